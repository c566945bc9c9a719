"""The distributed runtime against bare Zenoh, measured in the same run.

Every figure beside its floor: pose latency leader -> follower (two robot processes,
real time) against a bare put -> callback between two processes; lockstep steps/s
with N robot processes against a skeleton of N processes that only answer each tick;
real time at scale (deadline misses, CPU per process); a robot process's footprint
and spawn -> first pose against a process that only imports the same libraries and
opens a session.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import threading
import time
from functools import partial
from pathlib import Path
from typing import Any

import zenoh

from services import keys
from services.client import robot_stats
from services.messages import encode_clock, encode_pose, pack, unpack
from services.procs import free_port, stop
from services.zconf import zenoh_config

from .common import cpu_seconds, memory, pct, py, wait_until

POSE_BYTES = len(encode_pose("r1", 123456, 12.34, (1.0, 2.0, 0.5), 0.5, 0.01, "keep"))


def scenario(n: int, duration: float, path: Path) -> Path:
    """N robots in a column kept by deviated pursuit behind a leader driving straight."""
    lines = ['name = "bench"', "dt = 0.05", f"duration = {duration}", 'engine = "pymunk"', "",
             "[defaults]", "radius = 0.25", "v_max = 2.0", "omega_max = 2.0", ""]
    for k in range(n):
        lines += ["[[robots]]", f'id = "r{k}"', f"pose = [{-1.0 * k}, {0.05 * (k % 3)}, 0.0]"]
    lines += ["", "[formation]", 'shape = "column"', "spacing = 1.0",
              'architecture = "global"', "", "[leader]", 'motion = "straight"', "speed = 0.5",
              "heading = 0.0", "", "[init]", 'law = "none"', "", "[keep]", 'law = "pursuit"']
    path.write_text("\n".join(lines) + "\n")
    return path


class Site:
    """A router process and an observer session."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.procs: list[Any] = [py("-m", "services.cli", "router", "--listen", self.endpoint,
                                    log=tmp / "router.log")]
        # A client session opens once it is connected: the router is up after this.
        self.session = zenoh.open(zenoh_config("client", connect=[self.endpoint]))

    def zargs(self, fleet: str) -> list[str]:
        return ["--mode", "client", "--connect", self.endpoint, "--fleet", fleet]

    def spawn(self, name: str, *args: str, env: dict[str, str] | None = None) -> Any:
        p = py(*args, env=env, log=self.tmp / f"{name}.log")
        self.procs.append(p)
        return p

    def robots(self, fleet: str, sc: Path, n: int, *extra: str, hosts: int = 0,
               trace: bool = False) -> list[Any]:
        """Robots r0..r{n-1} of scenario ``sc``: a process each, or shared out over
        ``hosts`` processes (one session each). ``trace``: each process writes its
        ``--trace`` to :meth:`trace_of` its first robot when it ends."""
        groups = ([[f"r{k}"] for k in range(n)] if not hosts else
                  [[f"r{k}" for k in range(n) if k % hosts == h] for h in range(hosts)])
        return [self.spawn(f"{fleet}-{g[0]}", "-m", "services.cli", "robot",
                           *self.zargs(fleet), "--id", ",".join(g), "--scenario", str(sc),
                           *extra, *(("--trace", str(self.trace_of(fleet, g[0])))
                                     if trace else ())) for g in groups]

    def trace_of(self, fleet: str, robot: str) -> Path:
        return self.tmp / f"trace-{fleet}-{robot}.txt"

    def close(self) -> None:
        self.session.close()
        stop(self.procs[1:])
        stop(self.procs[:1])


