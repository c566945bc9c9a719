"""Collision-cone avoidance (paper §1 and §2: the pair ``(s_ib, gamma_ib)``).

For robot i and a circular obstacle or another robot b at range ``s_ib`` and
visibility angle ``gamma_ib``, with combined radius ``R = r_i + r_b``, the
collision cone is the set of relative velocities ``V_i - V_b`` whose direction
lies within ``asin(R / s_ib)`` of ``gamma_ib``: a relative velocity inside it means
the two circles will touch. Within a time horizon the commanded velocity is
deflected to the nearer cone edge plus a margin, keeping the commanded speed;
with several obstacles the admissible velocity closest to the command is
chosen among the cone edges of every threat (and a ring of headings), and if
none is admissible the robot brakes. Ties turn right (clockwise), so two robots
meeting head-on pass each other on the right.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ParameterError

__all__ = ["AvoidanceParams", "Neighbours", "collision_cone", "avoid", "safe_speed",
           "make_neighbours", "obstacle_discs", "clear_commands", "safe_speeds",
           "pack_neighbours", "Packed", "NeighbourTable", "ConeField", "heading_velocities"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Neighbours:
    """What one robot's collision cone sees: centres (K, 2), velocities (K, 2), radii (K,)."""

    centres: Array
    velocities: Array
    radii: Array


def heading_velocities(poses: Array, speeds: Array) -> Array:
    """(K, 2) velocities of unicycles at ``poses`` (K, 3) moving at forward ``speeds``
    (K,) along their headings: what another robot's cone takes them to do."""
    vel = np.empty((len(poses), 2))
    vel[:, 0] = speeds * np.cos(poses[:, 2])
    vel[:, 1] = speeds * np.sin(poses[:, 2])
    return vel


def make_neighbours(poses: ArrayLike, speeds: ArrayLike, radii: ArrayLike,
                    discs: ArrayLike) -> Neighbours:
    """Neighbours from other robots (poses (K, 3), forward speeds (K,), radii (K,)) and
    static discs ``(x, y, r)`` (M, 3)."""
    P = np.asarray(poses, dtype=float).reshape(-1, 3)
    v = np.asarray(speeds, dtype=float).reshape(-1)
    d = np.asarray(discs, dtype=float).reshape(-1, 3)
    # (np.r_ and np.column_stack cost ~20 us each here, per robot and step)
    vel = np.concatenate((heading_velocities(P, v), np.zeros((len(d), 2))))
    return Neighbours(np.concatenate((P[:, :2], d[:, :2])), vel,
                      np.concatenate((np.asarray(radii, dtype=float).reshape(-1), d[:, 2])))


def obstacle_discs(circles: ArrayLike, segments: ArrayLike) -> Array:
    """Static obstacles as discs ``(x, y, r)``: circles as they are, each segment as a
    chain of discs spaced by at most its half thickness (>= 5 cm)."""
    discs = [c for c in np.asarray(circles, dtype=float).reshape(-1, 3)]
    for x1, y1, x2, y2, r in np.asarray(segments, dtype=float).reshape(-1, 5):
        L = math.hypot(x2 - x1, y2 - y1)
        n = max(2, int(math.ceil(L / max(r, 0.05))) + 1)
        for u in np.linspace(0.0, 1.0, n):
            discs.append(np.array([x1 + u * (x2 - x1), y1 + u * (y2 - y1), max(r, 0.05)]))
    return np.array(discs, dtype=float).reshape(-1, 3)


@dataclass(frozen=True, kw_only=True)
class AvoidanceParams:
    """Collision-cone parameters.

    Attributes
    ----------
    horizon : float
        Threats that would touch later than this are ignored, s.
    margin : float
        Extra angle beyond the cone edge, rad.
    clearance : float
        Added to every combined radius, m.
    ring : int
        Extra candidate headings spread evenly around the circle.
    brake_horizon : float
        The velocity the body actually has (along its current heading, which
        lags the command) must be clear for this long, s; else it slows down.
    """

    horizon: float = 4.0
    margin: float = math.radians(5.0)
    clearance: float = 0.05
    ring: int = 36
    brake_horizon: float = 1.0

    def __post_init__(self) -> None:
        if not (self.horizon > 0 and self.margin >= 0 and self.clearance >= 0 and self.ring >= 0):
            raise ParameterError("AvoidanceParams need horizon > 0, margin, clearance, ring >= 0")


