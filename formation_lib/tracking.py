"""Heading and speed tracking: from a law's ``(v_cmd, theta_cmd)`` to ``(v, omega)``.

A real robot's heading is a state, not an input: every law in this package
outputs a commanded speed and heading, and the tracker turns them into the
unicycle's inputs ``omega = sat(k_theta * wrap(theta_cmd - theta), omega_max)``
and ``v`` limited to ``[-v_reverse, v_max]`` (``v_reverse`` 0 unless the robot can
back up; optionally also by an acceleration limit). A negative ``v_cmd`` with heading
``theta_cmd`` asks for the velocity ``v_cmd e(theta_cmd)``: backing up while facing
``theta_cmd`` gives exactly that, where stopping gives nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import kernels
from .errors import ParameterError
from .xp import VECTOR

__all__ = ["TrackerParams", "track", "track_arrays", "track_law"]


@dataclass(frozen=True, kw_only=True)
class TrackerParams:
    """Limits and gain of the heading/speed tracker.

    Attributes
    ----------
    v_max : float
        Maximum linear speed, m/s (> 0).
    omega_max : float
        Maximum turn rate, rad/s (> 0).
    k_theta : float
        Heading gain, 1/s (> 0): the turn rate per radian of heading error.
    a_max : float or None
        Maximum linear acceleration, m/s^2; ``None`` for no limit.
    v_reverse : float
        Fastest the robot backs up, m/s (>= 0; 0: it never does, and a negative speed
        command stops it).
    """

    v_max: float = 1.0
    omega_max: float = 2.0
    k_theta: float = 4.0
    a_max: float | None = None
    v_reverse: float = 0.0

    def __post_init__(self) -> None:
        for name in ("v_max", "omega_max", "k_theta"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val > 0):
                raise ParameterError(f"TrackerParams.{name} must be finite and > 0, got {val!r}")
        if self.a_max is not None and not (math.isfinite(self.a_max) and self.a_max > 0):
            raise ParameterError(f"TrackerParams.a_max must be None or > 0, got {self.a_max!r}")
        if not (math.isfinite(self.v_reverse) and self.v_reverse >= 0):
            raise ParameterError(f"TrackerParams.v_reverse must be finite and >= 0, got "
                                 f"{self.v_reverse!r}")


def track(
    theta: ArrayLike,
    v_cmd: ArrayLike,
    theta_cmd: ArrayLike,
    params: TrackerParams,
    *,
    v_prev: ArrayLike | None = None,
    dt: float | None = None,
    omega_ff: ArrayLike = 0.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Unicycle inputs ``(v, omega)`` that track a commanded speed and heading.

    Parameters
    ----------
    theta : array_like
        Current headings, rad.
    v_cmd, theta_cmd : array_like
        Commanded speed (m/s) and heading (rad). A non-finite command means
        "no command": the robot brakes (``v -> 0``) and holds its heading.
    params : TrackerParams
    v_prev : array_like, optional
        Previous speed, m/s; with ``dt`` and ``params.a_max`` limits the change.
    dt : float, optional
        Step, s.
    omega_ff : array_like
        Feed-forward turn rate, rad/s: the rate of the commanded heading (e.g. its
        change since the last step over dt). Without it a first-order tracker
        lags a turning command by ``rate / k_theta``, and a low-gain law such as
        the LNF turns that lag into a standing position error.

    Examples
    --------
    >>> v, w = track(0.0, 5.0, np.pi / 2, TrackerParams(v_max=1.0, omega_max=0.5))
    >>> float(v), float(w)
    (1.0, 0.5)
    """
    return track_arrays(theta, v_cmd, theta_cmd, v_max=params.v_max,
                        omega_max=params.omega_max, k_theta=params.k_theta,
                        a_max=params.a_max, v_prev=v_prev, dt=dt, omega_ff=omega_ff,
                        v_reverse=params.v_reverse)


def track_arrays(
    theta: ArrayLike,
    v_cmd: ArrayLike,
    theta_cmd: ArrayLike,
    *,
    v_max: ArrayLike,
    omega_max: ArrayLike,
    k_theta: ArrayLike,
    a_max: ArrayLike | None = None,
    v_prev: ArrayLike | None = None,
    dt: float | None = None,
    omega_ff: ArrayLike = 0.0,
    v_reverse: ArrayLike = 0.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`track` with per-robot limits given as arrays (``a_max`` may hold ``inf``)."""
    vp = dv = None
    if a_max is not None and v_prev is not None and dt is not None:
        vp = np.asarray(v_prev, dtype=float)
        dv = np.asarray(a_max, dtype=float) * dt
    th = np.asarray(theta, dtype=float)
    if th.ndim == 1 and kernels.enabled(len(th)):
        return kernels.track(th, v_cmd, theta_cmd, omega_ff, k_theta, omega_max, v_max, vp,
                             dv, v_reverse)
    return track_law(VECTOR, th, np.asarray(v_cmd, dtype=float),
                     np.asarray(theta_cmd, dtype=float), np.asarray(omega_ff, dtype=float),
                     np.asarray(k_theta, dtype=float), np.asarray(omega_max, dtype=float),
                     np.asarray(v_max, dtype=float), vp, dv,
                     v_rev=np.asarray(v_reverse, dtype=float))


def track_law(xp: Any, theta: Any, v_cmd: Any, theta_cmd: Any, omega_ff: Any, k_theta: Any,
              omega_max: Any, v_max: Any, v_prev: Any = None, dv: Any = None, *,
              v_rev: Any = 0.0) -> tuple[Any, Any]:
    """The tracker in namespace ``xp`` (:mod:`formation_lib.xp`): arrays from
    :func:`track_arrays`, floats from a robot process. ``dv`` is the largest speed
    change of the step (``a_max * dt``), None for no limit; ``v_rev``: the fastest
    reverse (>= 0)."""
    ok = xp.isfinite(v_cmd) & xp.isfinite(theta_cmd)
    err = xp.where(ok, xp.wrap(xp.where(ok, theta_cmd, 0.0) - theta), 0.0)
    ff = xp.where(ok, omega_ff, 0.0)
    # minimum/maximum, not np.clip: the same on arrays, without np.clip's Python
    # wrapper (most of the cost for one robot).
    omega = xp.minimum(xp.maximum(ff + k_theta * err, -omega_max), omega_max)
    lo = 0.0 - v_rev  # (+0.0 where a robot does not reverse: the bits of a plain clip at 0)
    v = xp.minimum(xp.maximum(xp.where(ok, v_cmd, 0.0), lo), v_max)
    if dv is not None:
        v = xp.minimum(xp.maximum(xp.minimum(xp.maximum(v, v_prev - dv), v_prev + dv), lo),
                       v_max)
    return v, omega
