"""Linear navigation functions (paper §4, eqs. 9-16): static initialization.

A robot at range ``s_p`` and line-of-sight angle ``gamma_p`` from its target
point P (``gamma_p`` is the direction from the robot to P, eq. 9) is driven by

    v = m * s_p                                         (10)
    theta = 2 * gamma_p + c0 * exp(-a t) + c1           (11)

with ``c1 = -theta_f`` and ``c0`` from continuity at ``t = 0`` (12). The closed
loop (14) for ``gamma_p`` does not depend on ``s_p``: with ``u = gamma_p + c1``,
``u' = -m sin(u + c0 exp(-a t))``. So the whole path, scaled by ``s_0``, is fixed by
``(u_0, c0, a/m)`` before the robot moves, and ``m`` can be *chosen* to satisfy the
paper's condition ``m * s_max < v_max`` exactly, instead of clipping the speed
(which breaks the law's time scaling and makes the robot loop far out).

For ``c0 = 0`` the path is a circular arc, ``s = s_0 |sin u| / |sin u_0|``, so the
excursion ``s_max / s_0`` is 1 for ``|u_0| <= pi/2`` and ``1/|sin u_0|`` otherwise,
unbounded as ``|u_0| -> pi``. :func:`plan_lnf` picks the representative of ``c0``
(mod 2 pi) and the ratio ``a/m`` that arrive soonest within the excursion bound,
and where no choice does, it plans one intermediate waypoint. It also keeps the
commanded heading rate ``|theta_cmd'| <= m (2 + (a/m) |c0|)`` below the robot's
turn-rate limit, so a real unicycle with limited ``omega`` can track it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .angles import wrap
from .errors import ParameterError

__all__ = [
    "lnf_heading",
    "lnf_clock_rate",
    "lnf_command",
    "lnf_leg_step",
    "lnf_constants",
    "lnf_excursion_c0_zero",
    "predict_unit_path",
    "plan_legs",
    "LNFLeg",
    "LNFPlan",
    "PlannerParams",
    "plan_lnf",
    "plan_lnf_many",
    "plan_leg",
    "plan_after_turn",
    "next_leg",
    "LNFExecutor",
]

Array = NDArray[np.float64]


def lnf_heading(gamma_p: ArrayLike, t: ArrayLike, *, a: ArrayLike, c0: ArrayLike,
                c1: ArrayLike) -> Array:
    """Commanded heading of the linear navigation function (eq. 11).

    ``theta = 2 gamma_p + c0 exp(-a t) + c1``, wrapped to (-pi, pi].

    Examples
    --------
    >>> round(float(lnf_heading(0.5, 0.0, a=1.0, c0=0.2, c1=-0.3)), 6)
    0.9
    """
    g = np.asarray(gamma_p, dtype=float)
    return wrap(2.0 * g + np.asarray(c0) * np.exp(-np.asarray(a) * np.asarray(t)) + np.asarray(c1))


def _los(pose: Array, target: Array) -> tuple[Array, Array]:
    dx = target[..., 0] - pose[..., 0]
    dy = target[..., 1] - pose[..., 1]
    return np.hypot(dx, dy), np.arctan2(dy, dx)


def lnf_command(pose: ArrayLike, target: ArrayLike, t: ArrayLike, *, m: ArrayLike,
                a: ArrayLike, c0: ArrayLike, c1: ArrayLike, s_stop: ArrayLike = 0.0,
                rate: ArrayLike = 1.0) -> tuple[Array, Array]:
    """Speed and heading commands of the static LNF (eqs. 10-11), vectorised.

    Parameters
    ----------
    pose : array_like, shape (..., 3)
        Robot poses ``(x, y, theta)``.
    target : array_like, shape (..., 2)
        Target points P, m.
    t : array_like
        Time since the law started, s.
    m, a : array_like
        Gains, 1/s.
    c0, c1 : array_like
        Constants of eq. 12, rad.
    s_stop : array_like
        Arrival radius, m: inside it the robot stops (``v = 0``) and holds the
        final heading ``-c1``. The line of sight is ill-conditioned as
        ``s_p -> 0`` (it is a difference of nearly equal coordinates), so the
        law needs an end; 0 runs the printed law forever.
    rate : array_like
        The speed schedule's clock rate, :func:`lnf_clock_rate` (1: the printed law):
        the robot drives at ``rate m s_p``, and ``t`` must be the leg's clock, which
        runs at that rate (the path stays the law's).

    Returns
    -------
    v_cmd, theta_cmd : ndarray
        ``rate m s_p`` (m/s) and eq. 11 (rad).

    Examples
    --------
    >>> v, th = lnf_command([0.0, 0.0, 0.0], [2.0, 0.0], 0.0, m=0.5, a=1.0, c0=0.0, c1=0.0)
    >>> float(v), float(th)
    (1.0, 0.0)
    """
    p = np.asarray(pose, dtype=float)
    s, g = _los(p, np.asarray(target, dtype=float))
    stop = s <= np.asarray(s_stop)
    v = np.where(stop, 0.0, np.asarray(rate) * np.asarray(m) * s)
    th = np.where(stop, wrap(-np.asarray(c1, dtype=float)), lnf_heading(g, t, a=a, c0=c0, c1=c1))
    return v, th


def lnf_clock_rate(pose: ArrayLike, target: ArrayLike, t: ArrayLike, *, m: ArrayLike,
                   a: ArrayLike, c0: ArrayLike, c1: ArrayLike, v_cap: ArrayLike,
                   boost: ArrayLike = 1.0) -> Array:
    """How fast an LNF leg's clock runs under the speed schedule, ``m_eff / m``.

    The closed loop in ``tau = integral of m dt`` does not depend on ``m`` when the
    heading's exponential is ``exp(-(a/m) tau)``: a robot may drive at any
    ``m_eff`` times its range on the very path of the constant-``m`` law if the law's
    clock ``t`` runs at ``m_eff / m``. The schedule takes the largest ``m_eff`` that

    * keeps the speed ``m_eff s`` within ``v_cap``;
    * keeps the commanded heading's rate ``m_eff |d theta_cmd / d tau|`` within the
      planner's ``m (2 + (a/m)|c0|)``, where ``|d theta_cmd / d tau| <= D = 2|sin(theta -
      gamma)| + (a/m)|c0| exp(-a t)`` with the robot's heading ``theta`` (the planner's
      ``m`` bounds ``D`` by its largest value; the schedule uses the value it has now);
    * is at most ``boost`` times ``m`` (a bound for the step of a discrete controller).

    With ``boost = 1`` only the speed term acts: the robot drives at its cap while far
    away and by the law (``m s``) near the target.

    >>> r = lnf_clock_rate([[-4.0, 0.0, 0.0], [-1.0, 0.0, 0.0]], [0.0, 0.0], 0.0, m=0.5,
    ...                    a=0.5, c0=0.0, c1=0.0, v_cap=1.0)
    >>> r.tolist()
    [0.5, 1.0]
    """
    p = np.asarray(pose, dtype=float)
    s, g = _los(p, np.asarray(target, dtype=float))
    mm, aa = np.asarray(m, dtype=float), np.asarray(a, dtype=float)
    e = np.asarray(c0, dtype=float) * np.exp(-aa * np.asarray(t, dtype=float))
    alpha = aa / np.where(mm > 0, mm, 1.0)  # (m = 0: a robot with no leg; its rate unused)
    return _rate(mm * s, v_cap, p[..., 2] - g, e, alpha, c0, boost)


def lnf_leg_step(pose: ArrayLike, target: ArrayLike, t: float, *, t_start: ArrayLike,
                 lag: ArrayLike, rate: ArrayLike, t_last: ArrayLike, m: ArrayLike,
                 a: ArrayLike, c0: ArrayLike, c1: ArrayLike, v_cap: ArrayLike,
                 boost: ArrayLike, s_stop: ArrayLike) -> tuple[Array, Array, Array, Array]:
    """One step of LNF legs under the speed schedule, at time ``t``.

    Each leg's clock is behind the time since it began (``t_start``) by ``lag``, which
    grows at ``1 - rate`` over the time since the step before (``t_last``, with the
    ``rate`` set then): exactly the time since it began where the rate stayed 1.
    Returns ``(v_cmd, theta_cmd, lag, rate)``: the commands (:func:`lnf_command` on the
    clock) and the lag and rate to keep for the next step (its ``t_last`` is ``t``).

    A robot 4 m out, its speed capped at 1 m/s (m s = 2): its clock ran at half speed
    over the last second, and runs so on.

    >>> v, th, lag, rate = lnf_leg_step([[-4.0, 0.0, 0.0]], [[0.0, 0.0]], 1.0,
    ...     t_start=[0.0], lag=[0.0], rate=[0.5], t_last=[0.0], m=0.5, a=0.5, c0=0.0,
    ...     c1=0.0, v_cap=1.0, boost=1.0, s_stop=0.0)
    >>> v.tolist(), lag.tolist(), rate.tolist()
    ([1.0], [0.5], [0.5])
    """
    lag = np.asarray(lag, dtype=float) + (t - np.asarray(t_last, dtype=float)) * (
        1.0 - np.asarray(rate, dtype=float))
    clock = (t - np.asarray(t_start, dtype=float)) - lag
    new = lnf_clock_rate(pose, target, clock, m=m, a=a, c0=c0, c1=c1, v_cap=v_cap,
                         boost=boost)
    v, th = lnf_command(pose, target, clock, m=m, a=a, c0=c0, c1=c1, s_stop=s_stop,
                        rate=new)
    return v, th, lag, new


def _rate(ms: Any, v_cap: Any, off: Any, e: Any, alpha: Any, c0: Any, boost: Any) -> Array:
    """:func:`lnf_clock_rate` from ``m s``, the heading off the line of sight, the
    exponential term ``c0 exp(-a t)`` and ``a/m`` (the planner's predicted paths too)."""
    d_max = 2.0 + alpha * np.abs(c0)
    # (The line of sight turns at m_eff sin(theta - gamma) with the robot's own heading:
    # the command's rate is bounded by what the robot does, not by what it was told.)
    d_now = 2.0 * np.abs(np.sin(off)) + alpha * np.abs(e)
    cap = np.asarray(v_cap, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        speed = np.where(ms > cap, cap / np.where(ms > 0, ms, 1.0), np.inf)
        turn = np.where(d_now * boost > d_max, d_max / d_now, boost)
    # Raised only while the robot faces its target: driving away (near the loop's
    # unstable turn-back) a faster pass in real time let the tracker's lag grow the loop.
    turn = np.where(np.cos(off) > TOWARDS, turn, np.minimum(turn, 1.0))
    return np.asarray(np.minimum(speed, turn), dtype=float)


def lnf_constants(pose: ArrayLike, target: ArrayLike, theta_f: ArrayLike,
                  k: ArrayLike = 0) -> tuple[Array, Array]:
    """Constants ``(c0, c1)`` of eq. 12.

    ``c1 = -theta_f`` and ``theta_0 = 2 gamma_p0 + c0 + c1`` holds modulo 2 pi;
    ``k`` picks the representative ``c0 = wrap(theta_0 - 2 gamma_p0 - c1) + 2 pi k``.

    Examples
    --------
    >>> c0, c1 = lnf_constants([0.0, 0.0, 0.0], [1.0, 0.0], np.pi / 4)
    >>> round(float(c0), 6), round(float(c1), 6)
    (0.785398, -0.785398)
    """
    p = np.asarray(pose, dtype=float)
    _, g = _los(p, np.asarray(target, dtype=float))
    c1 = -np.asarray(theta_f, dtype=float)
    c0 = wrap(p[..., 2] - 2.0 * g - c1) + 2.0 * np.pi * np.asarray(k)
    return c0, c1 + 0.0 * c0


def lnf_excursion_c0_zero(u0: ArrayLike) -> Array:
    """Closed-form excursion ``s_max / s_0`` of the LNF with ``c0 = 0``.

    With ``u = gamma_p + c1`` the path is ``s = s_0 |sin u| / |sin u_0|`` and ``u``
    goes monotonically to 0, so ``s`` first grows only if ``|u_0| > pi/2``.

    Examples
    --------
    >>> lnf_excursion_c0_zero([0.3, np.pi / 2, 5 * np.pi / 6]).round(6).tolist()
    [1.0, 1.0, 2.0]
    """
    u = np.abs(wrap(u0))
    return np.where(u <= np.pi / 2, 1.0, 1.0 / np.maximum(np.abs(np.sin(u)), 1e-300))


#: The speed schedule raises ``m`` only where the robot's heading is within this cosine
#: of the line of sight (see :func:`lnf_clock_rate`).
TOWARDS = 0.5

#: The planner's step in dimensionless time (``tau = m t``).
DTAU = 0.05


def predict_unit_path(gamma0: ArrayLike, c0: ArrayLike, c1: ArrayLike, alpha: ArrayLike, *,
                      tau_max: float = 16.0, dtau: float = DTAU, arrive: float = 1e-3,
                      arrive_heading: float = math.radians(0.25)
                      ) -> tuple[Array, Array, Array]:
    """Ideal LNF path in units of ``s_0`` and dimensionless time ``tau = m t``.

    The robot starts at unit range with line of sight ``gamma0`` to the target at
    the origin, and follows eq. 11 with ``a = alpha * m`` exactly (heading equals
    the command). Integrated with RK4 on the position as a complex number, vectorised.

    Returns
    -------
    rel : ndarray, shape (steps + 1, ..., 2)
        Position relative to the target, in units of ``s_0``.
    s_max : ndarray
        Excursion ``max s / s_0``.
    tau_arrive : ndarray
        First ``tau`` from which on ``s <= arrive`` and the heading is within
        ``arrive_heading`` of ``-c1`` (``inf`` if not within ``tau_max``). The
        heading converges at the slower of ``m`` and ``a``, so a small ``a/m``
        arrives in place long before it arrives in heading.

    Examples
    --------
    For ``c0 = 0`` the excursion matches the closed form:

    >>> _, smax, _ = predict_unit_path(np.pi - 0.0 + np.pi / 3, 0.0, 0.0, 1.0)
    >>> round(float(smax), 3), round(float(lnf_excursion_c0_zero(np.pi / 3 - np.pi)), 3)
    (1.155, 1.155)
    """
    g0, c0a, c1a, al = np.broadcast_arrays(*(np.asarray(x, dtype=float)
                                            for x in (gamma0, c0, c1, alpha)))
    # In complex form, with -z = s e^{i g}: the velocity s e^{i(2g + c)} of eq. 11 is
    # z^2 / s e^{i c}, c = c0 e^{-alpha tau} + c1, and e^{i c} is known for every
    # stage beforehand: no arctan2, cos or sin in the loop (3.2 times faster on a
    # planner's grid than the Cartesian form, which gives the same path to 1e-12).
    z = -np.exp(1j * g0)
    steps = int(math.ceil(tau_max / dtau))
    # tau at every half step, accumulated as the integration counts it
    taus = np.empty(2 * steps + 1)
    taus[0::2] = np.cumsum(np.r_[0.0, np.full(steps, dtau)])
    taus[1::2] = taus[0:-1:2] + 0.5 * dtau
    ex = c0a * np.exp(-al * taus.reshape((-1,) + (1,) * al.ndim))  # c0 e^{-alpha tau}
    turns = np.exp(1j * ex) * np.exp(1j * c1a)

    def f(zz: Array, c: Array) -> Array:
        return zz * zz / np.maximum(np.abs(zz), 1e-300) * c  # 0 at the target

    zs = np.empty((steps + 1,) + z.shape, dtype=complex)
    zs[0] = z
    h = 0.5 * dtau
    for k in range(steps):
        c_start, c_mid, c_end = turns[2 * k], turns[2 * k + 1], turns[2 * k + 2]
        k1 = f(z, c_start)
        k2 = f(z + h * k1, c_mid)
        k3 = f(z + h * k2, c_mid)
        k4 = f(z + dtau * k3, c_end)
        z = z + (dtau / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        zs[k + 1] = z
    herr = np.empty((steps + 1,) + g0.shape)
    herr[0] = np.pi
    herr[1:] = np.abs(wrap(2.0 * np.angle(-zs[1:]) + ex[2::2] + 2.0 * c1a))
    out = np.stack([zs.real, zs.imag], axis=-1)
    s = np.abs(zs)
    s_max = s.max(axis=0)
    bad = (s > arrive) | (herr > arrive_heading)
    # Last step that is still outside the tolerance, counted from the end.
    last_bad = steps - np.argmax(bad[::-1], axis=0)
    tau_arrive = np.where(bad[-1], np.inf, last_bad * dtau)
    return out, s_max, tau_arrive


@dataclass(frozen=True, kw_only=True)
class PlannerParams:
    """How :func:`plan_lnf` chooses the LNF constants.

    Attributes
    ----------
    v_max : float
        Robot speed limit, m/s.
    omega_max : float
        Robot turn-rate limit, rad/s.
    excursion_bound : float
        Largest allowed ``max s_p / s_0`` over the whole plan (dimensionless).
    speed_margin : float
        ``m = speed_margin * v_max / s_max``: the paper's ``m s_max < v_max``.
    turn_margin : float
        Fraction of ``omega_max`` the commanded heading may turn at.
    alphas : tuple of float
        Candidate ratios ``a / m`` (dimensionless).
    waypoint_switch : float
        A waypoint counts as reached at this fraction of its leg's ``s_0``.
    stop_fraction : float
        The last leg stops at this fraction of its ``s_0`` (its arrival radius).
    boost : float
        The speed schedule may raise ``m`` up to this many times where the heading turns
        slower than the turn limit allows (:func:`lnf_clock_rate`; 1: never).
    tail_rate : float
        ... and on a leg with a small ``c0`` up to this, 1/s, where ``boost`` times its
        ``m`` is less (a robot that turns slowly: its final approach, at that rate, is
        most of its time); at most ``tail_boost`` times ``m`` (0: ``boost`` alone).
    tail_boost : float
        The most ``tail_rate`` may raise ``m`` by.
    turn_first : bool
        The plan may begin by turning in place, where that arrives sooner
        (:func:`plan_lnf`).
    """

    v_max: float = 1.0
    omega_max: float = 2.0
    excursion_bound: float = 3.0
    speed_margin: float = 0.98
    turn_margin: float = 0.5
    alphas: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    waypoint_switch: float = 0.05
    stop_fraction: float = 1e-4
    boost: float = 3.0
    tail_rate: float = 1.5
    tail_boost: float = 5.0
    turn_first: bool = True

    def __post_init__(self) -> None:
        for name in ("v_max", "omega_max"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val > 0):
                raise ParameterError(f"PlannerParams.{name} must be finite and > 0, got {val!r}")
        if not self.excursion_bound >= 1.0:
            raise ParameterError("PlannerParams.excursion_bound must be >= 1")
        if not (0 < self.speed_margin <= 1 and 0 < self.turn_margin <= 1):
            raise ParameterError("PlannerParams margins must be in (0, 1]")
        for name in ("boost", "tail_boost"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val >= 1.0):
                raise ParameterError(f"PlannerParams.{name} must be finite and >= 1, got "
                                     f"{val!r}")
        if not (math.isfinite(self.tail_rate) and self.tail_rate >= 0.0):
            raise ParameterError(f"PlannerParams.tail_rate must be finite and >= 0, got "
                                 f"{self.tail_rate!r}")
        if not self.alphas or any(not (a > 0 and math.isfinite(a)) for a in self.alphas):
            raise ParameterError("PlannerParams.alphas must be positive and finite")


@dataclass(frozen=True, kw_only=True)
class LNFLeg:
    """One leg of an LNF plan: drive to ``target`` arriving with heading ``theta_f``.

    Attributes
    ----------
    target : tuple of float
        Point P, m.
    theta_f : float
        Final heading, rad.
    m, a : float
        Gains, 1/s (eqs. 10-11).
    c0, c1 : float
        Constants of eq. 12, rad.
    s0 : float
        Range to the target when the leg starts, m.
    s_max : float
        Predicted largest range to the target on this leg, m.
    duration : float
        Predicted time to reach ``1e-3 s0``, s.
    switch_range : float
        The next leg starts once the range is below this, m (0 for the last leg).
    stop_range : float
        Arrival radius of the last leg, m (see :func:`lnf_command`).
    v_cap : float
        The speed schedule's cap, m/s (inf: the constant-``m`` law).
    boost : float
        The most the schedule may raise ``m`` by where the heading turns slowly (1: not
        at all). The robot drives at ``rate m s`` on a clock that runs at ``rate``
        (:func:`lnf_clock_rate`).
    turn_to : float
        The robot first turns in place to this heading (rad), and the leg is planned
        again from the pose it then has; NaN: it drives at once.
    """

    target: tuple[float, float]
    theta_f: float
    m: float
    a: float
    c0: float
    c1: float
    s0: float
    s_max: float
    duration: float
    switch_range: float = 0.0
    stop_range: float = 0.0
    v_cap: float = math.inf
    boost: float = 1.0
    turn_to: float = math.nan


@dataclass(frozen=True, kw_only=True)
class LNFPlan:
    """A static LNF plan: one leg, or two when a waypoint bounds the excursion.

    Attributes
    ----------
    legs : tuple of LNFLeg
    s0 : float
        Initial range to the final target, m.
    excursion : float
        Predicted ``max s_p / s_0`` over the plan, measured from the final target.
    duration : float
        Predicted time to arrival, s.
    """

    legs: tuple[LNFLeg, ...]
    s0: float
    excursion: float
    duration: float
    params: PlannerParams = field(repr=False, default_factory=PlannerParams)


_KS = (-1, 0, 1)

#: The tail rate (``PlannerParams.tail_rate``) applies to legs with ``|c0|`` up to this
#: (rad): raised more where a large ``c0`` term lasted, the tracker fell behind the
#: prediction (a leg's clock ran ahead of the heading it had).
TAIL_C0 = 1.0


_CHUNK = 256  # robots a prediction pass (x 12 candidate paths each)


def _limits(p: PlannerParams | Sequence[PlannerParams], n: int) -> dict[str, Array]:
    ps = [p] * n if isinstance(p, PlannerParams) else list(p)
    if len(ps) != n:
        raise ParameterError(f"need one PlannerParams or {n} of them, got {len(ps)}")
    if len({q.alphas for q in ps}) > 1:
        raise ParameterError("PlannerParams in one batch must share their alphas")
    names = ("v_max", "omega_max", "speed_margin", "turn_margin", "excursion_bound", "boost",
             "tail_rate", "tail_boost")
    return {k: np.array([getattr(q, k) for q in ps], dtype=float) for k in names}


def _plan_legs(poses: Array, targets: Array, theta_f: Array,
               p: PlannerParams | Sequence[PlannerParams],
               switch_fraction: float = 0.0, schedule: bool = True,
               ks: tuple[int, ...] = _KS) -> list[LNFLeg]:
    """Best single leg for each of K (pose, target, theta_f): one vectorised prediction.
    ``schedule``: with the speed schedule (``m`` from the turn limit alone, the speed
    capped at ``speed_margin x v_max``, :func:`lnf_clock_rate`); else the constant
    ``m`` that keeps ``m s_max`` within that cap. ``ks``: the representatives of ``c0``
    tried, ``base + 2 pi k``."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    lim = _limits(p, len(poses))
    first = p if isinstance(p, PlannerParams) else p[0]
    targets = np.asarray(targets, dtype=float).reshape(-1, 2)
    theta_f = np.broadcast_to(np.asarray(theta_f, dtype=float), (len(poses),))
    s0, g0 = _los(poses, targets)
    if not np.all(s0 > 0):
        raise ParameterError("LNF leg needs the robot away from its target (s_0 > 0)")
    c1 = -theta_f
    base = wrap(poses[:, 2] - 2.0 * g0 - c1)
    kk = np.array(ks, dtype=float)
    al = np.array(first.alphas, dtype=float)
    # Candidate grid (K, len(ks), len(alphas)).
    c0 = base[:, None, None] + 2.0 * np.pi * kk[None, :, None] + 0.0 * al[None, None, :]
    alpha = np.broadcast_to(al[None, None, :], c0.shape)
    col = {k: v[:, None, None] for k, v in lim.items()}
    m_turn = col["turn_margin"] * col["omega_max"] / (2.0 + alpha * np.abs(c0))
    v_cap = np.broadcast_to(col["speed_margin"] * col["v_max"], c0.shape)
    # A slow turner's m is small, and so its final approach (at boost times m) is long:
    # where c0 is small it may reach tail_rate (its c0-free m times tail_boost at most).
    m0 = col["turn_margin"] * col["omega_max"] / 2.0
    tail = np.minimum(col["tail_boost"], col["tail_rate"] / m0)
    boost = np.where(np.abs(c0) <= TAIL_C0, np.maximum(col["boost"], tail), col["boost"])
    rho, tau, slow = np.empty(c0.shape), np.empty(c0.shape), np.empty(c0.shape)
    for lo in range(0, len(poses), _CHUNK):
        # A few thousand candidate paths a pass stay in cache: 1.5 times faster than
        # all at once (the numbers are the same: each path is integrated alone).
        sl = slice(lo, lo + _CHUNK)
        rel, rho[sl], tau[sl] = predict_unit_path(
            np.broadcast_to(g0[sl, None, None], c0[sl].shape), c0[sl],
            np.broadcast_to(c1[sl, None, None], c0[sl].shape), alpha[sl])
        if schedule:
            # dtau over the clock's rate (lnf_clock_rate on the predicted path, its
            # heading the command), summed to the arrival: the leg's time, times m
            z = rel[:-1, ..., 0] + 1j * rel[:-1, ..., 1]
            taus = np.arange(len(z)).reshape((-1, 1, 1, 1)) * DTAU
            e = c0[sl] * np.exp(-alpha[sl] * taus)
            # heading (the command) off the line of sight: 2 gamma + e + c1 - gamma
            off = np.angle(-z) + e + c1[sl, None, None]
            rate = _rate(m_turn[sl] * s0[sl, None, None] * np.abs(z), v_cap[sl], off, e,
                         alpha[sl], c0[sl], boost[sl])
            slow[sl] = DTAU * np.where(taus < tau[sl], 1.0 / rate, 0.0).sum(axis=0)
    if schedule:
        m = m_turn
        dur = np.where(np.isfinite(tau), slow / m, np.inf)
    else:
        m = np.minimum(col["speed_margin"] * col["v_max"] / (rho * s0[:, None, None]), m_turn)
        dur = tau / m
    # The soonest arrival among the loops close to the smallest one (a user wants
    # the tight path; a much wider loop that arrives a little sooner is not it),
    # and always inside the bound when any candidate is.
    best_rho = rho.min(axis=(1, 2), keepdims=True)
    wide = rho > np.minimum(col["excursion_bound"], np.maximum(1.25 * best_rho, 1.0 + 1e-9))
    key = np.where(wide, 1e300, 0.0) + np.where(np.isfinite(dur), dur, 1e299) + 1e-9 * rho
    legs = []
    for i in range(len(poses)):
        j = np.unravel_index(np.argmin(key[i]), key[i].shape)
        legs.append(LNFLeg(
            target=(float(targets[i, 0]), float(targets[i, 1])), theta_f=float(theta_f[i]),
            m=float(m[i][j]), a=float(alpha[i][j] * m[i][j]), c0=float(c0[i][j]),
            c1=float(c1[i]), s0=float(s0[i]), s_max=float(rho[i][j] * s0[i]),
            duration=float(dur[i][j]), switch_range=float(switch_fraction * s0[i]),
            stop_range=0.0 if switch_fraction else float(first.stop_fraction * s0[i]),
            v_cap=float(v_cap[i][j]) if schedule else math.inf,
            boost=float(boost[i][j]) if schedule else 1.0))
    return legs


def plan_legs(poses: ArrayLike, targets: ArrayLike, theta_f: ArrayLike,
              params: PlannerParams | Sequence[PlannerParams], *,
              schedule: bool = True) -> list[LNFLeg]:
    """:func:`plan_leg` for K robots at once (``params`` one for all or one each,
    sharing their ``alphas``): one vectorised prediction, each leg as
    :func:`plan_leg` plans it alone. ``schedule`` False: the constant-``m`` law (the
    direct approach's legs, whose law has no clock of its own)."""
    pz = np.asarray(poses, dtype=float).reshape(-1, 3)
    tg = np.asarray(targets, dtype=float).reshape(-1, 2)
    th = np.broadcast_to(np.asarray(theta_f, dtype=float), (len(pz),)).copy()
    _check_inputs(pz, tg, th)
    return _plan_legs(pz, tg, th, params, schedule=schedule)


def plan_leg(pose: ArrayLike, target: ArrayLike, theta_f: float, params: PlannerParams,
             *, switch_fraction: float = 0.0) -> LNFLeg:
    """Best single LNF leg from ``pose`` to ``target``: the soonest predicted arrival.

    Examples
    --------
    >>> leg = plan_leg([5.0, -4.0, 2.5], [1.0, 1.0], -np.pi / 4, PlannerParams(v_max=1.0))
    >>> round(leg.s_max / leg.s0, 3), min(leg.m * leg.s_max, leg.v_cap) <= 1.0
    (1.0, True)
    """
    return _plan_legs(np.asarray(pose, dtype=float), np.asarray(target, dtype=float),
                      np.asarray([theta_f], dtype=float), params, switch_fraction)[0]


def plan_after_turn(pose: ArrayLike, leg: LNFLeg, params: PlannerParams) -> LNFLeg:
    """``leg`` planned again from ``pose``, the robot having turned in place to
    ``leg.turn_to``: with the small ``c0`` it was chosen for (not a representative
    ``2 pi`` round, a loop that :func:`plan_leg` might prefer as tighter)."""
    frac = leg.switch_range / leg.s0 if leg.s0 > 0 else 0.0
    return _plan_legs(np.asarray(pose, dtype=float), np.asarray(leg.target, dtype=float),
                      np.asarray([leg.theta_f], dtype=float), params, frac, ks=(0,))[0]


def next_leg(pose: ArrayLike, legs: Sequence[LNFLeg], k: int,
             params: PlannerParams) -> LNFLeg:
    """Leg ``k`` of a plan's ``legs``, planned again from ``pose``, the one the robot has
    as it switches to it (so ``c0`` keeps its heading continuous, eq. 12): the planned
    target and heading, switching on at ``waypoint_switch`` unless it is the last."""
    nxt = legs[k]
    frac = 0.0 if k == len(legs) - 1 else params.waypoint_switch
    return plan_leg(pose, nxt.target, nxt.theta_f, params, switch_fraction=frac)


def _waypoint_plans(pose: Array, target: Array, theta_f: float, s0: float,
                    p: PlannerParams) -> list[tuple[float, float, tuple[LNFLeg, LNFLeg]]]:
    d = np.array([0.5, 1.0]) * s0
    phi = np.linspace(-np.pi, np.pi, 8, endpoint=False)
    th_w = np.linspace(-np.pi, np.pi, 8, endpoint=False)
    D, PHI, TH = (x.ravel() for x in np.meshgrid(d, phi, th_w, indexing="ij"))
    w = target[None, :] + D[:, None] * np.stack([np.cos(PHI), np.sin(PHI)], axis=-1)
    keep = np.hypot(*(w - pose[None, :2]).T) > 1e-9 * s0
    w, TH = w[keep], TH[keep]
    legs1 = _plan_legs(np.broadcast_to(pose, (len(w), 3)), w, TH, p, p.waypoint_switch)
    legs2 = _plan_legs(np.column_stack([w, TH]), np.broadcast_to(target, w.shape),
                       np.full(len(w), theta_f), p)
    plans = []
    for wi, l1, l2 in zip(w, legs1, legs2, strict=True):
        # Leg 1's loop measured from the final target, bounded through the
        # waypoint by the triangle inequality (cheap and conservative).
        exc = max(float(np.hypot(*(wi - target))) + l1.s_max, l2.s_max) / s0
        plans.append((exc, l1.duration + l2.duration, (l1, l2)))
    return plans


def _check_inputs(poses: Array, targets: Array, theta_f: Array) -> None:
    if poses.ndim != 2 or poses.shape[1] != 3 or targets.shape != (len(poses), 2):
        raise ParameterError(
            f"LNF planning needs poses (N, 3) and targets (N, 2), got {poses.shape} and "
            f"{targets.shape}")
    if theta_f.shape != (len(poses),):
        raise ParameterError(f"theta_f must have shape ({len(poses)},), got {theta_f.shape}")
    bad = ~(np.isfinite(poses).all(axis=1) & np.isfinite(targets).all(axis=1)
            & np.isfinite(theta_f))
    if bad.any():
        raise ParameterError(f"non-finite pose, target or theta_f at index {np.flatnonzero(bad)}")


#: A plan may begin by turning in place (``PlannerParams.turn_first``) to the heading that
#: makes ``c0 = 0`` or one of these offsets from it (rad): a start far off that heading
#: has a large ``c0``, whose turn-rate bound on ``m`` made the robot creep round a loop
#: for many seconds; turned first, it drives at once (docs/laws.md).
TURN_OFFSETS = (0.0, math.pi / 4, -math.pi / 4, math.pi / 2, -math.pi / 2)
#: ... tried only where the plan from the robot's own heading takes longer than this
#: many times the straight-line time ``s_0 / v_max``,
TURN_WORTH = 2.0
#: The turn is over within this of its heading (rad).
TURN_DONE = 0.02
#: ... and keeps its loop within this many ``s_0``: it chose its heading, and a wide loop
#: near the law's unstable turn-back is what the tracker's lag widens (a 0.57 m leg
#: predicted to loop out to 2.97 ``s_0`` looped to 4.6).
TURN_EXCURSION = 2.0
#: A turn's time is counted for a tracker of this heading gain (1/s, TrackerParams'
#: default k_theta): at omega_max, then closing the last ``omega_max / k`` exponentially.
TURN_GAIN = 4.0


def _turn_time(turn: Array, omega_max: Array) -> Array:
    """Seconds to turn in place by ``|turn|`` rad to within :data:`TURN_DONE`."""
    lin = omega_max / TURN_GAIN
    a = np.abs(turn)
    return (np.maximum(a - lin, 0.0) / omega_max
            + np.log(np.maximum(np.minimum(a, lin), TURN_DONE) / TURN_DONE) / TURN_GAIN)


def plan_lnf_many(poses: ArrayLike, targets: ArrayLike, theta_f: ArrayLike,
                  params: PlannerParams | Sequence[PlannerParams] | None = None
                  ) -> list[LNFPlan]:
    """:func:`plan_lnf` for N robots at once (one vectorised prediction).

    ``params`` is one :class:`PlannerParams` for all, or one per robot (robots
    with different limits; the candidate ``alphas`` must be shared).
    """
    pz = np.asarray(poses, dtype=float).reshape(-1, 3)
    tg = np.asarray(targets, dtype=float).reshape(-1, 2)
    th = np.broadcast_to(np.asarray(theta_f, dtype=float), (len(pz),)).copy()
    _check_inputs(pz, tg, th)
    pp = params or PlannerParams()
    plist = [pp] * len(pz) if isinstance(pp, PlannerParams) else list(pp)
    plans = _plans(pz, tg, th, plist)
    v_max = np.array([p.v_max for p in plist])
    w_max = np.array([p.omega_max for p in plist])
    slow = np.flatnonzero(np.array([p.turn_first for p in plist], dtype=bool)
                          & (np.array([pl.duration for pl in plans])
                             > TURN_WORTH * np.array([pl.s0 for pl in plans]) / v_max))
    if not len(slow):
        return plans
    _, g0 = _los(pz[slow], tg[slow])
    best = [plans[i].duration for i in slow]
    for off in TURN_OFFSETS:
        head = wrap(2.0 * g0 - th[slow] + off)
        turn = _turn_time(wrap(head - pz[slow, 2]), w_max[slow])
        # (c0 is the offset there: its other representatives are loops)
        turned = _plans(np.column_stack([pz[slow, :2], head]), tg[slow], th[slow],
                        [plist[i] for i in slow], ks=(0,), waypoints=False)
        for k, (i, plan) in enumerate(zip(slow.tolist(), turned, strict=True)):
            cost = float(turn[k]) + plan.duration
            if cost < best[k] and plan.excursion <= min(plist[i].excursion_bound,
                                                        TURN_EXCURSION):
                best[k] = cost
                first = replace(plan.legs[0], turn_to=float(head[k]))
                plans[i] = replace(plan, legs=(first, *plan.legs[1:]), duration=cost)
    return plans


def _plans(pz: Array, tg: Array, th: Array, plist: list[PlannerParams],
           ks: tuple[int, ...] = _KS, waypoints: bool = True) -> list[LNFPlan]:
    """Each robot's plan from the heading it has: one leg, or two through a waypoint
    (``waypoints``) where one leg loops out too far."""
    plans = []
    for i, leg in enumerate(_plan_legs(pz, tg, th, plist, ks=ks)):
        p = plist[i]
        s0 = leg.s0
        single = LNFPlan(legs=(leg,), s0=s0, excursion=leg.s_max / s0,
                         duration=leg.duration, params=p)
        if single.excursion <= p.excursion_bound or not waypoints:
            plans.append(single)
            continue
        cands = _waypoint_plans(pz[i], tg[i], float(th[i]), s0, p)
        inside = [c for c in cands if c[0] <= p.excursion_bound]
        exc, dur, legs = (min(inside, key=lambda c: (c[1], c[0])) if inside
                          else min(cands, key=lambda c: (c[0], c[1])))
        plans.append(single if exc >= single.excursion else
                     LNFPlan(legs=legs, s0=s0, excursion=exc, duration=dur, params=p))
    return plans


def plan_lnf(pose: ArrayLike, target: ArrayLike, theta_f: float,
             params: PlannerParams | None = None) -> LNFPlan:
    """Plan a static LNF initialization (eqs. 10-12) with a bounded excursion.

    Chooses ``c0`` (its representative mod 2 pi), ``a/m`` and ``m`` so that the
    paper's condition ``m s_max < v_max`` holds for the predicted ``s_max`` and the
    commanded heading turns no faster than the robot can; if no single leg stays
    within ``params.excursion_bound``, plans one waypoint.

    Parameters
    ----------
    pose : array_like, shape (3,)
        Start pose.
    target : array_like, shape (2,)
        Point P, m.
    theta_f : float
        Final heading, rad.
    params : PlannerParams, optional

    Examples
    --------
    The robot starts ahead of P, facing away: the printed law would loop out.

    >>> plan = plan_lnf([10.0, 0.0, 0.0], [0.0, 0.0], 0.0, PlannerParams(v_max=1.0))
    >>> plan.excursion <= 3.0
    True
    """
    return plan_lnf_many(np.asarray(pose, dtype=float)[None], np.asarray(target,
                         dtype=float)[None], [theta_f], params)[0]


class LNFExecutor:
    """Runs LNF plans for N robots: commands, leg switches, re-planning.

    A later leg is re-planned from the pose the robot actually has when it
    switches (so ``c0`` keeps the heading continuous, eq. 12), with the planned
    waypoint target and heading.

    Parameters
    ----------
    plans : sequence of LNFPlan
        One plan per robot.
    t0 : float
        Time the plans start, s.
    """

    def __init__(self, plans: list[LNFPlan], t0: float = 0.0) -> None:
        self.plans = list(plans)
        n = len(self.plans)
        self.leg_index = np.zeros(n, dtype=int)
        self._legs = [pl.legs[0] for pl in self.plans]
        self.t_start = np.full(n, float(t0))
        # Each leg's clock (lnf_clock_rate): behind t - t_start by ``lag``.
        self.lag, self.rate, self.t_last = np.zeros(n), np.ones(n), np.full(n, float(t0))
        self._refresh()

    def _refresh(self) -> None:
        legs = self._legs
        self.target = np.array([lg.target for lg in legs], dtype=float).reshape(-1, 2)
        self.m = np.array([lg.m for lg in legs])
        self.a = np.array([lg.a for lg in legs])
        self.c0 = np.array([lg.c0 for lg in legs])
        self.c1 = np.array([lg.c1 for lg in legs])
        self.switch = np.array([lg.switch_range for lg in legs])
        self.stop = np.array([lg.stop_range for lg in legs])
        self.v_cap = np.array([lg.v_cap for lg in legs])
        self.boost = np.array([lg.boost for lg in legs])
        self.turn_to = np.array([lg.turn_to for lg in legs])

    def command(self, poses: ArrayLike, t: float) -> tuple[Array, Array]:
        """Commands ``(v_cmd, theta_cmd)`` for poses ``(N, 3)`` at time ``t``."""
        p = np.asarray(poses, dtype=float).reshape(-1, 3)
        s, _ = _los(p, self.target)
        turning = np.isfinite(self.turn_to)
        # A leg that begins with a turn in place starts once the robot faces its
        # heading, planned again from there.
        turned = np.flatnonzero(turning & (np.abs(wrap(p[:, 2] - np.where(
            turning, self.turn_to, 0.0))) <= TURN_DONE))
        switching = np.flatnonzero(~turning & (s <= self.switch))
        for i in turned:
            self._legs[i] = plan_after_turn(p[i], self._legs[i], self.plans[i].params)
            self.t_start[i] = self.t_last[i] = t
            self.lag[i], self.rate[i] = 0.0, 1.0
        for i in switching:
            k = int(self.leg_index[i]) + 1
            self._legs[i] = next_leg(p[i], self.plans[i].legs, k, self.plans[i].params)
            self.leg_index[i] = k
            self.t_start[i] = self.t_last[i] = t
            self.lag[i], self.rate[i] = 0.0, 1.0
        if len(switching) or len(turned):
            self._refresh()
        v, th, self.lag, self.rate = lnf_leg_step(
            p, self.target, t, t_start=self.t_start, lag=self.lag, rate=self.rate,
            t_last=self.t_last, m=self.m, a=self.a, c0=self.c0, c1=self.c1,
            v_cap=self.v_cap, boost=self.boost, s_stop=self.stop)
        self.t_last[:] = t
        turning = np.isfinite(self.turn_to)
        if turning.any():
            # (the leg's clock starts when the turn ends, above)
            v = np.where(turning, 0.0, v)
            th = np.where(turning, self.turn_to, th)
        return v, th

    @property
    def final_targets(self) -> Array:
        """The last leg's target of every robot, ``(N, 2)``."""
        return np.array([pl.legs[-1].target for pl in self.plans], dtype=float).reshape(-1, 2)
