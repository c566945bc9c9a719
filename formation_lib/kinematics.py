"""Unicycle kinematics and the paper's polar and relative models.

Conventions (see ``docs/conventions.md``): a pose is ``(x, y, theta)``; a stack
of poses is an ``(N, 3)`` array. The relative vector of a pair is
``x_ij = x_i - x_j`` (eq. 2), so ``s_ij, gamma_ij`` are the range and angle of the
vector *from robot j to robot i*. In a leader-follower pair i is the leader and
j the follower: ``gamma_ij`` is the line of sight from the follower to its leader.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import kernels
from .angles import wrap, wrap1
from .xp import VECTOR

__all__ = [
    "unicycle_step",
    "chord_velocity",
    "chord_velocity1",
    "unicycle_step1",
    "polar",
    "polar_rates",
    "relative_geometry",
    "relative_rates",
]

Array = NDArray[np.float64]


def _sinc_series(h2: Any) -> Any:
    # sin(h)/h by its series in h^2 = h2 (error < 1e-16 for |h| <= 1e-2).
    return 1.0 - h2 / 6.0 * (1.0 - h2 / 20.0 * (1.0 - h2 / 42.0))


def _chord(v: Array, omega: Array, dt: float) -> tuple[Array, Array]:
    # Over a step at constant (v, omega) the robot moves along an arc whose chord
    # has length v*dt*sinc(omega*dt/2) and direction theta + omega*dt/2. This
    # form has no 0/0 at omega = 0 (np.sinc is sin(pi x)/(pi x)).
    half = np.asarray(0.5 * omega * dt, dtype=float)
    # The series where |h| is small and the quotient elsewhere: np.sinc costs a
    # sine and a division for every robot.
    s = np.asarray(_sinc_series(half * half))
    big = np.abs(half) > 1e-2
    if big.ndim == 0:
        s = np.sin(half) / half if big else s
    elif big.any():
        s[big] = np.sin(half[big]) / half[big]
    return v * dt * s, half


def _chord1(v: float, omega: float, dt: float) -> tuple[float, float]:
    # _chord of one robot in floats: (chord length, half the turn).
    half = 0.5 * omega * dt
    s = math.sin(half) / half if abs(half) > 1e-2 else _sinc_series(half * half)
    return v * dt * s, half


def chord_velocity1(theta: float, v: float, omega: float, dt: float) -> tuple[float, float]:
    """:func:`chord_velocity` of one robot in Python floats (a robot process steps
    one body, where numpy's call overhead is most of the cost).

    Examples
    --------
    >>> chord_velocity1(0.0, 2.0, 0.0, 0.1)
    (2.0, 0.0)
    """
    length, half = _chord1(v, omega, dt)
    mid = theta + half
    return length * math.cos(mid) / dt, length * math.sin(mid) / dt


def unicycle_step1(x: float, y: float, theta: float, v: float, omega: float,
                   dt: float) -> tuple[float, float, float]:
    """:func:`unicycle_step` of one robot in Python floats (a robot extrapolating its
    leader's last pose, every step).

    Examples
    --------
    >>> [round(c, 12) for c in unicycle_step1(0.0, 0.0, 0.0, 1.0, 1.0, math.pi / 2)]
    [1.0, 1.0, 1.570796326795]
    """
    length, half = _chord1(v, omega, dt)
    mid = theta + half
    return x + length * math.cos(mid), y + length * math.sin(mid), wrap1(theta + omega * dt)


def unicycle_step(pose: ArrayLike, v: ArrayLike, omega: ArrayLike, dt: float) -> Array:
    """Advance unicycles (eq. 1) exactly over ``dt`` for constant ``(v, omega)``.

    The motion is a straight segment (``omega = 0``) or a circular arc; both come
    from the same closed form, vectorised over N robots.

    Parameters
    ----------
    pose : array_like, shape (3,) or (N, 3)
        ``(x, y, theta)`` in m, m, rad.
    v : array_like, shape () or (N,)
        Linear speed, m/s.
    omega : array_like, shape () or (N,)
        Turn rate, rad/s.
    dt : float
        Step, s.

    Returns
    -------
    ndarray
        The new poses, heading wrapped to (-pi, pi].

    Examples
    --------
    A quarter circle of radius 1 m:

    >>> p = unicycle_step([0.0, 0.0, 0.0], 1.0, 1.0, np.pi / 2)
    >>> np.round(p, 12).tolist()
    [1.0, 1.0, 1.570796326795]
    """
    p = np.asarray(pose, dtype=float)
    v_a = np.asarray(v, dtype=float)
    w_a = np.asarray(omega, dtype=float)
    if (p.ndim == 2 and kernels.enabled(len(p)) and v_a.shape in ((), p.shape[:1])
            and w_a.shape in ((), p.shape[:1])):
        return kernels.unicycle(p, v_a, w_a, dt)
    x, y, th = p[..., 0], p[..., 1], p[..., 2]
    length, half = _chord(v_a, w_a, dt)
    mid = th + half
    out = np.empty(np.broadcast(p[..., 0], v_a, w_a).shape + (3,))
    out[..., 0] = x + length * np.cos(mid)
    out[..., 1] = y + length * np.sin(mid)
    out[..., 2] = wrap(th + w_a * dt)
    return out


def chord_velocity(theta: ArrayLike, v: ArrayLike, omega: ArrayLike, dt: float) -> Array:
    """Constant Cartesian velocity that lands on the end of the exact arc.

    A rigid-body integrator that moves a body by ``velocity * dt`` (pymunk does)
    reproduces :func:`unicycle_step` exactly when given this velocity.

    Returns
    -------
    ndarray, shape (..., 2)
        ``(vx, vy)`` in m/s.

    Examples
    --------
    >>> np.round(chord_velocity(0.0, 2.0, 0.0, 0.1), 12).tolist()
    [2.0, 0.0]
    """
    th = np.asarray(theta, dtype=float)
    length, half = _chord(np.asarray(v, dtype=float), np.asarray(omega, dtype=float), dt)
    mid = th + half
    return np.stack([length * np.cos(mid) / dt, length * np.sin(mid) / dt], axis=-1)


def polar(xy: ArrayLike) -> tuple[Array, Array]:
    """Range and visibility angle of points from the origin (eq. 3).

    Examples
    --------
    >>> s, g = polar([0.0, 2.0])
    >>> float(s), round(float(g), 6)
    (2.0, 1.570796)
    """
    p = np.asarray(xy, dtype=float)
    return np.hypot(p[..., 0], p[..., 1]), np.arctan2(p[..., 1], p[..., 0])


def polar_rates(s: ArrayLike, gamma: ArrayLike, v: ArrayLike, theta: ArrayLike) -> tuple[
    Array, Array
]:
    """Polar unicycle model (eq. 6): ``s' = v cos(theta - gamma)``,
    ``gamma' = v sin(theta - gamma) / s``.

    Examples
    --------
    Moving straight away from the origin: the range grows at ``v``, the angle stays.

    >>> sd, gd = polar_rates(1.0, 0.3, 2.0, 0.3)
    >>> float(sd), float(gd)
    (2.0, 0.0)
    """
    s_a = np.asarray(s, dtype=float)
    d = np.asarray(theta, dtype=float) - np.asarray(gamma, dtype=float)
    v_a = np.asarray(v, dtype=float)
    return v_a * np.cos(d), v_a * np.sin(d) / s_a


def relative_geometry(pose_i: ArrayLike, pose_j: ArrayLike) -> tuple[Array, Array]:
    """Range ``s_ij`` and visibility angle ``gamma_ij`` of ``x_i - x_j`` (eq. 2).

    With i the leader and j the follower, ``gamma_ij`` is the line of sight from
    the follower to the leader.

    Examples
    --------
    >>> s, g = relative_geometry([3.0, 4.0, 0.0], [0.0, 0.0, 1.0])
    >>> float(s), round(float(g), 6)
    (5.0, 0.927295)
    """
    pi_ = np.asarray(pose_i, dtype=float)
    pj = np.asarray(pose_j, dtype=float)
    return line_of_sight(VECTOR, pi_[..., 0] - pj[..., 0], pi_[..., 1] - pj[..., 1])


def line_of_sight(xp: Any, dx: Any, dy: Any) -> tuple[Any, Any]:
    """Range and angle of the vector ``(dx, dy)`` (eq. 2's ``s_ij, gamma_ij`` for
    ``dx, dy = x_i - x_j, y_i - y_j``), in namespace ``xp`` (:mod:`formation_lib.xp`)."""
    # sqrt of the sum of squares: np.hypot's overflow care is not needed at
    # robot scales and costs ten times more on large fleets.
    return xp.sqrt(dx * dx + dy * dy), xp.arctan2(dy, dx)


def relative_rates(
    s_ij: ArrayLike,
    gamma_ij: ArrayLike,
    v_i: ArrayLike,
    theta_i: ArrayLike,
    v_j: ArrayLike,
    theta_j: ArrayLike,
) -> tuple[Array, Array]:
    """Relative kinematics of a pair (eq. 8).

    ``s_ij' = v_i cos(theta_i - gamma_ij) - v_j cos(theta_j - gamma_ij)`` and
    ``gamma_ij' = [v_i sin(theta_i - gamma_ij) - v_j sin(theta_j - gamma_ij)] / s_ij``.

    The paper writes both with the speed ratio ``k = v_j / v_i`` factored out;
    this form is the same and stays defined for a stationary leader.

    Examples
    --------
    Follower chasing straight behind a leader at the same speed: nothing changes.

    >>> sd, gd = relative_rates(2.0, 0.0, 1.0, 0.0, 1.0, 0.0)
    >>> float(sd), float(gd)
    (0.0, 0.0)
    """
    s_a = np.asarray(s_ij, dtype=float)
    g = np.asarray(gamma_ij, dtype=float)
    vi = np.asarray(v_i, dtype=float)
    vj = np.asarray(v_j, dtype=float)
    ti = np.asarray(theta_i, dtype=float)
    tj = np.asarray(theta_j, dtype=float)
    sdot = vi * np.cos(ti - g) - vj * np.cos(tj - g)
    gdot = (vi * np.sin(ti - g) - vj * np.sin(tj - g)) / s_a
    return sdot, gdot
