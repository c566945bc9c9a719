"""The ``formation`` command line."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence

import formation_lib as fl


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


def _cmd_plan(args: argparse.Namespace) -> int:
    try:
        params = fl.PlannerParams(v_max=args.v_max, omega_max=args.omega_max,
                                  excursion_bound=args.bound)
        plan = fl.plan_lnf(args.pose, args.target, math.radians(args.heading), params)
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
    from formation_lib.engine import Simulation
    from formation_lib.metrics import summary
    from formation_lib.output import write_run
    from formation_lib.plot import describe
    from formation_lib.scenario import load_scenario

    try:
        sc = load_scenario(args.scenario)
    except ValueError as exc:
        print(f"formation run: {exc}", file=sys.stderr)
        return 2
    engine = args.engine or sc.engine
    sim = Simulation(sc.setup, engine)
    show = not args.quiet and sys.stderr.isatty()
    result = sim.run(progress=_progress if show else None)
    summ = summary(result, sc.anchor)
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="formation", description=__doc__)
    parser.add_argument("--version", action="version", version=f"formation {fl.__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("plan", help="plan a static LNF initialization (eqs. 10-12) and print it")
    p.add_argument("--pose", type=lambda s: _floats(s, 3), required=True,
                   help="X,Y,THETA (m, m, rad)")
    p.add_argument("--target", type=lambda s: _floats(s, 2), required=True, help="X,Y (m)")
    p.add_argument("--heading", type=float, default=0.0, help="final heading, degrees")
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
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
