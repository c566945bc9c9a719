"""Lockstep with many robots in a few host processes, against a skeleton of the same
processes that does no work (``python -m bench --only hosts``).

Runtime: a router, ``H`` host processes (``formation robot --id ...``) and the
coordinator, on the demo's story with ``N`` robots (``services/demo.toml``); its rate is
timed on the clock ticks, from the 20th to the last. Floor: the same processes' bare
pattern - a coordinator that ticks once it holds the step's ``N`` poses, hosts that put
their share of ``N`` poses (90 bytes, batched, blocking) on each tick.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from functools import partial
from pathlib import Path
from typing import Any

import zenoh

from services import keys
from services.demo import demo_scenario, host_groups
from services.procs import free_port, stop
from services.zconf import zenoh_config

from .common import median_of, py, table

#: Ticks before the rate is timed (the start, the first commands).
WARM = 20


def _open(endpoint: str) -> zenoh.Session:
    return zenoh.open(zenoh_config("client", connect=[endpoint]))


def _skeleton_host(endpoint: str, h: int, hosts: int, n: int) -> None:
    with _open(endpoint) as s:
        pubs = [s.declare_publisher(f"skel/robots/r{i}/pose", express=False,
                                    congestion_control=zenoh.CongestionControl.BLOCK)
                for i in range(h, n, hosts)]
        ticks: list[bytes] = []
        cond = threading.Condition()

        def on_tick(sample: zenoh.Sample) -> None:
            with cond:
                ticks.append(sample.payload.to_bytes())
                cond.notify()
        sub = s.declare_subscriber("skel/clock", on_tick)
        token = s.liveliness().declare_token(f"skel/alive/{h}")
        payload = bytes(90)
        while True:
            with cond:
                cond.wait_for(lambda: bool(ticks), timeout=30.0)
                if not ticks:
                    break
                tick = ticks.pop(0)
            if tick == b"stop":
                break
            for p in pubs:
                p.put(payload)
        token.undeclare()
        sub.undeclare()


def routers(count: int) -> tuple[list[str], list[Any]]:
    """``count`` routers on loopback, each after the first linked to the first (two sites
    as the README's "Run it across machines" links them): their endpoints and processes."""
    ends = [f"tcp/127.0.0.1:{free_port()}" for _ in range(count)]
    procs = [py("-m", "services.cli", "router", "--listen", ends[0])]
    procs += [py("-m", "services.cli", "router", "--listen", e, "--connect", ends[0])
              for e in ends[1:]]
    return ends, procs


def skeleton(n: int, hosts: int, steps: int, sites: int = 1) -> float:
    """Steps/s of the no-work pattern (host h behind router h mod ``sites``; the driver
    behind the first)."""
    ends, procs = routers(sites)
    endpoint = ends[0]
    try:
        procs += [py("-m", "bench.hosts", "--skeleton-host", ends[h % sites], str(h),
                     str(hosts), str(n)) for h in range(hosts)]
        with _open(endpoint) as s:
            got = [0]
            full = threading.Event()

            def on_pose(sample: zenoh.Sample) -> None:
                got[0] += 1
                if got[0] >= n:
                    full.set()
            sub = s.declare_subscriber("skel/robots/*/pose", on_pose)
            clock = s.declare_publisher("skel/clock", express=True)
            end = time.monotonic() + 60.0
            while sum(r.ok is not None for r in s.liveliness().get("skel/alive/*")) < hosts:
                if time.monotonic() > end:
                    raise TimeoutError("skeleton hosts did not start")
                time.sleep(0.1)
            t0 = time.monotonic()
            for k in range(steps + WARM):
                if k == WARM:
                    t0 = time.monotonic()
                got[0] = 0
                full.clear()
                clock.put(b"tick")
                if not full.wait(30.0):
                    raise TimeoutError(f"skeleton step {k}: {got[0]} of {n} poses")
            rate = steps / (time.monotonic() - t0)
            clock.put(b"stop")
            sub.undeclare()
        return rate
    finally:
        stop(procs)


def runtime(n: int, hosts: int, steps: int, tmp: Path, extra: tuple[str, ...] = (),
            sites: int = 1) -> float:
    """Steps/s of the runtime on the demo story with ``n`` robots in ``hosts`` hosts
    (host k behind router k mod ``sites``; the coordinator behind the first)."""
    scen = demo_scenario(n, None, tmp / f"story{n}.toml")
    from formation_lib.scenario import load_robot

    ids = [r.id for r in load_robot(scen).robots]
    ends, procs = routers(sites)
    endpoint = ends[0]
    fleet = "benchhosts"

    def client(k: int) -> list[str]:
        return ["--mode", "client", "--connect", ends[k % sites], "--fleet", fleet]
    try:
        with _open(endpoint) as s:
            stamps: list[float] = []
            done = threading.Event()

            def on_tick(_: zenoh.Sample) -> None:
                stamps.append(time.monotonic())
                if len(stamps) >= WARM + steps:
                    done.set()
            sub = s.declare_subscriber(keys.clock(fleet), on_tick)
            for k, group in enumerate(host_groups(ids, ids[-1], hosts)):
                procs.append(py("-m", "services.cli", "robot", "--id", ",".join(group),
                                "--scenario", str(scen), "--clock", "lockstep", *client(k),
                                log=tmp / f"host{k}.log"))
            procs.append(py("-m", "services.cli", "coordinator", "--scenario", str(scen),
                            "--clock", "lockstep", "--steps", str(WARM + steps + 5), *client(0),
                            *extra, log=tmp / "coordinator.log"))
            if not done.wait(120.0 + steps):
                raise TimeoutError(f"{len(stamps)} of {WARM + steps} ticks: see "
                                   f"{tmp / 'coordinator.log'}")
            sub.undeclare()
        return steps / (stamps[WARM + steps - 1] - stamps[WARM - 1])
    finally:
        stop(procs)


def _echo(endpoint: str) -> None:
    with _open(endpoint) as s:
        pub = s.declare_publisher("lat/pong", express=True)
        sub = s.declare_subscriber("lat/ping", lambda sample: pub.put(sample.payload))
        token = s.liveliness().declare_token("lat/alive")
        done = threading.Event()
        stop_sub = s.declare_subscriber("lat/stop", lambda _: done.set())
        done.wait(300.0)
        for d in (stop_sub, token, sub, pub):
            d.undeclare()


def latency(sites: int, count: int = 400) -> tuple[float, float]:
    """p50 and p99 of half a put -> put round trip (µs), the echo behind the last router
    and the driver behind the first: one router, or two linked."""
    ends, procs = routers(sites)
    procs.append(py("-m", "bench.hosts", "--echo", ends[-1]))
    try:
        with _open(ends[0]) as s:
            got = threading.Event()
            sub = s.declare_subscriber("lat/pong", lambda _: got.set())
            ping = s.declare_publisher("lat/ping", express=True)
            end = time.monotonic() + 60.0
            while not any(r.ok is not None for r in s.liveliness().get("lat/alive")):
                if time.monotonic() > end:
                    raise TimeoutError("echo did not start")
                time.sleep(0.1)
            half = []
            for k in range(count + 20):
                got.clear()
                t0 = time.perf_counter()
                ping.put(bytes(90))
                if not got.wait(5.0):
                    raise TimeoutError(f"no echo of ping {k}")
                if k >= 20:
                    half.append((time.perf_counter() - t0) / 2 * 1e6)
            s.put("lat/stop", b"")
            sub.undeclare()
        half.sort()
        return half[len(half) // 2], half[int(len(half) * 0.99)]
    finally:
        stop(procs)


def run(quick: bool, repeats: int) -> dict[str, Any]:
    sizes = [(40, 2)] if quick else [(100, 2), (1000, 4)]
    steps = 30 if quick else 300
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as d:
        for n, hosts in sizes:
            for sites in (1, 2):
                floor, _ = median_of(partial(skeleton, n, hosts, steps, sites), repeats)
                rate, _ = median_of(partial(runtime, n, hosts, steps, Path(d), sites=sites),
                                    repeats)
                out[f"{n}/{hosts}/{sites}"] = {"robots": n, "hosts": hosts, "routers": sites,
                                               "floor": floor, "rate": rate}
                print(f"N={n} in {hosts} hosts, {sites} router(s): skeleton {floor:.1f}, "
                      f"runtime {rate:.1f} steps/s", flush=True)
        for sites in (1, 2):
            p50, p99 = latency(sites)
            out[f"latency/{sites}"] = {"routers": sites, "p50": p50, "p99": p99}
            print(f"{sites} router(s): half a round trip p50 {p50:.0f} µs, p99 {p99:.0f} µs",
                  flush=True)
    return out


def tables(res: dict[str, Any]) -> list[str]:
    rows = [(r["robots"], r["hosts"], r["routers"], r["floor"], r["rate"],
             r["rate"] / r["floor"], 1e3 / r["rate"])
            for k, r in res.items() if not k.startswith("latency")]
    lat = [(r["routers"], r["p50"], r["p99"]) for k, r in res.items()
           if k.startswith("latency")]
    return [*table(["robots", "host processes", "routers", "skeleton steps/s (floor)",
                    "runtime steps/s", "× floor", "ms a step"], rows), "",
            *table(["routers between the two", "p50 µs", "p99 µs"], lat)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.hosts", description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skeleton-host", nargs=4, metavar=("ENDPOINT", "H", "HOSTS", "N"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--echo", metavar="ENDPOINT", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.echo:
        _echo(a.echo)
        return 0
    if a.skeleton_host:
        endpoint, h, hosts, n = a.skeleton_host
        _skeleton_host(endpoint, int(h), int(hosts), int(n))
        return 0
    print("\n".join(tables(run(a.quick, a.repeats))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