def _alive(site: Site, fleet: str, n: int, timeout: float) -> None:
    seen: set[str] = set()
    cond = threading.Condition()

    def on(s: zenoh.Sample) -> None:
        with cond:
            if s.kind == zenoh.SampleKind.PUT:
                seen.add(str(s.key_expr))
            cond.notify_all()
    sub = site.session.liveliness().declare_subscriber(keys.all_alive(fleet), on, history=True)
    with cond:
        ok = cond.wait_for(lambda: len(seen) >= n, timeout)
    sub.undeclare()
    if not ok:
        raise TimeoutError(f"only {len(seen)} of {n} processes came up")


# ----------------------------------------------------------------------------- latency
def read_trace(path: Path, kind: str) -> dict[int, int]:
    """A robot's ``--trace`` events of one kind: seq (or command version) ->
    monotonic ns of its first occurrence (e.g. the first step that used pose seq)."""
    out: dict[int, int] = {}
    for ln in path.read_text().splitlines():
        k, q, ns = ln.split()
        if k == kind:
            out.setdefault(int(q), int(ns))
    return out


def latency_floor(site: Site, count: int, second: bool = False) -> list[float]:
    """One-way put -> callback between two bare processes, µs. ``second``: a third
    process subscribes to the same key (as the coordinator does to every pose)."""
    out = site.tmp / "lat.txt"
    lis = [site.spawn("listen", "-m", "bench.worker", "listen", "--connect", site.endpoint,
                      "--out", str(out))]
    if second:
        lis.append(site.spawn("listen2", "-m", "bench.worker", "listen", "--connect",
                              site.endpoint, "--id", "w1", "--watch", "w0",
                              "--out", str(site.tmp / "lat2.txt")))
    _alive(site, "bench", len(lis), 30)
    snd = site.spawn("send", "-m", "bench.worker", "send", "--connect", site.endpoint,
                     "--size", str(POSE_BYTES), "--count", str(count))
    snd.wait(120)
    for p in lis:
        p.wait(30)
    return [int(x) / 1e3 for x in out.read_text().split()]


def latency_runtime(site: Site, seconds: float) -> dict[str, list[float]]:
    """Leader publishes pose k -> follower's control step uses it, µs (two robot processes,
    real time, traced by --trace): ``total``, and its two parts: ``wire`` (publish
    -> the follower's callback has it) and ``robot`` (callback -> the step uses it)."""
    sc = scenario(2, 1e6, site.tmp / "pair.toml")
    fleet = "pair"
    robots = site.robots(fleet, sc, 2, "--clock", "realtime", trace=True)
    coord = site.spawn("coord-pair", "-m", "services.cli", "coordinator", *site.zargs(fleet),
                       "--scenario", str(sc), "--clock", "realtime",
                       "--steps", str(int(seconds * 20)))
    coord.wait(seconds + 60)
    for r in robots:
        r.wait(30)
    r0, r1 = site.trace_of(fleet, "r0"), site.trace_of(fleet, "r1")
    pub, recv, use = read_trace(r0, "pub"), read_trace(r1, "recv"), read_trace(r1, "use")
    seqs = [q for q in use if q in pub and q in recv and q > 20]
    return {"total": [(use[q] - pub[q]) / 1e3 for q in seqs],
            "wire": [(recv[q] - pub[q]) / 1e3 for q in seqs],
            "robot": [(use[q] - recv[q]) / 1e3 for q in seqs]}