def collision_cone(rel_pos: ArrayLike, rel_vel: ArrayLike, radius: ArrayLike
                   ) -> tuple[NDArray[np.bool_], Array, Array]:
    """Cone test for relative positions ``p_b - p_i`` and velocities ``V_i - V_b``.

    Returns
    -------
    inside : ndarray of bool
        The relative velocity points into the cone (a collision ahead).
    t_hit : ndarray
        Time until the circles touch (``inf`` when they do not; 0 if they overlap).
    half_angle : ndarray
        ``asin(R / s_ib)``, rad (``pi/2`` when overlapping).

    Examples
    --------
    Head-on at 2 m/s from 5 m with R = 1: touch after 2 s.

    >>> inside, t, half = collision_cone([5.0, 0.0], [2.0, 0.0], 1.0)
    >>> bool(inside), float(t), round(float(half), 6)
    (True, 2.0, 0.201358)
    """
    d = np.asarray(rel_pos, dtype=float)
    w = np.asarray(rel_vel, dtype=float)
    R = np.asarray(radius, dtype=float)
    # Dot products by component: np.sum's dispatch costs more than the arithmetic on
    # the few threats a robot has (and a sum of two is one addition either way).
    dx, dy, wx, wy = d[..., 0], d[..., 1], w[..., 0], w[..., 1]
    s2 = dx * dx + dy * dy
    s = np.sqrt(s2)
    half = np.arcsin(np.minimum(R / np.maximum(s, 1e-300), 1.0))  # (R, s >= 0)
    dw = dx * wx + dy * wy
    ww = wx * wx + wy * wy
    disc = dw * dw - ww * (s2 - R * R)
    approaching = (dw > 0) & (disc >= 0) & (ww > 0)
    t = np.full(approaching.shape, np.inf)
    np.divide(dw - np.sqrt(np.maximum(disc, 0.0)), ww, out=t, where=approaching)
    overlap = s <= R
    t = np.where(overlap, 0.0, t)
    return approaching | overlap, t, np.where(overlap, np.pi / 2, half)


def avoid(pose: ArrayLike, v_cmd: float, theta_cmd: float, radius: float, *,
          obstacles: ArrayLike, obstacle_radii: ArrayLike,
          obstacle_vel: ArrayLike | None = None,
          params: AvoidanceParams | None = None) -> tuple[float, float, bool]:
    """Deflect one robot's command out of every collision cone within the horizon.

    Parameters
    ----------
    pose : array_like, shape (3,)
        Robot pose.
    v_cmd, theta_cmd : float
        The law's command, m/s and rad.
    radius : float
        Robot radius, m.
    obstacles : array_like, shape (K, 2)
        Obstacle (or other robots') centres, m.
    obstacle_radii : array_like, shape (K,)
        Their radii, m.
    obstacle_vel : array_like, shape (K, 2), optional
        Their velocities, m/s (static if omitted).
    params : AvoidanceParams, optional

    Returns
    -------
    v, theta, active : float, float, bool
        The command to track, and whether it was changed.

    Examples
    --------
    An obstacle dead ahead: turn right past its cone edge.

    >>> v, th, active = avoid([0.0, 0.0, 0.0], 1.0, 0.0, 0.2, obstacles=[[3.0, 0.0]],
    ...                       obstacle_radii=[0.5])
    >>> active, v, bool(th < -np.arcsin(0.75 / 3.0))
    (True, 1.0, True)
    """
    prm = params or AvoidanceParams()
    p = np.asarray(pose, dtype=float)
    obs = np.asarray(obstacles, dtype=float).reshape(-1, 2)
    if len(obs) == 0 or not v_cmd > 0:
        return float(v_cmd), float(theta_cmd), False
    vb = (np.zeros_like(obs) if obstacle_vel is None
          else np.asarray(obstacle_vel, dtype=float).reshape(-1, 2))
    R = np.asarray(obstacle_radii, dtype=float).reshape(-1) + radius + prm.clearance
    d = obs - p[None, :2]
    s = np.hypot(d[:, 0], d[:, 1])
    # Only obstacles that could be reached within the horizon matter.
    reach = s - R <= (v_cmd + np.hypot(vb[:, 0], vb[:, 1])) * prm.horizon
    d, vb, R, s = d[reach], vb[reach], R[reach], s[reach]
    if len(d) == 0:
        return float(v_cmd), float(theta_cmd), False

    def threatened(vel: Array) -> NDArray[np.bool_]:
        # Overlapping already: a velocity that still closes the range is a threat.
        return _threat(d, vb, R, vel, prm.horizon)

    want = v_cmd * np.array([math.cos(theta_cmd), math.sin(theta_cmd)])
    if not threatened(want[None])[0]:
        return float(v_cmd), float(theta_cmd), False
    gamma = np.arctan2(d[:, 1], d[:, 0])
    half = np.arcsin(np.clip(R / np.maximum(s, 1e-300), 0.0, 1.0))
    edges = np.concatenate([gamma + half + prm.margin, gamma - half - prm.margin])
    vb2 = np.concatenate([vb, vb])
    e = np.stack([np.cos(edges), np.sin(edges)], axis=-1)
    be = np.sum(vb2 * e, axis=-1)
    ring = np.linspace(-math.pi, math.pi, prm.ring, endpoint=False) + theta_cmd
    ring_e = np.stack([np.cos(ring), np.sin(ring)], axis=-1)
    parts = []
    # At the commanded speed first, then at half of it (a slower pass often fits
    # where the full-speed one does not).
    for speed in (v_cmd, 0.5 * v_cmd):
        # Robot velocity speed e(theta) with relative velocity along edge psi:
        # |vb + lam e(psi)| = speed, lam >= 0.
        disc = be * be - np.sum(vb2 * vb2, axis=-1) + speed * speed
        lam = -be + np.sqrt(np.maximum(disc, 0.0))
        ok = (disc >= 0) & (lam >= 0)
        parts += [vb2[ok] + lam[ok, None] * e[ok], speed * ring_e]
    cand = np.concatenate(parts)
    free = ~threatened(cand)
    if not free.any():
        return 0.0, float(theta_cmd), True
    cand = cand[free]
    turn = np.arctan2(cand[:, 1], cand[:, 0]) - theta_cmd
    turn = (turn + math.pi) % (2 * math.pi) - math.pi
    # Closest to the command; ties (within 1e-9) broken towards a right turn.
    cost = np.sum((cand - want) ** 2, axis=1) + 1e-9 * (turn > 0)
    best = cand[int(np.argmin(cost))]
    return float(np.hypot(*best)), float(math.atan2(best[1], best[0])), True


