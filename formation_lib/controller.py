"""The robot-side control loop, vectorised over N robots.

:class:`FleetController` holds each robot's :class:`~formation_lib.commands.Command`
and law state and turns poses into unicycle inputs ``(v, omega)``, one step at a
time. The in-process engines run one controller for all robots; a robot
process runs one for itself (N = 1). Step semantics: every robot's law is
evaluated on the state of step k-1 (its own pose and its leader's pose and
velocity), then every robot advances.

Modes: ``idle`` (no command), ``init`` (driving to a target or to its slot),
``keep`` (keeping its slot, or a root running its motion), ``hold`` (arrived, or
braking), ``lost`` (its leader's pose is missing: brake and wait for a repair).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import kernels
from .angles import wrap, wrap1
from .approach import (
    direct_command,
    plan_direct_many,
    relative_command_printed,
    slot_error,
    slot_point,
)
from .avoidance import (
    AvoidanceParams,
    ConeField,
    Neighbours,
    Packed,
    avoid,
    clear_commands,
    pack_neighbours,
    safe_speeds,
)
from .commands import Command, links_ok, params_problems
from .errors import ParameterError
from .lnf import (
    TURN_DONE,
    LNFLeg,
    PlannerParams,
    lnf_leg_step,
    next_leg,
    plan_after_turn,
    plan_leg,
    plan_lnf,
    plan_lnf_many,
)
from .proportional import proportional_angle, proportional_law
from .pursuit import deviated_pursuit, pursuit_law, turn_offset
from .tracking import TrackerParams, track_arrays, track_law
from .xp import SCALAR, VECTOR

__all__ = ["MODES", "FleetController", "Neighbours", "goto_arrived", "ARRIVE", "HOLD_FRACTION",
           "REST_SPEED"]

#: A follower approaching a slot at rest holds it within this fraction of its handover
#: radius, facing as its leader does (see ``FleetController``).
HOLD_FRACTION = 0.1

#: A leader driving slower than this (m/s) has stopped: a follower that kept its slot while
#: the leader drove stops where it is, within its handover radius of the slot, and turns
#: to the leader's heading (see ``FleetController``). A leader braking to a stop passes it
#: within a step; one creeping into a target by an LNF (v = m s) passes it a few mm out.
REST_SPEED = 1e-3
#: Deviated pursuit's deviation, fed a turning leader's slot heading, is held within this
#: (rad) of a right angle's, where its speed law's cos c0 would vanish; a c0 given wider
#: than that is kept as given.
C0_LIMIT = math.pi / 2 - 0.05
#: A leader's turn rate is fed forward smoothed over this many times the time the leader
#: takes to cover the range (see FleetController._lead_turn).
TURN_SMOOTHING = 0.5
#: A follower whose leader follows too (a local chain) feeds its leader's turn forward
#: only as far as a circle of this many ranges, |omega| <= |v| / (TURN_RADII x range):
#: a follower's turn holds its own corrections, and fed forward whole they grew down
#: the chain (see FleetController._lead_turn).
TURN_RADII = 3.0
#: A follower plans its approach for a slot moving at most this fraction of its own
#: ``v_max``: a leader driving faster is itself approaching and slows down; planned for
#: its speed now, the follower was left a crawl (see docs/laws.md).
POINT_SPEED_CAP = 0.95
#: A follower kept directly (keep = "direct") that has reached its slot closes its error
#: at this rate (1/s), straight on (see _follow_init).
KEEP_GAIN = 1.0
#: A direct approach is planned again where its point has slowed so that the speed the
#: robot has left over it (``v_max - |V_P|``) is this many times what it was planned on.
BUDGET_REPLAN = 2.0
#: A follower whose leader follows too sets its slot in a frame that turns with its
#: leader's heading at most this fraction of ``(v_max - |v_leader|) / range`` (rad/s): the
#: slot then moves no faster than the follower can drive. A leader still forming up whirls
#: at its top speed; its slot, rigid in its frame, ran at v + range x omega, faster than
#: any follower, which whirled in turn (see FleetController._slot_frame).
FRAME_RATE = 0.5
#: ... and follows its leader's heading through a lag of this many times the time the
#: leader takes to cover the range (at least at FRAME_SPEED x the follower's v_max), its
#: turn rate fed forward through a lag FRAME_TURN_LAG times that time.
FRAME_LAG = 1.0
FRAME_TURN_LAG = 3.0
FRAME_SPEED = 0.25

#: Default arrival tolerance of a ``goto``: (range m, heading rad).
ARRIVE = (0.02, math.radians(2.0))

Array = NDArray[np.float64]
Index = NDArray[np.intp]

# The codes the arrays hold, named. Plain int class attributes, not IntEnums: numpy takes
# an IntEnum member as an object, and every array operation with one cost four times as
# much (an engine step of 10 robots 30 % slower).
class Mode:
    """What a robot is doing (the ``mode`` of its pose messages: :data:`MODES` by code)."""

    IDLE = 0  # no command, or told to stand
    INIT = 1  # on its way to its slot or target
    KEEP = 2  # keeping its slot, or driving its path
    HOLD = 3  # holding still where it is
    LOST = 4  # its leader's pose is missing: braking, waiting for a repair


MODES = ("idle", "init", "keep", "hold", "lost")
IDLE, INIT, KEEP, HOLD, LOST = Mode.IDLE, Mode.INIT, Mode.KEEP, Mode.HOLD, Mode.LOST


class Law:
    """A command's law."""

    IDLE = 0
    HOLD = 1
    GOTO = 2
    PATH = 3
    FOLLOW = 4


L_IDLE, L_HOLD, L_GOTO, L_PATH, L_FOLLOW = Law.IDLE, Law.HOLD, Law.GOTO, Law.PATH, Law.FOLLOW


class Motion:
    """A ``path`` command's motion."""

    STATIONARY = 0
    STRAIGHT = 1
    CIRCLE = 2
    WAYPOINTS = 3


class Init:
    """How a follower reaches its slot: an approach law (``direct`` and ``relative`` run
    the same one), the paper's printed gains, or none (it keeps from where it is)."""

    APPROACH = 0
    PRINTED = 1
    NONE = 2


class Keep:
    """How a follower keeps its slot once there."""

    PURSUIT = 0
    PROPORTIONAL = 1
    DIRECT = 2  # the approach law itself, all the way


_LAW = {"idle": Law.IDLE, "hold": Law.HOLD, "goto": Law.GOTO, "path": Law.PATH,
        "follow": Law.FOLLOW}
_MOTION = {"stationary": Motion.STATIONARY, "straight": Motion.STRAIGHT,
           "circle": Motion.CIRCLE, "waypoints": Motion.WAYPOINTS}
_INIT = {"direct": Init.APPROACH, "relative": Init.APPROACH,
         "relative_printed": Init.PRINTED, "none": Init.NONE}
_KEEP = {"pursuit": Keep.PURSUIT, "proportional": Keep.PROPORTIONAL, "direct": Keep.DIRECT}


def goto_arrived(pose: Sequence[float] | Array, cmd: Command | None,
                 tol: tuple[float, float] = ARRIVE) -> bool:
    """Whether a robot running ``goto`` is at its target within ``tol``."""
    if cmd is None or cmd.law != "goto" or cmd.target is None:
        return False
    px, py, pth = (float(pose[0]), float(pose[1]),  # (floats: the coordinator asks it of
                   float(pose[2]))                  # every robot, every step)
    x, y, th = cmd.target
    return math.hypot(x - px, y - py) <= tol[0] and abs(wrap1(pth - th)) <= tol[1]


