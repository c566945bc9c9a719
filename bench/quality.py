"""``python -m bench --only quality``: does a formation settle, how fast, how well.

A seeded random matrix of cases - shape x robots x architecture x motion x keeping law x
avoidance - each written as a scenario document, read by the scenario loader (a case it
refuses is counted with the loader's reason, not run) and run on the in-process engines:
the vector engine, or pymunk in dynamic mode (contacts) where avoidance is on.

Per case: settled or not (every edge within 5 cm and 3 deg to the end of the run, or
before the corner on a waypoint path; kept by proportional angle, which holds ranges and
not bearings, the range alone), the settle time over the worst robot's straight-line time
to its slot (its distance at t = 0 over ``v_max``), the worst error after settling,
contacts, minimum clearance, and on a local chain behind a cornering root the string
ratio: the last follower's peak range error after the corner over the first's. The L's
first leg is 60 m, or longer where a straight case of that start would have longer to
settle (12 times its straight-line time and 40 s): the corner comes after that window;
the run goes on 60 m past it and as far again as the longest chain of ranges from the
root (the time the formation takes to pass the corner), the root driving on to the end.
"""

from __future__ import annotations

import argparse
import math
import random
import re
import statistics
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import tomli_w
from numpy.typing import NDArray

from formation_lib.engine import Result, simulate
from formation_lib.errors import FormationError
from formation_lib.metrics import edge_error_series, min_clearance, slot_errors
from formation_lib.scenario import Scenario, parse_scenario
from formation_lib.shapes import SHAPES

RANGE_TOL = 0.05
ANGLE_TOL = math.radians(3.0)
SPACING = 2.0
RADIUS = 0.25
V_MAX = 1.5
OMEGA_MAX = 2.0
SPEED = 0.4  # the root's, m/s
LEG = 60.0   # m, each leg of the waypoint path
DT = 0.05
TURN_AHEAD = 10.0  # s: the root starts its turn before it reaches the corner

MOTIONS = ("static", "straight", "circle", "waypoints")
KEEPS = ("pursuit", "proportional", "direct")
ARCHS = ("global", "local")
SIZES = (4, 6, 10, 20, 30, 50)
FULL = 80  # cases: each cell shape x motion x architecture once
SEED = 2026

ABOUT = ("A seeded random matrix: every named shape x motion (static by LNF, straight, "
         "circle of radius 10-40 m, an L: 60 m or more, as long as a straight run's "
         "window, then a 90 deg corner) x architecture, robots (4-50), keeping law and "
         "avoidance (pymunk dynamic mode) drawn at random; robots "
         f"scattered at random, v_max {V_MAX} m/s, root at {SPEED} m/s. Settled: every "
         "edge within 5 cm and 3 deg to the end (ranges only under proportional angle), "
         "before the corner on the L; the ratio is the settle time over the worst robot's "
         "distance to its slot at t = 0 over v_max; the string ratio, on local chains of "
         "3+ links, is the last link's peak range error after the corner over the first's.")


@dataclass(frozen=True, kw_only=True)
class Case:
    """One cell of the matrix (``keep`` is ``"-"`` for a static formation: it holds)."""

    shape: str
    n: int
    architecture: str
    motion: str
    keep: str
    avoidance: bool
    seed: int

    @property
    def label(self) -> str:
        return (f"{self.shape}/{self.n}/{self.architecture}/{self.motion}/{self.keep}"
                f"{'/avoid' if self.avoidance else ''}#{self.seed}")


def matrix(count: int, seed: int, sizes: Sequence[int] = SIZES) -> list[Case]:
    """``count`` cases: the cells shape x motion x architecture in a seeded order (so
    a sample of 80 covers each once), robots, keeping law and avoidance drawn at random."""
    rng = random.Random(seed)
    cells = [(s, m, a) for s in sorted(SHAPES) for m in MOTIONS for a in ARCHS]
    rng.shuffle(cells)
    out = []
    for k in range(count):
        shape, motion, arch = cells[k % len(cells)]
        out.append(Case(shape=shape, n=rng.choice(list(sizes)), architecture=arch,
                        motion=motion, keep="-" if motion == "static" else rng.choice(KEEPS),
                        avoidance=rng.random() < 0.3, seed=rng.randrange(1 << 30)))
    return out


