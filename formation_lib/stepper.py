"""One step of a fleet: its laws and its bodies, for the engine and a robot host alike.

At step k each robot takes its leader's pose and ``(v, omega)`` of step k-1, and
what its collision cone sees, runs its law on the state of step k-1 and moves its
body by ``dt``. :class:`FleetStepper` is that step, and the only copy of it: the
in-process engine (:class:`formation_lib.engine.Simulation`) and a robot process
(:class:`services.robot.Host`) differ only in where the leaders' states come from
(a :class:`Leaders`: an index into the same fleet, or poses off the wire) and in
which robots outside the fleet are near (an :class:`Outside`).

A robot alone in a kinematic world, without a collision cone - a robot process's
usual case - is stepped in Python floats (``FleetController.step1`` and
``World.step1``): the same numbers without numpy's per-call costs. That lane is
internal; :meth:`FleetStepper.step` takes it when it applies.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import kernels
from .avoidance import (
    AvoidanceParams,
    ConeField,
    NeighbourTable,
    heading_velocities,
    obstacle_discs,
)
from .controller import LOST, FleetController

__all__ = ["FleetStepper", "Leaders", "IndexedLeaders", "Outside", "Physics",
           "LeaderState", "LeaderInputs", "neighbour_table", "reach"]

Array = NDArray[np.float64]

#: One leader's state as a step takes it: ``(x, y, theta, v, omega)``, m, rad, m/s, rad/s.
LeaderState = tuple[float, float, float, float, float]
#: Every robot's leader pose ``(N, 3)``, velocity ``(N, 2)`` and presence ``(N,)``.
LeaderInputs = tuple[Array, Array, NDArray[np.bool_]]

#: Above this many distance pairs a step finds its neighbours with a KD-tree; below,
#: with one dense pass (no tree to build, and no scipy to import in a robot process).
DENSE_PAIRS = 2_000


class Physics(Protocol):
    """The bodies a stepper drives: :class:`formation_lib.body.World`, or the vector
    engine's plain unicycles."""

    @property
    def lone(self) -> bool:
        """One body alone, stepped by :meth:`pose1` and :meth:`step1` in floats."""
        ...

    def poses(self) -> Array: ...

    def step(self, v: ArrayLike, omega: ArrayLike, dt: float) -> None: ...

    def pose1(self) -> tuple[float, float, float]: ...

    def step1(self, v: float, omega: float, dt: float) -> None: ...


class Leaders(Protocol):
    """Where a step's leader states come from."""

    def one(self) -> LeaderState | None:
        """The first robot's leader state (None: none to use); asked only on the float
        lane, where nothing else is."""
        ...

    def arrays(self, P: Array, vel: Array) -> LeaderInputs:
        """Every robot's leader state, given the poses ``P`` and velocities ``vel`` of
        step k-1."""
        ...


class IndexedLeaders:
    """Leaders within the fleet itself, by index (-1: none), as the engine has them."""

    def __init__(self, index: NDArray[np.int64]) -> None:
        self.index = index

    def one(self) -> LeaderState | None:
        return None  # a lone robot's only possible leader is itself: it has none

    def arrays(self, P: Array, vel: Array) -> LeaderInputs:
        # Where there is no leader these rows are unused (ok is False there). np.take:
        # the same rows as P[idx], several times faster on large fleets.
        src = np.maximum(self.index, 0)
        return (np.take(P, src, axis=0), np.take(vel, src, axis=0), self.index >= 0)


@dataclass(frozen=True)
class Outside:
    """Robots near the fleet but not in it (a host's view of other processes): poses
    ``(M, 3)`` and forward speeds ``(M,)``. Their size is unknown, so each is taken to be
    of the size of the robot that considers it."""

    poses: Array
    speeds: Array

    @staticmethod
    def none() -> Outside:
        return Outside(np.zeros((0, 3)), np.zeros(0))


def reach(v_max: Array, horizon: float) -> float:
    """How far a step looks for neighbours, m: two of the fastest robots closing head-on
    for the avoidance horizon, and 2 m more. A robot's cone tests only what it can reach
    within the horizon anyway; this bounds the search.

    >>> reach(np.array([0.5, 1.0]), 4.0)
    10.0
    """
    return float(v_max.max(initial=0.0)) * 2 * horizon + 2


