"""``formation demo``: router, coordinator, logger and N robots as separate OS processes.

The story (``services/demo.toml``): the robots initialize a static diamond by
linear navigation functions, move off as a column behind a leader on a path,
reshape to a line abreast, one robot's process is killed and the coordinator
repairs the formation, a sub-formation splits off and rejoins. At the end the
demo reads the logger's MCAP back, prints a summary table, writes the figure and
the summary, and exits 0 only when the formation errors are within the
scenario's tolerances.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import re
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from formation_lib.metrics import edge_errors
from formation_lib.plot import plot_trajectories
from formation_lib.scenario import load_scenario

from . import keys
from .messages import MessageError, decode_clock
from .procs import free_port, stop
from .replay import read_recording
from .zconf import zenoh_config

__all__ = ["MAX_ROBOTS", "run_demo", "demo_scenario"]

#: Most robot processes the demo starts.
MAX_ROBOTS = 200


def _check_robots(robots: int) -> None:
    if robots < 4:
        raise ValueError("the demo needs at least 4 robots (its split and rejoin use R3, "
                         "and one robot is killed)")
    if robots > MAX_ROBOTS:
        # Each robot is an OS process: a slip of the keyboard should not start a
        # million of them on a laptop.
        raise ValueError(f"the demo starts a process per robot: at most {MAX_ROBOTS}, "
                         f"got {robots} (for more robots on one machine, host several in "
                         "one process: formation robot --id r1,r2,...)")


#: When the demo kills its last robot's process, as a fraction of the run.
KILL_AT = 0.52

_REJOIN = re.compile(r'(?m)^\[\[events\]\]\n(?P<t>t = .*\n)kind = "rejoin"\n'
                     r'sub_leader = "(?P<sub>[^"]+)"\nleader = .*\nrange = .*\nangle = .*\n')


def demo_scenario(robots: int, duration: float | None, path: Path,
                  kill_at: float | None = None) -> Path:
    """The packaged story with ``robots`` robots (4 to :data:`MAX_ROBOTS`), written to
    ``path``; its last robot to be killed at ``kill_at`` simulated seconds (default:
    :data:`KILL_AT` of the duration)."""
    _check_robots(robots)
    text = resources.files("services").joinpath("demo.toml").read_text()
    head, _, rest = text.partition("[[robots]]")
    tail = rest[rest.index("[formation]"):]
    lines = []
    for k in range(robots):
        if k == 0:
            x, y, th = 0.0, 0.0, 0.0
        else:
            x = -1.6 * k
            y = (-1) ** k * (1.2 + 0.4 * (k % 3))
            th = (-1) ** k * 15.0
        lines.append(f'[[robots]]\nid = "R{k + 1}"\npose = [{x:.2f}, {y:.2f}, {th:.1f}]\n')
    out = head + "\n".join(lines) + "\n" + tail
    if duration is not None:
        out = re.sub(r"(?m)^duration = .*$", f"duration = {float(duration)}", out)
    path.write_text(_rejoin_where_it_left(out, f"R{robots}", kill_at))
    return path


def _rejoin_where_it_left(text: str, victim: str, kill_at: float | None) -> str:
    """The story with its rejoin putting the robot split off back where it left: under
    the leader it had at the split, at the same range and angle. Who that is depends on
    the number of robots (the diamond's slots are assigned, and the reshapes deal the
    robots out from there) and on whether ``victim``, killed at ``kill_at`` (s), was
    that leader; a fixed leader and offset stacked two robots in one slot for 16 of
    the counts from 4 to 40, and the scenario was refused."""
    from formation_lib.director import apply_change
    from formation_lib.engine import Event
    from formation_lib.scenario import parse_scenario

    m = _REJOIN.search(text)
    assert m is not None, "the packaged story has a rejoin"
    sub = m["sub"]
    su = parse_scenario(text[:m.start()] + text[m.end():]).setup  # (without the rejoin)
    kill = KILL_AT * su.duration if kill_at is None else kill_at
    events = sorted([*su.events, Event(t=kill, kind="remove", args={"id": victim})],
                    key=lambda e: e.t)
    g, laws = su.graph, su.laws
    motions: dict[str, Mapping[str, Any]] = {}
    for ev in events:
        if ev.kind == "split" and ev.args["at"] == sub:
            break
        g, laws, motions = apply_change(g, laws, motions, ev.kind, ev.args)
    else:
        raise AssertionError("the packaged story splits where it rejoins")
    leader = g.leader_of(sub)
    assert leader is not None, f"{sub} leads the formation when it splits"
    rng, ang = g.edge(leader, sub)
    return (text[:m.start()] + f'[[events]]\n{m["t"]}kind = "rejoin"\nsub_leader = "{sub}"\n'
            f'leader = "{leader}"\nrange = {rng!r}\nangle = {math.degrees(ang)!r}\n'
            + text[m.end():])


def run_demo(robots: int = 6, duration: float | None = None, realtime: bool = False,
             out: str | Path = "runs/demo", kill_at: float | None = None, fleet: str = "demo",
             quiet: bool = False) -> int:
    """Run the demo; returns the exit code. The last robot's process is killed at
    ``kill_at`` simulated seconds (default: 52 % of the duration)."""
    out = Path(out)
    _check_robots(robots)  # before anything is made
    out.mkdir(parents=True, exist_ok=True)
    # One demo at a time in a directory: a second one would write over the first's
    # scenario and logs while it runs (its logger is refused the MCAP, see McapLog).
    lock = (out / ".demo.lock").open("w")
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        lock.close()
        raise ValueError(f"another demo is running in {out}: give it another --out") from None
    try:
        return _run_demo(robots, duration, realtime, out, kill_at, fleet, quiet)
    finally:
        lock.close()


def _run_demo(robots: int, duration: float | None, realtime: bool, out: Path,
              kill_at: float | None, fleet: str, quiet: bool) -> int:
    # Kept with the outputs (not in a temporary directory, which was left behind): the
    # run's own scenario, which `formation run` takes again in-process.
    scen_path = demo_scenario(robots, duration, out / "demo.toml", kill_at)
    sc = load_scenario(scen_path)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    client = ["--mode", "client", "--connect", endpoint, "--fleet", fleet]
    cli = [sys.executable, "-m", "services.cli"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs: dict[str, subprocess.Popen[bytes]] = {}
    logs = {}

    def spawn(name: str, args: list[str]) -> None:
        logs[name] = (out / f"{name}.log").open("wb")
        procs[name] = subprocess.Popen(cli + args, stdout=logs[name], stderr=subprocess.STDOUT,
                                       env=env)

    say = (lambda *a: None) if quiet else (lambda *a: print(*a, flush=True))
    clock = "realtime" if realtime else "lockstep"
    victim = sc.setup.robots[-1].id
    if kill_at is None:
        kill_at = KILL_AT * sc.setup.duration
    t_start = time.monotonic()
    code = 1
    try:
        spawn("router", ["router", "--listen", endpoint])
        with zenoh.open(zenoh_config("client", connect=[endpoint])) as session:
            ticks: list[dict[str, Any]] = []
            got = threading.Event()

            def on_clock(sample: zenoh.Sample) -> None:
                try:
                    ticks.append(decode_clock(sample.payload.to_bytes()))
                    got.set()
                except MessageError:
                    pass

            sub = session.declare_subscriber(keys.clock(fleet), on_clock)
            spawn("logger", ["logger", "--out", str(out / "run.mcap")] + client)
            for r in sc.setup.robots:
                spawn(r.id, ["robot", "--id", r.id, "--scenario", str(scen_path), "--clock", clock]
                      + client)
            spawn("coordinator", ["coordinator", "--scenario", str(scen_path), "--clock", clock]
                  + client)
            say(f"demo: {len(sc.setup.robots)} robots, {clock}, {sc.setup.duration:g} s of "
                f"simulated time; logs in {out}/")
            killed = False
            last = -1.0
            while procs["coordinator"].poll() is None:
                got.wait(0.5)
                got.clear()
                t = ticks[-1]["t"] if ticks else 0.0
                if realtime:
                    t = time.monotonic() - t_start
                if not killed and t >= kill_at:
                    procs[victim].kill()
                    killed = True
                    say(f"  t = {t:6.1f} s: killed robot {victim} (pid {procs[victim].pid})")
                if t - last >= 10.0:
                    last = t
                    say(f"  t = {t:6.1f} s")
            sub.undeclare()
        coord_rc = procs["coordinator"].returncode
        stop(p for name, p in procs.items() if name != "router")  # the logger finishes its file
        code = summarise(out, sc, victim, coord_rc, time.monotonic() - t_start, say)
    finally:
        stop(procs.values())
        for fh in logs.values():
            fh.close()
    return code


def summarise(out: Path, sc: Any, victim: str, coord_rc: int | None, wall: float,
              say: Any) -> int:
    rec = read_recording(out / "run.mcap")
    g = rec.graph
    if g is None:
        say("demo: FAILED - the coordinator never announced its final graph")
        return 1
    last = np.full((len(rec.ids), 3), np.nan)
    for j in range(len(rec.ids)):
        ok = np.flatnonzero(np.isfinite(rec.poses[:, j, 0]))
        if len(ok):
            last[j] = rec.poses[ok[-1], j]
    errs = edge_errors(g, rec.ids, last)
    poses = sum(v for k, v in rec.counts.items() if k.endswith("/pose"))
    last_row = int(np.nanmax([np.flatnonzero(np.isfinite(rec.poses[:, j, 0])).max()
                              for j in range(len(rec.ids))]))
    steps = rec.first_step + last_row
    rows = [{"leader": u, "follower": v, "range_error": e[0],
             "angle_error_deg": math.degrees(e[1])} for (u, v), e in errs.items()]
    max_r = max((abs(e[0]) for e in errs.values()), default=0.0)
    max_a = max((abs(math.degrees(e[1])) for e in errs.values()), default=0.0)
    P = last[[rec.ids.index(r) for r in g.ids]]
    d = np.hypot(*(P[:, None, :2] - P[None, :, :2]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    lost = [e for e in rec.events if e.get("kind") == "lost"]
    fails = []
    if "max_range_error" in sc.expect and max_r > sc.expect["max_range_error"]:
        fails.append(f"max range error {max_r:.4f} m > {sc.expect['max_range_error']}")
    if "max_angle_error" in sc.expect and max_a > math.degrees(sc.expect["max_angle_error"]):
        fails.append(f"max angle error {max_a:.3f} deg > "
                     f"{math.degrees(sc.expect['max_angle_error']):.3f}")
    if victim in g:
        fails.append(f"killed robot {victim} is still in the graph")
    if coord_rc != 0:
        fails.append(f"coordinator exited with {coord_rc}")
    summary = {"edges": rows, "max_range_error": max_r, "max_angle_error_deg": max_a,
               "min_distance_final": float(d.min()) if len(P) > 1 else None,
               "pose_messages": poses, "steps": steps, "wall_seconds": wall,
               "steps_per_second": steps / wall if wall > 0 else None,
               "lost": [e["detail"].get("robot") for e in lost],
               "graph_version": g.version, "failures": fails}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    plot_trajectories(rec.t, rec.ids, rec.poses, out / "demo.png", title="formation demo",
                      edges=list(g.edges))
    say("\n  edge           range error (m)   angle error (deg)")
    for r in rows:
        say(f"  {r['leader']:>4} -> {r['follower']:<4}   {r['range_error']:14.5f}"
            f"   {r['angle_error_deg']:15.3f}")
    say(f"\n  steps {steps}, pose messages {poses}, {summary['steps_per_second']:.1f} steps/s "
        f"(wall), robots lost {summary['lost']}, graph version {g.version}")
    say(f"  outputs: {out / 'run.mcap'}, {out / 'demo.png'}, {out / 'summary.json'}; "
        f"the scenario: {out / 'demo.toml'}")
    for f in fails:
        say(f"  FAILED {f}")
    return 1 if fails else 0
