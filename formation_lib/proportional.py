"""Formation keeping by proportional angle (paper §6, eqs. 24-25).

The follower's heading is proportional to its line of sight to the leader,
``theta_j = K gamma_ij`` with ``1 <= K <= 2`` (24).

Erratum: the printed speed law (25) divides by ``cos(K gamma_ij)``. From eq. 8,
``s_ij' = v_i cos(theta_i - gamma_ij) - v_j cos(theta_j - gamma_ij)`` and
``theta_j - gamma_ij = (K - 1) gamma_ij``, so a constant range needs

    v_j = v_i cos(theta_i - gamma_ij) / cos((K - 1) gamma_ij).

:func:`proportional_angle` implements the derived law (with our range term
``+ k_s (s_ij - s_des) / cos((K-1) gamma_ij)``); :func:`proportional_angle_printed`
keeps eq. 25 as printed, to show it does not hold the range.

Frame. Eq. 24 compares a heading with a bearing in one fixed frame, and with
``K != 1`` it is not rotation-invariant: turn the scene and the law changes. Its
command also jumps by ``2 pi (K - 1)`` where the line of sight crosses ``+-pi``
(a leader heading west with its follower behind: followers stuck at ``gamma = pi``
while the range drifted). The formation runs it in the leader's frame,

    theta_j = theta_i + K wrap(gamma_ij - theta_i),

which is eq. 24 itself for a leader heading along x (the paper's examples), is
rotation-invariant, and jumps only where the follower passes straight in front of
its leader. From eq. 8 as above, ``theta_j - gamma_ij = (K - 1) wrap(gamma_ij -
theta_i)``, and the speed law divides by its cosine. ``frame="world"`` keeps eq. 24
in the fixed frame.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import kernels
from .errors import ParameterError
from .kinematics import line_of_sight, relative_geometry
from .xp import VECTOR

__all__ = ["proportional_angle", "proportional_angle_printed", "proportional_law"]

Array = NDArray[np.float64]


def _check_k(K: Array) -> None:
    if not np.all((K >= 1.0) & (K <= 2.0)):
        raise ParameterError("proportional angle needs 1 <= K <= 2 (eq. 24)")


def proportional_angle(follower: ArrayLike, leader: ArrayLike, leader_v: ArrayLike, *,
                       K: ArrayLike, k_s: ArrayLike = 0.0, s_des: ArrayLike = 0.0,
                       cos_min: float = 0.05, frame: str = "leader",
                       turn: ArrayLike = 0.0) -> tuple[Array, Array]:
    """Commands ``(v_j, theta_j)`` of the proportional-angle law (24), derived speed law,
    in the leader's frame (``frame="leader"``, see the module's notes) or the fixed one
    (``"world"``, eq. 24 as printed).

    Where ``cos((K-1) gamma_ij)`` falls below ``cos_min`` (the follower's heading
    nearly perpendicular to the line of sight) no finite speed holds the range;
    the denominator is floored there and the speed saturates in the tracker.

    Examples
    --------
    >>> v, th = proportional_angle([-2.0, 0.0, 0.0], [0.0, 0.0, 0.0], 1.0, K=1.5)
    >>> float(v), float(th)
    (1.0, 0.0)
    """
    if frame not in ("leader", "world"):
        raise ParameterError(f"frame must be 'leader' or 'world', got {frame!r}")
    Ka = np.asarray(K, dtype=float)
    _check_k(Ka)
    li = np.asarray(leader, dtype=float)
    fo = np.asarray(follower, dtype=float)
    if frame == "leader" and fo.ndim == 2 and li.shape == fo.shape and kernels.enabled(len(fo)):
        return kernels.proportional(li[:, 0], li[:, 1], li[:, 2], fo[:, 0], fo[:, 1],
                                    np.asarray(leader_v, dtype=float), Ka, k_s, s_des,
                                    cos_min, turn)
    return proportional_law(VECTOR, li[..., 0], li[..., 1], li[..., 2], fo[..., 0],
                            fo[..., 1], np.asarray(leader_v, dtype=float), Ka,
                            np.asarray(k_s, dtype=float), np.asarray(s_des, dtype=float),
                            cos_min, leader_frame=frame == "leader",
                            turn=np.asarray(turn, dtype=float))


def proportional_law(xp: Any, x_i: Any, y_i: Any, theta_i: Any, x_j: Any, y_j: Any, v_i: Any,
                     K: Any, k_s: Any, s_des: Any, cos_min: float = 0.05, *,
                     leader_frame: bool = False, turn: Any = 0.0) -> tuple[Any, Any]:
    """Eq. 24 and the derived speed law in namespace ``xp`` (:mod:`formation_lib.xp`),
    unchecked: :func:`proportional_angle` validates and calls it on arrays, a robot
    process on floats. ``leader_frame``: in the leader's frame (the module's notes);
    ``turn``: there, the slot's heading off the leader's
    (:func:`formation_lib.pursuit.turn_offset`, 0 for a leader driving straight)."""
    s, g = line_of_sight(xp, x_i - x_j, y_i - y_j)
    if not leader_frame:
        den = xp.maximum(xp.cos((K - 1.0) * g), cos_min)
        return (v_i * xp.cos(theta_i - g) + k_s * (s - s_des)) / den, K * g
    d = xp.wrap(g - theta_i)  # the line of sight in the leader's frame
    # theta_j - gamma = turn + (K - 1) d: the speed law divides by its cosine.
    den = xp.maximum(xp.cos(turn + (K - 1.0) * d), cos_min)
    return (v_i * xp.cos(theta_i - g) + k_s * (s - s_des)) / den, theta_i + turn + K * d


def proportional_angle_printed(follower: ArrayLike, leader: ArrayLike, leader_v: ArrayLike, *,
                               K: ArrayLike) -> tuple[Array, Array]:
    """Eq. 25 as printed: ``v_j = v_i cos(theta_i - gamma_ij) / cos(K gamma_ij)`` (erratum)."""
    Ka = np.asarray(K, dtype=float)
    _check_k(Ka)
    li = np.asarray(leader, dtype=float)
    _, g = relative_geometry(li, follower)
    v = np.asarray(leader_v, dtype=float) * np.cos(li[..., 2] - g) / np.cos(Ka * g)
    return v, Ka * g
