"""Engine throughput: steps per second against N, for the vector and pymunk engines.

A real scenario: N robots in a column (global leader: every robot follows the
leader directly, so the per-step work is the keeping law for N - 1 followers; past
1 000 robots, columns of 1 000 side by side, so that every range stays within the
graph's 10 km limit) kept by deviated pursuit behind a leader driving straight, no
avoidance,
contact tracking off in the vector engine (pymunk always detects contacts).
Prints a table and writes docs/performance.md (section "Engines").

Then the same with collision-cone avoidance: N robots in a column driving through a
field of discs, against the same run without avoidance (section "Engines with
avoidance").

Run: ``python -m bench.engines [--quick]``.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np
from numpy.typing import NDArray

from formation_lib import FormationGraph, TrackerParams, kernels
from formation_lib.avoidance import AvoidanceParams
from formation_lib.commands import LawConfig
from formation_lib.engine import RobotSpec, Setup, Simulation

from .common import DOC, machine, table, write_section

Array = NDArray[np.float64]

#: The longest column of :func:`setup`: longer fleets stand in columns side by side.
ROWS = 1000


def slot(k: int, lateral: float = 1.0) -> tuple[float, float]:
    """Robot k's place behind the leader (robot 0), 1 m apart: the leader's column,
    then columns of :data:`ROWS` to its left, ``lateral`` m apart, each starting 1 m
    behind it."""
    c, r = divmod(k, ROWS)
    return (-float(r), 0.0) if c == 0 else (-float(r + 1), lateral * c)


def setup(n: int, lateral: float = 1.0) -> Setup:
    ids = [f"r{k}" for k in range(n)]
    at = [slot(k, lateral) for k in range(n)]
    g = FormationGraph(ids, {(ids[0], r): (float(np.hypot(x, y)), float(np.arctan2(-y, -x)))
                             for r, (x, y) in zip(ids[1:], at[1:], strict=True)})
    rng = np.random.default_rng(0)
    robots = tuple(RobotSpec(id=r, pose=(x + rng.uniform(-0.1, 0.1),
                                         y + rng.uniform(-0.1, 0.1), 0.0),
                             tracker=TrackerParams(v_max=2.0))
                   for r, (x, y) in zip(ids, at, strict=True))
    laws = LawConfig(motion={"motion": "straight", "speed": 0.5, "heading": 0.0}, init="none")
    return Setup(robots=robots, graph=g, laws=laws, dt=0.05, duration=1e9)


#: Columns of :func:`field_setup` past :data:`ROWS` robots stand this far apart (m), a
#: row of discs between each two.
FIELD_LATERAL = 3.0


def field_setup(n: int, avoid: bool) -> Setup:
    """:func:`setup`'s column driving at 0.5 m/s through two rows of discs 3 m apart
    (r = 0.5 m, every 5 m), with avoidance or without; past :data:`ROWS` robots,
    columns :data:`FIELD_LATERAL` m apart with a row of discs between each two."""
    cols = -(-n // ROWS)
    base = setup(n, FIELD_LATERAL if cols > 1 else 1.0)
    xs = np.arange(3.0, 3.0 + 5.0 * 20, 5.0)
    rows = [-1.5] + [FIELD_LATERAL * c + 1.5 for c in range(cols)]
    circles = np.array([(x, y, 0.5) for x in xs for y in rows])
    return Setup(robots=base.robots, graph=base.graph, laws=base.laws, dt=base.dt,
                 duration=base.duration, circles=circles,
                 avoidance=AvoidanceParams() if avoid else None)


def measure(n: int, engine: str, steps: int, repeats: int, s: Setup | None = None, *,
            contacts: bool = False, kernels_on: bool = True, warm: int = 3
            ) -> tuple[float, float]:
    """Median steps/s over `repeats` runs of `steps` steps (after `warm` warm-up steps)."""
    s = setup(n) if s is None else s
    rates = []
    for _ in range(repeats):
        with kernels.use(kernels_on):
            rates.append(_rate(Simulation(s, engine, record=False, track_contacts=contacts),
                               steps, warm))
    return statistics.median(rates), min(rates)


def _rate(sim: Simulation, steps: int, warm: int) -> float:
    for _ in range(warm):
        sim.step()
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step()
    return steps / (time.perf_counter() - t0)


def floor_ns(n: int, steps: int, repeats: int) -> float:
    """A bare numpy unicycle integration of N robots (Euler, constant inputs): ns per
    robot-step, the floor of any vectorised engine."""
    rng = np.random.default_rng(0)
    x, y, th = rng.normal(size=n), rng.normal(size=n), rng.normal(size=n)
    v, w, dt = np.full(n, 0.5), np.full(n, 0.1), 0.05
    vals = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            x += v * np.cos(th) * dt
            y += v * np.sin(th) * dt
            th += w * dt
        vals.append((time.perf_counter() - t0) / steps / n * 1e9)
    return statistics.median(vals)


def compiled_floor_ns(n: int, steps: int, repeats: int) -> float:
    """The elementary functions a kept robot's step cannot do without, in a compiled
    loop (numba): the law's atan2 and cos (line of sight, the leader's heading against
    it) and the exact arc's sin and cos, ns per robot-step; nan without numba."""
    if not kernels.available():
        return float("nan")
    import numba

    @numba.njit(cache=False)  # type: ignore[misc]
    def libm(x: Array, y: Array, out: Array) -> None:
        for i in range(x.shape[0]):
            g = math.atan2(y[i], x[i])
            out[i] = math.cos(g - x[i]) + math.sin(y[i]) + math.cos(x[i])

    rng = np.random.default_rng(0)
    x, y, out = rng.normal(size=n), rng.normal(size=n), np.empty(n)
    libm(x, y, out)
    vals = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            libm(x, y, out)
        vals.append((time.perf_counter() - t0) / steps / n * 1e9)
    return statistics.median(vals)


