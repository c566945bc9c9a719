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
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import kernels
from .errors import ParameterError
from .kinematics import line_of_sight
from .xp import VECTOR

__all__ = ["PursuitParams", "deviated_pursuit", "pursuit_law", "turn_offset"]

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
                     c0: ArrayLike, k_s: ArrayLike = 0.0, s_des: ArrayLike = 0.0,
                     cos_c0: ArrayLike | None = None) -> tuple[Array, Array]:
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
    cos_c0 : array_like, optional
        ``cos(c0)``, when the caller keeps it (a controller, per command: c0 changes
        only with the command, and at 100 000 robots the cosine was a sixth of a step).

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
    fo = np.asarray(follower, dtype=float)
    if (cos_c0 is not None and fo.ndim == 2 and li.shape == fo.shape
            and kernels.enabled(len(fo))):
        return kernels.pursuit(li[:, 0], li[:, 1], li[:, 2], fo[:, 0], fo[:, 1],
                               np.asarray(leader_v, dtype=float), c0a, k_s, s_des, cos_c0)
    return pursuit_law(VECTOR, li[..., 0], li[..., 1], li[..., 2], fo[..., 0], fo[..., 1],
                       np.asarray(leader_v, dtype=float), c0a, np.asarray(k_s, dtype=float),
                       np.asarray(s_des, dtype=float),
                       None if cos_c0 is None else np.asarray(cos_c0, dtype=float))


def turn_offset(xp: Any, v_i: Any, w_i: Any, s_des: Any, beta: Any) -> Any:
    """How far a slot's own heading turns from its leader's, rad.

    The slot at range ``s_des`` and bearing ``beta`` (the leader seen from it, in the
    leader's frame) moves with the leader's frame: at ``v_i + w_i x (slot - leader)``,
    which in that frame is ``(v_i + w_i s_des sin beta, -w_i s_des cos beta)``. A
    follower that holds the slot heads that way; deviated pursuit with ``c0 = -beta``
    heads along the leader's heading instead, and on a circle of radius ``R`` ends at
    the bearing ``beta - asin(s_des cos beta / R)``. Adding this offset to ``c0`` (and
    to proportional angle's heading) feeds the leader's turn rate forward: 0 for a
    leader driving straight, so the paper's laws are unchanged there.

    >>> from formation_lib.xp import SCALAR
    >>> round(math.degrees(turn_offset(SCALAR, 0.4, 0.4 / 12, 2.0, 0.0)), 3)
    -9.462
    """
    return xp.arctan2(-w_i * s_des * xp.cos(beta), v_i + w_i * s_des * xp.sin(beta))


def pursuit_law(xp: Any, x_i: Any, y_i: Any, theta_i: Any, x_j: Any, y_j: Any, v_i: Any,
                c0: Any, k_s: Any, s_des: Any, cos_c0: Any = None) -> tuple[Any, Any]:
    """Eqs. 21 and 23 with our range term in namespace ``xp`` (:mod:`formation_lib.xp`),
    unchecked: :func:`deviated_pursuit` validates and calls it on arrays, a robot
    process on floats. Leader i at ``(x_i, y_i, theta_i)`` moving at ``v_i``, follower
    j at ``(x_j, y_j)``; ``cos_c0``: ``cos(c0)`` if the caller keeps it."""
    s, g = line_of_sight(xp, x_i - x_j, y_i - y_j)
    cc = xp.cos(c0) if cos_c0 is None else cos_c0
    v = (v_i * xp.cos(theta_i - g) + k_s * (s - s_des)) / cc
    return v, g + c0
