"""``formation demo``: router, coordinator, logger and N robots as separate OS processes.

The story (``services/demo.toml``): the robots initialize a static diamond by
linear navigation functions, move off as a column behind a leader on a path and
turn, reshape to a line abreast, one robot's process is killed and the coordinator
repairs the formation, a sub-formation splits off and rejoins. At the end the
demo reads the logger's MCAP back, prints a summary table, writes the figure and
the summary, and exits 0 only when the formation held the scenario's tolerances
as each phase ended (lockstep), and at the end.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Mapping
from importlib import resources
from itertools import groupby
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w
import zenoh

from formation_lib.engine import Setup
from formation_lib.graph import FormationGraph
from formation_lib.metrics import edge_errors
from formation_lib.plot import plot_trajectories
from formation_lib.scenario import load_scenario
from formation_lib.warmup import needs_warming, warm_kernels

from . import keys
from .messages import MessageError, decode_clock
from .procs import free_port, stop
from .progress import ProgressLine
from .replay import read_recording
from .zconf import zenoh_config

__all__ = ["MAX_ROBOTS", "run_demo", "demo_scenario"]

#: Most robot processes the demo starts.
MAX_ROBOTS = 200
#: Most robots the demo runs in host processes (``--hosts``).
MAX_HOSTED = 10_000
#: Most host processes.
MAX_HOSTS = 64


def _check_robots(robots: int, hosts: int = 0) -> None:
    if robots < 4:
        raise ValueError("the demo needs at least 4 robots (its split and rejoin use R3, "
                         "and one robot is killed)")
    if not 0 <= hosts <= MAX_HOSTS:
        raise ValueError(f"--hosts must be 0 (a process per robot) to {MAX_HOSTS}, got {hosts}")
    if hosts and robots > MAX_HOSTED:
        raise ValueError(f"the demo runs at most {MAX_HOSTED} robots in host processes, got "
                         f"{robots}")
    if not hosts and robots > MAX_ROBOTS:
        # Each robot is an OS process: a slip of the keyboard should not start a
        # million of them on a laptop.
        raise ValueError(f"the demo starts a process per robot: at most {MAX_ROBOTS}, "
                         f"got {robots} (for more robots on one machine, host them in a few "
                         "processes: formation demo --hosts 4, or formation robot --id "
                         "r1,r2,...)")


def host_groups(ids: list[str], victim: str, hosts: int) -> list[list[str]]:
    """The robots of each process: with ``hosts``, every robot but the one the demo
    kills shared out over that many host processes (dealt in turn, so each holds a share
    of every part of the formation), the victim alone in its own (so killing it kills
    one robot); without, a process per robot.

    Examples
    --------
    >>> host_groups(["R1", "R2", "R3", "R4", "R5"], "R5", 2)
    [['R1', 'R3'], ['R2', 'R4'], ['R5']]
    >>> host_groups(["R1", "R2"], "R2", 0)
    [['R1'], ['R2']]
    """
    if not hosts:
        return [[r] for r in ids]
    rest = [r for r in ids if r != victim]
    return [g for g in (rest[k::hosts] for k in range(hosts)) if g] + [[victim]]


#: After the run, the demo waits for the coordinator's last event and for poses to go
#: quiet this long (s), at most DRAIN_MAX s, before it stops the logger.
DRAIN_QUIET = 1.0
DRAIN_MAX = 60.0
#: Longest the logger is given to write its queue and close its file (s).
LOGGER_FINISH = 300.0

#: When the demo kills a robot's process (:func:`story_victim`), as a fraction of the
#: run: in the line abreast, before the split.
KILL_AT = 0.56

#: The robot count the story's own clock is set for. A longer formation takes longer to
#: form (its tail has further to go), so with more robots every phase is stretched in
#: proportion: at 10 robots the column's tail takes 41 s to settle against 23 s at 6.
STORY_ROBOTS = 6

def demo_scenario(robots: int, duration: float | None, path: Path,
                  kill_at: float | None = None) -> Path:
    """The packaged story with ``robots`` robots (4 to :data:`MAX_HOSTED`), written to
    ``path``; a robot (:func:`story_victim`) to be killed at ``kill_at`` simulated
    seconds (default: :data:`KILL_AT` of the duration).

    The story is told over ``duration`` s: every event comes at the same fraction of the
    run and the leader's path is stretched with it (its speed is kept). By default the
    packaged duration, stretched by ``robots`` / :data:`STORY_ROBOTS` past that many."""
    _check_robots(robots, hosts=1)  # (how many processes run it is run_demo's to check)
    doc = story_document(robots, duration)
    _rejoin_where_it_left(doc, kill_at)
    path.write_text(f"# `formation demo --robots {robots}`: services/demo.toml (the story, "
                    "told there) for this run\n" + tomli_w.dumps(doc))
    return path


def story_document(robots: int, duration: float | None) -> dict[str, Any]:
    """The packaged story as a TOML document, with ``robots`` robots and told over
    ``duration`` s (see :func:`demo_scenario`)."""
    doc = tomllib.loads(resources.files("services").joinpath("demo.toml").read_text())
    f = (float(duration) / doc["duration"] if duration is not None
         else max(1.0, robots / STORY_ROBOTS))
    poses = [(0.0, 0.0, 0.0)] + [(-1.6 * k, (-1) ** k * (1.2 + 0.4 * (k % 3)),
                                  (-1) ** k * 15.0) for k in range(1, robots)]
    doc["robots"] = [{"id": f"R{k + 1}", "pose": [round(x, 2), round(y, 2), th]}
                     for k, (x, y, th) in enumerate(poses)]
    # Stretched f times: its duration, its events' times and its waypoints (a leader at
    # the same speed reaches each at the same fraction of the run).
    doc["duration"] *= f
    for ev in doc.get("events", []):
        ev["t"] *= f
        if "waypoints" in ev:
            ev["waypoints"] = [[x * f for x in p] for p in ev["waypoints"]]
    return doc


def story_phases(setup: Setup, victim: str | None, kill_at: float | None
                 ) -> list[tuple[float, str, FormationGraph]]:
    """The story's phases: ``(end s, what ends it, the formation held until then)``, the
    last ending with the run. ``victim`` is killed at ``kill_at`` s (the coordinator
    removes a robot it lost, as a ``remove`` event would); None: no one. What comes after
    the run's end never happens in it, and is left out."""
    from formation_lib.director import apply_change
    from formation_lib.engine import Event

    kill = [] if victim is None or kill_at is None else [
        Event(t=kill_at, kind="remove", args={"id": victim})]
    events = sorted([e for e in [*setup.events, *kill] if e.t <= setup.duration],
                    key=lambda e: e.t)
    g, laws = setup.graph, setup.laws
    motions: dict[str, Mapping[str, Any]] = {}
    phases = []
    for t, same_time in groupby(events, key=lambda e: e.t):
        group = list(same_time)
        phases.append((t, " + ".join(f"kill {victim}" if kill and ev is kill[0] else ev.kind
                                     for ev in group), g))
        for ev in group:
            g, laws, motions = apply_change(g, laws, motions, ev.change)
    return [p for p in phases if p[0] > 0] + [(setup.duration, "end", g)]


