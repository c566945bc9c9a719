"""The ``formation`` command line."""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import formation_lib as fl
from formation_lib.commands import MOTIONS
from formation_lib.ids import id_problem
from formation_lib.shapes import SHAPES


def _floats(text: str, n: int) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(
            f"expected {n} finite comma-separated numbers, got {text!r}")
    return vals


_UNITS = {"deg": math.pi / 180, "rad": 1.0}


def _angle_in(text: str, unit: str) -> float:
    """An angle in radians from ``text``: a number in ``unit`` (``deg`` or ``rad``), or one
    that names its own unit (``90deg``, ``1.57rad``)."""
    t = text.strip()
    for suffix in _UNITS:
        if t.endswith(suffix):
            t, unit = t[:-len(suffix)].strip(), suffix
            break
    try:
        v = float(t)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected an angle ({unit} unless it ends in deg or rad), got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite angle, got {text!r}")
    return v * _UNITS[unit]


def _degrees(text: str) -> float:
    """An argparse type: an angle in degrees (or ending in ``rad``), as radians."""
    return _angle_in(text, "deg")


def _pose(text: str) -> list[float]:
    """An argparse type: ``X,Y,THETA`` (m, m, and THETA in radians unless it ends in
    ``deg``), THETA as radians."""
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(
            f"expected X,Y,THETA (m, m, rad; or THETA ending in deg), got {text!r}")
    xy = _floats(",".join(parts[:2]), 2)
    return [*xy, _angle_in(parts[2], "rad")]


def _number(text: str, *, zero: bool) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and (v >= 0 if zero else v > 0)):
        raise argparse.ArgumentTypeError(
            f"expected a finite number {'>=' if zero else '>'} 0, got {text!r}")
    return v


def _positive(text: str) -> float:
    """An argparse type: a finite number > 0 (a rate, a period, a size)."""
    return _number(text, zero=False)


def _non_negative(text: str) -> float:
    """An argparse type: a finite number >= 0 (a time into a run)."""
    return _number(text, zero=True)