Row = tuple[int, str, float, float, float, float, float, float, float]


def run(quick: bool, repeats: int, *, million: bool = True) -> list[Row]:
    """(N, engine, steps/s median, min, ns per robot-step, numpy floor ns, compiled floor
    ns, steps/s on the numpy path, steps/s with contact tracking) - the last two for the
    vector engine where the kernels run (nan elsewhere)."""
    plan = [(10, "vector"), (10, "pymunk"), (100, "vector"), (100, "pymunk"),
            (1000, "vector"), (1000, "pymunk"), (10000, "vector"), (10000, "pymunk"),
            (100000, "vector")] + ([(1000000, "vector")] if million else [])
    if quick:
        plan = [p for p in plan if p[0] <= 100]
    rows = []
    nan = float("nan")
    for n, engine in plan:
        steps = max(10, min(2000, int(2e5 / n)))
        reps = 1 if n >= 1000000 else repeats
        s = setup(n)
        med, worst = measure(n, engine, steps, reps, s)
        plain = contacts = nan
        if engine == "vector" and kernels.enabled(n):
            plain = measure(n, engine, steps, reps, s, kernels_on=False)[0]
        if engine == "vector" and n >= 1000:
            contacts = measure(n, engine, steps, reps, s, contacts=True)[0]
        rows.append((n, engine, med, worst, 1e9 / (med * n), floor_ns(n, steps, reps),
                     compiled_floor_ns(n, steps, reps), plain, contacts))
        print(f"N={n:>7} {engine:>6}: {med:10.1f} steps/s (min {worst:.1f}), "
              f"{1e9 / (med * n):8.1f} ns/robot-step (numpy floor {rows[-1][5]:.1f}, "
              f"compiled {rows[-1][6]:.1f}; numpy path {plain:.1f} steps/s, "
              f"contacts on {contacts:.1f})", flush=True)
    return rows


ARow = tuple[int, str, float, float, float, float]

#: Steps before an avoidance run is timed: the fleet starts at rest, where every cone
#: of a column sees the robot ahead closing.
AVOID_WARM = 40