def story_victim(setup: Setup, kill_at: float) -> str:
    """The robot the demo kills at ``kill_at`` s: the last of the scenario's robots that
    leads another in the formation then, so that the coordinator has followers to
    re-attach (the last robot was often a tail, and its loss changed nothing else). The
    leader and the robots the story splits off are spared. Without such a robot, the
    last robot."""
    spared = {setup.graph.roots[0]} | {str(e.args[k]) for e in setup.events
                                       for k in ("at", "sub_leader") if k in e.args}
    phases = story_phases(setup, None, None)
    # The formation then: the one of the phase the kill falls in (before the events of its
    # own instant), or the last.
    g = next((g for t, _, g in phases if t >= kill_at), phases[-1][2])
    leads = [r.id for r in setup.robots if r.id not in spared and g.followers_of(r.id)]
    return leads[-1] if leads else setup.robots[-1].id


def phase_errors(phases: list[tuple[float, str, FormationGraph]], ids: list[str],
                 t: np.ndarray, poses: np.ndarray, max_range: float,
                 max_angle: float) -> list[dict[str, Any]]:
    """Each phase as it ended, from ``poses`` (K, N, 3) at times ``t`` (K,), the last row
    before its end: ``{"t", "until", "max_range_error" (m), "max_angle_error_deg",
    "held"}``, held when within ``max_range`` (m) and ``max_angle`` (deg). NaN errors: a
    robot of the phase had no pose then, and the phase is not held."""
    out = []
    for t_end, why, g in phases:
        k = int(np.searchsorted(t, t_end - 1e-9)) - 1
        errs = np.array(list(edge_errors(g, ids, poses[max(k, 0)]).values()) or [(0.0, 0.0)])
        r, a = float(np.abs(errs[:, 0]).max()), math.degrees(float(np.abs(errs[:, 1]).max()))
        out.append({"t": t_end, "until": why, "max_range_error": r, "max_angle_error_deg": a,
                    "held": bool(r <= max_range and a <= max_angle)})
    return out


def _rejoin_where_it_left(doc: dict[str, Any], kill_at: float | None) -> None:
    """The story (``doc``, changed in place) with its rejoin putting the robot split off
    back where it left: under the leader it had at the split, at the same range and
    angle. Who that is depends on the number of robots (the diamond's slots are
    assigned, and the reshapes deal the robots out from there) and on whether the robot
    killed at ``kill_at`` (s; see :func:`story_victim`) was that leader; a fixed leader
    and offset stacked two robots in one slot for 16 of the counts from 4 to 40, and
    the scenario was refused."""
    from formation_lib.scenario import parse_scenario

    events = doc["events"]
    rejoin = next((ev for ev in events if ev["kind"] == "rejoin"), None)
    assert rejoin is not None, "the packaged story has a rejoin"
    sub = rejoin["sub_leader"]
    without = {**doc, "events": [ev for ev in events if ev is not rejoin]}
    su = parse_scenario(tomli_w.dumps(without)).setup
    kill = KILL_AT * su.duration if kill_at is None else kill_at
    victim = story_victim(su, kill)
    split = [g for _, why, g in story_phases(su, victim, kill) if "split" in why.split(" + ")]
    assert split, "the packaged story splits where it rejoins"
    g = split[0]  # the formation just before the split
    leader = g.leader_of(sub)
    assert leader is not None, f"{sub} leads the formation when it splits"
    rng, ang = g.edge(leader, sub)
    angles = math.degrees if doc.get("angles") == "degrees" else float
    rejoin.update(leader=leader, range=rng, angle=angles(ang))


def run_demo(robots: int = 6, duration: float | None = None, realtime: bool = False,
             out: str | Path = "runs/demo", kill_at: float | None = None, fleet: str = "demo",
             quiet: bool = False, hosts: int = 0, ros2: bool = False) -> int:
    """Run the demo; returns the exit code. The last robot's process is killed at
    ``kill_at`` simulated seconds (default: :data:`KILL_AT` of the duration). With
    ``hosts``, the robots run in that many host processes (:func:`host_groups`); with
    ``ros2``, the robots and the coordinator also publish ROS 2 topics (docs/ros2.md)."""
    out = Path(out)
    _check_robots(robots, hosts)  # before anything is made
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
        return _run_demo(robots, duration, realtime, out, kill_at, fleet, quiet, hosts,
                         ["--ros2"] if ros2 else [])
    finally:
        lock.close()


def _run_demo(robots: int, duration: float | None, realtime: bool, out: Path,
              kill_at: float | None, fleet: str, quiet: bool, hosts: int, ros: list[str]
              ) -> int:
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
    if kill_at is None:
        kill_at = KILL_AT * sc.setup.duration
    victim = story_victim(sc.setup, kill_at)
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
            heard = {"pose": time.monotonic(), "done": 0.0}

            def on_pose(sample: zenoh.Sample) -> None:
                heard["pose"] = time.monotonic()

            def on_event(sample: zenoh.Sample) -> None:
                if b"done" in sample.payload.to_bytes():
                    heard["done"] = time.monotonic()

            drain = [session.declare_subscriber(keys.events(fleet), on_event)]
            spawn("logger", ["logger", "--out", str(out / "run.mcap"), "--scenario",
                             str(scen_path)] + client)
            groups = host_groups([r.id for r in sc.setup.robots], victim, hosts)
            cones, big = needs_warming(max(map(len, groups)),
                                       avoidance=sc.setup.avoidance is not None)
            if cones or big:
                # Once here, so that the hosts load them from the disk cache rather than
                # each compile them at once (on a fresh machine: ~20 s each).
                say("demo: compiling the kernels (cached for later runs) ...")
                warm_kernels(cones=cones, step=big)
            for group in groups:
                name = group[0] if len(group) == 1 else f"host{group[0]}"
                spawn(name, ["robot", "--id", ",".join(group), "--scenario", str(scen_path),
                             "--clock", clock] + client + ros)
            spawn("coordinator", ["coordinator", "--scenario", str(scen_path), "--clock", clock]
                  + client + ros)
            say(f"demo: {len(sc.setup.robots)} robots"
                + (f" in {hosts} host processes (and {victim} alone)" if hosts else "")
                + f", {clock}, {sc.setup.duration:g} s of simulated time; logs in {out}/")
            killed = False
            phases = story_phases(sc.setup, victim, kill_at)
            line = None if quiet else ProgressLine(sys.stdout, sc.setup.duration, "sim s")
            while procs["coordinator"].poll() is None:
                got.wait(0.5)
                got.clear()
                t = ticks[-1]["t"] if ticks else 0.0
                if realtime:
                    t = time.monotonic() - t_start
                if not killed and t >= kill_at:
                    procs[victim].kill()
                    killed = True
                    if line is not None:
                        line.close()
                    say(f"  t = {t:6.1f} s: killed robot {victim} (pid {procs[victim].pid})")
                if line is not None:
                    nxt = next(((at, why) for at, why, _ in phases if at > t), None)
                    step = ticks[-1]["step"] if ticks else 0
                    line.update(round(t, 1), f"step {step}" + (
                        "" if nxt is None or nxt[1] == "end" else f" | next: {nxt[1]} at "
                                                                   f"{nxt[0]:g} s"))
            if line is not None:
                line.close()
            # A large fleet's poses queue up on the way to the logger: stop it only once the
            # coordinator's last event is through and the poses have gone quiet here (the
            # same router feeds both), or it would close its file with the end still in
            # flight (at 1 000 robots the final graph was lost).
            drain.append(session.declare_subscriber(keys.all_poses(fleet), on_pose))
            heard["pose"] = time.monotonic()
            quiet_until = time.monotonic() + DRAIN_MAX
            while time.monotonic() < quiet_until and not (
                    heard["done"] and (realtime  # (real-time robots go on stepping)
                                       or time.monotonic() - heard["pose"] > DRAIN_QUIET)):
                time.sleep(0.05)
            for d in drain:
                d.undeclare()
            sub.undeclare()
        coord_rc = procs["coordinator"].returncode
        stop(p for name, p in procs.items() if name not in ("router", "logger"))
        # The logger writes what it has queued before it closes its file: a large fleet's
        # backlog takes longer than a process is given to end.
        stop([procs["logger"]], timeout=LOGGER_FINISH)
        code = summarise(out, sc, victim, coord_rc, time.monotonic() - t_start, say,
                         phases=None if realtime else story_phases(sc.setup, victim, kill_at))
    finally:
        stop(procs.values())
        for fh in logs.values():
            fh.close()
    return code