def scatter(n: int, rng: np.random.Generator) -> list[list[float]]:
    """``n`` poses at random in a square that holds them with room to move (no two
    bodies closer than 1 m), robot 0 at the origin heading along x; degrees."""
    side = max(8.0, 2.2 * SPACING * math.sqrt(n))
    pts = [np.zeros(2)]
    while len(pts) < n:
        # (x from a pair drawn for it, as the bench's seeded cases were made)
        p = np.array([rng.uniform(-side, side * 0.3, 2)[0], rng.uniform(-side / 2, side / 2)])
        if min(float(np.hypot(*(p - q))) for q in pts) >= 1.0:
            pts.append(p)
    return [[0.0, 0.0, 0.0]] + [[round(float(p[0]), 3), round(float(p[1]), 3),
                                 round(float(rng.uniform(-180, 180)), 1)] for p in pts[1:]]


def document(case: Case, first_leg: float = LEG,
             second_leg: float = 2 * LEG) -> tuple[dict[str, Any], float]:
    """The scenario document of a case and its corner time (s; inf: no corner);
    ``first_leg``, ``second_leg``: the L's legs, m."""
    rng = np.random.default_rng(case.seed)
    poses = scatter(case.n, rng)
    robots = [{"id": f"R{k + 1}", "pose": p} for k, p in enumerate(poses)]
    form: dict[str, Any] = {"shape": case.shape, "spacing": SPACING,
                            "architecture": case.architecture}
    if case.shape == "polygon":
        form["options"] = {"sides": 4}
    if case.motion == "static":
        form["anchor"] = [0.0, 0.0, 0.0]
    doc: dict[str, Any] = {
        "name": case.label.replace("/", "_").replace("#", "_"), "angles": "degrees",
        "dt": DT, "duration": 0.0, "engine": "pymunk" if case.avoidance else "vector",
        "defaults": {"radius": RADIUS, "v_max": V_MAX, "omega_max": OMEGA_MAX},
        "robots": robots, "formation": form}
    if case.avoidance:
        doc["mode"] = "dynamic"
        doc["avoidance"] = {"enabled": True}
    corner = math.inf
    if case.motion == "static":
        doc["init"] = {"law": "lnf"}
    else:
        if case.motion == "straight":
            doc["leader"] = {"motion": "straight", "speed": SPEED, "heading": 0.0}
        elif case.motion == "circle":
            radius = float(rng.uniform(10.0, 40.0))
            doc["leader"] = {"motion": "circle", "speed": SPEED, "radius": round(radius, 2)}
        else:
            doc["leader"] = {"motion": "waypoints", "speed": SPEED,
                             "waypoints": [[first_leg, 0.0], [first_leg, second_leg]]}
            corner = first_leg / SPEED
        doc["init"] = {"law": "relative"}
        doc["keep"] = {"law": case.keep}
    return doc, corner


@dataclass(frozen=True, kw_only=True)
class Outcome:
    """What a case did (``refused`` holds the loader's reason, and nothing else is set)."""

    case: Case
    refused: str | None = None
    settled: bool = False
    settle_s: float | None = None
    straight_s: float = math.nan
    ratio: float | None = None
    after_range: float | None = None
    after_angle_deg: float | None = None
    final_range: float = math.nan
    final_angle_deg: float = math.nan
    contacts: int = 0
    clearance: float | None = None
    string_ratio: float | None = None
    wall_s: float = 0.0


def _chain(res: Result) -> list[tuple[str, str]] | None:
    """The edges (leader, follower) along the deepest
    root-to-leaf path, if it has at least three edges (a chain worth the name)."""
    g = res.graph
    depth: dict[str, int] = {}
    for r in g.order():  # leaders first
        lead = g.leader_of(r)
        depth[r] = 0 if lead is None else depth[lead] + 1
    leaf = max(depth, key=lambda r: depth[r])
    if depth[leaf] < 3:
        return None
    path = [leaf]
    while (lead := g.leader_of(path[-1])) is not None:
        path.append(lead)
    path.reverse()
    return list(zip(path[:-1], path[1:], strict=True))


