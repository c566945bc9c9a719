"""The physical reference for an LNF approach: the shortest Dubins path.

A unicycle at speed ``v_max`` that turns no tighter than ``v_max / omega_max`` reaches a
pose no sooner than the shortest Dubins path to it takes (Dubins 1957; the six words
LSL, RSR, LSR, RSL, RLR, LRL in the closed forms of Shkel and Lumelsky 2001). The quality
bench sets the LNF planner's predicted arrival, and the plan run by the tracker, beside it,
over random starts.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from formation_lib.angles import wrap
from formation_lib.kinematics import unicycle_step
from formation_lib.lnf import LNFExecutor, PlannerParams, plan_lnf_many
from formation_lib.tracking import TrackerParams, track_arrays

from .common import pct

TWO_PI = 2.0 * math.pi


EPS = 1e-9  # rounding at a degenerate word (a segment of length 0)
#: Arrived, as the planner's prediction counts it: range over s0, heading (rad).
ARRIVE, ARRIVE_HEADING = 1e-3, math.radians(0.25)


def _mod(a: float) -> float:
    m = a % TWO_PI
    return 0.0 if m > TWO_PI - EPS else m


def words(alpha: float, beta: float, d: float) -> dict[str, tuple[float, float, float]]:
    """Each feasible word's segment lengths ``(t, p, q)`` for the normalised problem:
    from ``(0, 0, alpha)`` to ``(d, 0, beta)`` with unit turning radius (``p`` of a
    middle turn in radians, of a middle straight in radius units)."""
    sa, sb, ca, cb = math.sin(alpha), math.sin(beta), math.cos(alpha), math.cos(beta)
    cab = math.cos(alpha - beta)
    out: dict[str, tuple[float, float, float]] = {}
    p2 = 2 + d * d - 2 * cab + 2 * d * (sa - sb)
    if p2 >= -EPS:
        tmp = math.atan2(cb - ca, d + sa - sb)
        out["LSL"] = (_mod(-alpha + tmp), math.sqrt(max(p2, 0.0)), _mod(beta - tmp))
    p2 = 2 + d * d - 2 * cab + 2 * d * (sb - sa)
    if p2 >= -EPS:
        tmp = math.atan2(ca - cb, d - sa + sb)
        out["RSR"] = (_mod(alpha - tmp), math.sqrt(max(p2, 0.0)), _mod(-beta + tmp))
    p2 = -2 + d * d + 2 * cab + 2 * d * (sa + sb)
    if p2 >= -EPS:
        p = math.sqrt(max(p2, 0.0))
        tmp = math.atan2(-ca - cb, d + sa + sb) - math.atan2(-2.0, p)
        out["LSR"] = (_mod(-alpha + tmp), p, _mod(-_mod(beta) + tmp))
    p2 = -2 + d * d + 2 * cab - 2 * d * (sa + sb)
    if p2 >= -EPS:
        p = math.sqrt(max(p2, 0.0))
        tmp = math.atan2(ca + cb, d - sa - sb) - math.atan2(2.0, p)
        out["RSL"] = (_mod(alpha - tmp), p, _mod(beta - tmp))
    tmp = (6.0 - d * d + 2 * cab + 2 * d * (sa - sb)) / 8.0
    if abs(tmp) <= 1 + EPS:
        p = _mod(TWO_PI - math.acos(max(-1.0, min(1.0, tmp))))
        t = _mod(alpha - math.atan2(ca - cb, d - sa + sb) + p / 2.0)
        out["RLR"] = (t, p, _mod(alpha - beta - t + p))
    tmp = (6.0 - d * d + 2 * cab + 2 * d * (sb - sa)) / 8.0
    if abs(tmp) <= 1 + EPS:
        p = _mod(TWO_PI - math.acos(max(-1.0, min(1.0, tmp))))
        t = _mod(-alpha - math.atan2(ca - cb, d + sa - sb) + p / 2.0)
        out["LRL"] = (t, p, _mod(_mod(beta) - alpha - t + p))
    return out


def normalise(start: Sequence[float], goal: Sequence[float], radius: float
              ) -> tuple[float, float, float, float]:
    """``(alpha, beta, d, theta)``: the headings off the line from start to goal, its
    length in turning radii, and its direction."""
    dx, dy = goal[0] - start[0], goal[1] - start[1]
    theta = math.atan2(dy, dx)
    return (_mod(start[2] - theta), _mod(goal[2] - theta), math.hypot(dx, dy) / radius,
            theta)


def shortest(start: Sequence[float], goal: Sequence[float], radius: float
             ) -> tuple[float, str]:
    """Length (m) and word of the shortest Dubins path from pose ``start`` to ``goal``
    (``(x, y, heading)``) turning no tighter than ``radius`` (m).

    Examples
    --------
    Straight ahead, and a U-turn onto the parallel lane one diameter to the left:

    >>> shortest((0.0, 0.0, 0.0), (5.0, 0.0, 0.0), 1.0)
    (5.0, 'LSL')
    >>> round(shortest((0.0, 0.0, 0.0), (0.0, 2.0, math.pi), 1.0)[0], 9) == round(math.pi, 9)
    True
    """
    alpha, beta, d, _ = normalise(start, goal, radius)
    best = min(words(alpha, beta, d).items(), key=lambda kv: sum(kv[1]))
    return radius * sum(best[1]), best[0]


def endpoint(start: Sequence[float], word: str, seg: Sequence[float], radius: float
             ) -> tuple[float, float, float]:
    """Where driving ``word`` with segment lengths ``seg`` (normalised) ends: to check
    the closed forms against the path itself."""
    x, y, th = start
    for w, s in zip(word, seg, strict=True):
        if w == "S":
            x, y = x + radius * s * math.cos(th), y + radius * s * math.sin(th)
        else:
            k = 1.0 if w == "L" else -1.0
            nth = th + k * s
            x += k * radius * (math.sin(nth) - math.sin(th))
            y -= k * radius * (math.cos(nth) - math.cos(th))
            th = nth
    return x, y, th


@dataclass(frozen=True)
class Against:
    """The LNF planner's arrival over the shortest Dubins path's time, per start:
    ``predicted`` (the plan's duration), ``tracked`` (the plan run by the tracker)."""

    predicted: list[float]
    tracked: list[float]


#: The tracked run: its step (s), and how long it may take beyond the plan's duration.
DT, LATE, EXTRA_S = 0.05, 3.0, 5.0


def lnf_against_dubins(n: int = 1000, seed: int = 1) -> Against:
    """The LNF planner's predicted arrival time, and the time it takes run by the
    tracker (``k_theta = 4/s``, ``dt = 0.05 s``, the inputs limited), over the shortest
    Dubins path's time, for ``n`` random starts (range 1-20 m, headings at random,
    v_max 0.2-3 m/s, omega_max 0.3-4 rad/s). Arrived: within ``1e-3 s0`` and 0.25 deg
    of the goal from then on, as the planner counts it."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(1.0, 20.0, n)
    phi = rng.uniform(-math.pi, math.pi, n)
    poses = np.column_stack([s * np.cos(phi), s * np.sin(phi), rng.uniform(-math.pi,
                                                                           math.pi, n)])
    targets = np.zeros((n, 2))
    theta_f = rng.uniform(-math.pi, math.pi, n)
    v = rng.uniform(0.2, 3.0, n)
    w = rng.uniform(0.3, 4.0, n)
    params = [PlannerParams(v_max=float(a), omega_max=float(b)) for a, b in zip(v, w,
                                                                                strict=True)]
    plans = plan_lnf_many(poses, targets, theta_f, params)
    dubins = np.array([shortest(poses[k], (0.0, 0.0, float(theta_f[k])),
                                float(v[k] / w[k]))[0] / float(v[k]) for k in range(n)])
    planned = np.array([p.duration for p in plans])
    arrived = _tracked(LNFExecutor(plans), poses, s, theta_f, v, w, planned)
    return Against(predicted=(planned / dubins).tolist(), tracked=(arrived / dubins).tolist())


def _tracked(ex: LNFExecutor, poses: NDArray[np.float64], s0: NDArray[np.float64],
             theta_f: NDArray[np.float64], v: NDArray[np.float64], w: NDArray[np.float64],
             planned: NDArray[np.float64]) -> NDArray[np.float64]:
    """The last time each robot was outside the arrival tolerance (inf: still out at
    ``LATE`` times its plan and ``EXTRA_S``)."""
    P = poses.copy()
    trk = TrackerParams()
    out = np.zeros(len(P))
    end = LATE * planned + EXTRA_S
    t, k = 0.0, 0
    while t < end.max():
        v_cmd, th_cmd = ex.command(P, t)
        vv, ww = track_arrays(P[:, 2], v_cmd, th_cmd, v_max=v, omega_max=w,
                              k_theta=trk.k_theta)
        P = unicycle_step(P, vv, ww, DT)
        k += 1
        t = k * DT
        ok = ((np.hypot(P[:, 0], P[:, 1]) <= ARRIVE * s0)
              & (np.abs(wrap(P[:, 2] - theta_f)) <= ARRIVE_HEADING))
        out = np.where(ok | (t > end), out, t)
    out[out >= end - DT] = math.inf
    return out


def report(r: Against) -> str:
    p, t = sorted(r.predicted), sorted(r.tracked)
    return (f"LNF planner against the shortest Dubins path ({len(p)} random starts, v_max "
            "0.2-3 m/s, omega_max 0.3-4 rad/s, 1-20 m away; arrived within 1e-3 s0 and "
            "0.25 deg, over the Dubins time at v_max): the planner's prediction median "
            f"{statistics.median(p):.2f}, 90th percentile {pct(p, 90):.2f}, worst "
            f"{p[-1]:.1f}; run by the tracker (k_theta 4/s, dt {DT} s) median "
            f"{statistics.median(t):.2f}, 90th percentile {pct(t, 90):.2f}, worst "
            f"{t[-1]:.1f}.")


if __name__ == "__main__":
    print(report(lnf_against_dubins()))