def _count(text: str) -> int:
    """An argparse type: a whole number >= 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return v


def _robot_id(text: str) -> str:
    """An argparse type: a valid robot id."""
    problem = id_problem(text)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return text


def _cmd_plan(args: argparse.Namespace) -> int:
    try:
        params = fl.PlannerParams(v_max=args.v_max, omega_max=args.omega_max,
                                  excursion_bound=args.bound)
        plan = fl.plan_lnf(args.pose, args.target, args.heading, params)
    except ValueError as exc:
        print(f"formation plan: {exc}", file=sys.stderr)
        return 2
    out = {
        "s0": plan.s0,
        "excursion": plan.excursion,
        "duration": plan.duration,
        "legs": [
            {"target": lg.target, "theta_f": lg.theta_f, "m": lg.m, "a": lg.a, "c0": lg.c0,
             "c1": lg.c1, "s_max": lg.s_max, "duration": lg.duration}
            for lg in plan.legs
        ],
    }
    print(json.dumps(out, indent=2))
    return 0


def _progress(k: int, total: int) -> None:
    if k == total or k % max(1, total // 200) == 0:
        width = 40
        done = int(width * k / total)
        sys.stderr.write(f"\r[{'#' * done}{'.' * (width - done)}] {k}/{total} steps")
        if k == total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def _cmd_run(args: argparse.Namespace) -> int:
    from formation_lib.output import write_run
    from formation_lib.plot import describe
    from formation_lib.scenario import load_scenario
    from services.paths import write_problem

    try:
        sc = load_scenario(args.scenario)
    except ValueError as exc:
        print(f"formation run: {exc}", file=sys.stderr)
        return 2
    problem = write_problem(args.out, directory=True)  # before the run, not after it
    if problem is not None:
        print(f"formation run: --out {problem}", file=sys.stderr)
        return 2
    engine = args.engine or sc.engine
    show = not args.quiet and sys.stderr.isatty()
    result = sc.run(engine, progress=_progress if show else None)
    summ = sc.summary(result)
    failures = sc.check(summ)
    summ["engine"] = engine
    summ["scenario"] = sc.name
    summ["expect_failures"] = failures
    paths = write_run(result, summ, args.out, sc.name, figure=not args.no_figure,
                      title=f"{sc.name} ({engine})")
    print(f"{sc.name}: {describe(summ)}")
    for kind, p in paths.items():
        print(f"  {kind}: {p}")
    for f in failures:
        print(f"  FAILED {f}", file=sys.stderr)
    return 1 if failures else 0


def _say_outliers(cmd: str, n: int) -> None:
    if n:
        print(f"formation {cmd}: left out {n} poses of steps far from the run's others "
              f"(stray seqs)", file=sys.stderr)


MAX_COMPARE_FROM = 1_000_000  # steps the engine runs to reach a late recording's first


def _cmd_compare(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from formation_lib.metrics import pose_differences
    from formation_lib.scenario import load_scenario
    from services.replay import asked_changes, read_recording, with_changes

    try:
        rec = read_recording(args.mcap)
        sc = load_scenario(args.scenario)
    except (OSError, ValueError) as exc:
        print(f"formation compare: {exc}", file=sys.stderr)
        return 2
    if not rec.ids:
        print(f"formation compare: no robot poses in {args.mcap}", file=sys.stderr)
        return 2
    first = rec.first_step
    if first > MAX_COMPARE_FROM:
        print(f"formation compare: {args.mcap} starts at step {first} (its logger started "
              f"late); the engine would have to run {first} steps to reach it, more than "
              f"{MAX_COMPARE_FROM}", file=sys.stderr)
        return 2
    # The changes asked for during the run are made at the same steps in the engine.
    changes, bad = asked_changes(rec, sc.setup.dt)
    if not args.no_changes:
        sc = replace(sc, setup=with_changes(sc.setup, changes))
    # The engine runs through the last step the recording holds (row k: step first + k).
    engine = args.engine or sc.engine
    ref = sc.run(engine, duration=max(first + len(rec.t) - 1, 1) * sc.setup.dt)
    out = pose_differences(rec.ids, rec.poses, ref.ids, ref.poses[first:], tol=args.tol)
    for d in out["robots"].values():
        if d["first_over_tol"] is not None:
            d["first_over_tol"] += first
    versions = {"run": max((e["version"] for e in rec.events if e.get("kind") == "graph"
                            and isinstance(e.get("version"), int)), default=None),
                "engine": max((e["version"] for e in ref.events if e["kind"] == "graph"),
                              default=None)}
    failed = [f"t = {e['t']:g} s: {e['detail'].get('event')}: {e['detail'].get('message')}"
              for e in ref.events if e["kind"] == "error"]
    out = {"run": str(args.mcap), "scenario": sc.name, "engine": engine, "tol": args.tol,
           "first_step": first,
           "changes_replayed": 0 if args.no_changes else len(changes),
           "graph_version": versions, **out}
    _say_outliers("compare", rec.outliers)
    if bad:
        print(f"formation compare: left out {bad} change events that are not well formed",
              file=sys.stderr)
    for f in failed:
        print(f"formation compare: in the engine, at {f}", file=sys.stderr)
    if not args.no_changes and None not in versions.values() and len(set(versions.values())) > 1:
        print(f"formation compare: the run's graph reached version {versions['run']}, the "
              f"engine's {versions['engine']}: the run changed in ways neither the scenario "
              "nor the changes asked for say (robots that joined, or were lost)",
              file=sys.stderr)
    print(json.dumps(out, indent=2))
    why = [f"{r} from step {d['first_over_tol']}" for r, d in sorted(out["robots"].items())
           if d["first_over_tol"] is not None]
    if out["only_in_run"]:
        why.append(f"robots only in the run {out['only_in_run']}")
    if out["only_in_reference"]:
        why.append(f"robots only in the scenario {out['only_in_reference']}")
    if why or not out["robots"]:
        print(f"formation compare: differs from the engine beyond {args.tol:g}: "
              + "; ".join(why), file=sys.stderr)
        return 1
    return 0


def _given(args: argparse.Namespace, *names: str) -> dict[str, Any]:
    """The flags among ``names`` that were given: the rest keep the service's defaults."""
    return {n: getattr(args, n) for n in names if getattr(args, n) is not None}


STOP_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM})


@contextmanager
def _stop_signals() -> Iterator[threading.Event]:
    """An event set by SIGINT/SIGTERM while the block runs: services close their sessions
    and exit cleanly.

    The signals are taken by a thread of their own (``sigwait``) and blocked in the main
    thread, instead of by a handler that runs wherever the main thread is: a
    ``queue.SimpleQueue.get(timeout)`` such a handler interrupts can block for good
    (CPython 3.11 recomputes the time left after the handler and, when that has gone
    negative, waits with no timeout: a robot whose inbox stayed empty never exited,
    about one SIGTERM in 500), and ``Event.set()`` in a handler deadlocks if the main
    thread holds that event's lock. Threads started in the block inherit the mask;
    one started before it (numpy's) that takes a signal has the handler forward it to
    the signal thread. Enter it before the session opens. On the way out the mask and
    the handlers are put back.
    """
    stop = threading.Event()
    done = threading.Event()

    def take() -> None:
        while not done.is_set():
            signal.sigwait(STOP_SIGNALS)
            if not done.is_set():
                stop.set()
    th = threading.Thread(target=take, name="stop-signals", daemon=True)
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    th.start()
    ident = th.ident
    assert ident is not None

    def forward(sig: int, _frame: Any) -> None:
        signal.pthread_kill(ident, sig)  # (no lock taken here, unlike stop.set())
    handlers = {sig: signal.signal(sig, forward) for sig in STOP_SIGNALS}
    try:
        yield stop
    finally:
        done.set()
        signal.pthread_kill(ident, signal.SIGTERM)  # its sigwait takes it and it ends
        th.join(timeout=5)
        for sig, h in handlers.items():
            signal.signal(sig, h)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def _cmd_router(args: argparse.Namespace) -> int:
    from services import router
    from services.zconf import zenoh_config

    listen = args.listen or ["tcp/127.0.0.1:7447"]
    cfg = zenoh_config("router", args.connect, listen, args.config, args.multicast)
    with _stop_signals() as stop:
        return router.main(cfg, stop=stop)


def _robot_spec(args: argparse.Namespace, rid: str, part: Any) -> Any:
    """Robot ``rid``: from the scenario's part (``part``, or None), else from the flags."""
    from formation_lib.spec import RobotSpec
    from formation_lib.tracking import TrackerParams

    spec = None if part is None else part.spec(rid)
    if spec is None:
        if args.pose is None:
            raise ValueError(f"robot {rid!r}: give --pose (or a --scenario that lists it)")
        return RobotSpec(id=rid, pose=tuple(args.pose), radius=args.radius,
                         tracker=TrackerParams(v_max=args.v_max, omega_max=args.omega_max))
    if args.pose is not None:
        return RobotSpec(id=spec.id, pose=tuple(args.pose), radius=spec.radius,
                         mass=spec.mass, tracker=spec.tracker)
    return spec


def _cmd_robot(args: argparse.Namespace) -> int:
    from formation_lib.ids import validate_id
    from formation_lib.scenario import load_robot
    from services import robot
    from services.zconf import from_args

    ids = [r for r in str(args.id).split(",") if r]
    if args.clock == "lockstep" and (args.rate, args.timeout) != (None, None):
        # Lockstep robots step on the coordinator's ticks and wait for their leaders'
        # poses of the step before, however long: neither value would do anything.
        print("formation robot: --rate and --timeout go with --clock realtime (in lockstep "
              "the coordinator's ticks pace the run: see its --rtf)", file=sys.stderr)
        return 2
    try:
        if not ids:
            raise ValueError("give --id")
        if len(ids) > 1 and args.pose is not None:
            raise ValueError("--pose goes with one --id; several robots take theirs from "
                             "--scenario")
        for rid in ids:
            validate_id(rid)
        if len(set(ids)) != len(ids):
            raise ValueError(f"--id names a robot twice: {args.id}")
        # The robots' part of the scenario only (read once): no graph, no planner.
        part = load_robot(args.scenario) if args.scenario else None
        specs = [_robot_spec(args, rid, part) for rid in ids]
    except ValueError as exc:
        print(f"formation robot: {exc}", file=sys.stderr)
        return 2
    world: dict[str, Any] = {} if part is None else {
        "avoidance": part.avoidance, "circles": part.circles, "segments": part.segments}
    dt = args.dt if args.dt is not None else 0.05 if part is None else part.dt
    with _stop_signals() as stop:
        return robot.main(from_args(args), fleet=args.fleet, specs=specs, dt=dt,
                          clock=args.clock, **_given(args, "rate", "timeout"),
                          mode="kinematic" if part is None else part.mode,
                          substeps=4 if part is None else part.substeps, stop=stop, **world)


def _cmd_coordinator(args: argparse.Namespace) -> int:
    from formation_lib.scenario import load_scenario
    from services import coordinator
    from services.zconf import from_args

    rtf = args.rtf
    if args.clock == "realtime" and (args.relay or rtf is not None or args.paused):
        # Each paces, holds or feeds lockstep ticks, which a real-time run does not send.
        print("formation coordinator: --relay, --rtf and --paused go with --clock lockstep",
              file=sys.stderr)
        return 2
    if args.clock == "lockstep" and args.rate is not None:
        print("formation coordinator: --rate goes with --clock realtime (a lockstep run "
              "goes as fast as its robots answer, or at --rtf times real time)",
              file=sys.stderr)
        return 2
    try:
        if args.scenario:
            sc = load_scenario(args.scenario)
        else:
            # No scenario: an open formation that robots join; paced to real time.
            sc = coordinator.open_formation(args.shape, args.spacing,
                                            architecture=args.architecture)
            rtf = 1.0 if rtf is None else rtf
    except ValueError as exc:
        print(f"formation coordinator: {exc}", file=sys.stderr)
        return 2
    with _stop_signals() as stop:
        return coordinator.main(from_args(args), fleet=args.fleet, scenario=sc,
                                clock=args.clock, **_given(args, "rate"), steps=args.steps,
                                join_timeout=args.join_timeout, rtf=rtf,
                                deadline=args.deadline, state=args.state, relay=args.relay,
                                paused=args.paused, stop=stop)


def _cmd_logger(args: argparse.Namespace) -> int:
    from services import logger
    from services.zconf import from_args

    with _stop_signals() as stop:
        return logger.main(from_args(args), fleet=args.fleet, out=args.out, stop=stop)


def _cmd_demo(args: argparse.Namespace) -> int:
    from services.demo import run_demo

    try:
        return run_demo(robots=args.robots, duration=args.duration, realtime=args.realtime,
                        out=args.out, kill_at=args.kill_at)
    except ValueError as exc:
        print(f"formation demo: {exc}", file=sys.stderr)
        return 2


def _cmd_plot(args: argparse.Namespace) -> int:
    from formation_lib.plot import plot_trajectories
    from services.paths import write_problem
    from services.replay import read_recording

    try:
        rec = read_recording(args.mcap)
    except (OSError, ValueError) as exc:
        print(f"formation plot: {exc}", file=sys.stderr)
        return 2
    problem = write_problem(args.output)
    if problem is not None:
        print(f"formation plot: -o {problem}", file=sys.stderr)
        return 2
    if not rec.ids:
        print(f"formation plot: no robot poses in {args.mcap} "
              f"({sum(rec.counts.values())} messages, {rec.skipped} not readable)",
              file=sys.stderr)
        return 2
    if rec.skipped:
        print(f"formation plot: left out {rec.skipped} messages that are not the logger's",
              file=sys.stderr)
    _say_outliers("plot", rec.outliers)
    edges = list(rec.graph.edges) if rec.graph is not None else None
    p = plot_trajectories(rec.t, rec.ids, rec.poses, args.output, title=str(args.mcap),
                          edges=edges)
    print(p)
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from bench.__main__ import main as bench_main

    return bench_main(args.rest)


def _cmd_acl(args: argparse.Namespace) -> int:
    from services.acl import (
        credentials_problems,
        new_credentials,
        read_credentials,
        render,
        router_config,
        users,
    )

    robots = [r for r in args.robots.split(",") if r]
    names = lambda text: [u for u in text.split(",") if u]  # noqa: E731
    roles_kw = {"coordinator": args.coordinator, "observers": names(args.observers),
                "operators": names(args.operators)}
    try:
        roles = users(robots, **roles_kw)
    except ValueError as exc:
        print(f"formation acl: {exc}", file=sys.stderr)
        return 2
    expected = [*roles, args.router_user]
    creds = Path(args.credentials)
    if args.new_credentials:
        if creds.exists():
            print(f"formation acl: {creds} exists; not overwritten (drop --new-credentials "
                  "to check it)", file=sys.stderr)
            return 2
        try:
            creds.parent.mkdir(parents=True, exist_ok=True)
            creds.touch(mode=0o600)
            creds.write_text(new_credentials(expected))
        except OSError as exc:
            print(f"formation acl: cannot write {creds}: {exc.strerror or exc}", file=sys.stderr)
            return 2
        print(f"formation acl: wrote {creds} with a random password for each user",
              file=sys.stderr)
    password = args.router_password
    if creds.exists():
        problems = credentials_problems(creds, list(roles))
        if problems:
            print("formation acl: " + "; ".join(problems) + " (every user below must have "
                  "one)", file=sys.stderr)
            return 2
        if password is None:
            password = read_credentials(creds).get(args.router_user)
    else:
        print(f"formation acl: {creds} is not on this machine: it must be where the router "
              "runs (or create it here with --new-credentials)", file=sys.stderr)
    if password is None:
        password = "change-me-router"
        print("formation acl: the router's own password is change-me-router: give "
              "--router-password (it logs in with it to routers it links to)", file=sys.stderr)
    print("formation acl: users expected: " + ", ".join(
        f"{u} ({r})" for u, r in roles.items()), file=sys.stderr)
    try:
        text = render(router_config(robots, args.credentials, listen=args.listen,
                                    user=args.router_user, password=password, **roles_kw),
                      robots)
    except ValueError as exc:
        print(f"formation acl: {exc}", file=sys.stderr)
        return 2
    if args.output == "-":
        print(text, end="")
        return 0
    try:
        Path(args.output).write_text(text)
    except OSError as exc:
        print(f"formation acl: cannot write {args.output}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
    return 0


def _cmd_recover(args: argparse.Namespace) -> int:
    from services.replay import recover_mcap

    try:
        n = recover_mcap(args.mcap, args.output)
    except (OSError, ValueError) as exc:
        print(f"formation recover: {exc}", file=sys.stderr)
        return 2
    print(f"{args.output}: {n} messages")
    return 0


def _cmd_watch(args: argparse.Namespace) -> int:
    import zenoh

    from services.client import watch
    from services.zconf import from_args

    topics = [t for t in args.what.split(",") if t]

    def show(m: dict[str, Any]) -> None:
        print(json.dumps(m, default=str), flush=True)  # one JSON object a line (for jq)

    with _stop_signals() as stop, zenoh.open(from_args(args)) as session:
        try:
            watch(session, args.fleet, topics, show, stop=stop, count=args.count,
                  duration=args.duration)
        except ValueError as exc:
            print(f"formation watch: {exc}", file=sys.stderr)
            return 2
        except BrokenPipeError:  # `formation watch | head`: the reader has gone
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


def _cmd_stats(args: argparse.Namespace) -> int:
    import zenoh

    from services.client import alive_robots, robot_stats
    from services.zconf import from_args

    with zenoh.open(from_args(args)) as session:
        alive = alive_robots(session, args.fleet, timeout=args.timeout)
        # A named robot with no liveliness token has no process to answer: say so at
        # once instead of waiting out the timeout for its stats queryable. Only a client
        # sees every token at once (its router answers for them); a peer that has just
        # opened may not have met them all yet, so it asks anyway.
        exact = args.mode == "client"
        gone = [rid for rid in args.ids if rid not in alive] if exact else []
        ids = [rid for rid in args.ids if rid not in gone] if args.ids else alive
        out: dict[str, Any] = {rid: None for rid in args.ids}
        out.update({rid: robot_stats(session, args.fleet, rid, timeout=args.timeout)
                    for rid in ids})
    print(json.dumps(out, indent=2, default=str))
    if gone:
        print(f"formation stats: not alive in fleet {args.fleet!r} (no liveliness token): "
              f"{gone}", file=sys.stderr)
    silent = [rid for rid in ids if out[rid] is None]
    if silent:
        print(f"formation stats: no answer from {silent} within {args.timeout} s",
              file=sys.stderr)
    return 1 if gone or silent else 0


def query_payload(args: argparse.Namespace) -> dict[str, Any] | None:
    """What a client command sends: ``None`` reads, a map changes."""
    payload = args.build(args) if args.build is not None else None
    if payload is not None and getattr(args, "expect_version", None) is not None:
        payload["expect_version"] = args.expect_version
    return payload


def _cmd_query(args: argparse.Namespace) -> int:
    import zenoh

    from services.client import QueryError, ask
    from services.zconf import from_args

    try:
        payload = query_payload(args)
    except (OSError, ValueError) as exc:  # a graph file that cannot be read
        print(f"formation {args.command}: {exc}", file=sys.stderr)
        return 2
    with zenoh.open(from_args(args)) as session:
        try:
            reply = ask(session, args.fleet, args.queryable, payload, timeout=args.timeout)
        except QueryError as exc:
            print(f"formation {args.command}: {exc}", file=sys.stderr)
            return 1
    print(json.dumps(reply, indent=2, default=str))
    return 0


def _waypoints(text: str) -> list[list[float]]:
    """``"X,Y X,Y ..."`` (m) -> ``[[x, y], ...]``."""
    try:
        return [_floats(w, 2) for w in text.replace(";", " ").split()]
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"waypoints are X,Y pairs separated by spaces: "
                                         f"{exc}") from None


def _split_payload(a: argparse.Namespace) -> dict[str, Any]:
    if a.motion is None:
        if (a.speed, a.heading, a.radius, a.waypoints) != (None, None, None, None) or a.loop:
            raise SystemExit("formation split: --speed, --heading, --radius, --waypoints "
                             "and --loop need --motion")
        return {"at": a.at}
    if (a.waypoints is not None or a.loop) and a.motion != "waypoints":
        raise SystemExit("formation split: --waypoints and --loop go with --motion waypoints")
    if a.motion == "waypoints" and not a.waypoints:
        raise SystemExit("formation split: --motion waypoints needs --waypoints 'X,Y X,Y ...'")
    motion: dict[str, Any] = {"motion": a.motion}
    if a.speed is not None:
        motion["speed"] = a.speed
    if a.heading is not None:
        motion["heading"] = a.heading
    if a.radius is not None:
        motion["radius"] = a.radius
    if a.waypoints is not None:
        motion["waypoints"] = a.waypoints
    if a.loop:
        motion["loop"] = True
    return {"at": a.at, "motion": motion}


def _graph_payload(a: argparse.Namespace) -> dict[str, Any] | None:
    """``formation graph --set FILE``: the file is what ``formation graph`` prints (JSON,
    angles in radians), edited. Its ``version`` makes the change conditional on the graph
    not having changed since it was read; ``roots`` follows from ``A`` and is dropped."""
    if a.set is None:
        return None
    text = sys.stdin.read() if a.set == "-" else Path(a.set).read_text()
    try:
        g = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{a.set}: not JSON ({exc})") from None
    if not isinstance(g, dict):
        raise ValueError(f"{a.set}: a graph is a JSON object with ids, A, D and Gamma, "
                         f"got {type(g).__name__}")
    g.pop("roots", None)
    version = g.pop("version", None)
    if version is not None and not a.force:  # (query_payload puts --expect-version over it)
        g["expect_version"] = version
    return g


def _sim_payload(a: argparse.Namespace) -> dict[str, Any] | None:
    if a.action is None:
        if a.steps is not None:
            raise SystemExit("formation sim: --steps goes with step")
        return None  # a read
    return {"action": a.action, **({"steps": a.steps} if a.steps is not None else {})}