def _follow_params(prm: Mapping[str, Any]) -> tuple[float, ...]:
    """A ``follow`` command's parameters as the controller's columns hold them: init,
    keep (codes), k_s, K, handover, printed m and a, chain (1.0: the leader follows too)."""
    return (_INIT[prm.get("init", "relative")], _KEEP[prm.get("keep", "pursuit")],
            float(prm.get("k_s", 0.5)), float(prm.get("K", 1.5)),
            float(prm.get("handover", 0.05)), float(prm.get("printed_m", 0.3)),
            float(prm.get("printed_a", 1.0)), float(bool(prm.get("chain", False))))


class FleetController:
    """Commands and law state for N robots.

    Parameters
    ----------
    n : int
        Number of robots (more can be added).
    tracker : TrackerParams or sequence of TrackerParams
        Speed and turn limits of each robot.
    dt : float
        Control step, s.
    radius : float or sequence of float
        Robot radii, m (collision cone).
    avoidance : AvoidanceParams, optional
        Enables collision-cone avoidance.
    arrive : tuple of float
        ``(range m, heading rad)`` under which a ``goto`` counts as arrived.
    replan : float
        Re-plan an LNF approach each time its range falls below this fraction of
        the range it was planned from (0 disables). ``v = m s`` with ``m`` fixed by
        the start makes a far robot crawl in; re-planning from the current pose
        (``c0`` keeps the heading continuous) raises ``m`` as the range shrinks, so
        the arrival time grows linearly with the distance, not logarithmically
        slower with a tiny gain.
    replan_after : float
        Also re-plan a direct approach that has run this long without halving
        its range, s (0 disables). A start whose LNF constant ``c0`` is large
        gets a tiny ``m`` (the turn-rate bound) and would crawl for minutes;
        from the pose reached a few seconds later, heading now toward the slot,
        the new plan's ``c0`` is small and ``m`` is set by the speed bound.
    """

    def __init__(self, n: int, tracker: TrackerParams | Sequence[TrackerParams], dt: float, *,
                 radius: float | Sequence[float] = 0.25,
                 avoidance: AvoidanceParams | None = None,
                 arrive: tuple[float, float] = ARRIVE,
                 replan: float = 0.5, replan_after: float = 5.0) -> None:
        if not (dt > 0 and math.isfinite(dt)):
            raise ParameterError(f"dt must be finite and > 0, got {dt!r}")
        self.dt = float(dt)
        self.avoidance = avoidance
        self.arrive = arrive
        self.replan = replan
        self.replan_after = replan_after
        self.revision = 0  # bumped on every command or robot change (callers cache on it)
        self.n = 0
        self._alloc(0)
        trk = [tracker] * n if isinstance(tracker, TrackerParams) else list(tracker)
        rad = [radius] * n if isinstance(radius, (int, float)) else list(radius)
        if len(trk) != n or len(rad) != n:
            raise ParameterError(f"need {n} trackers and radii, got {len(trk)} and {len(rad)}")
        self._add_many(trk, [float(r) for r in rad])

    # ----------------------------------------------------------------- storage
    # One array per column, one row per robot, made by `_alloc` and grown by
    # `_add_many`; declared here so that type checkers see them.
    v_max: Array
    v_rev: Array
    w_max: Array
    k_th: Array
    a_max: Array
    radius: Array
    rng: Array
    ang: Array
    k_s: Array
    K: Array
    hand: Array
    s0: Array
    m: Array
    a: Array
    c0: Array
    c1: Array
    t0: Array
    tx: Array
    ty: Array
    tth: Array
    stop: Array  # a goto leg's arrival range, m (inf: held where it is)
    switch: Array  # range at which a waypoint's leg hands over, m (0: a last leg)
    speed: Array
    heading: Array
    turn: Array
    prev_cmd: Array
    pm: Array
    pa: Array
    cos_c0: Array
    lead_w: Array  # the leader's turn rate, smoothed (_lead_turn), rad/s
    frame: Array  # the heading of a chained follower's slot frame (_slot_frame), rad
    frame_w: Array  # and its leader's turn rate, smoothed, rad/s
    turn_to: Array  # the heading a goto's leg first turns to in place (turning), rad
    chain: Array  # 1.0 where the leader follows too (a local chain), else 0.0
    vcap: Array  # an LNF leg's speed cap (its speed schedule), m/s
    boost: Array  # and the most it may raise m by
    lag: Array  # how far the leg's clock is behind the time since it began, s
    rate: Array  # the leg's clock rate since the last step (lnf_clock_rate)
    tlast: Array  # time of that step, s
    budget: Array  # a direct approach's speed budget when it was planned, m/s
    stop_r: Array
    law: NDArray[np.int64]
    mode: NDArray[np.int64]
    motion: NDArray[np.int64]
    init: NDArray[np.int64]
    keep: NDArray[np.int64]
    version: NDArray[np.int64]
    wp: NDArray[np.int64]
    planned: NDArray[np.bool_]
    ff_ok: NDArray[np.bool_]
    avoided: NDArray[np.bool_]
    held: NDArray[np.bool_]
    moving: NDArray[np.bool_]
    stopped: NDArray[np.bool_]
    framed: NDArray[np.bool_]  # frame holds a heading (else it starts at the leader's)
    reached: NDArray[np.bool_]  # the follower has been at its slot since its command
    turning: NDArray[np.bool_]  # a goto's leg turns in place before it drives

    _FLOATS = ("v_max", "v_rev", "w_max", "k_th", "a_max", "radius", "rng", "ang", "k_s", "K",
               "hand", "s0", "m", "a", "c0", "c1", "t0", "tx", "ty", "tth", "stop", "switch",
               "speed", "heading", "turn", "prev_cmd", "pm", "pa", "cos_c0", "stop_r", "lead_w",
               "frame", "frame_w", "turn_to", "chain", "vcap", "boost", "lag", "rate", "tlast",
               "budget")
    _INTS = ("law", "mode", "motion", "init", "keep", "version", "wp")
    _BOOLS = ("planned", "ff_ok", "avoided", "held", "moving", "stopped", "framed",
               "reached", "turning")

    def _alloc(self, n: int) -> None:
        for k in self._FLOATS:
            setattr(self, k, np.zeros(n))
        for k in self._INTS:
            setattr(self, k, np.zeros(n, dtype=np.int64))
        for k in self._BOOLS:
            setattr(self, k, np.zeros(n, dtype=bool))
        self.commands: list[Command | None] = []
        self._group_cache: tuple[int, Any] = (-1, None)
        self._lone_cache: tuple[int, tuple[Any, ...]] = (-1, ())
        self._no_a_max = True
        self._any_stopped = False  # (a robot leaving the followers may leave it set: harmless)
        self._legs: list[tuple[LNFLeg, ...]] = []
        self._leg_i: list[int] = []
        self._waypoints: list[Array] = []
        self._loop: list[bool] = []

    def add(self, tracker: TrackerParams, radius: float) -> int:
        """Add a robot (idle); returns its index."""
        self._add_many([tracker], [radius])
        return self.n - 1

    def _add_many(self, trackers: Sequence[TrackerParams], radii: Sequence[float]) -> None:
        k, m = self.n, len(trackers)
        for name in (*self._FLOATS, *self._INTS, *self._BOOLS):
            arr = getattr(self, name)
            setattr(self, name, np.concatenate([arr, np.zeros(m, dtype=arr.dtype)]))
        self.v_max[k:] = [t.v_max for t in trackers]
        # (With collision cones on, robots stop rather than back up: the cone steers and
        # brakes forward motion only.)
        self.v_rev[k:] = [0.0 if self.avoidance is not None else t.v_reverse
                          for t in trackers]
        self.w_max[k:] = [t.omega_max for t in trackers]
        self.k_th[k:] = [t.k_theta for t in trackers]
        self.a_max[k:] = [np.inf if t.a_max is None else t.a_max for t in trackers]
        self.radius[k:] = radii
        self.commands += [None] * m
        self._legs += [()] * m
        self._leg_i += [0] * m
        self._waypoints += [np.zeros((0, 2))] * m
        self._loop += [False] * m
        self.n += m
        self.revision += 1

    @property
    def modes(self) -> list[str]:
        """Mode name of each robot."""
        return [MODES[m] for m in self.mode.tolist()]

    def _planner(self, i: int) -> PlannerParams:
        return PlannerParams(v_max=float(self.v_max[i]), omega_max=float(self.w_max[i]))

    def _set_leg(self, i: int, leg: LNFLeg, t: float) -> None:
        self.tx[i], self.ty[i], self.tth[i] = leg.target[0], leg.target[1], leg.theta_f
        self.m[i], self.a[i], self.c0[i], self.c1[i] = leg.m, leg.a, leg.c0, leg.c1
        # A waypoint's leg hands over at its switch range and never stops; a last leg
        # (switch 0) stops at its arrival range.
        self.stop[i] = leg.stop_range if leg.switch_range == 0 else 0.0
        self.switch[i] = leg.switch_range
        self.s0[i] = leg.s0
        self.t0[i] = t
        self.vcap[i], self.boost[i] = leg.v_cap, leg.boost
        self.lag[i], self.rate[i], self.tlast[i] = 0.0, 1.0, t
        self.turning[i] = math.isfinite(leg.turn_to)
        self.turn_to[i] = leg.turn_to if self.turning[i] else 0.0

    # ----------------------------------------------------------------- commands
    def set_command(self, i: int, cmd: Command, pose: ArrayLike, t: float) -> None:
        """Give robot ``i`` a new command at time ``t`` (its pose now: ``pose``).

        Raises
        ------
        ParameterError
            If the command is invalid (nothing changes then).
        """
        cmd.check()
        p = np.asarray(pose, dtype=float)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise ParameterError(f"pose must be finite (x, y, theta), got {pose!r}")
        self._apply(i, cmd, p, t)

    def set_commands(self, commands: Sequence[tuple[int, Command]], poses: ArrayLike,
                     t: float) -> None:
        """:meth:`set_command` for many robots at once (``commands``: ``(i, command)``;
        ``poses``: every robot's, ``(n, 3)``), with the same result: what a fleet's
        setup and a formation change do. Each distinct law parameter map is checked
        once, and the ``follow`` commands are written as arrays.

        Raises
        ------
        ParameterError
            If a command or a pose is invalid (nothing changes then).
        """
        P = np.asarray(poses, dtype=float).reshape(-1, 3)
        if len({i for i, _ in commands}) != len(commands):
            raise ParameterError("set_commands takes each robot at most once")
        known: dict[tuple[str, int], list[str]] = {}
        for _, cmd in commands:
            key = (cmd.law, id(cmd.params))
            if key not in known:
                known[key] = params_problems(cmd.law, cmd.params)
        if any(known.values()) or not links_ok([c for _, c in commands]):
            for _, cmd in commands:  # (one by one: the first bad one says why)
                cmd.check(known[(cmd.law, id(cmd.params))])
        rows = np.fromiter((i for i, _ in commands), dtype=np.intp, count=len(commands))
        if len(rows) and not np.isfinite(P[rows]).all():
            bad = int(rows[~np.isfinite(P[rows]).all(axis=1)][0])
            raise ParameterError(f"pose must be finite (x, y, theta), got {P[bad].tolist()!r}")
        follow = [(i, c) for i, c in commands if c.law == "follow"]
        # Every goto's approach planned in one call (plan_lnf is plan_lnf_many of one).
        goto = [(i, c.target) for i, c in commands if c.law == "goto" and c.target is not None
                and math.hypot(c.target[0] - P[i, 0], c.target[1] - P[i, 1]) > 1e-9]
        legs: dict[int, tuple[LNFLeg, ...]] = {}
        if goto:
            plans = plan_lnf_many(P[[i for i, _ in goto]], [tg[:2] for _, tg in goto],
                                  [tg[2] for _, tg in goto], [self._planner(i) for i, _ in goto])
            legs = {i: plan.legs for (i, _), plan in zip(goto, plans, strict=True)}
        for i, cmd in commands:
            if cmd.law != "follow":
                self._apply(i, cmd, P[i], t, legs.get(i))
        if not follow:
            return
        F = np.fromiter((i for i, _ in follow), dtype=np.intp, count=len(follow))
        for i, cmd in follow:
            self.commands[i] = cmd
        self._reset(F, L_FOLLOW, [c.version for _, c in follow])
        per: dict[int, tuple[float, ...]] = {}
        for _, c in follow:
            if id(c.params) not in per:
                per[id(c.params)] = _follow_params(c.params)
        # (math.cos, as _apply: the same bits one robot at a time or all at once)
        self._set_follow(F, [c.range for _, c in follow], [c.angle for _, c in follow],
                         [math.cos(-c.angle) for _, c in follow],
                         tuple(np.array([per[id(c.params)] for _, c in follow]).T), t)

    def _reset(self, idx: int | NDArray[np.intp], law: int, version: Any) -> None:
        """What every new command starts from, for robot ``idx`` (or robots)."""
        self.revision += 1
        self.law[idx] = law
        self.version[idx] = version
        for flags in (self.ff_ok, self.avoided, self.held, self.moving, self.stopped,
                      self.framed, self.reached, self.turning):
            flags[idx] = False
        self.lead_w[idx] = 0.0

    def _set_follow(self, idx: int | NDArray[np.intp], rng: Any, ang: Any, cos_c0: Any,
                    params: Sequence[Any], t: float) -> None:
        """A ``follow`` command's columns for robot ``idx`` (or robots): range, angle,
        deviated pursuit's ``cos(c0)`` with ``c0 = -angle`` (eq. 23), the
        :func:`_follow_params` (one tuple, or one column each)."""
        self.rng[idx], self.ang[idx], self.cos_c0[idx] = rng, ang, cos_c0
        (self.init[idx], self.keep[idx], self.k_s[idx], self.K[idx], self.hand[idx],
         self.pm[idx], self.pa[idx], self.chain[idx]) = params
        self.planned[idx] = False
        self.t0[idx] = t
        self.mode[idx] = np.where(self.init[idx] == Init.NONE, KEEP, INIT)

    def _apply(self, i: int, cmd: Command, p: Array, t: float,
               planned: tuple[LNFLeg, ...] | None = None) -> None:
        """Robot ``i`` takes ``cmd``, checked, from pose ``p`` at ``t`` (``planned``: a
        goto's legs, planned already)."""
        prm = cmd.params
        law = _LAW[cmd.law]
        legs: tuple[LNFLeg, ...] = ()
        if law == L_GOTO and planned is not None:
            legs = planned
        elif law == L_GOTO:
            assert cmd.target is not None
            tgt = np.asarray(cmd.target[:2], dtype=float)
            if np.hypot(*(tgt - p[:2])) <= 1e-9:
                legs = ()
            else:
                legs = plan_lnf(p, tgt, float(cmd.target[2]), self._planner(i)).legs
        self.commands[i] = cmd
        self._reset(i, law, cmd.version)
        if law == L_GOTO:
            self._legs[i], self._leg_i[i] = legs, 0
            if legs:
                self._set_leg(i, legs[0], t)
                self.mode[i] = INIT
            else:
                assert cmd.target is not None
                self.tx[i], self.ty[i], self.tth[i] = cmd.target
                self.stop[i], self.switch[i] = np.inf, 0.0
                self.mode[i] = HOLD
        elif law == L_PATH:
            self.motion[i] = _MOTION[prm.get("motion", "stationary")]
            self.speed[i] = float(prm.get("speed", 0.0))
            self.heading[i] = float(prm.get("heading", p[2]))
            r = float(prm.get("radius", 0.0))
            self.turn[i] = self.speed[i] / r if r else 0.0
            self._waypoints[i] = np.asarray(prm.get("waypoints", []), dtype=float).reshape(-1, 2)
            self._loop[i] = bool(prm.get("loop", False))
            self.wp[i] = 0
            self.mode[i] = HOLD if self.motion[i] == Motion.STATIONARY else KEEP
        elif law == L_FOLLOW:
            self._set_follow(i, cmd.range, cmd.angle, math.cos(-cmd.angle),
                             _follow_params(prm), t)
        else:
            self.mode[i] = IDLE if law == L_IDLE else HOLD

    def arrived(self, poses: ArrayLike) -> NDArray[np.bool_]:
        """Robots on ``goto`` within the arrival tolerance of their final target."""
        P = np.asarray(poses, dtype=float).reshape(-1, 3)
        out = np.zeros(self.n, dtype=bool)
        for i in np.flatnonzero(self.law == L_GOTO):
            out[i] = goto_arrived(P[i], self.commands[i], self.arrive)
        return out

    # ----------------------------------------------------------------- the step
    def step(self, t: float, poses: ArrayLike, vel: ArrayLike, leader_pose: ArrayLike,
             leader_vel: ArrayLike, leader_ok: ArrayLike,
             neighbours: Sequence[Neighbours | None] | None = None) -> tuple[Array, Array]:
        """Unicycle inputs for every robot.

        Parameters
        ----------
        t : float
            Time of the state, s.
        poses : (N, 3)
            Every robot's pose at step k-1.
        vel : (N, 2)
            Their applied ``(v, omega)`` over step k-1 (the speed is the tracker's
            previous output, for the acceleration limit).
        leader_pose, leader_vel : (N, 3), (N, 2)
            Each robot's leader's pose and ``(v, omega)`` at step k-1 (any value
            where there is no leader).
        leader_ok : (N,) bool
            The leader's state is present and fresh.
        neighbours : sequence of Neighbours or None, optional
            Per robot, what its collision cone considers (if avoidance is on). A
            sequence with a ``gather(idx)`` method (the engines') hands over the
            neighbours of many robots at once, packed (see ``_gather``).
        """
        if self.n == 1 and (self.avoidance is None or neighbours is None):
            one = self._step1(t, poses, vel, leader_pose, leader_vel, leader_ok)
            if one is not None:
                return one
        P = np.asarray(poses, dtype=float).reshape(-1, 3)
        V = np.asarray(vel, dtype=float).reshape(-1, 2)
        LP = np.asarray(leader_pose, dtype=float).reshape(-1, 3)
        LV = np.asarray(leader_vel, dtype=float).reshape(-1, 2)
        ok = np.asarray(leader_ok, dtype=bool).reshape(-1)
        v_cmd = np.zeros(self.n)
        th_cmd = P[:, 2].copy()
        w_ff = np.zeros(self.n)
        law, g, pth, f = self._groups()
        if len(g):
            self._goto(t, P, g, v_cmd, th_cmd)
        if len(pth):
            self._path(P, pth, v_cmd, th_cmd, w_ff)
        if len(f):
            self._follow(t, P, V, LP, LV, ok, f, v_cmd, th_cmd)

        if self.avoidance is not None and neighbours is not None:
            self._avoid(P, v_cmd, th_cmd, neighbours)
        if kernels.enabled(self.n):
            ff = kernels.feed_forward(self.ff_ok, th_cmd, self.prev_cmd, self.dt, w_ff)
        else:
            ff = np.where(self.ff_ok, wrap(th_cmd - self.prev_cmd) / self.dt, 0.0) + w_ff
        self.prev_cmd = th_cmd.copy()
        # A law that gives its own turn rate (a root on a circle) holds the heading
        # it has: differencing that command would count the turn twice.
        self.ff_ok = (law != L_IDLE) & (w_ff == 0.0)
        a_max = None if self._no_a_max else self.a_max
        v, w = track_arrays(P[:, 2], v_cmd, th_cmd, v_max=self.v_max, omega_max=self.w_max,
                            k_theta=self.k_th, a_max=a_max, v_prev=V[:, 0], dt=self.dt,
                            omega_ff=ff, v_reverse=self.v_rev)
        if self.avoidance is not None and neighbours is not None:
            # The body moves along its current heading while it turns to the
            # command: that motion must be clear too.
            field: ConeField | None = getattr(neighbours, "field", None)
            safe = None if field is None else kernels.safe_speeds(
                *field.arrays(), v, far=field.far, horizon=self.avoidance.brake_horizon,
                clearance=self.avoidance.clearance)
            if safe is not None:
                v = safe
            elif len(moving := np.flatnonzero(v > 0)):
                near, nbs, _ = _gather(moving, neighbours)
                if len(near):
                    v[near] = safe_speeds(P[near], v[near], self.radius[near], nbs,
                                          self.avoidance)
        idle = law == L_IDLE
        v[idle] = 0.0
        w[idle] = 0.0
        return v, w

    def _avoid(self, P: Array, v_cmd: Array, th_cmd: Array,
               neighbours: Sequence[Neighbours | None]) -> None:
        """Collision-cone avoidance of the commands (in place): every moving robot with
        neighbours tested at once, :func:`avoid` only for those under a threat."""
        assert self.avoidance is not None
        field: ConeField | None = getattr(neighbours, "field", None)
        if field is not None and self._avoid_compiled(field, v_cmd, th_cmd):
            return
        moving = np.flatnonzero(v_cmd > 0)
        if not len(moving):
            return
        near, nbs, lonely = _gather(moving, neighbours)
        self.avoided[lonely] = False
        if not len(near):
            return
        vc = np.minimum(v_cmd[near], self.v_max[near])
        v_cmd[near] = vc  # (avoid's speed is the capped one, deflected or not)
        clear = clear_commands(P[near], vc, th_cmd[near], self.radius[near], nbs,
                               self.avoidance)
        calm = near[clear]
        self.ff_ok[calm[self.avoided[calm]]] = False  # the end of a deflection, a jump too
        self.avoided[calm] = False
        for r in np.flatnonzero(~clear).tolist():
            i = int(near[r])
            nb = neighbours[i]
            assert nb is not None
            v_i, th_i, hit = avoid(P[i], float(vc[r]), float(th_cmd[i]),
                                   float(self.radius[i]), obstacles=nb.centres,
                                   obstacle_radii=nb.radii, obstacle_vel=nb.velocities,
                                   params=self.avoidance)
            v_cmd[i], th_cmd[i] = v_i, th_i
            if hit or self.avoided[i]:
                self.ff_ok[i] = False  # a deflection is a jump, not a rate
            self.avoided[i] = hit

    def _avoid_compiled(self, field: ConeField, v_cmd: Array, th_cmd: Array) -> bool:
        """:meth:`_avoid` by :func:`formation_lib.kernels.avoid_commands` (the same
        operations per robot, in one compiled pass); False where it does not apply."""
        assert self.avoidance is not None
        prm = self.avoidance
        out = kernels.avoid_commands(*field.arrays(), v_cmd, th_cmd, self.v_max,
                                     far=field.far, horizon=prm.horizon, margin=prm.margin,
                                     clearance=prm.clearance, ring=prm.ring)
        if out is None:
            return False
        status, v_out, th_out = out
        self.avoided[status == 1] = False
        near = status >= 2
        v_cmd[near] = v_out[near]
        calm = np.flatnonzero(status == 2)
        self.ff_ok[calm[self.avoided[calm]]] = False  # the end of a deflection, a jump too
        self.avoided[calm] = False
        hit = np.flatnonzero(status == 3)
        th_cmd[hit] = th_out[hit]
        self.ff_ok[hit] = False  # a deflection is a jump, not a rate
        self.avoided[hit] = True
        return True

    def _step1(self, t: float, poses: ArrayLike, vel: ArrayLike, leader_pose: ArrayLike,
               leader_vel: ArrayLike, leader_ok: ArrayLike) -> tuple[Array, Array] | None:
        """:meth:`step1` on :meth:`step`'s arrays (one row each)."""
        pose = tuple(np.asarray(poses, dtype=float).ravel().tolist())
        lead = None
        if bool(np.asarray(leader_ok).ravel()[0]):
            lead = (*np.asarray(leader_pose, dtype=float).ravel().tolist(),
                    *np.asarray(leader_vel, dtype=float).ravel()[:2].tolist())
        one = self.step1(t, pose, float(np.asarray(vel, dtype=float).ravel()[0]), lead)
        return None if one is None else (np.array([one[0]]), np.array([one[1]]))

    def _lone(self) -> tuple[Any, ...]:
        """The lone robot's command parameters as Python floats, read again only when
        the commands change (:attr:`revision`): a numpy element read costs more than
        the arithmetic it feeds."""
        if self._lone_cache[0] != self.revision:
            self._lone_cache = (self.revision, (
                int(self.law[0]), int(self.keep[0]), float(self.k_s[0]), float(self.rng[0]),
                -float(self.ang[0]), float(self.cos_c0[0]), float(self.K[0]),
                int(self.motion[0]), float(self.speed[0]), float(self.heading[0]),
                float(self.turn[0]), float(self.k_th[0]), float(self.w_max[0]),
                float(self.v_max[0]), float(self.a_max[0]), float(self.v_rev[0])))
        return self._lone_cache[1]

    def step1(self, t: float, pose: tuple[float, float, float], v_prev: float,
              leader: tuple[float, float, float, float, float] | None
              ) -> tuple[float, float] | None:
        """:meth:`step` of a lone robot (a robot process) in Python floats, for what it
        runs nearly every step: idle, hold, a root's straight or circular path, a
        follower keeping its slot by pursuit or proportional angle, or braking for a
        lost leader. The same formulas (:mod:`formation_lib.xp`), without numpy.

        Parameters
        ----------
        t : float
            Time of the state, s.
        pose : (x, y, theta)
            The robot's pose at step k-1, m and rad.
        v_prev : float
            Its speed over step k-1, m/s.
        leader : (x, y, theta, v, omega) or None
            Its leader's pose, speed and turn rate at step k-1; None when absent or
            stale.

        Returns
        -------
        (v, omega) or None
            The unicycle inputs, m/s and rad/s; None for the rest (approaches,
            waypoints, a leader stopping or coming back), which take :meth:`step`'s
            general path. Nothing changes then.
        """
        (law, keep, k_s, s_des, c0, cos_c0, K, motion, speed, heading, turn, k_th, w_max,
         v_max, a_max, v_rev) = self._lone()
        mode = int(self.mode[0])
        x, y, th = pose
        v_cmd, th_cmd, w_ff = 0.0, th, 0.0
        if law == L_FOLLOW:
            if leader is None:
                self.mode[0] = LOST
                self.moving[0] = self.stopped[0] = False
            else:
                lx, ly, lth, lv, lw = leader
                if (mode != KEEP or keep == Keep.DIRECT or not abs(lv) > REST_SPEED
                        or self.stopped[0]):
                    return None  # (a leader stopping, or stopped: the general path)
                self.moving[0] = True
                if keep == Keep.PURSUIT:
                    if not abs(c0) < math.pi / 2:
                        deviated_pursuit(pose, leader[:3], lv, c0=c0)  # raises, says why
                    lw = self._lead_turn1(lv, lw, s_des)
                    if lw != 0.0:  # a turning leader: the slot's own heading (turn_offset)
                        lim = max(abs(c0), C0_LIMIT)
                        c0 = min(lim, max(-lim, c0 + turn_offset(SCALAR, lv, lw, s_des,
                                                                 -c0)))
                        cos_c0 = math.cos(c0)
                    v_cmd, th_cmd = pursuit_law(SCALAR, lx, ly, lth, x, y, lv, c0, k_s, s_des,
                                                cos_c0)
                else:
                    if not 1.0 <= K <= 2.0:
                        proportional_angle(pose, leader[:3], lv, K=K)  # raises, says why
                    lw = self._lead_turn1(lv, lw, s_des)
                    turn = turn_offset(SCALAR, lv, lw, s_des, 0.0) if lw != 0.0 else 0.0
                    v_cmd, th_cmd = proportional_law(SCALAR, lx, ly, lth, x, y, lv, K, k_s,
                                                     s_des, leader_frame=True, turn=turn)
        elif law == L_PATH:
            if motion == Motion.WAYPOINTS:
                return None
            if motion in (Motion.STRAIGHT, Motion.CIRCLE):
                v_cmd = speed
            if motion == Motion.STRAIGHT:
                th_cmd = heading
            elif motion == Motion.CIRCLE:
                w_ff = turn
        elif law == L_GOTO:
            return None
        ff = (wrap1(th_cmd - self.prev_cmd.item(0)) / self.dt if self.ff_ok[0] else 0.0) + w_ff
        self.prev_cmd[0] = th_cmd
        self.ff_ok[0] = law != L_IDLE and w_ff == 0.0
        v, w = track_law(SCALAR, th, v_cmd, th_cmd, ff, k_th, w_max, v_max, v_prev,
                         None if math.isinf(a_max) else a_max * self.dt, v_rev=v_rev)
        if law == L_IDLE:
            v = w = 0.0
        return v, w

    def _groups(self) -> tuple[NDArray[np.int64], Index, Index, Index]:
        """Each robot's law and the indices running goto, path and follow. They change
        only with the commands: cached on :attr:`revision`, because for one robot finding
        them costs more than its law."""
        if self._group_cache[0] == self.revision:
            return self._group_cache[1]
        law = self.law.copy()
        out = (law, (law == L_GOTO).nonzero()[0], (law == L_PATH).nonzero()[0],
               (law == L_FOLLOW).nonzero()[0])
        self._no_a_max = bool(np.all(np.isinf(self.a_max)))
        self._group_cache = (self.revision, out)
        return out

    def _goto(self, t: float, P: Array, g: Index, v_cmd: Array, th_cmd: Array) -> None:
        turning = self.turning[g]
        if turning.any():
            # A leg that begins with a turn in place: planned again once the robot
            # faces its heading (LNFLeg.turn_to).
            tg = g[turning]
            done = tg[np.abs(wrap(P[tg, 2] - self.turn_to[tg])) <= TURN_DONE]
            for i in done.tolist():
                leg = self._legs[i][self._leg_i[i]]
                stop = self.stop[i]
                self._set_leg(i, plan_after_turn(P[i], leg, self._planner(i)), t)
                self.stop[i] = stop  # (the first plan's arrival radius, as on a re-plan)
                self.ff_ok[i] = False  # (the command's heading jumps)
        s = np.hypot(self.tx[g] - P[g, 0], self.ty[g] - P[g, 1])
        last = self.switch[g] == 0
        for j in np.flatnonzero(~last & (s <= self.switch[g]) & ~self.turning[g]):
            i = int(g[j])
            self._leg_i[i] += 1
            self._set_leg(i, next_leg(P[i], self._legs[i], self._leg_i[i], self._planner(i)),
                          t)
        if self.replan > 0:
            # Only a last leg, and not inside the arrival zone.
            again = (last & np.isfinite(self.stop[g]) & (s > 100 * self.stop[g])
                     & (s <= self.replan * self.s0[g]))
            for j in np.flatnonzero(again):
                i = int(g[j])
                leg = plan_leg(P[i], (self.tx[i], self.ty[i]), float(self.tth[i]),
                               self._planner(i))
                stop_first = self.stop[i]
                self._set_leg(i, leg, t)
                # The arrival radius stays the first plan's: re-planning ends where
                # the line of sight would become noise.
                self.stop[i] = stop_first
        stop = self.stop[g]
        # (each leg on its own clock: the speed schedule, lnf_leg_step)
        v, th, self.lag[g], self.rate[g] = lnf_leg_step(
            P[g], np.column_stack([self.tx[g], self.ty[g]]), t, t_start=self.t0[g],
            lag=self.lag[g], rate=self.rate[g], t_last=self.tlast[g], m=self.m[g],
            a=self.a[g], c0=self.c0[g], c1=self.c1[g], v_cap=self.vcap[g],
            boost=self.boost[g], s_stop=stop)
        self.tlast[g] = t
        held = np.isinf(self.stop[g])
        v_cmd[g] = np.where(held, 0.0, v)
        th_cmd[g] = np.where(held, self.tth[g], th)
        turning = self.turning[g]
        if turning.any():
            # (the leg's clock starts when the turn ends: _set_leg, above)
            tg = g[turning]
            v_cmd[tg], th_cmd[tg] = 0.0, self.turn_to[tg]
            self.ff_ok[tg] = False
        s2 = np.hypot(self.tx[g] - P[g, 0], self.ty[g] - P[g, 1])
        self.mode[g] = np.where(held | ((self.switch[g] == 0) & (s2 <= stop)), HOLD, INIT)

    def _path(self, P: Array, pth: Index, v_cmd: Array, th_cmd: Array, w_ff: Array) -> None:
        mo = self.motion[pth]
        straight = pth[mo == Motion.STRAIGHT]
        v_cmd[straight] = self.speed[straight]
        th_cmd[straight] = self.heading[straight]
        circ = pth[mo == Motion.CIRCLE]
        v_cmd[circ] = self.speed[circ]
        w_ff[circ] = self.turn[circ]
        for i in pth[mo == Motion.WAYPOINTS]:
            wps = self._waypoints[i]
            reach = max(0.5, float(self.speed[i]) * 2 * self.dt)
            while self.wp[i] < len(wps) and math.hypot(*(wps[self.wp[i]] - P[i, :2])) <= reach:
                self.wp[i] += 1
                if self.wp[i] == len(wps) and self._loop[i]:
                    self.wp[i] = 0
            if self.wp[i] >= len(wps):
                self.mode[i] = HOLD
                continue
            d = wps[self.wp[i]] - P[i, :2]
            v_cmd[i] = self.speed[i]
            th_cmd[i] = math.atan2(d[1], d[0])

    def _follow(self, t: float, P: Array, V: Array, LP: Array, LV: Array,
                ok: NDArray[np.bool_], f: Index, v_cmd: Array, th_cmd: Array) -> None:
        # Masks over views where the index runs are contiguous (a fleet's followers
        # usually are): at 100 000 robots each gather is a pass over the fleet.
        okf = ok[_sel(f)]
        if okf.all():
            live = f
        else:
            gone = f[~okf]
            self.mode[gone] = LOST
            self.moving[gone] = self.stopped[gone] = False
            live = f[okf]
        if not len(live):
            return
        sl = _sel(live)
        back = live[self.mode[sl] == LOST]
        if len(back):
            # The leader is back: start over from init (its pose may have jumped).
            self.mode[back] = np.where(self.init[back] == Init.NONE, KEEP, INIT)
            self.planned[back] = False
            self.framed[back] = self.reached[back] = False
            self.t0[back] = t
        live = self._stop_with_leader(P, V, LP, LV, live, v_cmd, th_cmd)
        if not len(live):
            return
        sl = _sel(live)
        mode, keep = self.mode[sl], self.keep[sl]
        # "direct" keeps the slot with the approach law itself: it stays on that path.
        ini = live[(mode == INIT) | (keep == Keep.DIRECT)]
        if len(ini):
            self._follow_init(t, P, V, LP, LV, ini, v_cmd, th_cmd)
            mode = self.mode[sl]  # some were handed over to keeping
        kp = (mode == KEEP) & (keep != Keep.DIRECT)
        for code, law in ((Keep.PURSUIT, "pursuit"), (Keep.PROPORTIONAL, "proportional")):
            grp = _sel(live[kp & (keep == code)])
            if isinstance(grp, np.ndarray) and not len(grp):
                continue
            lv = LV[grp, 0]
            lw = self._lead_turn(grp, lv, LV[grp, 1], self.rng[grp])
            turning = bool(np.any(lw != 0.0))
            if law == "pursuit":
                c0, cc = -self.ang[grp], self.cos_c0[grp]
                if turning:  # a turning leader: each slot's own heading (turn_offset)
                    lim = np.maximum(np.abs(c0), C0_LIMIT)
                    c0 = np.clip(c0 + turn_offset(VECTOR, lv, lw, self.rng[grp], -c0),
                                 -lim, lim)
                    cc = np.where(lw != 0.0, np.cos(c0), cc)
                v, th = deviated_pursuit(P[grp], LP[grp], lv, c0=c0, k_s=self.k_s[grp],
                                         s_des=self.rng[grp], cos_c0=cc)
            else:
                turn = (turn_offset(VECTOR, lv, lw, self.rng[grp], 0.0) if turning
                        else 0.0)
                v, th = proportional_angle(P[grp], LP[grp], lv, K=self.K[grp],
                                           k_s=self.k_s[grp], s_des=self.rng[grp], turn=turn)
            v_cmd[grp], th_cmd[grp] = v, th

    def _lead_turn(self, grp: Index | slice, v: Array, w: Array, s_des: Array) -> Array:
        """The leader's turn rate as the keeping laws feed it forward: smoothed over
        ``TURN_SMOOTHING`` times the time the leader takes to cover the range. Fed raw,
        a follower's heading would follow its leader's every correction, scaled by range
        over speed: down a local chain each link amplified the one before. Behind a
        leader that follows too (``chain``), its change held to (v / range)^2 a second
        (the slot's heading offset then turns by about v / range a second at most) and
        its value to the turn of a circle of ``TURN_RADII`` ranges: a corner (a turn on
        a radius of centimetres) swung deviated pursuit's deviation to nearly a right
        angle while the smoothing lasted, and down a chain each swerve grew
        (docs/laws.md, "String stability"). A root's turn is its path's and is fed
        whole: capped, a global column's tail 18 m behind its root on a 30 m circle held
        its bearing 7 deg off."""
        prev = self.lead_w[grp]
        if not (w.any() or prev.any()):
            return w  # (straight leaders, nothing left of a turn: the usual case)
        speed = np.maximum(np.abs(v), REST_SPEED)
        tau = TURN_SMOOTHING * s_des / speed
        change = np.minimum(1.0, self.dt / tau) * (w - prev)
        chain = self.chain[grp] != 0.0
        chained = bool(chain.any())
        if chained:
            step = np.where(chain, self.dt * (speed / s_des) ** 2, np.inf)
            change = np.clip(change, -step, step)
        out = prev + change
        out[(w == 0.0) & (np.abs(out) < 1e-9)] = 0.0  # a turn over ends at 0
        self.lead_w[grp] = out
        if not chained:
            return out
        cap = np.where(chain, np.abs(v) / (TURN_RADII * s_des), np.inf)
        return np.clip(out, -cap, cap)

    def _lead_turn1(self, v: float, w: float, s_des: float) -> float:
        """:meth:`_lead_turn` of robot 0, in floats (the same operations)."""
        prev = self.lead_w.item(0)
        if w == 0.0 and prev == 0.0:
            return 0.0
        speed = max(abs(v), REST_SPEED)
        tau = TURN_SMOOTHING * s_des / speed
        change = min(1.0, self.dt / tau) * (w - prev)
        chain = self.chain.item(0) != 0.0
        if chain:
            step = self.dt * (speed / s_des) ** 2
            change = min(step, max(-step, change))
        out = prev + change
        if w == 0.0 and abs(out) < 1e-9:
            out = 0.0
        self.lead_w[0] = out
        if not chain:
            return out
        cap = abs(v) / (TURN_RADII * s_des)
        return min(cap, max(-cap, out))

    def _stop_with_leader(self, P: Array, V: Array, LP: Array, LV: Array, live: Index,
                          v_cmd: Array, th_cmd: Array) -> Index:
        """Followers whose leader stopped while they kept their slot stop where they are
        and face as the leader does; returns the others (``live``: followers with a
        leader heard from).

        A slot that comes to rest under a follower moving with it is one step's travel
        (v dt) behind it: the follower saw the leader stop a step late. No keeping law
        takes it back without a loop (the tracker does not reverse; the direct approach
        to a point at rest behind comes about on a circle), and in the local architecture
        each follower's turn swings its own followers' slots (range x turn), which they
        chase in turn: a 4-robot echelon kept directly travelled 13 and 32 m in loops
        after its root stopped, through each other. Deviated pursuit and proportional
        angle, for their part, hold no bearing behind a still leader. So the follower
        stops, within its handover radius of the slot and the step it drove late, until
        the leader drives on (:data:`REST_SPEED`); a leader still all along (a static
        formation, an open one) is approached as before, to within the hold radius.
        """
        sl = _sel(live)
        rest = np.abs(LV[sl, 0]) <= REST_SPEED
        keeping = self.mode[sl] == KEEP
        if not self._any_stopped and not rest.any():
            self.moving[sl] = keeping  # (a fleet under way: every step)
            return live
        stop = keeping & rest & (self.moving[sl] | self.stopped[sl])
        self.moving[sl] = keeping & ~rest
        was = self.stopped[sl]
        if stop.any():
            s = live[stop]
            new = s[~was[stop]]
            self.stop_r[new] = self.hand[new] + np.abs(V[new, 0]) * self.dt
            err = slot_error(P[s], LP[s], range_=self.rng[s], angle=self.ang[s])
            # Farther: it was not at its slot (deviated pursuit keeps the range, not the
            # slot), or its leader swung the slot off by turning: it goes on by its law.
            stop[np.flatnonzero(stop)[err > self.stop_r[s]]] = False
        elif not was.any():
            return live  # (nearly every step: nobody stops, nobody stopped)
        self.ff_ok[live[stop != was]] = False  # the commanded heading jumps
        self.stopped[sl] = stop
        self._any_stopped = bool(self.stopped.any())
        s = live[stop]
        v_cmd[s] = 0.0
        th_cmd[s] = LP[s, 2]
        return live[~stop]

    def _slot_frame(self, ini: Array, LP: Array, LV: Array) -> tuple[Array, Array]:
        """The heading of each slot's frame and its turn rate, for robots ``ini``: their
        leader's, except behind a leader that follows too (``chain``).

        There the frame turns towards the leader's heading at most
        :data:`FRAME_RATE` x ``(v_max - |v_leader|) / range``, and once the follower has
        reached its slot it follows through a lag that holds a steady turn without
        error: ``theta_f = L_x(theta_leader + x L_x2(omega_leader))``, ``L_x`` a first-order
        lag of ``x = FRAME_LAG range / |v_leader|`` and ``x2 = FRAME_TURN_LAG range /
        |v_leader|`` (a steady circle: ``L_x2(omega) = omega``, and the lag cancels), the
        turn rate fed in at most that of a circle of :data:`TURN_RADII` ranges.
        A slot rigid in its leader's frame passes the leader's sideways swing on with
        a gain of ``|1 - s range / v|``, over one at every frequency, with the leader's
        turn rate raw: a settled chain of 10 links broke into a period-2 wobble grown
        from rounding noise, and a leader still forming up, whirling at its top speed,
        swung the slot faster than any robot drives. Through the lag the gain is at most
        1.01 a link (docs/laws.md, "String stability"). A root's heading is its path's
        and is taken whole."""
        th, w = LP[ini, 2], LV[ini, 1]
        chain = self.chain[ini] != 0.0
        if not chain.any():
            return th, w
        c = ini[chain]
        lth, lw = th[chain], w[chain]
        new = ~self.framed[c]
        self.frame[c[new]] = lth[new]
        # A leader at rest turns only to face its last heading: nothing to pass on.
        reached = self.reached[c] & (np.abs(LV[c, 0]) > REST_SPEED)
        speed = np.maximum(np.abs(LV[c, 0]), FRAME_SPEED * self.v_max[c])
        x = FRAME_LAG * self.rng[c] / speed
        k = np.where(reached, np.minimum(1.0, self.dt / x), 1.0)
        k2 = np.where(reached, np.minimum(1.0, self.dt * speed / (FRAME_TURN_LAG
                                                                  * self.rng[c])), 0.0)
        # Only as much turn as a circle of TURN_RADII ranges has is fed forward (the
        # frame then leads by at most 1/TURN_RADII rad): a leader's sharp turn (forming
        # up, a corner) held in the slow lag led the frame by a third of the turn for
        # many lag times after.
        gate = speed / (TURN_RADII * self.rng[c])
        fw = np.where(reached, self.frame_w[c] + k2 * (np.clip(lw, -gate, gate)
                                                        - self.frame_w[c]), 0.0)
        room = np.maximum(self.v_max[c] - np.abs(LV[c, 0]), 0.0)
        cap = FRAME_RATE * room / self.rng[c]
        rate = np.clip(k * wrap(lth + x * fw - self.frame[c]) / self.dt, -cap, cap)
        self.frame[c] = wrap(self.frame[c] + rate * self.dt)
        self.frame_w[c] = fw
        self.framed[c] = True
        th, w = th.copy(), w.copy()
        th[chain], w[chain] = self.frame[c], rate
        return th, w

    def _follow_init(self, t: float, P: Array, V: Array, LP: Array, LV: Array, ini: Array,
                     v_cmd: Array, th_cmd: Array) -> None:
        frame, frame_rate = self._slot_frame(ini, LP, LV)
        Ps, Vs = slot_point(LP[ini], LV[ini, 0], frame_rate, range_=self.rng[ini],
                            angle=self.ang[ini], frame=frame)
        err = np.hypot(Ps[:, 0] - P[ini, 0], Ps[:, 1] - P[ini, 1])
        direct_keep = self.keep[ini] == Keep.DIRECT
        self.mode[ini[direct_keep]] = np.where(err[direct_keep] < self.hand[ini[direct_keep]],
                                               KEEP, INIT)
        self.reached[ini[direct_keep]] |= self.mode[ini[direct_keep]] == KEEP
        ready = (err < self.hand[ini]) & ~direct_keep
        if ready.any():
            hand = ini[ready]
            self.mode[hand] = KEEP
            self.framed[hand] = False
            # Behind a root the turn fed forward starts at the root's own (its path's): from
            # 0 the smoothing, slow for a far slot, let a slot on a circle drift for a minute.
            root_led = hand[self.chain[hand] == 0.0]
            self.lead_w[root_led] = LV[root_led, 1]
            # Those keep their slot from this step on.
            self._follow(t, P, V, LP, LV, np.ones(len(P), dtype=bool), hand, v_cmd, th_cmd)
            keep = ~ready
            ini, Ps, Vs, err = ini[keep], Ps[keep], Vs[keep], err[keep]
        direct = (self.init[ini] == Init.APPROACH) | (self.keep[ini] == Keep.DIRECT)
        # The fastest the slot may move (its leader's speed and turn, capped): what an
        # approach is planned on, and what a re-plan compares with.
        speed_p = np.minimum(np.abs(LV[ini, 0]) + self.rng[ini] * np.abs(LV[ini, 1]),
                             POINT_SPEED_CAP * self.v_max[ini])
        if self.replan > 0:
            due = err <= self.replan * self.s0[ini]
            if self.replan_after > 0:
                due |= t - self.t0[ini] >= self.replan_after
            # ... or where its point has slowed so that its speed budget has grown
            # BUDGET_REPLAN-fold (a leader forming up that reached its slot: planned on
            # the speed it had then, a follower would shadow it for up to replan_after).
            due |= self.v_max[ini] - speed_p >= BUDGET_REPLAN * self.budget[ini]
            again = direct & self.planned[ini] & due & (err > 2 * self.hand[ini])
            self.planned[ini[again]] = False
        todo = np.flatnonzero(~self.planned[ini])
        dn = todo[direct[todo]]
        if len(dn):
            # One vectorised plan for every robot that needs one this step (a fleet
            # starting its approach plans all of it in the first step).
            i = ini[dn]
            legs = plan_direct_many(P[i], Ps[dn], Vs[dn], v_max=self.v_max[i],
                                    omega_max=self.w_max[i], v0=V[i, 0],
                                    point_speed_max=speed_p[dn])
            self.budget[i] = self.v_max[i] - speed_p[dn]
            self.m[i] = [leg.m for leg in legs]
            self.a[i] = [leg.a for leg in legs]
            self.c0[i] = [leg.c0 for leg in legs]
            self.c1[i] = [leg.c1 for leg in legs]
            self.s0[i] = [leg.s0 for leg in legs]
        for j in todo[~direct[todo]]:
            i = int(ini[j])
            g = math.atan2(LP[i, 1] - P[i, 1], LP[i, 0] - P[i, 0])
            self.c1[i] = -(LP[i, 2] + self.ang[i])
            self.c0[i] = float(wrap(P[i, 2] - 2 * g - self.c1[i]))
            self.m[i], self.a[i] = self.pm[i], self.pa[i]
        self.t0[ini[todo]] = t
        self.planned[ini[todo]] = True
        dj = np.flatnonzero(direct)
        if len(dj):
            d = ini[dj]
            # Kept directly, once it has reached its slot, a follower closes its error
            # straight on: V = V_slot + KEEP_GAIN e, the correction at most what its
            # speed leaves (and a quarter of v_max). The LNF field attracts only from
            # behind its approach line: a follower a millimetre ahead of its slot was
            # driven further ahead at the rate m and came back round a loop.
            near = (self.keep[d] == Keep.DIRECT) & self.reached[d]
            v, th = np.empty(len(d)), np.empty(len(d))
            far = ~near
            if far.any():
                f = d[far]
                v[far], th[far] = direct_command(P[f], Ps[dj[far]], Vs[dj[far]], t - self.t0[f],
                                                 m=self.m[f], a=self.a[f], c0=self.c0[f],
                                                 c1=self.c1[f])
                # The part of that velocity along the robot's heading, the nearest a
                # unicycle that does not reverse gives now: the tracker drives at the
                # speed it is told along the heading it has, and one facing away drove
                # off backwards at speed while it turned round.
                v[far] *= np.maximum(np.cos(P[f, 2] - th[far]), 0.0)
            if near.any():
                k = d[near]
                e = (Ps[dj[near]] - P[k, :2]) * KEEP_GAIN
                vs = Vs[dj[near]]
                room = np.maximum(self.v_max[k] - np.hypot(vs[:, 0], vs[:, 1]),
                                  0.25 * self.v_max[k])
                scale = np.minimum(1.0, room / np.maximum(np.hypot(e[:, 0], e[:, 1]), 1e-300))
                vx, vy = vs[:, 0] + scale * e[:, 0], vs[:, 1] + scale * e[:, 1]
                v[near] = np.hypot(vx, vy)
                th[near] = np.where(v[near] > 1e-12, np.arctan2(vy, vx), P[k, 2])
            # At a slot at rest (its leader holding still), within HOLD_FRACTION of the
            # handover radius: hold it, facing as the leader does. The direction of a vanishing
            # error is noise, and a robot that turned with it swung every slot defined
            # in its frame (the local architecture) by range x turn: its followers
            # chased them for good. "At rest": the slot moves slower than the approach
            # would close that radius.
            r_hold = HOLD_FRACTION * self.hand[d]
            held = ((err[dj] <= r_hold)
                    & (np.hypot(Vs[dj, 0], Vs[dj, 1]) <= self.m[d] * r_hold))
            v_cmd[d] = np.where(held, 0.0, v)
            th_cmd[d] = np.where(held, LP[d, 2], th)
            # Into or out of a hold the commanded heading jumps: not a rate to feed forward.
            self.ff_ok[d[held != self.held[d]]] = False
            self.held[d] = held
        pr = ini[(self.init[ini] == Init.PRINTED) & ~direct]
        if len(pr):
            v, th = relative_command_printed(P[pr], LP[pr], t - self.t0[pr], s_des=self.rng[pr],
                                             m=self.m[pr], a=self.a[pr], c0=self.c0[pr],
                                             c1=self.c1[pr])
            v_cmd[pr], th_cmd[pr] = v, th


def _gather(idx: Index, neighbours: Sequence[Neighbours | None]
            ) -> tuple[Index, Packed, list[int]]:
    """Those of robots ``idx`` that have neighbours, their neighbours packed, and the
    rest. ``neighbours`` may pack them itself (``gather(idx)``, as the engine's do,
    without one :class:`Neighbours` per robot)."""
    gather = getattr(neighbours, "gather", None)
    if gather is not None:
        return gather(idx)  # type: ignore[no-any-return]
    keep, nbs, rest = [], [], []
    for i in idx.tolist():
        nb = neighbours[i]
        if nb is not None and len(nb.radii):
            keep.append(i)
            nbs.append(nb)
        else:
            rest.append(i)
    return np.array(keep, dtype=np.intp), pack_neighbours(nbs), rest


def _sel(idx: NDArray[np.intp]) -> NDArray[np.intp] | slice:
    """A contiguous index run as a slice: views instead of gathers for big fleets."""
    if len(idx) > 1 and idx[-1] - idx[0] + 1 == len(idx):
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx
