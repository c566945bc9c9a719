"""Initialization of a mobile formation (paper §5): direct and relative approach.

*Direct approach* (eqs. 17-18): the follower drives to a virtual point
``P(t)`` that moves with velocity ``V_P``. The paper gives the heading law (18)
but no speed law. Ours applies the linear navigation function to the *relative*
motion: the commanded velocity is

    V_cmd = V_P + m s_p [cos theta_lnf, sin theta_lnf],
    theta_lnf = 2 gamma_p + c0 exp(-a t) + c1,

so the robot's velocity relative to P is exactly the static LNF field (10)-(11)
and the proposition carries over. The robot must be faster than the point:
``|V_P| + m s_max <= v_max``, so ``m`` is planned on the budget
``v_max - |V_P|`` (:func:`plan_direct`). With ``V_P = 0`` it is the static LNF.

*Relative approach* (eqs. 19-20) as printed, ``v = m (s_ij - s_des)`` and
``theta = 2 gamma_ij + c0 exp(-a t) + c1``, stops at ``s_des`` (it cannot keep up with a
moving leader) and, even behind a still leader, freezes its angle before it
reaches ``gamma_des``: the rate of ``u = gamma_ij + c1`` carries the factor
``(1 - s_des/s)``. :func:`relative_command_printed` keeps it for comparison.
:func:`relative_command` is the direct approach to the follower's slot
``x_i - s_des [cos(theta_i + Gamma), sin(theta_i + Gamma)]`` (``Gamma`` in the
leader's frame), with the slot's velocity as feed-forward; once the slot error
is small the follower hands over to formation keeping.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .angles import wrap
from .errors import ParameterError
from .lnf import LNFLeg, PlannerParams, lnf_heading, plan_legs

#: Closer than this (m) to the point, a robot is on it (:func:`plan_direct`): the
#: direction of the line of sight is rounding noise, or none.
AT_POINT = 1e-6
#: Slower than this fraction of its ``v_max``, a robot is at rest (:func:`plan_direct`).
AT_REST = 0.05

__all__ = [
    "direct_command",
    "plan_direct",
    "plan_direct_many",
    "slot_point",
    "slot_error",
    "relative_command",
    "relative_command_printed",
]

Array = NDArray[np.float64]


def direct_command(pose: ArrayLike, point: ArrayLike, point_vel: ArrayLike, t: ArrayLike, *,
                   m: ArrayLike, a: ArrayLike, c0: ArrayLike, c1: ArrayLike,
                   s_stop: ArrayLike = 0.0) -> tuple[Array, Array]:
    """Direct approach to a moving point (eqs. 17-18 with our speed law).

    Parameters
    ----------
    pose : array_like, shape (..., 3)
    point, point_vel : array_like, shape (..., 2)
        The virtual point P (m) and its velocity (m/s).
    t : array_like
        Time since the approach started, s.
    m, a, c0, c1 : array_like
        LNF gains and constants, as in :func:`formation_lib.lnf.lnf_command`.
    s_stop : array_like
        Inside this range the LNF term is dropped and the robot moves with P.

    Returns
    -------
    v_cmd, theta_cmd : ndarray
        Speed (m/s) and heading (rad) of ``V_P + m s_p e(theta_lnf)``.

    Examples
    --------
    On the point, the robot simply moves with it:

    >>> v, th = direct_command([1.0, 1.0, 0.0], [1.0, 1.0], [0.0, 2.0], 0.0,
    ...                        m=1.0, a=1.0, c0=0.0, c1=0.0)
    >>> float(v), round(float(th), 6)
    (2.0, 1.570796)
    """
    p = np.asarray(pose, dtype=float)
    q = np.asarray(point, dtype=float)
    vp = np.asarray(point_vel, dtype=float)
    dx = q[..., 0] - p[..., 0]
    dy = q[..., 1] - p[..., 1]
    s = np.hypot(dx, dy)
    g = np.arctan2(dy, dx)
    th_lnf = lnf_heading(g, t, a=a, c0=c0, c1=c1)
    mag = np.where(s <= np.asarray(s_stop), 0.0, np.asarray(m) * s)
    vx = vp[..., 0] + mag * np.cos(th_lnf)
    vy = vp[..., 1] + mag * np.sin(th_lnf)
    v = np.hypot(vx, vy)
    # A zero command has no direction: keep the current heading.
    th = np.where(v > 1e-12, np.arctan2(vy, vx), p[..., 2])
    return v, wrap(th)


def plan_direct(pose: ArrayLike, point: ArrayLike, point_vel: ArrayLike, *, v_max: float,
                omega_max: float, v0: float = 0.0, point_speed_max: float | None = None,
                theta_f: float | None = None) -> LNFLeg:
    """Plan the gains of :func:`direct_command` for one robot.

    The LNF acts on the relative motion, so it is planned like a static leg in
    P's frame, on the speed budget ``v_max - point_speed_max`` (the robot must be
    faster than the point). ``c0`` makes the initial relative velocity
    ``v0 e(theta_0) - V_P`` continuous, or, from rest (``v0`` at most
    :data:`AT_REST` ``v_max``), starts it along the line of sight (``c0 = 0``);
    ``theta_f`` (default: the line of sight) is the direction of the final relative
    approach.

    Raises
    ------
    ParameterError
        If the point is not slower than the robot.

    Examples
    --------
    >>> leg = plan_direct([0.0, 0.0, 0.0], [-3.0, 4.0], [0.5, 0.0], v_max=1.0, omega_max=2.0)
    >>> leg.m * leg.s_max + 0.5 <= 1.0
    True
    """
    p = np.asarray(pose, dtype=float)
    vp = np.asarray(point_vel, dtype=float)
    q = np.asarray(point, dtype=float)
    if not (p.shape == (3,) and q.shape == (2,) and vp.shape == (2,)
            and np.isfinite(p).all() and np.isfinite(q).all() and np.isfinite(vp).all()):
        raise ParameterError(f"direct approach: pose (x, y, theta), point (x, y) and "
                             f"point_vel (vx, vy) must be finite, got {p}, {q}, {vp}")
    return plan_direct_many(p[None], q[None], vp[None], v_max=[v_max], omega_max=[omega_max],
                            v0=[v0], point_speed_max=None if point_speed_max is None
                            else [point_speed_max],
                            theta_f=None if theta_f is None else [theta_f])[0]


def plan_direct_many(poses: ArrayLike, points: ArrayLike, point_vels: ArrayLike, *,
                     v_max: ArrayLike, omega_max: ArrayLike, v0: ArrayLike,
                     point_speed_max: ArrayLike | None = None,
                     theta_f: ArrayLike | None = None) -> list[LNFLeg]:
    """:func:`plan_direct` for K robots at once (rows of ``poses (K, 3)``, ``points``
    and ``point_vels (K, 2)``, and of each other argument): one vectorised prediction,
    each leg as :func:`plan_direct` plans it alone.

    Examples
    --------
    >>> legs = plan_direct_many([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]], [[-3.0, 4.0], [5.0, 5.0]],
    ...                         [[0.5, 0.0], [0.0, 0.2]], v_max=[1.0, 1.5],
    ...                         omega_max=[2.0, 2.0], v0=[0.0, 0.3])
    >>> legs[1] == plan_direct([1.0, 2.0, 3.0], [5.0, 5.0], [0.0, 0.2], v_max=1.5,
    ...                        omega_max=2.0, v0=0.3)
    True
    """
    p = np.asarray(poses, dtype=float).reshape(-1, 3)
    k = len(p)
    q = np.asarray(points, dtype=float).reshape(k, 2)
    vp = np.asarray(point_vels, dtype=float).reshape(k, 2)
    vm = np.broadcast_to(np.asarray(v_max, dtype=float), (k,))
    wm = np.broadcast_to(np.asarray(omega_max, dtype=float), (k,))
    v0a = np.broadcast_to(np.asarray(v0, dtype=float), (k,))
    speed = np.hypot(vp[:, 0], vp[:, 1])
    speed_p = speed if point_speed_max is None else np.broadcast_to(
        np.asarray(point_speed_max, dtype=float), (k,))
    budget = vm - speed_p
    slow = ~(budget > 0)
    if slow.any():
        i = int(np.flatnonzero(slow)[0])
        raise ParameterError(
            f"direct approach: the robot (v_max={vm[i]} m/s) must be faster than the point "
            f"({speed_p[i]} m/s)")
    rel_v = v0a[:, None] * np.column_stack([np.cos(p[:, 2]), np.sin(p[:, 2])]) - vp
    moving = np.hypot(rel_v[:, 0], rel_v[:, 1]) > 1e-12
    rel_heading = np.where(moving, np.arctan2(rel_v[:, 1], rel_v[:, 0]), p[:, 2])
    dist = np.hypot(q[:, 0] - p[:, 0], q[:, 1] - p[:, 1])
    los = np.arctan2(q[:, 1] - p[:, 1], q[:, 0] - p[:, 0])
    # A robot at rest has no velocity to keep continuous: from it, its relative heading
    # starts on the line of sight (c0 = 0, a straight relative path). Kept continuous,
    # it started along -V_P: behind a moving slot, c0 near pi, whose turn-rate bound
    # set a tiny m, and the robot crept round a loop until its re-plan.
    rest = (v0a <= AT_REST * vm) & (dist >= AT_POINT)
    rel_heading = np.where(rest, los, rel_heading)
    if theta_f is None:
        # Arrive along the line of sight, the shortest way in, whether the point moves
        # or not: the relative velocity vanishes at the end, so the robot ends up moving
        # as the point does whatever the relative direction it came in on. (Arriving
        # along the point's heading, from behind, a robot ahead of its slot was sent
        # round a loop of the relative field; arriving as the robot now heads loops
        # round a point at rest behind or beside it: 84 s to one 0.1 m off.)
        # (On the point: the line of sight of the start it is planned from, below.)
        th_f = np.where(dist >= AT_POINT, los, rel_heading)
    else:
        th_f = np.broadcast_to(np.asarray(theta_f, dtype=float), (k,))
    rel_pose = np.column_stack([p[:, 0], p[:, 1], rel_heading])
    on = dist < AT_POINT
    if on.any():
        # On the point the line of sight has no direction (the planner refused s_0 = 0)
        # and the command is V_P whatever the gains: plan them from just behind it,
        # along the relative heading (the gains do not depend on the scale of s_0).
        rel_pose[on, :2] = q[on] - AT_POINT * np.column_stack(
            [np.cos(rel_heading[on]), np.sin(rel_heading[on])])
    params = [PlannerParams(v_max=float(b), omega_max=float(w))
              for b, w in zip(budget.tolist(), wm.tolist(), strict=True)]
    return plan_legs(rel_pose, q, th_f, params, schedule=False)


def slot_point(leader_pose: ArrayLike, leader_v: ArrayLike, leader_omega: ArrayLike, *,
               range_: ArrayLike, angle: ArrayLike,
               frame: ArrayLike | None = None) -> tuple[Array, Array]:
    """A follower's slot and its velocity, from its leader's pose and motion.

    The follower at the slot sees its leader at range ``range_`` and visibility
    angle ``gamma_ij = theta_i + angle`` (``angle`` is Gamma, in the leader's
    frame): the slot is ``x_i - range_ e(theta_i + angle)``. With ``frame`` the slot
    is set in a frame of that heading instead of ``theta_i`` (the leader still drives
    along ``theta_i``) and ``leader_omega`` is the frame's turn rate.

    Examples
    --------
    Straight behind a leader heading +x:

    >>> P, V = slot_point([0.0, 0.0, 0.0], 1.0, 0.0, range_=2.0, angle=0.0)
    >>> P.tolist(), V.tolist()
    ([-2.0, 0.0], [1.0, 0.0])
    """
    lp = np.asarray(leader_pose, dtype=float)
    d = np.asarray(range_, dtype=float)
    fr = lp[..., 2] if frame is None else np.asarray(frame, dtype=float)
    ang = fr + np.asarray(angle, dtype=float)
    c, s = np.cos(ang), np.sin(ang)
    P = np.stack([lp[..., 0] - d * c, lp[..., 1] - d * s], axis=-1)
    v = np.asarray(leader_v, dtype=float)
    w = np.asarray(leader_omega, dtype=float)
    vx = v * np.cos(lp[..., 2]) + d * w * s
    vy = v * np.sin(lp[..., 2]) - d * w * c
    return P, np.stack([vx, vy], axis=-1)


def slot_error(pose: ArrayLike, leader_pose: ArrayLike, *, range_: ArrayLike,
               angle: ArrayLike) -> Array:
    """Distance from a follower to its slot, m.

    Examples
    --------
    >>> float(slot_error([-2.0, 0.5, 0.0], [0.0, 0.0, 0.0], range_=2.0, angle=0.0))
    0.5
    """
    P, _ = slot_point(leader_pose, 0.0, 0.0, range_=range_, angle=angle)
    p = np.asarray(pose, dtype=float)
    return np.hypot(P[..., 0] - p[..., 0], P[..., 1] - p[..., 1])


def relative_command(pose: ArrayLike, leader_pose: ArrayLike, leader_v: ArrayLike,
                     leader_omega: ArrayLike, t: ArrayLike, *, range_: ArrayLike,
                     angle: ArrayLike, m: ArrayLike, a: ArrayLike, c0: ArrayLike,
                     c1: ArrayLike) -> tuple[Array, Array]:
    """Relative approach (eqs. 19-20), extended: the direct approach to the slot.

    Reaches ``(s_des, Gamma)`` relative to a moving (and turning) leader; see the
    module notes for why the printed law cannot.
    """
    P, VP = slot_point(leader_pose, leader_v, leader_omega, range_=range_, angle=angle)
    return direct_command(pose, P, VP, t, m=m, a=a, c0=c0, c1=c1)


def relative_command_printed(pose: ArrayLike, leader_pose: ArrayLike, t: ArrayLike, *,
                             s_des: ArrayLike, m: ArrayLike, a: ArrayLike, c0: ArrayLike,
                             c1: ArrayLike) -> tuple[Array, Array]:
    """The relative approach exactly as printed (eqs. 19-20).

    ``v = m (s_ij - s_des)``, ``theta = 2 gamma_ij + c0 exp(-a t) + c1`` with
    ``-c1`` the desired visibility angle. Kept to document its limits.
    """
    lp = np.asarray(leader_pose, dtype=float)
    p = np.asarray(pose, dtype=float)
    s = np.hypot(lp[..., 0] - p[..., 0], lp[..., 1] - p[..., 1])
    g = np.arctan2(lp[..., 1] - p[..., 1], lp[..., 0] - p[..., 0])
    return np.asarray(m) * (s - np.asarray(s_des)), lnf_heading(g, t, a=a, c0=c0, c1=c1)