def _threat(d: Array, vb: Array, R: Array, vel: Array, horizon: float,
            mask: NDArray[np.bool_] | None = None) -> NDArray[np.bool_]:
    """(..., C) whether each candidate robot velocity (..., C, 2) meets a threat within
    horizon among obstacles (..., K) (those in ``mask``, if given): one robot's, or a
    batch of robots' padded to the same K.

    A threat is an obstacle whose cone the relative velocity points into with the
    circles touching within ``horizon`` (:func:`collision_cone`), or, for an obstacle
    already overlapped, any velocity that closes the range, relative or its own. The cone test is
    written out here for (C, K) pairs without the half-angle and the time itself:
    ``t <= horizon`` is ``dw - sqrt(disc) <= horizon * ww``, as ``ww > 0`` wherever
    ``dw > 0``. (Avoidance spends most of its time here: ~20 obstacles times ~200
    candidates per robot and step.)
    """
    dx, dy = d[..., None, :, 0], d[..., None, :, 1]
    s2 = dx * dx + dy * dy
    Rk = R[..., None, :]
    over = np.sqrt(s2) <= Rk
    wx = vel[..., :, 0:1] - vb[..., None, :, 0]
    wy = vel[..., :, 1:2] - vb[..., None, :, 1]
    dw = wx * dx + wy * dy
    ww = wx * wx + wy * wy
    disc = dw * dw - ww * (s2 - Rk * Rk)
    closing = dw > 0
    hit = closing & (disc >= 0) & (dw - np.sqrt(np.maximum(disc, 0.0)) <= horizon * ww)
    out = hit
    if over.any():
        # Inside an obstacle's clearance a robot does not close on it whatever the
        # obstacle does: one moving away may stop (its own pass brakes it), and two
        # robots each counting on the other's motion grazed. (Rarely anything is that
        # close: the test is made only then.)
        toward = vel[..., :, 0:1] * dx + vel[..., :, 1:2] * dy > 0
        out = np.where(over, closing | toward, hit)
    if mask is not None:
        out &= mask[..., None, :]
    return np.asarray(out.any(axis=-1))


def safe_speed(pose: ArrayLike, v: float, radius: float, *, obstacles: ArrayLike,
               obstacle_radii: ArrayLike, obstacle_vel: ArrayLike | None = None,
               params: AvoidanceParams | None = None) -> float:
    """The largest of ``v, v/2, v/4, 0`` whose motion along the *current* heading is
    clear for ``params.brake_horizon``.

    :func:`avoid` chooses a safe command, but a unicycle turns to it over time and
    meanwhile moves along its present heading; this filter keeps that motion
    from running into what the command steers around.

    Examples
    --------
    >>> safe_speed([0.0, 0.0, 0.0], 1.0, 0.25, obstacles=[[0.9, 0.0]], obstacle_radii=[0.25])
    0.25
    """
    prm = params or AvoidanceParams()
    p = np.asarray(pose, dtype=float)
    obs = np.asarray(obstacles, dtype=float).reshape(-1, 2)
    if len(obs) == 0 or not v > 0:
        return float(v)
    vb = (np.zeros_like(obs) if obstacle_vel is None
          else np.asarray(obstacle_vel, dtype=float).reshape(-1, 2))
    R = np.asarray(obstacle_radii, dtype=float).reshape(-1) + radius + prm.clearance
    d = obs - p[None, :2]
    # As in avoid: what cannot be reached within the horizon is no threat (the range
    # closes at most at v + |vb|); most of the time nothing is near.
    reach = (np.hypot(d[:, 0], d[:, 1]) - R
             <= (v + np.hypot(vb[:, 0], vb[:, 1])) * prm.brake_horizon)
    if not reach.any():
        return float(v)
    d, vb, R = d[reach], vb[reach], R[reach]
    heading = np.array([math.cos(p[2]), math.sin(p[2])])
    speeds = np.array([v, v / 2, v / 4])
    bad = _threat(d, vb, R, speeds[:, None] * heading[None], prm.brake_horizon)
    ok = np.flatnonzero(~bad)
    return float(speeds[ok[0]]) if len(ok) else 0.0


# ------------------------------------------------------------ many robots at once
# A fleet's robots each have a few dozen neighbours: one robot's tests are a dozen numpy
# calls on arrays of that size, where each call's own cost is the arithmetic's several
# times over. These run the same element-wise operations for every robot at once on
# the neighbours padded to one size, so they give avoid's and safe_speed's bits.


#: Neighbours of M robots padded to one size K: centres (M, K, 2), velocities (M, K, 2),
#: radii (M, K) and the mask of real entries (M, K).
Packed = tuple[Array, Array, Array, NDArray[np.bool_]]