def run_case(case: Case, duration: float | None = None) -> Outcome:
    """Load and run one case."""
    doc, corner = document(case)
    t0 = time.perf_counter()
    probe = parse_or_reason({**doc, "duration": 1.0})
    if isinstance(probe, str):
        return Outcome(case=case, refused=probe)
    setup = probe.setup
    start = np.array([r.pose for r in setup.robots])
    ids = [r.id for r in setup.robots]
    anchor = probe.anchor
    slots0 = slot_errors(setup.graph, ids, start, anchor)
    straight = max(e[0] for e in slots0.values()) / V_MAX
    window_s = max(60.0, 12.0 * straight + 40.0)
    after_s = LEG / SPEED
    if math.isfinite(corner):
        # The root turns its corner after the window a straight run has to settle in (a
        # far-flung 50-robot column needs longer than the first 60 m take), and the run
        # goes on 60 m and the time the formation takes to pass the corner (a follower
        # that keeps to its leader's path turns where the leader did).
        reach: dict[str, float] = {}
        for r, lead, rng_, _ in setup.graph.links():  # leaders first
            reach[r] = 0.0 if lead is None else reach[lead] + rng_
        after_s += max(reach.values()) / SPEED
        doc, corner = document(case, max(LEG, SPEED * (window_s + TURN_AHEAD)),
                               SPEED * after_s + LEG)  # (the root drives to the end)
        probe = parse_or_reason({**doc, "duration": 1.0})
        assert not isinstance(probe, str), probe  # (only the path changed)
        setup = probe.setup
    if duration is None:
        duration = window_s if not math.isfinite(corner) else corner + after_s
    # The scenario read once: only its duration changes, as Scenario.run changes it.
    res = simulate(replace(setup, duration=duration), probe.engine,
                   track_contacts=case.avoidance)
    keys, rerr, aerr = edge_error_series(res)
    angles = case.keep != "proportional"
    rerr, aerr = np.abs(rerr), np.abs(aerr)
    with np.errstate(invalid="ignore"):
        ok: NDArray[np.bool_] = np.asarray((rerr <= RANGE_TOL).all(axis=1))
        if angles:
            ok &= (aerr <= ANGLE_TOL).all(axis=1)
    window = res.t < corner - TURN_AHEAD if math.isfinite(corner) else np.ones(len(res.t), bool)
    w_ok = ok[window]
    settled = bool(w_ok[-1]) and bool(ok[-1])
    settle_s = None
    after_r = after_a = None
    if w_ok[-1]:
        bad = np.flatnonzero(~w_ok)
        k0 = 0 if len(bad) == 0 else int(bad[-1]) + 1
        settle_s = float(res.t[k0])
        sl = slice(k0, int(window.sum()))
        after_r = float(rerr[sl].max(initial=0.0))
        after_a = math.degrees(float(aerr[sl].max(initial=0.0)))
    string = None
    chain = _chain(res) if case.architecture == "local" else None
    if chain is not None and math.isfinite(corner):
        col = {k: c for c, k in enumerate(keys)}
        after = np.flatnonzero(res.t >= corner)
        first = float(rerr[after, col[chain[0]]].max())
        last = float(rerr[after, col[chain[-1]]].max())
        string = last / first if first > 0 else math.inf
    clear = min_clearance(res)
    return Outcome(
        case=case, settled=settled, settle_s=settle_s, straight_s=straight,
        ratio=None if settle_s is None else settle_s / max(straight, DT),
        after_range=after_r, after_angle_deg=after_a,
        final_range=float(rerr[-1].max(initial=0.0)),
        final_angle_deg=math.degrees(float(aerr[-1].max(initial=0.0))),
        contacts=res.contacts, clearance=clear if math.isfinite(clear) else None,
        string_ratio=string, wall_s=time.perf_counter() - t0)


def parse_or_reason(doc: dict[str, Any]) -> Scenario | str:
    """The scenario, or the loader's first reason for refusing it."""
    try:
        return parse_scenario(tomli_w.dumps(doc))
    except (FormationError, ValueError) as exc:
        lines = [ln.strip(" -") for ln in str(exc).splitlines()[1:] if ln.strip()]
        return lines[0] if lines else str(exc)


