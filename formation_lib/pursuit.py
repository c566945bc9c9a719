"""Formation keeping by deviated pursuit (paper §6, eqs. 21-23).

The follower j keeps a constant angle ``c0`` between its line of sight to the
leader i and its velocity: ``theta_j = gamma_ij + c0`` (21). Setting ``s_ij' = 0`` in
eq. 8 gives ``v_i cos(theta_i - gamma_ij) - v_j cos c0 = 0`` (22), so

    v_j = v_i cos(theta_i - gamma_ij) / cos c0,          |c0| < pi/2      (23)

Behind a leader moving straight, ``gamma_ij -> theta_i - c0``: a desired bearing
``beta`` of the leader in its own frame (Gamma) is ``c0 = -beta``. The printed law
only holds the range it starts with; our range term
``+ k_s (s_ij - s_des) / cos c0`` gives ``s_ij' = -k_s (s_ij - s_des)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ParameterError
from .kinematics import relative_geometry

__all__ = ["PursuitParams", "deviated_pursuit"]

Array = NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class PursuitParams:
    """Deviated-pursuit parameters.

    Attributes
    ----------
    c0 : float
        Deviation angle, rad, ``|c0| < pi/2``.
    k_s : float
        Range gain, 1/s (0: the printed law, which holds the initial range).
    s_des : float or None
        Desired range, m (required when ``k_s > 0``).
    """

    c0: float
    k_s: float = 0.0
    s_des: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.c0) and abs(self.c0) < math.pi / 2):
            raise ParameterError(f"deviated pursuit needs |c0| < pi/2 (eq. 23), got {self.c0!r}")
        if not (math.isfinite(self.k_s) and self.k_s >= 0):
            raise ParameterError(f"k_s must be finite and >= 0, got {self.k_s!r}")
        if self.k_s > 0 and (self.s_des is None or not self.s_des > 0):
            raise ParameterError("k_s > 0 needs a desired range s_des > 0")


def deviated_pursuit(follower: ArrayLike, leader: ArrayLike, leader_v: ArrayLike, *,
                     c0: ArrayLike, k_s: ArrayLike = 0.0, s_des: ArrayLike = 0.0
                     ) -> tuple[Array, Array]:
    """Commands ``(v_j, theta_j)`` of deviated pursuit (eqs. 21, 23), vectorised.

    Parameters
    ----------
    follower, leader : array_like, shape (..., 3)
        Poses of j and i.
    leader_v : array_like
        Leader speed ``v_i``, m/s.
    c0 : array_like
        Deviation, rad; every entry must satisfy ``|c0| < pi/2``.
    k_s, s_des : array_like
        Range gain (1/s) and desired range (m) of our extension.

    Raises
    ------
    ParameterError
        If some ``|c0| >= pi/2`` (``cos c0`` would vanish or flip sign).

    Examples
    --------
    Directly behind a leader moving at 1 m/s: follow at the same speed.

    >>> v, th = deviated_pursuit([-2.0, 0.0, 0.0], [0.0, 0.0, 0.0], 1.0, c0=0.0)
    >>> float(v), float(th)
    (1.0, 0.0)
    """
    c0a = np.asarray(c0, dtype=float)
    if not np.all(np.abs(c0a) < np.pi / 2):
        raise ParameterError("deviated pursuit needs |c0| < pi/2 (eq. 23)")
    li = np.asarray(leader, dtype=float)
    s, g = relative_geometry(li, follower)
    cc = np.cos(c0a)
    v = (np.asarray(leader_v, dtype=float) * np.cos(li[..., 2] - g)
         + np.asarray(k_s, dtype=float) * (s - np.asarray(s_des, dtype=float))) / cc
    return v, g + c0a