def neighbour_table(P: Array, v: Array, radius: Array, v_max: Array, modes: NDArray[np.int64],
                    avoidance: AvoidanceParams, discs: Array,
                    outside: Outside | None = None) -> NeighbourTable:
    """What each robot's collision cone considers, as rows of one table.

    Rows, in this order: the outside robots (once for each radius among the fleet's,
    see :class:`Outside`), the fleet's robots, the static discs. Robot ``i`` sees those
    within :func:`reach` of it, except itself and fleet robots in ``lost`` mode (their
    poses are not to be relied on, as those of outside robots that say ``lost`` are not).

    Parameters
    ----------
    P : (N, 3)
        The fleet's poses at step k-1.
    v : (N,)
        Their forward speeds over step k-1, m/s.
    radius, v_max : (N,)
        m, m/s.
    modes : (N,)
        Controller modes (:data:`formation_lib.controller.MODES` indices).
    avoidance : AvoidanceParams
    discs : (K, 3)
        Static discs ``(x, y, r)`` (:func:`formation_lib.avoidance.obstacle_discs`).
    outside : Outside, optional
    """
    out = Outside.none() if outside is None else outside
    Q, qv = out.poses.reshape(-1, 3), out.speeds.reshape(-1)
    n, nq, nd = len(P), len(Q), len(discs)
    sizes = sorted(set(radius.tolist())) if nq else []
    block = {r: b * nq for b, r in enumerate(sizes)}
    at_p = len(sizes) * nq
    at_d = at_p + n
    far = reach(v_max, avoidance.horizon)
    lost = np.flatnonzero(modes == LOST)
    near: list[tuple[_Near, _Near, _Near]] = []

    def nears() -> tuple[_Near, _Near, _Near]:
        # On the first row asked for: the compiled pass needs none of them.
        if not near:
            near.append(_near_dense(P, Q, discs, far, lost) if n * (n + nq + nd) <= DENSE_PAIRS
                        else _near_tree(P, Q, discs, far, lost))
        return near[0]

    vel: list[tuple[Array, Array]] = []

    def velocities() -> tuple[Array, Array]:
        # (Once: the compiled field and the rows' table both take them.)
        if not vel:
            vel.append((heading_velocities(Q, qv), heading_velocities(P, v)))
        return vel[0]

    def table() -> tuple[Array, Array, Array]:
        vq, vp = velocities()
        return (np.concatenate([Q[:, :2]] * len(sizes) + [P[:, :2], discs[:, :2]]),
                np.concatenate([vq] * len(sizes) + [vp, np.zeros((nd, 2))]),
                np.concatenate([np.full(nq, r) for r in sizes] + [radius, discs[:, 2]]))

    def rows(k: int) -> list[int]:
        near_q, near_p, near_d = nears()
        b = block.get(float(radius[k]), 0)
        return ([b + q for q in near_q(k)] + [at_p + j for j in near_p(k)]
                + [at_d + d for d in near_d(k)])

    field = None
    if kernels.enabled(n, kernels.MIN_CONES):
        vq, vp = velocities()
        field = ConeField(P, nq, np.concatenate([Q[:, 0], P[:, 0], discs[:, 0]]),
                          np.concatenate([Q[:, 1], P[:, 1], discs[:, 1]]),
                          np.concatenate([vq[:, 0], vp[:, 0], np.zeros(nd)]),
                          np.concatenate([vq[:, 1], vp[:, 1], np.zeros(nd)]),
                          np.concatenate([np.zeros(nq), radius, discs[:, 2]]), modes == LOST,
                          far)
    return NeighbourTable(n, table, rows, field)


_Near = Callable[[int], list[int]]


def _near_dense(P: Array, Q: Array, discs: Array, far: float, lost: NDArray[np.intp]
                ) -> tuple[_Near, _Near, _Near]:
    # One distance pass for every pair: a host's few robots, a small engine. A robot
    # itself and the lost ones are out of reach of everyone.
    dq = np.hypot(Q[None, :, 0] - P[:, None, 0], Q[None, :, 1] - P[:, None, 1])
    dp = np.hypot(P[None, :, 0] - P[:, None, 0], P[None, :, 1] - P[:, None, 1])
    np.fill_diagonal(dp, np.inf)
    dp[:, lost] = np.inf
    dd = np.hypot(discs[None, :, 0] - P[:, None, 0], discs[None, :, 1] - P[:, None, 1])

    def of(d: Array) -> _Near:
        return lambda k: np.flatnonzero(d[k] <= far).tolist()

    return of(dq), of(dp), of(dd)


def _near_tree(P: Array, Q: Array, discs: Array, far: float, lost: NDArray[np.intp]
               ) -> tuple[_Near, _Near, _Near]:
    # Many robots: O(N log N), one query for all of them (a query each costs more than
    # the cone tests). Each row sorted, as the dense pass gives it.
    from scipy.spatial import cKDTree

    xy = P[:, :2]

    def hits(pts: Array) -> list[list[int]]:
        if not len(pts) or not len(xy):
            return [[] for _ in range(len(xy))]
        return list(cKDTree(pts[:, :2]).query_ball_point(xy, far, return_sorted=True))

    hq, hp, hd = hits(Q), hits(P), hits(discs)
    gone = set(lost.tolist())

    def mates(k: int) -> list[int]:
        return [j for j in hp[k] if j != k and j not in gone]

    return hq.__getitem__, mates, hd.__getitem__