def pack_neighbours(nbs: Sequence[Neighbours]) -> Packed:
    """``nbs`` as :data:`Packed`, each padded with zeros to the largest K."""
    if len(nbs) == 1:  # (the common case of a few robots moving at a time)
        nb = nbs[0]
        return (nb.centres[None], nb.velocities[None], nb.radii[None],
                np.ones((1, len(nb.radii)), dtype=bool))
    ks = np.array([len(nb.radii) for nb in nbs], dtype=np.intp)
    M, K = len(nbs), int(ks.max()) if len(nbs) else 0
    starts = np.cumsum(ks) - ks
    rows = np.repeat(np.arange(M), ks)
    cols = np.arange(int(ks.sum())) - np.repeat(starts, ks)
    C, VB, R = np.zeros((M, K, 2)), np.zeros((M, K, 2)), np.zeros((M, K))
    valid = np.zeros((M, K), dtype=bool)
    if len(rows):
        C[rows, cols] = np.concatenate([nb.centres for nb in nbs])
        VB[rows, cols] = np.concatenate([nb.velocities for nb in nbs])
        R[rows, cols] = np.concatenate([nb.radii for nb in nbs])
        valid[rows, cols] = True
    return C, VB, R, valid


@dataclass(frozen=True)
class ConeField:
    """What a fleet's collision cones may see at one step, as flat arrays: the input of
    the compiled pass (:func:`formation_lib.kernels.avoid_commands`).

    ``x, y, vx, vy, radii`` (M,) hold ``outside`` robots not of the fleet (each as large
    as the robot that sees it: their radii are not read), the fleet's N robots (in
    order, velocities along their headings), then the static discs; robot i sees the
    items within ``far`` (m) of it, except itself and the robots marked ``lost`` (N,).
    """

    poses: Array
    outside: int
    x: Array
    y: Array
    vx: Array
    vy: Array
    radii: Array
    lost: NDArray[np.bool_]
    far: float

    def arrays(self) -> tuple[Array, int, Array, Array, Array, Array, Array,
                              NDArray[np.bool_]]:
        return (self.poses, self.outside, self.x, self.y, self.vx, self.vy, self.radii,
                self.lost)


class NeighbourTable(Sequence[Neighbours | None]):
    """The neighbours of ``n`` robots at one step, as rows of one table.

    ``table()`` gives the table: centres (T, 2), velocities (T, 2) and radii (T,) of
    everything any robot may see (robots, discs). ``rows(i)`` gives the rows robot
    ``i`` sees, in its order (None: nothing known). Both are
    called when first needed, and once. The controller gathers many robots'
    neighbours at once, padded (:meth:`gather`), and takes one robot's
    :class:`Neighbours` (``table[i]``) only for a robot under a threat: a robot that
    does not move costs nothing. ``field``: the same as a :class:`ConeField`, where the
    compiled pass may take it.
    """

    def __init__(self, n: int, table: Callable[[], tuple[Array, Array, Array]],
                 rows: Callable[[int], list[int] | None], field: ConeField | None = None
                 ) -> None:
        self._n, self._make, self._rows_of = n, table, rows
        self.field = field
        self._table: tuple[Array, Array, Array] | None = None
        self._rows: dict[int, list[int] | None] = {}  # (asked twice a step: command, speed)

    def _tab(self) -> tuple[Array, Array, Array]:
        if self._table is None:
            xy, vel, rad = self._make()
            # A row of zeros at the end, to pad with.
            self._table = (np.concatenate((xy, np.zeros((1, 2)))),
                           np.concatenate((vel, np.zeros((1, 2)))),
                           np.concatenate((rad, np.zeros(1))))
        return self._table

    def rows(self, i: int) -> list[int] | None:
        """The table rows robot ``i`` sees (None: nothing known)."""
        if i not in self._rows:
            self._rows[i] = self._rows_of(i)
        return self._rows[i]

    def gather(self, idx: NDArray[np.intp]) -> tuple[NDArray[np.intp], Packed, list[int]]:
        """Robots ``idx`` that see something, their neighbours :data:`Packed` (padded
        with zeros, as :func:`pack_neighbours`), and the rest."""
        near, rows, rest = [], [], []
        for i in idx.tolist():
            r = self.rows(i)
            if r:
                near.append(i)
                rows.append(r)
            else:
                rest.append(i)
        xy, vel, rad = self._tab()
        K = max((len(r) for r in rows), default=0)
        pad = len(rad) - 1
        J = (np.array([r + [pad] * (K - len(r)) for r in rows], dtype=np.intp) if rows
             else np.zeros((0, 0), dtype=np.intp))
        return np.array(near, dtype=np.intp), (xy[J], vel[J], rad[J], J != pad), rest

    def __len__(self) -> int:
        return self._n

    @overload
    def __getitem__(self, i: int) -> Neighbours | None: ...
    @overload
    def __getitem__(self, i: slice) -> Sequence[Neighbours | None]: ...

    def __getitem__(self, i: int | slice) -> Neighbours | None | Sequence[Neighbours | None]:
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        i = int(i)
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError(i)
        r = self.rows(i)
        if r is None:
            return None
        xy, vel, rad = self._tab()
        return Neighbours(xy[r], vel[r], rad[r])