# ----------------------------------------------------------------------------- lockstep
def skeleton_rate(site: Site, n: int, steps: int, follow: bool = False,
                  relay: bool = False) -> float:
    """Ticks/s of a driver that sends a tick and waits for one message from each of N bare
    processes (the lockstep floor). ``follow``: the processes have a robot's message
    pattern instead (all but the first also wait for the first's answer to the previous
    tick: a column in the global architecture, with no work). ``relay``: each tick
    carries the first's answer to the one before (as a relaying coordinator's ticks
    carry the pose of the global architecture's root), and every other process decodes
    it from there."""
    fleet = f"{'pat' if follow else 'rel' if relay else 'skel'}{n}"
    role = ["follower"] if follow else ["relay"] if relay else ["skeleton"]
    ws = [site.spawn(f"{fleet}-{i}", "-m", "bench.worker", *role, "--connect",
                     site.endpoint, "--fleet", fleet, "--id", f"w{i}",
                     "--size", str(POSE_BYTES),
                     *(["--leader", "w0"] if (follow or relay) and i > 0 else []))
          for i in range(n)]
    _alive(site, fleet, n, 60 + n)
    got = 0
    answers: dict[str, bytes] = {}
    lead = keys.pose(fleet, "w0")
    cond = threading.Condition()

    def on(s: zenoh.Sample) -> None:
        nonlocal got
        with cond:
            got += 1
            if relay and str(s.key_expr) == lead:
                answers["w0"] = s.payload.to_bytes()
            cond.notify_all()
    sub = site.session.declare_subscriber(keys.all_poses(fleet), on)
    pub = site.session.declare_publisher(keys.clock(fleet), express=True,
                                         congestion_control=zenoh.CongestionControl.BLOCK)
    time.sleep(0.5)  # the subscription reaching every worker: no event for that from here
    t0 = 0.0
    want = 0

    def answered() -> bool:
        return got >= want
    for k in range(steps + 10):
        if k == 10:
            t0 = time.perf_counter()
        with cond:
            want = got + n
            if relay:
                pub.put(encode_clock(k + 1, k * 0.05, 0.05, {}, 0, poses=dict(answers)))
                answers.clear()
            else:
                pub.put(pack({"step": k + 1}))
            if not cond.wait_for(answered, 10):
                raise TimeoutError(f"{fleet}: tick {k} unanswered")
    rate = steps / (time.perf_counter() - t0)
    pub.put(b"S")
    sub.undeclare()
    pub.undeclare()
    for w in ws:
        w.wait(30)
    return rate


def lockstep_rate(site: Site, n: int, steps: int, hosts: int = 0, relay: bool = False,
                  view: bool = False) -> float:
    """Steps/s of the coordinator and N robot processes on the bench scenario (with
    ``hosts``: the N robots shared out over that many processes, one session each;
    ``relay``: the coordinator's ticks carry the poses; ``view``: a ``formation view``
    process serves the fleet live to a WebSocket client subscribed to every channel)."""
    fleet = f"lock{n}h{hosts}{'r' if relay else ''}{'v' if view else ''}"
    watcher = _Watcher(site, fleet) if view else None
    sc = scenario(n, 1e6, site.tmp / f"lock{n}.toml")
    times: dict[int, float] = {}

    def on(s: zenoh.Sample) -> None:
        d = unpack(s.payload.to_bytes())
        times[int(d["step"])] = time.perf_counter()
    sub = site.session.declare_subscriber(keys.clock(fleet), on)
    rs = site.robots(fleet, sc, n, hosts=hosts)
    coord = site.spawn(f"{fleet}-coord", "-m", "services.cli", "coordinator",
                       *site.zargs(fleet), "--scenario", str(sc), "--steps", str(steps + 20),
                       "--join-timeout", str(60 + n), *(["--relay"] if relay else []))
    coord.wait(120 + n + steps)
    for r in rs:
        r.wait(30)
    sub.undeclare()
    if watcher is not None:
        watcher.close()
    a, b = 20, max(times)
    return (b - a) / (times[b] - times[a])