def _shape_payload(a: argparse.Namespace) -> dict[str, Any]:
    out: dict[str, Any] = {"shape": a.shape, "spacing": a.spacing}
    if a.architecture:
        out["architecture"] = a.architecture
    if a.order is not None:
        out["order"] = [r.strip() for r in a.order.split(",") if r.strip()]
    for name in ("sides", "cols"):
        if getattr(a, name) is not None:
            out[name] = getattr(a, name)
    for name in ("orientation", "span", "angle"):
        if getattr(a, name) is not None:
            out[name] = getattr(a, name)
    return out


def _add_client_commands(sub: Any, add_zenoh_args: Any) -> None:
    def cmd(name: str, queryable: str, help_: str, build: Any = None) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_)
        add_zenoh_args(p)
        p.add_argument("--timeout", type=_positive, default=5.0, help="s")
        if build is not None and name != "sim":
            p.add_argument("--expect-version", type=int,
                           help="change only if the graph is still at this version "
                                "(otherwise the coordinator answers conflict)")
        p.set_defaults(func=_cmd_query, queryable=queryable, build=build)
        return p

    p = cmd("graph", "graph", "print the formation graph, or replace it (--set)",
            _graph_payload)
    p.add_argument("--set", metavar="FILE",
                   help="replace the graph with the one in FILE (- for stdin): JSON as "
                        "this command prints it, with ids, A, D and Gamma (rad); its "
                        "version, if any, is the one the change expects")
    p.add_argument("--force", action="store_true",
                   help="with --set: replace it whatever version it is at now")
    cmd("robots", "robots", "print every robot's liveness, leader and last pose")
    p = cmd("shape", "shape", "reshape the formation to a named shape", _shape_payload)
    p.add_argument("shape", choices=sorted(SHAPES))
    p.add_argument("--spacing", type=float, default=2.0, help="m")
    p.add_argument("--architecture", choices=["global", "local"],
                   help="default: the formation's current one")
    p.add_argument("--orientation", type=_degrees, help="rotation of the layout, degrees")
    p.add_argument("--order", help="robot ids, comma-separated, the new leader first "
                                   "(default: the first root, then the graph's order)")
    # The shapes' own options (shapes.SHAPE_OPTIONS); the coordinator says which shape
    # takes which, so a wrong one is refused there, by name.
    p.add_argument("--sides", type=int, help="polygon: number of sides")
    p.add_argument("--cols", type=int, help="grid: number of columns")
    p.add_argument("--span", type=_degrees, help="arc: angle it spans, degrees")
    p.add_argument("--angle", type=_degrees, help="wedge, echelon: sweep of the arms, degrees")
    p = cmd("split", "split", "split the subtree under a robot off", _split_payload)
    p.add_argument("at")
    p.add_argument("--motion", choices=list(MOTIONS),
                   help="the new root's own motion (default: it goes on as the formation did)")
    p.add_argument("--waypoints", type=_waypoints,
                   help="m, 'X,Y X,Y ...' (with --motion waypoints)")
    p.add_argument("--loop", action="store_true",
                   help="go round the waypoints again (with --motion waypoints)")
    p.add_argument("--speed", type=float, help="m/s (with --motion)")
    p.add_argument("--heading", type=_degrees, help="degrees (with --motion; default: its own)")
    p.add_argument("--radius", type=float, help="m, > 0 turns left (with --motion circle)")
    p = cmd("remove", "remove", "remove a robot (followers re-attached, slots kept)",
            lambda a: {"id": a.id})
    p.add_argument("id")
    for name, queryable, fields in (("rejoin", "rejoin", ("sub_leader", "leader")),
                                    ("leader", "leader", ("follower", "leader")),
                                    ("add", "add", ("id", "leader"))):
        p = cmd(name, queryable, f"{name} " + " ".join(f.upper() for f in fields)
                + " [--range M] [--angle DEG]",
                lambda a, f=fields: {**{k: getattr(a, k) for k in f}, "range": a.range,
                                     "angle": a.angle})
        for f in fields:
            p.add_argument(f)
        p.add_argument("--range", type=float, default=2.0, help="m")
        p.add_argument("--angle", type=_degrees, default=0.0, help="degrees, leader frame")
    p = cmd("sim", "sim", "read the clock, or start, pause or step a lockstep run",
            _sim_payload)
    p.add_argument("action", nargs="?", choices=["start", "pause", "step"],
                   help="none: print the step, time and whether it runs")
    p.add_argument("--steps", type=int, help="with step: how many (default 1)")