def run(cases: Sequence[Case]) -> Iterator[Outcome]:
    for c in cases:
        yield run_case(c)


def report(outs: Sequence[Outcome]) -> list[str]:
    """The headline lines and tables (markdown)."""
    ran = [o for o in outs if o.refused is None]
    ok = [o for o in ran if o.settled]
    ratios = [o.ratio for o in ran if o.ratio is not None]
    strings = [o.string_ratio for o in ran if o.string_ratio is not None]
    lines = [f"{len(outs)} cases: {len(outs) - len(ran)} refused at load, {len(ran)} run, "
             f"{len(ok)} settled ({100 * len(ok) / max(1, len(ran)):.0f} %); contacts in "
             f"{sum(o.contacts > 0 for o in ran if o.case.avoidance)} of "
             f"{sum(o.case.avoidance for o in ran)} with avoidance."]
    if ratios:
        lines.append("Settle time over straight-line time: median "
                     f"{statistics.median(ratios):.2f}, worst {max(ratios):.2f} "
                     f"(of {len(ratios)} that settled in their window).")
    if strings:
        lines.append(f"String ratio (local chains, after a 90 deg corner): median "
                     f"{statistics.median(strings):.2f}, worst {max(strings):.2f} "
                     f"(of {len(strings)}).")
    lines.append("")
    by: dict[str, list[Outcome]] = {}
    for o in ran:
        by.setdefault(o.case.motion, []).append(o)
    lines += ["| motion | run | settled | median ratio | worst ratio |", "|---|---|---|---|---|"]
    for m in MOTIONS:
        os_ = by.get(m, [])
        rs = [o.ratio for o in os_ if o.ratio is not None]
        lines.append(f"| {m} | {len(os_)} | {sum(o.settled for o in os_)} | "
                     f"{statistics.median(rs) if rs else float('nan'):.2f} | "
                     f"{max(rs) if rs else float('nan'):.2f} |")
    bad = [o for o in ran if not o.settled]
    if bad:
        lines += ["", "Did not settle:", ""]
        lines += [f"- {o.case.label}: final range {o.final_range:.3g} m, angle "
                  f"{o.final_angle_deg:.3g} deg, contacts {o.contacts}" for o in bad]
    reasons: dict[str, list[str]] = {}
    for o in outs:
        if o.refused is not None:
            reasons.setdefault(_reason(o.refused), []).append(o.case.label)
    if reasons:
        lines += ["", "Refused at load (the loader's reason, cases):", ""]
        lines += [f"- {r}: {len(c)} ({', '.join(c[:3])}{', ...' if len(c) > 3 else ''})"
                  for r, c in sorted(reasons.items(), key=lambda kv: -len(kv[1]))]
    return lines


def _reason(text: str) -> str:
    """A refusal without its field, line and numbers: one group per cause."""
    text = re.sub(r"^[\w.\[\]]+ \(line \d+\): ", "", text)
    text = re.sub(r"^formation: invalid command: ", "", text)
    text = re.sub(r"got -?[\d.e+-]+", "got ...", text)
    cut = [k for k in (text.find(":", 20), text.find(";", 20), text.find(" (", 20)) if k > 0]
    return text[:min(cut)] if cut else text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.quality", description=__doc__)
    ap.add_argument("--cases", type=int, default=FULL)
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--max-n", type=int, default=max(SIZES))
    a = ap.parse_args(argv)
    cases = matrix(a.cases, a.seed, [n for n in SIZES if n <= a.max_n])
    outs = []
    for o in run(cases):
        outs.append(o)
        state = ("refused: " + (o.refused or "")) if o.refused else (
            f"settled={o.settled} ratio={o.ratio} final=({o.final_range:.3g} m, "
            f"{o.final_angle_deg:.3g} deg) contacts={o.contacts} string={o.string_ratio} "
            f"[{o.wall_s:.1f} s]")
        print(o.case.label, state, flush=True)
    print("\n".join(report(outs)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
