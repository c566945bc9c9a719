"""Commands that need no fleet: plan, run, compare, plot, recover, bench."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import formation_lib as fl

from .common import (
    _count,
    _degrees,
    _floats,
    _non_negative,
    _pose,
    _progress,
    _say_outliers,
    _speed,
    _turn_rate,
    examples,
)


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
             "c1": lg.c1, "s_max": lg.s_max, "duration": lg.duration,
             "v_cap": lg.v_cap if math.isfinite(lg.v_cap) else None,
             "turn_to": lg.turn_to if math.isfinite(lg.turn_to) else None}
            for lg in plan.legs
        ],
    }
    print(json.dumps(out, indent=2))
    return 0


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
    result = sc.run(engine, progress=_progress() if show else None,
                    record_every=args.record_every)
    summ = sc.summary(result)
    failures = sc.check(summ)
    summ["engine"] = engine
    summ["scenario"] = sc.name
    summ["expect_failures"] = failures
    paths = write_run(result, summ, args.out, sc.name, figure=not args.no_figure,
                      title=f"{sc.name} ({engine})")
    print(f"{sc.name}: {describe(summ)}")
    if args.mcap:
        from services.record import write_mcap

        paths["mcap"] = write_mcap(result, sc.setup, Path(args.out) / f"{sc.name}.mcap")
    for kind, p in paths.items():
        print(f"  {kind}: {p}")
    for f in failures:
        print(f"  FAILED {f}", file=sys.stderr)
    return 1 if failures else 0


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
    if args.animate is not None:
        from services.animate import animate

        print(animate(args.mcap, args.animate, count=args.frames))
        return 0
    edges = list(rec.graph.edges) if rec.graph is not None else None
    p = plot_trajectories(rec.t, rec.ids, rec.poses, args.output, title=str(args.mcap),
                          edges=edges)
    print(p)
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from bench.__main__ import main as bench_main

    return bench_main(args.rest)


def _cmd_recover(args: argparse.Namespace) -> int:
    from services.replay import recover_mcap

    try:
        n = recover_mcap(args.mcap, args.output)
    except (OSError, ValueError) as exc:
        print(f"formation recover: {exc}", file=sys.stderr)
        return 2
    print(f"{args.output}: {n} messages")
    return 0


def add_parsers(sub: Any) -> None:
    p = sub.add_parser(
        "plan", help="plan a static LNF initialization (eqs. 10-12) and print it",
        description="Plan one robot's static initialization by linear navigation functions "
                    "(eqs. 10-12): the legs, the excursion and the time it takes, as JSON.",
        epilog=examples("formation plan --pose 5,-4,143deg --target 1,1 --heading -45 "
                        "--v-max 1"))
    p.add_argument("--pose", type=_pose, required=True,
                   help="start X,Y,THETA (m, m, rad; THETA may end in deg: 5,-4,143deg)")
    p.add_argument("--target", type=lambda s: _floats(s, 2), required=True,
                   help="the slot X,Y, m")
    p.add_argument("--heading", type=_degrees, default=0.0,
                   help="final heading, degrees (or ending in rad)")
    p.add_argument("--v-max", type=_speed, default=1.0, help="speed limit, m/s")
    p.add_argument("--omega-max", type=_turn_rate, default="2rad",
                   help="turn-rate limit, deg/s, or rad/s ending in rad")
    p.add_argument("--bound", type=float, default=3.0,
                   help="excursion bound s_max/s0 (the Proposition's)")
    p.set_defaults(func=_cmd_plan)

    r = sub.add_parser(
        "run", help="run a scenario file in-process and write its outputs",
        description="Run a scenario in-process (no Zenoh) and write its poses (npz, CSV), "
                    "a summary and a figure; exits 1 if the scenario's [expect] fails.",
        epilog=examples("formation run examples/ex1_line_init.toml --out runs",
                        "formation run examples/ex3_mobile_line_dp.toml --engine vector "
                        "--no-figure"))
    r.add_argument("scenario", help="TOML scenario (see docs/scenarios.md)")
    r.add_argument("--engine", choices=["pymunk", "vector"],
                   help="pymunk (bodies, contacts) or vector (kinematics only); default: "
                        "the file's")
    r.add_argument("--out", default="runs", help="output directory")
    r.add_argument("--no-figure", action="store_true", help="skip the PNG")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--record-every", type=_count, default=1, metavar="K",
                   help="keep every K-th step in the outputs (and the last): a large fleet's "
                        "long run; the summary reads what was kept (default: 1, every step)")
    r.add_argument("--mcap", action="store_true",
                   help="also write NAME.mcap: the poses and the Foxglove scene (open it in "
                        "Foxglove, or animate it with formation plot --animate)")
    r.set_defaults(func=_cmd_run)

    p = sub.add_parser(
        "plot", help="replay a logger MCAP into a trajectory figure",
        epilog=examples("formation plot runs/demo/run.mcap -o runs/demo/replay.png",
                        "formation plot runs/demo/run.mcap --animate runs/demo/demo.gif"))
    p.add_argument("mcap", help="a recording of formation logger")
    p.add_argument("-o", "--output", default="run.png", help="the PNG to write")
    p.add_argument("--animate", metavar="GIF",
                   help="write an animated GIF instead: the robots, the edges and what "
                        "happens, over time")
    p.add_argument("--frames", type=int, default=120, help="frames of the GIF (12 a second)")
    p.set_defaults(func=_cmd_plot)

    p = sub.add_parser(
        "compare", help="compare a logger MCAP with the in-process engine run of its "
                        "scenario, step by step (a lockstep run equals it)",
        epilog=examples("formation compare runs/demo/run.mcap runs/demo/demo.toml"))
    p.add_argument("mcap", help="a recording of formation logger")
    p.add_argument("scenario", help="the scenario the run ran (TOML)")
    p.add_argument("--engine", choices=["pymunk", "vector"], help="default: the file's")
    p.add_argument("--tol", type=_non_negative, default=1e-6,
                   help="largest difference allowed, m and rad")
    p.add_argument("--no-changes", action="store_true",
                   help="run the scenario as written, without the formation changes asked "
                   "of the coordinator during the run (by default they are made at the "
                   "same steps)")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser(
        "bench", help="the benchmark suite (python -m bench; run it from the repository: "
                      "it writes docs/performance.md)",
        epilog=examples("formation bench --quick --no-write", "formation bench --only engines"))
    p.add_argument("rest", nargs=argparse.REMAINDER,
                   help="the suite's own flags: --quick, --repeats N, --only PART, --no-write")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser(
        "recover", help="rewrite an MCAP whose logger was killed as a finished, indexed file "
                        "(up to its last complete chunk)",
        epilog=examples("formation recover cut.mcap -o whole.mcap"))
    p.add_argument("mcap", help="the recording cut short")
    p.add_argument("-o", "--output", required=True, help="the MCAP to write")
    p.set_defaults(func=_cmd_recover)