class _Parser(argparse.ArgumentParser):
    """argparse that takes a value starting with a minus sign and a digit as a value,
    not an option: ``--pose -3,1,0``, ``--heading -45deg``, ``--target -1,1``. argparse
    alone takes only plain negative numbers (``-45``) as values, and refused the rest
    with "expected one argument". No option of ours looks like that."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # (what argparse matches such values with; subparsers are made of this class)
        self._negative_number_matcher = re.compile(r"^-\.?\d")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="formation", description=__doc__)
    parser.add_argument("--version", action="version", version=f"formation {fl.__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("plan", help="plan a static LNF initialization (eqs. 10-12) and print it")
    p.add_argument("--pose", type=_pose, required=True,
                   help="X,Y,THETA (m, m, rad; THETA may end in deg: 5,-4,143deg)")
    p.add_argument("--target", type=lambda s: _floats(s, 2), required=True, help="X,Y (m)")
    p.add_argument("--heading", type=_degrees, default=0.0, help="final heading, degrees")
    p.add_argument("--v-max", type=float, default=1.0, help="speed limit, m/s")
    p.add_argument("--omega-max", type=float, default=2.0, help="turn-rate limit, rad/s")
    p.add_argument("--bound", type=float, default=3.0, help="excursion bound s_max/s0")
    p.set_defaults(func=_cmd_plan)

    r = sub.add_parser("run", help="run a scenario file in-process and write its outputs")
    r.add_argument("scenario", help="TOML scenario (see docs/scenarios.md)")
    r.add_argument("--engine", choices=["pymunk", "vector"], help="default: the file's")
    r.add_argument("--out", default="runs", help="output directory (default: runs)")
    r.add_argument("--no-figure", action="store_true", help="skip the PNG")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_run)

    from services.zconf import add_zenoh_args

    p = sub.add_parser("router", help="a Zenoh router (session in router mode)")
    add_zenoh_args(p)
    p.set_defaults(func=_cmd_router)

    p = sub.add_parser("robot", help="one robot process (or several robots sharing one)")
    add_zenoh_args(p)
    p.add_argument("--id", default=os.environ.get("FORMATION_ID"), required=
                   "FORMATION_ID" not in os.environ,
                   help="robot id; a comma-separated list hosts those robots in this process "
                   "on one session (each still its own component on the wire)")
    # A string default goes through the type as a flag would: a bad FORMATION_POSE is an
    # error of this command, not a traceback of every command.
    p.add_argument("--pose", type=_pose, default=os.environ.get("FORMATION_POSE"),
                   help="X,Y,THETA (m, m, rad; THETA may end in deg: 0,0,90deg); "
                        "default: FORMATION_POSE")
    p.add_argument("--scenario", default=os.environ.get("FORMATION_SCENARIO"),
                   help="take pose and limits from this scenario's entry for --id")
    p.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep")
    p.add_argument("--rate", type=_positive,
                   help="step rate, Hz (--clock realtime; default 20)")
    p.add_argument("--timeout", type=_positive,
                   help="a leader's pose older than this is not used, s (--clock realtime; "
                        "default 0.5)")
    p.add_argument("--dt", type=_positive, help="step, s (default: the scenario's or 0.05)")
    p.add_argument("--radius", type=_positive, default=0.25, help="m")
    p.add_argument("--v-max", type=_positive, default=1.0, help="m/s")
    p.add_argument("--omega-max", type=_positive, default=2.0, help="rad/s")
    p.set_defaults(func=_cmd_robot)

    p = sub.add_parser("coordinator", help="the coordinator service")
    add_zenoh_args(p)
    p.add_argument("--scenario", default=os.environ.get("FORMATION_SCENARIO"),
                   help="scenario file; without one, robots that join form --shape")
    p.add_argument("--shape", default="column", choices=sorted(SHAPES),
                   help="shape of an open formation")
    p.add_argument("--spacing", type=_positive, default=2.0, help="m, open formation")
    p.add_argument("--architecture", choices=["local", "global"], default="local",
                   help="open formation: follow a neighbour (local) or the first robot")
    p.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep")
    p.add_argument("--rate", type=_positive,
                   help="ticks of the real-time clock, Hz (--clock realtime; default 20)")
    p.add_argument("--steps", type=_count, help="default: the scenario's duration / dt")
    p.add_argument("--join-timeout", type=_positive, default=30.0, help="s")
    p.add_argument("--rtf", type=_positive, help="lockstep: pace to this real-time factor "
                   "(1 = real time; default: as fast as the machine allows)")
    p.add_argument("--deadline", type=_positive, default=2.0,
                   help="real time: a robot whose newest pose is older is hung and removed, s "
                   "(a stall of the coordinator itself past half of it is not counted)")
    p.add_argument("--state", default=os.environ.get("FORMATION_STATE"),
                   help="snapshot file: written on every change; a coordinator started "
                   "again with it carries on")
    p.add_argument("--relay", action="store_true",
                   help="lockstep: each tick carries the leaders' poses of the step before, "
                   "so a robot takes one message a step instead of two (it drops its "
                   "subscription to its leader's key while the ticks carry that pose)")
    p.add_argument("--paused", action="store_true",
                   help="lockstep: once every robot has joined, wait at step 0 for "
                   "'formation sim start' or 'formation sim step'")
    p.set_defaults(func=_cmd_coordinator)

    p = sub.add_parser("logger", help="record a fleet's traffic to MCAP")
    add_zenoh_args(p)
    p.add_argument("--out", default="run.mcap")
    p.set_defaults(func=_cmd_logger)

    p = sub.add_parser("demo", help="router, coordinator, logger and N robots as processes")
    p.add_argument("--robots", type=int, default=6,
                   help="robot processes, 4 to 200 (past 6 the story is told slower, in "
                   "proportion: a longer formation takes longer to form)")
    p.add_argument("--duration", type=_positive,
                   help="simulated seconds, over which the whole story is told (default: "
                   "215, times robots/6 past 6 robots)")
    p.add_argument("--realtime", action="store_true")
    p.add_argument("--kill-at", type=_non_negative, help="simulated s at which a robot is killed "
                   "(default: 56 %% of the duration, in the line abreast)")
    p.add_argument("--out", default="runs/demo")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("plot", help="replay a logger MCAP into a trajectory figure")
    p.add_argument("mcap")
    p.add_argument("-o", "--output", default="run.png")
    p.set_defaults(func=_cmd_plot)

    p = sub.add_parser("compare", help="compare a logger MCAP with the in-process engine "
                       "run of its scenario, step by step (a lockstep run equals it)")
    p.add_argument("mcap")
    p.add_argument("scenario", help="the scenario the run ran (TOML)")
    p.add_argument("--engine", choices=["pymunk", "vector"], help="default: the file's")
    p.add_argument("--tol", type=_non_negative, default=1e-6,
                   help="largest difference allowed, m and rad (default 1e-6)")
    p.add_argument("--no-changes", action="store_true",
                   help="run the scenario as written, without the formation changes asked "
                   "of the coordinator during the run (by default they are made at the "
                   "same steps)")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("bench", help="the benchmark suite (python -m bench; run it from "
                       "the repository: it writes docs/performance.md)")
    p.add_argument("rest", nargs=argparse.REMAINDER, help="--quick, --repeats N, --only ...")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("acl", help="write a router config with access control by role "
                       "(robots, coordinator, observers, operators)")
    p.add_argument("--robots", required=True, help="robot ids, comma-separated: each may "
                   "publish only under its own keys")
    p.add_argument("--credentials", required=True,
                   help="the router's user:password file (checked when it exists here)")
    p.add_argument("--new-credentials", action="store_true",
                   help="create --credentials with a random password for every user")
    p.add_argument("--coordinator", default="coordinator",
                   help="the coordinator's user name (default: %(default)s)")
    p.add_argument("--observers", default="logger",
                   help="users that may only watch and read, comma-separated "
                        "(default: %(default)s)")
    p.add_argument("--operators", default="operator",
                   help="users that may also command the fleet (shape, split, sim, ...), "
                        "comma-separated (default: %(default)s)")
    p.add_argument("--router-user", default="router",
                   help="the router's own login, to routers it links to (default: "
                        "%(default)s)")
    p.add_argument("--router-password",
                   help="its password (default: the credentials file's entry for it)")
    p.add_argument("--listen", default="tcp/0.0.0.0:7447",
                   help="the router's endpoint (default: %(default)s)")
    p.add_argument("-o", "--output", default="-",
                   help="where to write the config (default: - for stdout)")
    p.set_defaults(func=_cmd_acl)

    p = sub.add_parser("recover", help="rewrite an MCAP whose logger was killed as a "
                       "finished, indexed file (up to its last complete chunk)")
    p.add_argument("mcap")
    p.add_argument("-o", "--output", required=True)
    p.set_defaults(func=_cmd_recover)

    p = sub.add_parser("watch", help="print a fleet's events, telemetry, ticks, poses or "
                       "commands as they happen, one JSON object a line")
    add_zenoh_args(p)
    p.add_argument("--what", default="events",
                   help="comma-separated: events, telemetry, clock, poses, commands "
                        "(default: events)")
    p.add_argument("--count", type=_count, help="stop after this many messages")
    p.add_argument("--for", dest="duration", type=_positive, metavar="SECONDS",
                   help="stop after this long")
    p.set_defaults(func=_cmd_watch)

    p = sub.add_parser("stats", help="each robot's own count of what it dropped (by "
                       "reason), its step, command and late steps")
    add_zenoh_args(p)
    p.add_argument("ids", nargs="*", type=_robot_id,
                   help="robot ids (default: every robot whose liveliness token this "
                        "session sees: all of them through a router as a client, and "
                        "then an id with no token is reported at once)")
    p.add_argument("--timeout", type=_positive, default=5.0, help="s")
    p.set_defaults(func=_cmd_stats)

    _add_client_commands(sub, add_zenoh_args)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    import logging

    logging.basicConfig(level=os.environ.get("FORMATION_LOG", "WARNING").upper(),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except Exception as exc:
        z = sys.modules.get("zenoh")
        if z is None or not isinstance(exc, z.ZError):
            raise
        # A config it cannot take (--config, --connect, ZENOH_MODE) or an endpoint it
        # cannot listen on: said plainly, as a bad flag is.
        print(f"formation {args.command}: zenoh: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