class FleetStepper:
    """The laws and the bodies of a fleet, stepped together.

    Parameters
    ----------
    ctrl : FleetController
    physics : Physics
    avoidance : AvoidanceParams, optional
        Collision-cone avoidance (None: off).
    circles, segments : array_like, optional
        Static obstacles ``(x, y, r)`` and ``(x1, y1, x2, y2, r)`` the cones see.
    on_failure : callable, optional
        Called with the exception when a control step raises. Given, the robots hold
        still for that step (zero inputs, :attr:`failed` True) and the next step tries
        again - a robot process must not end on a bug; None (the engine): it raises.

    Attributes
    ----------
    vel : ndarray (N, 2)
        The ``(v, omega)`` applied over the last step, m/s and rad/s.
    failed : bool
        The last control step raised (see ``on_failure``).
    """

    def __init__(self, ctrl: FleetController, physics: Physics, *,
                 avoidance: AvoidanceParams | None = None, circles: ArrayLike | None = None,
                 segments: ArrayLike | None = None,
                 on_failure: Callable[[Exception], None] | None = None) -> None:
        self.ctrl = ctrl
        self.physics = physics
        self.avoidance = avoidance
        self.discs = obstacle_discs(np.zeros((0, 3)) if circles is None else circles,
                                    np.zeros((0, 5)) if segments is None else segments)
        self.on_failure = on_failure
        self.vel = np.zeros((ctrl.n, 2))
        self.failed = False
        self._lone = self._is_lone()

    @property
    def dt(self) -> float:
        """The step, s."""
        return self.ctrl.dt

    @dt.setter
    def dt(self, dt: float) -> None:
        self.ctrl.dt = dt

    @property
    def lone(self) -> bool:
        """One robot, alone in a kinematic world, without a collision cone."""
        return self._lone

    def _is_lone(self) -> bool:
        # (Read once a step: kept until the fleet grows. Without a cone no ghosts come.)
        return self.ctrl.n == 1 and self.avoidance is None and self.physics.lone

    def grew(self) -> None:
        """A robot was added to the controller and the physics: it starts at rest."""
        self.vel = np.concatenate((self.vel, np.zeros((self.ctrl.n - len(self.vel), 2))))
        self._lone = self._is_lone()

    def neighbours(self, P: Array, outside: Outside | None = None) -> NeighbourTable:
        """:func:`neighbour_table` of the fleet at poses ``P``."""
        assert self.avoidance is not None
        c = self.ctrl
        return neighbour_table(P, self.vel[:, 0], c.radius, c.v_max, c.mode, self.avoidance,
                               self.discs, outside)

    def step(self, t: float, leaders: Leaders, *, P: Array | None = None,
             outside: Outside | None = None) -> bool:
        """Step every robot once, from the state of step k-1 at time ``t`` (s).

        ``P``: the poses now, if read already; ``outside``: robots outside the fleet
        for the collision cones. Returns whether the first robot had a leader state
        to use.
        """
        if self._lone:
            lead = leaders.one()
            if self._step1(t, lead):
                return lead is not None
        if P is None:
            P = self.physics.poses()
        LP, LV, ok = leaders.arrays(P, self.vel)
        nb = self.neighbours(P, outside) if self.avoidance is not None else None
        try:
            v, w = self.ctrl.step(t, P, self.vel, LP, LV, ok, nb)
            self.failed = False
        except Exception as exc:
            if self.on_failure is None:
                raise
            self._failed(exc)
            v = w = np.zeros(self.ctrl.n)
        self.physics.step(v, w, self.dt)
        vel = np.empty((len(v), 2))
        vel[:, 0], vel[:, 1] = v, w  # (np.column_stack: a dispatcher and copies, per step)
        self.vel = vel
        return bool(ok[0]) if len(ok) else False

    def _failed(self, exc: Exception) -> None:
        self.failed = True
        assert self.on_failure is not None
        self.on_failure(exc)

    def _step1(self, t: float, lead: LeaderState | None) -> bool:
        # The float lane; False, with nothing changed, where the general path is needed
        # (FleetController.step1 says when).
        try:
            out = self.ctrl.step1(t, self.physics.pose1(), self.vel.item(0), lead)
            if out is None:
                return False
            self.failed = False
        except Exception as exc:
            if self.on_failure is None:
                raise
            self._failed(exc)
            out = (0.0, 0.0)
        self.physics.step1(out[0], out[1], self.dt)
        self.vel[0] = out
        return True