class _Watcher:
    """A live view of a fleet and a Foxglove client of it, taking every message."""

    def __init__(self, site: Site, fleet: str) -> None:
        from websockets.sync.client import connect
        from websockets.typing import Subprotocol

        port = free_port()
        self.proc = site.spawn(f"{fleet}-view", "-m", "services.cli", "view", "-q",
                               *site.zargs(fleet), "--port", str(port))
        deadline = time.monotonic() + 30
        while True:
            try:
                self.ws = connect(f"ws://127.0.0.1:{port}",
                                  subprotocols=[Subprotocol("foxglove.sdk.v1")])
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)  # (the view's server is not up yet)
        self.received = 0
        self.done = threading.Event()
        self.th = threading.Thread(target=self._read, daemon=True)
        self.th.start()

    def _read(self) -> None:
        import json

        subscribed: set[int] = set()
        while not self.done.is_set():
            try:
                msg = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:  # (closed)
                return
            if isinstance(msg, str):
                d = json.loads(msg)
                if d.get("op") == "advertise":
                    new = [c["id"] for c in d["channels"] if c["id"] not in subscribed]
                    subscribed.update(new)
                    self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": c, "channelId": c} for c in new]}))
            else:
                self.received += 1

    def close(self) -> None:
        self.done.set()
        self.th.join(5)
        self.ws.close()
        stop([self.proc])