def run_avoidance(quick: bool, repeats: int) -> list[ARow]:
    """(N, engine, steps/s with avoidance, without, µs per robot-step with, the same on
    the numpy path where the kernels run at N = 3 000, nan elsewhere)."""
    rows = []
    for n in ((10, 30) if quick else (10, 30, 100, 300, 1000, 3000, 10000)):
        steps = max(10, min(200, int(4e3 / n)))
        reps = 1 if n >= 10000 else repeats
        fs = field_setup(n, True)
        on = measure(n, "vector", steps, reps, fs, warm=AVOID_WARM)[0]
        off = measure(n, "vector", steps, reps, field_setup(n, False), warm=AVOID_WARM)[0]
        plain = float("nan")
        if n == 3000:
            plain = 1e6 / (measure(n, "vector", steps, 1, fs, warm=AVOID_WARM,
                                   kernels_on=False)[0] * n)
        rows.append((n, "vector", on, off, 1e6 / (on * n), plain))
        print(f"N={n:>6} vector, avoidance: {on:10.1f} steps/s ({off:.1f} without), "
              f"{1e6 / (on * n):8.2f} µs/robot-step (numpy path {plain:.1f})", flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="small N only, for a smoke run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-million", action="store_true", help="stop at N = 100 000")
    ap.add_argument("--no-write", action="store_true", help="do not update docs/performance.md")
    args = ap.parse_args(argv)
    rows = run(args.quick, args.repeats, million=not args.no_million)
    arows = run_avoidance(args.quick, args.repeats)
    if not args.no_write and not args.quick:
        write(rows, args.repeats, arows)
    return 0


def write(rows: list[Row], repeats: int, arows: list[ARow]) -> None:
    write_section("Engines (`python -m bench.engines`)", section(rows, repeats))
    write_section("Engines with avoidance (`python -m bench.engines`)",
                  avoidance_section(arows, repeats))
    print(f"wrote {DOC}")


def avoidance_section(rows: list[ARow], repeats: int) -> list[str]:
    return [f"Measured {machine()}; median of {repeats} repeats (one at N = 10 000).",
            "Scenario: the column above driving at 0.5 m/s between two rows of discs "
            "(r = 0.5 m, 3 m apart, every 5 m); past 1 000 robots, columns 3 m apart with "
            "a row of discs between each two. Collision-cone avoidance on (default "
            "AvoidanceParams: 4 s horizon, a 36-heading ring), against the same run "
            f"without it; timed after {AVOID_WARM} steps (the fleet starts at rest). From "
            f"N = {kernels.MIN_CONES} on the cones run in compiled kernels; \"numpy path\" "
            "is the same run without them.", "",
            *table(["N", "engine", "steps/s with avoidance", "steps/s without",
                    "× without", "µs / robot-step with", "numpy path µs / robot-step"],
                   [(n, e, on, off, on / off, us, pl) for n, e, on, off, us, pl in rows])]


def section(rows: list[Row], repeats: int) -> list[str]:
    return [f"Measured {machine()}; median of {repeats} repeats (one at N = 1 000 000).",
            "Scenario: a column kept by deviated pursuit behind a leader driving straight "
            "(global leader), no avoidance, contact tracking off in the vector engine "
            "except in the last column. Floors: a bare numpy unicycle integration (Euler, "
            "constant inputs) of the same N, and the elementary functions a kept robot's "
            "step cannot do without (atan2 and cos of the law, sin and cos of the arc) in "
            "a compiled loop. From N = 2 048 on the vector engine steps through compiled "
            "kernels (`formation_lib.kernels`); \"numpy path\" is the same run without "
            "them.", "",
            *table(["N", "engine", "steps/s (median)", "steps/s (min)", "ns / robot-step",
                    "numpy floor ns", "× numpy floor", "compiled floor ns",
                    "× compiled floor", "numpy path steps/s", "with contacts steps/s"],
                   [(n, e, med, worst, ns, fl, ns / fl, cf, ns / cf, pl, ct)
                    for n, e, med, worst, ns, fl, cf, pl, ct in rows])]


if __name__ == "__main__":
    raise SystemExit(main())
