"""A closed-loop unicycle for the law tests: eq. 1 integrated exactly, the tracker in
the loop (limited turn rate and speed), the law evaluated every step."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from formation_lib import TrackerParams, unicycle_step, wrap
from formation_lib.tracking import track_arrays

Law = Callable[[np.ndarray, float], tuple[np.ndarray, np.ndarray]]


@dataclass
class Run:
    t: np.ndarray  # (K,)
    poses: np.ndarray  # (K, N, 3)
    v: np.ndarray  # (K, N) applied speeds


def run(law: Law, poses0: np.ndarray, tracker: TrackerParams | list[TrackerParams],
        t_end: float, dt: float = 0.05, feedforward: bool = False) -> Run:
    P = np.array(poses0, dtype=float).reshape(-1, 3)
    n = len(P)
    trk = tracker if isinstance(tracker, list) else [tracker] * n
    vmax = np.array([q.v_max for q in trk])
    wmax = np.array([q.omega_max for q in trk])
    kth = np.array([q.k_theta for q in trk])
    steps = int(round(t_end / dt))
    ts = np.arange(steps + 1) * dt
    out = np.empty((steps + 1, n, 3))
    vs = np.zeros((steps + 1, n))
    out[0] = P
    th_prev = None
    for k in range(steps):
        v_cmd, th_cmd = law(P, ts[k])
        ff: float | np.ndarray = 0.0
        if feedforward and th_prev is not None:
            ff = wrap(th_cmd - th_prev) / dt
        th_prev = th_cmd
        v, w = track_arrays(P[:, 2], v_cmd, th_cmd, v_max=vmax, omega_max=wmax, k_theta=kth,
                            omega_ff=ff)
        P = unicycle_step(P, v, w, dt)
        out[k + 1] = P
        vs[k + 1] = v
    return Run(ts, out, vs)