# ----------------------------------------------------------------------------- real time
def realtime_scale(site: Site, n: int, seconds: float, hosts: int = 0, warm: float = 5.0
                   ) -> dict[str, float]:
    """N robots at 20 Hz, a process each (or shared out over ``hosts`` processes): deadline
    misses, rate, CPU per process, formation error (the window after ``warm`` s)."""
    fleet = f"rt{n}h{hosts}"
    sc = scenario(n, 1e6, site.tmp / f"rt{n}.toml")
    rs = site.robots(fleet, sc, n, "--clock", "realtime", hosts=hosts)
    tel: list[dict[str, Any]] = []
    events: list[dict[str, Any]] = []
    window = threading.Event()  # set while the measured window runs
    sub = site.session.declare_subscriber(keys.telemetry(fleet),
                                          lambda s: tel.append(unpack(s.payload.to_bytes())))
    # Every robot runs throughout: a deadline removal in the window is a false one.
    esub = site.session.declare_subscriber(
        keys.events(fleet),
        lambda s: events.append(unpack(s.payload.to_bytes())) if window.is_set() else None)
    coord = site.spawn(f"{fleet}-coord", "-m", "services.cli", "coordinator",
                       *site.zargs(fleet),
                       "--scenario", str(sc), "--clock", "realtime",
                       "--steps", "10000000", "--join-timeout", str(60 + n))
    _alive(site, fleet, n, 60 + n)
    wait_until(lambda: tel, 60 + n, "telemetry")
    time.sleep(warm)  # let the formation settle before the measured window
    cpu0 = [cpu_seconds(p.pid) for p in rs]
    st0 = _stats(site, fleet, n)
    t0 = time.monotonic()
    first = len(tel)
    window.set()
    time.sleep(seconds)
    window.clear()
    st1 = _stats(site, fleet, n)
    wall = time.monotonic() - t0
    cpu1 = [cpu_seconds(p.pid) for p in rs]
    err = worst_range_error(tel[-1])
    err_window = max((worst_range_error(t) for t in tel[first:]), default=float("nan"))
    removed = sum(1 for e in events if e.get("kind") == "lost"
                  and e.get("detail", {}).get("reason") == "deadline")
    sub.undeclare()
    esub.undeclare()
    stop([coord], timeout=30)  # it runs until told (SIGTERM: it tells the robots to stop too)
    # A starved machine can lose the coordinator's stop (or kill it before it is sent):
    # what is still running then gets its own SIGTERM.
    end = time.monotonic() + 30
    for r in rs:
        try:
            r.wait(max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    stop(rs)
    steps = sum(st1[r]["seq"] - st0[r]["seq"] for r in st1 if r in st0)
    late = sum(st1[r]["late"] - st0[r]["late"] for r in st1 if r in st0)
    return {"steps": steps, "late": late, "miss_pct": 100.0 * late / max(1, steps),
            "rate_hz": steps / wall / n,
            "cpu_pct": 100.0 * statistics.mean(b - a for a, b in zip(cpu0, cpu1, strict=True))
            / wall, "range_error": err, "range_error_window": err_window,
            "deadline_removals": removed}


def worst_range_error(telemetry: dict[str, Any]) -> float:
    """The largest |range error| over the edges of one coordinator telemetry message, m."""
    return max((abs(e["range_error"]) for e in telemetry["edges"]), default=float("nan"))


def _stats(site: Site, fleet: str, n: int) -> dict[str, dict[str, Any]]:
    """The stats of robots r0..r{n-1} that answer."""
    got = {f"r{k}": robot_stats(site.session, fleet, f"r{k}") for k in range(n)}
    return {r: st for r, st in got.items() if st is not None}


# ----------------------------------------------------------------------------- footprint
FLOOR_CODE = ("import sys, zenoh, numpy, pymunk, msgpack\n"
              "from services.zconf import zenoh_config\n"
              "from services import keys\n"
              "s = zenoh.open(zenoh_config('client', connect=[sys.argv[1]]))\n"
              "p = s.declare_publisher(keys.pose('foot', 'floor'))\n"
              "import time\n"
              "while True:\n"
              "    p.put(b'x'); time.sleep(0.05)\n")


def footprint(site: Site) -> dict[str, float]:
    """Spawn -> first pose and RSS/USS after 2 s: a robot process and the floor process."""
    first: dict[str, float] = {}

    def on(s: zenoh.Sample) -> None:
        first.setdefault(keys.robot_of(str(s.key_expr)) or "", time.monotonic())
    sub = site.session.declare_subscriber(keys.all_poses("foot"), on)
    time.sleep(0.3)  # the subscription reaching the router (no event for it here)
    out: dict[str, float] = {}
    for name, args in (("floor", ["-c", FLOOR_CODE, site.endpoint]),
                       ("robot", ["-m", "services.cli", "robot", *site.zargs("foot"), "--id",
                                  "robot", "--pose=0,0,0", "--clock", "realtime"])):
        t0 = time.monotonic()
        p = site.spawn(f"foot-{name}", *args)
        wait_until(partial(first.__contains__, name), 30, f"{name}'s first pose")
        out[f"{name}_first_s"] = first[name] - t0
        time.sleep(2.0)
        out[f"{name}_rss_mb"], out[f"{name}_uss_mb"] = memory(p.pid)
        stop([p])
    code = ("import sys; import services.cli, services.robot; "
            "from formation_lib.scenario import load_robot; "
            "print(','.join(m for m in ('networkx', 'scipy', 'matplotlib') if m in sys.modules))")
    q = py("-c", code, log=site.tmp / "imports.txt")
    q.wait(60)
    out["heavy_imports"] = (site.tmp / "imports.txt").read_text().strip() or "none"  # type: ignore[assignment]
    sub.undeclare()
    return out


def run(quick: bool, repeats: int) -> dict[str, Any]:
    """Every runtime figure with its floor (medians over ``repeats`` where repeated)."""
    res: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as d:
        site = Site(Path(d))
        try:
            floors, floors2, runs, parts = [], [], [], []
            for _ in range(repeats):
                f = latency_floor(site, 40 if quick else 400)
                f2 = latency_floor(site, 40 if quick else 400, second=True)
                r = latency_runtime(site, 3 if quick else 15)
                floors.append((pct(f, 50), pct(f, 99)))
                floors2.append((pct(f2, 50), pct(f2, 99)))
                runs.append((pct(r["total"], 50), pct(r["total"], 99)))
                parts.append((pct(r["wire"], 50), pct(r["wire"], 99), pct(r["robot"], 50),
                              pct(r["robot"], 99)))
            res["latency"] = {"floor_p50": statistics.median(x[0] for x in floors),
                              "floor_p99": statistics.median(x[1] for x in floors),
                              "floor2_p50": statistics.median(x[0] for x in floors2),
                              "floor2_p99": statistics.median(x[1] for x in floors2),
                              "p50_ratio2": statistics.median(
                                  r[0] / f[0] for f, r in zip(floors2, runs, strict=True)),
                              "p99_ratio2": statistics.median(
                                  r[1] / f[1] for f, r in zip(floors2, runs, strict=True)),
                              "p50": statistics.median(x[0] for x in runs),
                              "p99": statistics.median(x[1] for x in runs),
                              **{f"{part}_p{q}": statistics.median(x[i] for x in parts)
                                 for i, (part, q) in enumerate([("wire", 50), ("wire", 99),
                                                                ("robot", 50), ("robot", 99)])},
                              # within each repeat (floor and robots back to back): the
                              # floor moves by up to 1.7x between runs here
                              "p50_ratio": statistics.median(
                                  r[0] / f[0] for f, r in zip(floors, runs, strict=True)),
                              "p99_ratio": statistics.median(
                                  r[1] / f[1] for f, r in zip(floors, runs, strict=True))}
            _progress(f"latency: {res['latency']}")
            res["lockstep"] = []
            # (quick: one size, with a root, a follower and, in two hosts, a link across)
            for n in ([3] if quick else [2, 10, 30, 100]):
                steps = 60 if quick else max(100, min(600, 6000 // n))
                # Interleaved, one of each per repeat, and ratios taken within a repeat:
                # this machine's speed drifts within minutes.
                reps = [{"skeleton": skeleton_rate(site, n, steps),
                         "pattern": skeleton_rate(site, n, steps, follow=True),
                         "runtime": lockstep_rate(site, n, steps),
                         # the same robots in two processes (one per core), a session each
                         "hosted": lockstep_rate(site, n, steps, hosts=2),
                         # the leaders' poses relayed in the ticks (coordinator --relay)
                         "relay_pattern": skeleton_rate(site, n, steps, relay=True),
                         "relayed": lockstep_rate(site, n, steps, relay=True),
                         "hosted_relayed": lockstep_rate(site, n, steps, hosts=2, relay=True),
                         # a live view attached (formation view and a Foxglove client)
                         "viewed": lockstep_rate(site, n, steps, view=True)}
                        for _ in range(repeats)]
                row: dict[str, float] = {"n": n}
                for key in reps[0]:
                    row[key] = statistics.median(r[key] for r in reps)
                for key, floor in (("pattern", "skeleton"), ("runtime", "skeleton"),
                                   ("hosted", "skeleton"), ("runtime", "pattern"),
                                   ("relay_pattern", "skeleton"), ("relayed", "skeleton"),
                                   ("relayed", "relay_pattern"), ("relayed", "runtime"),
                                   ("hosted_relayed", "skeleton"), ("viewed", "runtime")):
                    row[f"{key}/{floor}"] = statistics.median(r[key] / r[floor] for r in reps)
                res["lockstep"].append(row)
                _progress(f"lockstep N={n}: " + ", ".join(f"{k} {v:.3g}" for k, v in row.items()))
            n_rt = 4 if quick else 100
            warm = 1.0 if quick else 5.0
            res["realtime"] = realtime_scale(site, n_rt, 3 if quick else 60, warm=warm)
            res["realtime"]["n"] = n_rt
            _progress(f"real time, {n_rt} processes: {res['realtime']}")
            res["realtime_hosted"] = realtime_scale(site, n_rt, 3 if quick else 60, hosts=2,
                                                    warm=warm)
            if not quick:  # the scale issue's case: 1 000 robots in 4 hosts at 20 Hz
                res["realtime_1000"] = realtime_scale(site, 1000, 30, hosts=4, warm=warm)
            res["footprint"] = footprint(site)
        finally:
            site.close()
    return res


def _progress(line: str) -> None:
    """Each figure as it is measured (stderr): a long run that fails late keeps them."""
    print(f"[bench] {line}", file=sys.stderr, flush=True)


__all__ = ["run", "scenario", "worst_range_error", "POSE_BYTES"]
