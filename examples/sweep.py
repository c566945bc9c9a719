"""Sweep a scenario's law parameters in-process and compare the runs.

Every combination of the values given runs to the end on one engine; each gets one row:
when the formation settled (every edge within ``--range-tol`` of its range D and
``--angle-tol`` of its angle Gamma, and stayed there), the final errors, contacts and
whether the scenario's own ``[expect]`` criteria hold. For instance, the paper's
Example 3 kept by deviated pursuit or by proportional angle, at three range gains::

    python examples/sweep.py examples/ex3_mobile_line_dp.toml \\
        --set keep=pursuit,proportional --set k_s=0.25,0.5,1 --duration 60

prints a Markdown table (and ``--csv FILE`` writes the same rows). The parameters are
the laws' (``formation_lib.Scenario.with_laws``): ``init``, ``keep``, ``k_s``, ``K``,
``handover``. A combination the laws refuse (``K`` outside [1, 2]) is a row that says
why, not the end of the sweep.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import math
import sys
import time
from typing import Any

from formation_lib import load_scenario
from formation_lib.metrics import settle_time

#: The law parameters a sweep may set, and how a value is read.
PARAMS = {"init": str, "keep": str, "k_s": float, "K": float, "handover": float}
COLUMNS = ["settle_s", "range_err_m", "angle_err_deg", "slot_err_m", "contacts", "expect",
           "wall_s"]


def _assignment(text: str) -> tuple[str, list[Any]]:
    name, sep, values = text.partition("=")
    name = name.strip()
    if not sep or name not in PARAMS:
        raise argparse.ArgumentTypeError(
            f"expected NAME=V1,V2,... with NAME one of {sorted(PARAMS)}, got {text!r}")
    try:
        vals = [PARAMS[name](v.strip()) for v in values.split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{name}: {exc}") from None
    if not vals:
        raise argparse.ArgumentTypeError(f"{name}: no values in {text!r}")
    return name, vals


def sweep(path: str, grid: dict[str, list[Any]], *, engine: str | None = None,
          duration: float | None = None, range_tol: float = 0.05,
          angle_tol: float = math.radians(2.0)) -> list[dict[str, Any]]:
    """One row per combination of ``grid``'s values (the first name varies slowest)."""
    base = load_scenario(path)
    rows = []
    names = list(grid)
    for combo in itertools.product(*(grid[n] for n in names)):
        row: dict[str, Any] = dict(zip(names, combo, strict=True))
        try:
            sc = base.with_laws(**row)
        except ValueError as exc:
            rows.append({**row, "expect": f"refused: {exc}"})
            continue
        t0 = time.perf_counter()
        res = sc.run(engine, duration=duration)
        wall = time.perf_counter() - t0
        summ = sc.summary(res)
        failures = sc.check(summ)
        rows.append({**row,
                     "settle_s": settle_time(res, range_tol=range_tol, angle_tol=angle_tol),
                     "range_err_m": summ["max_range_error"],
                     "angle_err_deg": summ["max_angle_error_deg"],
                     "slot_err_m": summ["max_slot_error"], "contacts": summ["contacts"],
                     "expect": "pass" if not failures else "; ".join(failures),
                     "wall_s": wall})
    return rows


def _cell(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def table(rows: list[dict[str, Any]], names: list[str]) -> str:
    cols = names + COLUMNS
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    out += ["| " + " | ".join(_cell(r.get(c)) for c in cols) + " |" for r in rows]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", help="TOML scenario (docs/scenarios.md)")
    p.add_argument("--set", dest="grid", action="append", type=_assignment, default=[],
                   metavar="NAME=V1,V2", help=f"values of a law parameter {sorted(PARAMS)}")
    p.add_argument("--engine", choices=["vector", "pymunk"], help="default: the file's")
    p.add_argument("--duration", type=float, help="s (default: the file's)")
    p.add_argument("--range-tol", type=float, default=0.05, help="settled: range error, m")
    p.add_argument("--angle-tol", type=float, default=2.0, help="settled: angle error, deg")
    p.add_argument("--csv", help="also write the rows to this CSV file")
    args = p.parse_args(argv)
    grid = dict(args.grid)
    if len(grid) != len(args.grid):
        p.error("a parameter is set twice")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        p.error(f"--duration must be a number > 0, got {args.duration}")
    try:
        rows = sweep(args.scenario, grid, engine=args.engine, duration=args.duration,
                     range_tol=args.range_tol, angle_tol=math.radians(args.angle_tol))
    except (OSError, ValueError) as exc:  # an unreadable or invalid scenario, a bad tolerance
        print(f"sweep: {exc}", file=sys.stderr)
        return 2
    print(table(rows, list(grid)))
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(grid) + COLUMNS)
            w.writeheader()
            w.writerows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