def _unit(theta: Array) -> Array:
    # math.cos, as one robot's functions take it (numpy's may differ in the last bit).
    th = theta.tolist()
    return np.array([[math.cos(a) for a in th], [math.sin(a) for a in th]]).T.reshape(-1, 2)


def _within_reach(poses: Array, v: Array, radius: Array, nbs: Packed, clearance: float,
                  horizon: float) -> tuple[Array, Array, Array, NDArray[np.bool_]]:
    """Offsets to the neighbours (M, K, 2), their velocities, the combined radii
    (M, K), and which could be reached within ``horizon`` (the range closes at most at
    ``v + |vb|``; padding never), as avoid and safe_speed work them out."""
    C, VB, Rn, valid = nbs
    R = Rn + radius[:, None] + clearance
    d = C - poses[:, None, :2]
    reach = (np.hypot(d[..., 0], d[..., 1]) - R
             <= (v[:, None] + np.hypot(VB[..., 0], VB[..., 1])) * horizon)
    reach &= valid
    return d, VB, R, reach


def clear_commands(poses: Array, v_cmd: Array, theta_cmd: Array, radius: Array,
                   nbs: Packed, params: AvoidanceParams) -> NDArray[np.bool_]:
    """For M robots, whether :func:`avoid` would leave each command ``(v_cmd,
    theta_cmd)`` as it is (no threat within the horizon); ``nbs``: their neighbours,
    :data:`Packed` (:func:`pack_neighbours`). Where it is False, call :func:`avoid` for
    the deflection."""
    if not len(poses):
        return np.ones(0, dtype=bool)
    d, VB, R, reach = _within_reach(poses, v_cmd, radius, nbs, params.clearance,
                                    params.horizon)
    want = v_cmd[:, None] * _unit(theta_cmd)
    threat = _threat(d, VB, R, want[:, None, :], params.horizon, reach)[:, 0]
    return np.asarray(~(threat & (v_cmd > 0)))


def safe_speeds(poses: Array, v: Array, radius: Array, nbs: Packed,
                params: AvoidanceParams) -> Array:
    """:func:`safe_speed` of M robots at once (``nbs`` as in :func:`clear_commands`)."""
    out = np.array(v, dtype=float)
    if not len(poses):
        return out
    d, VB, R, reach = _within_reach(poses, out, radius, nbs, params.clearance,
                                    params.brake_horizon)
    go = np.flatnonzero(reach.any(axis=1) & (out > 0))
    if not len(go):
        return out
    vg = out[go]
    speeds = np.stack([vg, vg / 2, vg / 4], axis=1)  # (exact: halving is)
    cand = speeds[:, :, None] * _unit(poses[go, 2])[:, None, :]
    bad = _threat(d[go], VB[go], R[go], cand, params.brake_horizon, reach[go])
    first = np.argmin(bad, axis=1)
    out[go] = np.where(bad.all(axis=1), 0.0, speeds[np.arange(len(go)), first])
    return out