def summarise(out: Path, sc: Any, victim: str, coord_rc: int | None, wall: float,
              say: Any, phases: list[tuple[float, str, FormationGraph]] | None = None) -> int:
    """Read the run back, print and write its summary; 1 if it missed anything. With
    ``phases`` (:func:`story_phases`; lockstep, where a row of poses is one instant),
    every phase must hold the scenario's tolerances as it ends, not only the last."""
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
    if phases is None:
        # Real time: each robot steps on its own clock, so its last pose is of its own
        # instant (up to a period from the others'): the formation at one instant is
        # each robot interpolated to the last moment all were heard from.
        col = rec.column()
        at = rec.frame_interpolated(among=[r for r in g.ids if r in col])
        last = np.where(np.isfinite(at), at, last)
    errs = edge_errors(g, rec.ids, last)
    poses = sum(v for k, v in rec.counts.items() if k.endswith("/pose"))
    last_row = int(np.nanmax([np.flatnonzero(np.isfinite(rec.poses[:, j, 0])).max()
                              for j in range(len(rec.ids))]))
    steps = rec.first_step + last_row
    rows = [{"leader": u, "follower": v, "range_error": e[0],
             "angle_error_deg": math.degrees(e[1])} for (u, v), e in errs.items()]
    max_r = max((abs(e[0]) for e in errs.values()), default=0.0)
    max_a = max((abs(math.degrees(e[1])) for e in errs.values()), default=0.0)
    col = rec.column()
    P = last[[col[r] for r in g.ids]]
    P = P[np.isfinite(P[:, :2]).all(axis=1)]
    nearest = None
    if len(P) > 1:  # (by a tree: a matrix of every pair is gigabytes at 10 000 robots)
        from scipy.spatial import cKDTree
        nearest = float(cKDTree(P[:, :2]).query(P[:, :2], k=2)[0][:, 1].min())
    lost = [e for e in rec.events if e.get("kind") == "lost"]
    fails = []
    tol_r = sc.expect.get("max_range_error", math.inf)
    tol_a = math.degrees(sc.expect.get("max_angle_error", math.inf))
    if max_r > tol_r:
        fails.append(f"max range error {max_r:.4f} m > {tol_r}")
    if max_a > tol_a:
        fails.append(f"max angle error {max_a:.3f} deg > {tol_a:.3f}")
    held = [] if phases is None else phase_errors(phases[:-1], rec.ids, rec.t, rec.poses,
                                                  tol_r, tol_a)  # (the end: above)
    fails += [f"the formation before '{p['until']}' at t = {p['t']:g} s: range error "
              f"{p['max_range_error']:.4f} m, angle error {p['max_angle_error_deg']:.3f} deg "
              f"(tolerances {tol_r:g} m, {tol_a:g} deg)" for p in held if not p["held"]]
    if victim in g:
        fails.append(f"killed robot {victim} is still in the graph")
    if coord_rc != 0:
        fails.append(f"coordinator exited with {coord_rc}")
    summary = {"edges": rows, "max_range_error": max_r, "max_angle_error_deg": max_a,
               "min_distance_final": nearest,
               "pose_messages": poses, "steps": steps, "wall_seconds": wall,
               "steps_per_second": steps / wall if wall > 0 else None,
               "lost": [e["detail"].get("robot") for e in lost],
               "graph_version": g.version,
               "phases": held,
               "failures": fails}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    plot_trajectories(rec.t, rec.ids, rec.poses, out / "demo.png", title="formation demo",
                      edges=list(g.edges))
    if held:
        say("\n  the formation as each phase ended")
        say("  t (s)   before               range error (m)   angle error (deg)")
        for p in held:
            say(f"  {p['t']:6.1f}  {p['until']:<20} {p['max_range_error']:15.5f}   "
                f"{p['max_angle_error_deg']:15.3f}{'' if p['held'] else '   MISSED'}")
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
