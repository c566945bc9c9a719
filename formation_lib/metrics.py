"""What a run achieved: formation errors against D/Gamma, slot errors, clearances."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .angles import wrap, wrap1
from .controller import MODES
from .engine import Result
from .errors import FormationError, ParameterError, finite_number
from .graph import FormationGraph

__all__ = ["edge_errors", "edge_error_series", "settle_time", "slot_errors", "min_clearance",
           "pose_differences", "summary"]

Array = NDArray[np.float64]


def edge_errors(graph: FormationGraph, ids: list[str], poses: Array
                ) -> dict[tuple[str, str], tuple[float, float]]:
    """Per edge ``(range error m, angle error rad)`` of poses ``(N, 3)`` against D/Gamma.

    The angle error is that of the follower's line of sight to its leader,
    measured in the leader's frame, against Gamma.
    """
    idx = {r: k for k, r in enumerate(ids)}
    P = np.asarray(poses, dtype=float).tolist()  # floats: math per edge, not numpy scalars
    out = {}
    for (u, v), (rng, ang) in graph.edges.items():
        (lx, ly, lth), (fx, fy, _) = P[idx[u]], P[idx[v]]
        s = math.hypot(lx - fx, ly - fy)
        g = math.atan2(ly - fy, lx - fx)
        out[(u, v)] = (s - rng, wrap1(g - lth - ang))
    return out


def edge_error_series(result: Result, graph: FormationGraph | None = None
                      ) -> tuple[list[tuple[str, str]], Array, Array]:
    """Every edge's range and angle error at every recorded step, against ``graph``'s D
    and Gamma (default: the run's final graph).

    Returns ``(edges, range_err (K + 1, E) m, angle_err (K + 1, E) rad)``, computed as
    :func:`edge_errors` does; NaN where either robot of an edge is absent.

    Examples
    --------
    >>> from formation_lib.engine import Result
    >>> g = FormationGraph(["L", "f"], {("L", "f"): (2.0, 0.0)})
    >>> P = np.array([[[0.0, 0.0, 0.0], [-3.0, 0.0, 0.0]], [[0.0, 0.0, 0.0], [-2.0, 0.0, 0.0]]])
    >>> z = np.zeros((2, 2))
    >>> res = Result(["L", "f"], np.array([0.0, 0.1]), P, z, z, z.astype(int), g, [], 0, {},
    ...              np.full(2, 0.25), np.zeros((0, 3)), np.zeros((0, 5)))
    >>> edge_error_series(res)[1].ravel().tolist()
    [1.0, 0.0]
    """
    g = result.graph if graph is None else graph
    idx = {r: k for k, r in enumerate(result.ids)}
    unknown = [r for r in g.ids if r not in idx]
    if unknown:
        raise FormationError("the graph names robots the run does not have",
                             [f"no robot {r!r} in the run" for r in unknown])
    ge = g.edges  # (a copy each time it is read)
    edges = list(ge)
    P = result.poses
    n = len(result.t)
    if not edges:
        return edges, np.zeros((n, 0)), np.zeros((n, 0))
    u = np.array([idx[a] for a, _ in edges])
    v = np.array([idx[b] for _, b in edges])
    rng = np.array([ge[e][0] for e in edges])
    ang = np.array([ge[e][1] for e in edges])
    d = P[:, u, :2] - P[:, v, :2]
    range_err = np.hypot(d[..., 0], d[..., 1]) - rng
    angle_err = wrap(np.arctan2(d[..., 1], d[..., 0]) - P[:, u, 2] - ang)
    return edges, range_err, angle_err


def settle_time(result: Result, *, range_tol: float, angle_tol: float | None = None,
                graph: FormationGraph | None = None) -> float | None:
    """When the formation settled: the first recorded time from which every edge's
    range error stays within ``range_tol`` (m) - and its angle error within
    ``angle_tol`` (rad), if given - to the end of the run. ``None``: it never did.

    Against ``graph`` (default: the run's final one), so a run whose graph changes
    settles, at the earliest, once the last change is made. A step where a robot of an
    edge is absent counts as not settled.

    Examples
    --------
    A range error of 1 m halving every 0.1 s is within 0.2 m from t = 0.3 s on:

    >>> from formation_lib.engine import Result
    >>> g = FormationGraph(["L", "f"], {("L", "f"): (2.0, 0.0)})
    >>> t = np.arange(6) * 0.1
    >>> P = np.zeros((6, 2, 3))
    >>> P[:, 1, 0] = -2.0 - 0.5 ** np.arange(6)
    >>> z = np.zeros((6, 2))
    >>> res = Result(["L", "f"], t, P, z, z, z.astype(int), g, [], 0, {}, np.full(2, 0.25),
    ...              np.zeros((0, 3)), np.zeros((0, 5)))
    >>> round(settle_time(res, range_tol=0.2), 9)
    0.3
    >>> settle_time(res, range_tol=0.01) is None
    True
    """
    if not (finite_number(range_tol) and range_tol >= 0):
        raise ParameterError(f"range_tol must be a finite number >= 0 (m), got {range_tol!r}")
    if angle_tol is not None and not (finite_number(angle_tol) and angle_tol >= 0):
        raise ParameterError(f"angle_tol must be a finite number >= 0 (rad), got {angle_tol!r}")
    _, re, ae = edge_error_series(result, graph)
    with np.errstate(invalid="ignore"):  # NaN (absent) compares False: not settled
        ok: NDArray[np.bool_] = np.asarray((np.abs(re) <= range_tol).all(axis=1))
        if angle_tol is not None:
            ok &= (np.abs(ae) <= angle_tol).all(axis=1)
    if not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return float(result.t[0 if len(bad) == 0 else bad[-1] + 1])


def pose_differences(ids: list[str], poses: Array, ref_ids: list[str], ref_poses: Array, *,
                     tol: float = 1e-6) -> dict[str, Any]:
    """How far a run (``poses (K, N, 3)``, robots ``ids``) is from a reference run of the
    same story, step by step: a distributed lockstep run against the engine, say.

    Over the steps both have (rows ``0 .. min(K, K_ref) - 1``) and the robots both have,
    where both poses are known (finite), per robot: the largest position difference
    (m), the largest heading difference (rad, wrapped) and the first step where either
    is over ``tol`` (None: never). JSON-safe.

    Examples
    --------
    >>> P = np.zeros((3, 1, 3))
    >>> Q = P.copy()
    >>> Q[2, 0, 0] = 1e-3
    >>> d = pose_differences(["a"], P, ["a"], Q, tol=1e-6)["robots"]["a"]
    >>> d["max_position_m"], d["first_over_tol"]
    (0.001, 2)
    """
    if not (finite_number(tol) and tol >= 0):
        raise ParameterError(f"tol must be a finite number >= 0, got {tol!r}")
    a, b = np.asarray(poses, dtype=float), np.asarray(ref_poses, dtype=float)
    for arr, what, n in ((a, "poses", len(ids)), (b, "ref_poses", len(ref_ids))):
        if arr.ndim != 3 or arr.shape[1:] != (n, 3):
            raise ParameterError(f"{what} must be (K, {n}, 3) for its {n} ids, got "
                                 f"{arr.shape}")
    k = min(len(a), len(b))
    both = [r for r in ids if r in set(ref_ids)]
    out: dict[str, Any] = {"steps": k, "robots": {},
                           "only_in_run": [r for r in ids if r not in both],
                           "only_in_reference": [r for r in ref_ids if r not in both]}
    for rid in both:
        p, q = a[:k, ids.index(rid)], b[:k, ref_ids.index(rid)]
        known = np.isfinite(p).all(axis=1) & np.isfinite(q).all(axis=1)
        dp = np.where(known, np.hypot(p[:, 0] - q[:, 0], p[:, 1] - q[:, 1]), 0.0)
        dh = np.abs(wrap(np.where(known, p[:, 2] - q[:, 2], 0.0)))
        over = np.flatnonzero((dp > tol) | (dh > tol))
        out["robots"][rid] = {
            "steps_compared": int(known.sum()),
            "max_position_m": float(dp.max(initial=0.0)),
            "max_heading_rad": float(dh.max(initial=0.0)),
            "first_over_tol": int(over[0]) if len(over) else None}
    return out


def slot_errors(graph: FormationGraph, ids: list[str], poses: Array,
                anchor: tuple[float, float, float] | None = None) -> dict[str, tuple[float, float]]:
    """Per robot ``(distance to slot m, heading error rad)``.

    Slots come from the roots' actual poses, or from ``anchor`` for the first
    root (a static formation). A root whose pose is not known (NaN: a robot attached a
    moment before its first pose came) gives NaN for every robot of its tree.

    Examples
    --------
    >>> g = FormationGraph(["L", "f"], {("L", "f"): (2.0, 0.0)})
    >>> slot_errors(g, ["L", "f"], [[0.0, 0.0, 0.0], [-2.0, 0.5, 0.0]])["f"]
    (0.5, 0.0)
    >>> slot_errors(g, ["L", "f"], [[np.nan] * 3, [-2.0, 0.5, 0.0]])["f"]
    (nan, nan)
    """
    idx = {r: k for k, r in enumerate(ids)}
    P = np.asarray(poses, dtype=float).tolist()
    roots = {r: tuple(P[idx[r]]) for r in graph.roots}
    if anchor is not None and graph.roots:
        roots[graph.roots[0]] = anchor
    unknown = [r for r, p in roots.items() if not all(math.isfinite(v) for v in p)]
    for r in unknown:
        roots[r] = (0.0, 0.0, 0.0)  # (placeholder: its tree's errors are NaN below)
    slots = graph.slots(roots)
    out = {r: (math.hypot(p[0] - P[idx[r]][0], p[1] - P[idx[r]][1]),
               wrap1(P[idx[r]][2] - p[2])) for r, p in slots.items()}
    for r in unknown:
        for m in graph.subtree(r):
            out[m] = (math.nan, math.nan)
    return out


def min_clearance(result: Result) -> float:
    """Smallest gap between two robots, or a robot and an obstacle, over the run, m.

    Negative means overlap (a contact); ``inf`` for a lone robot in free space.
    """
    P = result.poses
    r = result.radii
    best = math.inf
    n = P.shape[1]
    for k in range(P.shape[0]):
        live = np.flatnonzero(np.isfinite(P[k, :, 0]))
        if len(live) == 0:
            continue
        Q = P[k, live, :2]
        rr = r[live]
        if len(live) > 1 and n <= 400:
            d = np.hypot(*(Q[:, None] - Q[None]).transpose(2, 0, 1)) - rr[:, None] - rr[None]
            np.fill_diagonal(d, np.inf)
            best = min(best, float(d.min()))
        for cx, cy, cr in result.circles:
            best = min(best, float((np.hypot(Q[:, 0] - cx, Q[:, 1] - cy) - rr - cr).min()))
        for seg in result.segments:
            a, b = seg[:2], seg[2:4]
            ab = b - a
            u = np.clip(((Q - a) @ ab) / max(float(ab @ ab), 1e-300), 0.0, 1.0)
            d = np.hypot(*(Q - (a + u[:, None] * ab)).T) - rr - seg[4]
            best = min(best, float(d.min()))
    return best


def summary(result: Result, anchor: tuple[float, float, float] | None = None) -> dict[str, Any]:
    """A run's summary: final errors per edge and per robot, clearance, contacts.

    Plain types only (JSON-safe).
    """
    final = result.poses[-1]
    alive = [r for k, r in enumerate(result.ids) if np.isfinite(final[k, 0])]
    g = result.graph
    edges = edge_errors(g, result.ids, final)
    slots = slot_errors(g, result.ids, final, anchor)
    clear = min_clearance(result)
    return {
        "duration": float(result.t[-1]),
        "steps": len(result.t) - 1,
        "robots": alive,
        "graph_version": g.version,
        "edges": [{"leader": u, "follower": v, "range_error": e[0],
                   "angle_error_deg": math.degrees(e[1])} for (u, v), e in edges.items()],
        "slots": [{"robot": r, "slot_error": e[0], "heading_error_deg": math.degrees(e[1]),
                   "mode": MODES[int(result.modes[-1, result.ids.index(r)])]}
                  for r, e in slots.items()],
        "max_range_error": max((abs(e[0]) for e in edges.values()), default=0.0),
        "max_angle_error_deg": max((abs(math.degrees(e[1])) for e in edges.values()),
                                   default=0.0),
        "max_slot_error": max((e[0] for e in slots.values()), default=0.0),
        "max_heading_error_deg": max((abs(math.degrees(e[1])) for e in slots.values()),
                                     default=0.0),
        "min_clearance": clear if math.isfinite(clear) else None,
        "contacts": result.contacts,
        "contact_pairs": [{"a": a, "b": b, "count": c}
                          for (a, b), c in result.contact_pairs.items()],
        "errors": [e for e in result.events if e["kind"] == "error"],
    }
