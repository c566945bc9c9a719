"""String stability of local chains: does a manoeuvre of the root grow down the chain?

A local column (or line abreast) of N robots, each on its slot at the start, behind a
root that drives straight and then turns a 90 deg corner, or weaves (a sine of 4 m
amplitude and 40 m wavelength, its amplitude growing over the first wavelength). Per
link (leader -> follower, root first) the peak range error once the manoeuvre begins;
the string ratio is the last link's peak over the first's. In-process vector engine,
kinematic; ``init = "none"`` (no approach: the chain only keeps).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import tomli_w

from formation_lib.engine import simulate
from formation_lib.errors import FormationError
from formation_lib.metrics import edge_error_series
from formation_lib.scenario import parse_scenario

SPACING = 2.0
SPEED = 0.4   # the root's, m/s
LEG = 40.0    # m to the corner
AMPLITUDE = 4.0   # m, of the weave
WAVELENGTH = 40.0  # m
RANGE_TOL = 0.05

ABOUT = ("A local chain of N robots on their slots (spacing 2 m, v_max 1.5 m/s, omega_max "
         "2 rad/s), the root at 0.4 m/s turning a 90 deg corner 40 m on, or weaving (a sine "
         "of 4 m amplitude, 40 m wavelength); vector engine, kinematic, no approach. Per "
         "link the peak range error from the manoeuvre on; the ratio is the last link's "
         "over the first's. Settled: every range within 5 cm at the end.")


@dataclass(frozen=True, kw_only=True)
class Chain:
    n: int
    shape: str       # "column" or "line"
    manoeuvre: str   # "corner" or "weave"
    keep: str

    @property
    def label(self) -> str:
        return f"{self.shape}/{self.n}/{self.manoeuvre}/{self.keep}"


@dataclass(frozen=True, kw_only=True)
class ChainOutcome:
    chain: Chain
    refused: str | None = None
    peaks: tuple[float, ...] = ()
    final: float = math.nan

    @property
    def ratio(self) -> float:
        return self.peaks[-1] / self.peaks[0] if self.peaks and self.peaks[0] > 0 else math.inf


def chains(sizes: Sequence[int] = (20, 50)) -> list[Chain]:
    """The issue's set: columns kept by each law, lines abreast by ``direct`` (the one
    law that holds a bearing of 90 deg)."""
    out = []
    for n in sizes:
        for man in ("corner", "weave"):
            out += [Chain(n=n, shape="column", manoeuvre=man, keep=k)
                    for k in ("pursuit", "proportional", "direct")]
            out.append(Chain(n=n, shape="line", manoeuvre=man, keep="direct"))
    return out


def _doc(c: Chain, poses: list[list[float]] | None) -> dict[str, Any]:
    if c.manoeuvre == "corner":
        path = [[LEG, 0.0], [LEG, 1000.0]]
        duration = (LEG + c.n * SPACING) / SPEED + 60.0
    else:
        # (The amplitude grows over the first wavelength: no kink where the weave begins.)
        k = 2 * math.pi / WAVELENGTH
        path = [[x, AMPLITUDE * min(1.0, x / WAVELENGTH) * math.sin(k * x)]
                for x in np.arange(1.0, 400.0, 1.0).tolist()]
        duration = 200.0 + c.n * SPACING / SPEED
    robots = [{"id": f"R{k + 1}",
               "pose": [-SPACING * k, -SPACING * k, 0.0] if poses is None else poses[k]}
              for k in range(c.n)]
    return {"name": c.label.replace("/", "_"), "dt": 0.05, "duration": duration,
            "engine": "vector",
            "defaults": {"radius": 0.25, "v_max": 1.5, "omega_max": 2.0},
            "robots": robots,
            "formation": {"shape": c.shape, "spacing": SPACING, "architecture": "local"},
            "leader": {"motion": "waypoints", "speed": SPEED, "waypoints": path},
            "init": {"law": "none"}, "keep": {"law": c.keep}}


def run_chain(c: Chain) -> ChainOutcome:
    """Place the chain on its slots, run it, measure each link."""
    # (The graph and its slots, read with a law that takes any shape: then the case.)
    first = parse_scenario(tomli_w.dumps(_doc(replace(c, keep="direct"), None)))
    g = first.setup.graph
    root = next(r for r in g.order() if g.leader_of(r) is None)
    slots = g.slots({root: [0.0, 0.0, 0.0]})
    ids = [r.id for r in first.setup.robots]
    poses = [[float(slots[r][0]), float(slots[r][1]), 0.0] for r in ids]
    try:
        sc = parse_scenario(tomli_w.dumps(_doc(c, poses)))
    except FormationError as exc:
        return ChainOutcome(chain=c, refused=_first_problem(exc))
    res = simulate(sc.setup, "vector", track_contacts=False)
    keys, rerr, _ = edge_error_series(res)
    start = LEG / SPEED - 10.0 if c.manoeuvre == "corner" else 0.0
    after = res.t >= start
    depth: dict[str, int] = {}
    for r in g.order():
        lead = g.leader_of(r)
        depth[r] = 0 if lead is None else depth[lead] + 1
    # the deepest path, root first
    leaf = max(depth, key=lambda r: depth[r])
    path = [leaf]
    while (lead := g.leader_of(path[-1])) is not None:
        path.append(lead)
    path.reverse()
    col = {k: i for i, k in enumerate(keys)}
    R = np.abs(rerr)
    peaks = tuple(float(R[after, col[e]].max()) for e in zip(path[:-1], path[1:], strict=True))
    return ChainOutcome(chain=c, peaks=peaks, final=float(R[-1].max()))


def _first_problem(exc: FormationError) -> str:
    lines = [ln.strip(" -") for ln in str(exc).splitlines()[1:] if ln.strip()]
    return lines[0] if lines else str(exc)


def report(outs: Sequence[ChainOutcome]) -> list[str]:
    lines = ["| chain | links | first link peak m | last link peak m | worst link peak m "
             "| ratio | settled |", "|---|---|---|---|---|---|---|"]
    for o in outs:
        if o.refused is not None:
            lines.append(f"| {o.chain.label} | refused: {o.refused[:90]} | | | | | |")
            continue
        lines.append(f"| {o.chain.label} | {len(o.peaks)} | {o.peaks[0]:.3g} | "
                     f"{o.peaks[-1]:.3g} | {max(o.peaks):.3g} | {o.ratio:.3g} | "
                     f"{'yes' if o.final <= RANGE_TOL else f'no ({o.final:.3g} m)'} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.strings", description=__doc__)
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 50])
    a = ap.parse_args(argv)
    outs = []
    for c in chains(a.sizes):
        o = run_chain(c)
        outs.append(o)
        print(c.label, "refused" if o.refused else [round(p, 3) for p in o.peaks], flush=True)
    print("\n".join(report(outs)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
