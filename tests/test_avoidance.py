"""Collision-cone avoidance: the cone itself, a head-on swap, an obstacle field."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from formation_lib import (
    LNFExecutor,
    PlannerParams,
    TrackerParams,
    plan_lnf,
    plan_lnf_many,
    track,
    unicycle_step,
    wrap,
)
from formation_lib.avoidance import AvoidanceParams, avoid, collision_cone

TRK = TrackerParams(v_max=1.0, omega_max=2.0)
PLN = PlannerParams(v_max=1.0, omega_max=2.0)


@given(s=st.floats(1.5, 20), R=st.floats(0.1, 1.0), off=st.floats(-1.5, 1.5),
       speed=st.floats(0.1, 3))
def test_cone_matches_closest_approach(s: float, R: float, off: float, speed: float) -> None:
    # Obstacle at (s, 0); relative velocity at angle `off` to the line of sight.
    d = np.array([s, 0.0])
    w = speed * np.array([np.cos(off), np.sin(off)])
    inside, t, half = collision_cone(d, w, R)
    assert_allclose(half, np.arcsin(R / s))
    # Closest approach of the straight relative motion decides it.
    tc = max(float(d @ w) / float(w @ w), 0.0)
    miss = np.hypot(*(d - w * tc))
    if abs(miss - R) > 1e-9:
        assert bool(inside) == (miss < R and tc > 0)
    if inside:
        assert_allclose(np.hypot(*(d - w * t)), R, rtol=1e-9)  # they touch at t_hit


def _threat_by_cone(d: np.ndarray, vb: np.ndarray, R: np.ndarray, vel: np.ndarray,
                    horizon: float) -> np.ndarray:
    """The threat test spelled with :func:`collision_cone`, as avoidance first had it;
    inside an obstacle's clearance, closing on it by the robot's own velocity too."""
    s = np.hypot(d[:, 0], d[:, 1])
    rel = vel[:, None, :] - vb[None, :, :]
    inside, t, _ = collision_cone(d[None], rel, R[None, :])
    closing = np.sum(rel * d[None], axis=-1) > 0
    toward = np.sum(vel[:, None, :] * d[None], axis=-1) > 0
    over = s[None, :] <= R[None, :]
    return ((inside & (t <= horizon) & ~over) | (over & (closing | toward))).any(axis=1)


coords = st.floats(-6, 6, allow_nan=False)


@given(obs=st.lists(st.tuples(coords, coords, st.floats(0.05, 2.5), coords, coords),
                    min_size=1, max_size=8),
       cand=st.lists(st.tuples(coords, coords), min_size=1, max_size=30),
       static=st.booleans(), horizon=st.floats(0.1, 10))
def test_threat_test_is_the_collision_cone(obs: list[tuple[float, ...]],
                                           cand: list[tuple[float, float]], static: bool,
                                           horizon: float) -> None:
    from formation_lib.avoidance import _threat

    o = np.array(obs)
    d, R = o[:, :2], o[:, 2]
    vb = np.zeros_like(d) if static else o[:, 3:5] / 3
    vel = np.array(cand) / 2
    np.testing.assert_array_equal(_threat(d, vb, R, vel, horizon),
                                  _threat_by_cone(d, vb, R, vel, horizon))


robot_pose = st.tuples(coords, coords, st.floats(-3.2, 3.2))
neigh = st.lists(st.tuples(coords, coords, st.floats(0.05, 1.5), coords, coords),
                 min_size=0, max_size=7)


@given(robots=st.lists(st.tuples(robot_pose, st.floats(0.0, 2.0), st.floats(-3.2, 3.2),
                                 st.floats(0.1, 0.5), neigh), min_size=1, max_size=6),
       horizon=st.floats(0.5, 6.0), brake=st.floats(0.2, 2.0))
def test_many_robots_at_once_decide_as_each_alone(robots: list[Any], horizon: float,
                                                 brake: float) -> None:
    from formation_lib.avoidance import (
        Neighbours,
        clear_commands,
        pack_neighbours,
        safe_speed,
        safe_speeds,
    )

    prm = AvoidanceParams(horizon=horizon, brake_horizon=brake)
    P = np.array([r[0] for r in robots])
    v = np.array([r[1] for r in robots])
    th = np.array([r[2] for r in robots])
    rad = np.array([r[3] for r in robots])
    nbs = [Neighbours(np.array(n).reshape(-1, 5)[:, :2], np.array(n).reshape(-1, 5)[:, 3:5] / 4,
                      np.array(n).reshape(-1, 5)[:, 2]) for *_, n in robots]
    packed = pack_neighbours(nbs)
    clear = clear_commands(P, v, th, rad, packed, prm)
    speeds = safe_speeds(P, v, rad, packed, prm)
    for i, nb in enumerate(nbs):
        kw: dict[str, Any] = {"obstacles": nb.centres, "obstacle_radii": nb.radii,
              "obstacle_vel": nb.velocities, "params": prm}
        v_i, th_i, hit = avoid(P[i], float(v[i]), float(th[i]), float(rad[i]), **kw)
        assert bool(clear[i]) == (not hit and (v_i, th_i) == (float(v[i]), float(th[i])))
        assert speeds[i] == safe_speed(P[i], float(v[i]), float(rad[i]), **kw)


@pytest.mark.parametrize("horizon,brake", [(4.0, 1.0), (1.0, 3.0)])
def test_a_crowd_at_once_decides_as_each_alone(horizon: float, brake: float) -> None:
    # Many random robots, so that the rare branches come up: threats just inside the
    # horizon, the half and the quarter speed.
    from formation_lib.avoidance import (
        Neighbours,
        clear_commands,
        pack_neighbours,
        safe_speed,
        safe_speeds,
    )

    rng = np.random.default_rng(7)
    M = 1500
    P = np.c_[rng.uniform(-6, 6, (M, 2)), rng.uniform(-3.2, 3.2, M)]
    v, th, rad = rng.uniform(0, 2, M), rng.uniform(-3.2, 3.2, M), rng.uniform(0.1, 0.5, M)
    v[:50] = 0.0
    nbs = [Neighbours(rng.uniform(-6, 6, (k, 2)), rng.uniform(-1, 1, (k, 2)),
                      rng.uniform(0.05, 1.5, k)) for k in rng.integers(0, 9, M)]
    prm = AvoidanceParams(horizon=horizon, brake_horizon=brake)
    packed = pack_neighbours(nbs)
    clear = clear_commands(P, v, th, rad, packed, prm)
    speeds = safe_speeds(P, v, rad, packed, prm)
    hits, slow = [], []
    for i, nb in enumerate(nbs):
        kw: dict[str, Any] = {"obstacles": nb.centres, "obstacle_radii": nb.radii,
              "obstacle_vel": nb.velocities, "params": prm}
        hits.append(avoid(P[i], float(v[i]), float(th[i]), float(rad[i]), **kw)[2])
        slow.append(safe_speed(P[i], float(v[i]), float(rad[i]), **kw))
    np.testing.assert_array_equal(clear, ~np.array(hits))
    np.testing.assert_array_equal(speeds, slow)
    got = np.array(slow)
    assert 0 < sum(hits) < M and (got == v / 4).any() and (got == v / 2).any()


def test_static_obstacle_dead_ahead_is_deflected_to_cone_edge() -> None:
    p = AvoidanceParams(margin=0.1, clearance=0.0)
    v, th, active = avoid([0.0, 0.0, 0.0], 1.0, 0.0, 0.2, obstacles=[[3.0, 0.0]],
                          obstacle_radii=[0.5], params=p)
    assert active and v == 1.0
    assert_allclose(th, -(np.arcsin(0.7 / 3.0) + 0.1), atol=1e-12)  # right edge + margin
    # Out of the horizon, nothing happens.
    v, th, active = avoid([0.0, 0.0, 0.0], 1.0, 0.0, 0.2, obstacles=[[30.0, 0.0]],
                          obstacle_radii=[0.5], params=p)
    assert not active and th == 0.0


def _drive(P: np.ndarray, goals: np.ndarray, headings: np.ndarray, radius: float,
           obstacles: np.ndarray, obstacle_radii: np.ndarray, dt: float = 0.05
           ) -> tuple[np.ndarray, float]:
    """Every robot runs its LNF plan through `avoid`, the others as moving obstacles."""
    plans = plan_lnf_many(P, goals, headings, PLN)
    ex = LNFExecutor(plans)
    n = len(P)
    v = np.zeros(n)
    clearance = np.inf
    t = 0.0
    while t < 1.3 * max(p.duration for p in plans):
        vc, thc = ex.command(P, t)
        vv = np.zeros(n)
        ww = np.zeros(n)
        vel = v[:, None] * np.c_[np.cos(P[:, 2]), np.sin(P[:, 2])]
        for i in range(n):
            o = np.arange(n) != i
            obs = np.r_[P[o, :2], obstacles]
            rad = np.r_[np.full(n - 1, radius), obstacle_radii]
            ovel = np.r_[vel[o], np.zeros_like(obstacles)]
            av, ath, _ = avoid(P[i], float(min(vc[i], TRK.v_max)), float(thc[i]), radius,
                               obstacles=obs, obstacle_radii=rad, obstacle_vel=ovel)
            vv[i], ww[i] = track(P[i, 2], av, ath, TRK)
        P = unicycle_step(P, vv, ww, dt)
        v = vv
        t += dt
        gaps = [np.hypot(*(obstacles - P[i, :2]).T) - obstacle_radii - radius
                for i in range(n) if len(obstacles)]
        for i in range(n):
            for j in range(i + 1, n):
                gaps.append(np.atleast_1d(np.hypot(*(P[i, :2] - P[j, :2])) - 2 * radius))
        if gaps:
            clearance = min(clearance, float(np.min(np.concatenate(gaps))))
    return P, clearance


def test_head_on_swap_passes_without_contact() -> None:
    P = np.array([[-5.0, 0.0, 0.0], [5.0, 0.0, np.pi]])
    goals = np.array([[5.0, 0.0], [-5.0, 0.0]])
    final, clearance = _drive(P, goals, np.array([0.0, np.pi]), 0.3, np.empty((0, 2)),
                              np.empty(0))
    assert clearance >= 0.0  # distance >= r_i + r_b throughout
    s = np.hypot(*(goals - final[:, :2]).T)
    assert np.all(s <= 1e-3 * 10 + 1e-3)
    assert np.all(np.degrees(np.abs(wrap(final[:, 2] - [0.0, np.pi]))) <= 0.5)


def _field(seed: int = 5) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    obs: list[np.ndarray] = []
    rad: list[float] = []
    while len(obs) < 25:
        c = rng.uniform([-8, -5], [8, 5])
        r = rng.uniform(0.3, 0.9)
        if all(np.hypot(*(c - o)) > r + q + 1.0 for o, q in zip(obs, rad, strict=True)):
            obs.append(c)
            rad.append(r)
    return np.array(obs), np.array(rad)


@pytest.mark.parametrize("start,goal", [([-12.0, 0.0, 0.0], [12.0, 0.0]),
                                        ([0.0, -9.0, 1.57], [1.0, 9.0])])
def test_crossing_an_obstacle_field(start: list[float], goal: list[float]) -> None:
    obs, rad = _field()
    P = np.array([start])
    g = np.array([goal])
    heading = np.arctan2(g[0, 1] - start[1], g[0, 0] - start[0])
    # Without avoidance the straight-ish LNF path would hit something.
    plan = plan_lnf(P[0], g[0], heading, PLN)
    assert plan.excursion < 1.5
    final, clearance = _drive(P, g, np.array([heading]), 0.3, obs, rad)
    assert clearance >= 0.0
    s0 = np.hypot(*(g[0] - P[0, :2]))
    assert np.hypot(*(g[0] - final[0, :2])) <= 1e-3 * s0 + 1e-3


def test_crossing_without_avoidance_would_collide() -> None:
    # The field is a real test: the undeflected LNF path touches an obstacle.
    obs, rad = _field()
    P = np.array([[-12.0, 0.0, 0.0]])
    g = np.array([12.0, 0.0])
    plan = plan_lnf(P[0], g, 0.0, PLN)
    ex = LNFExecutor([plan])
    t, worst = 0.0, np.inf
    while t < plan.duration:
        vc, thc = ex.command(P, t)
        v, w = track(P[:, 2], vc, thc, TRK)
        P = unicycle_step(P, v, w, 0.05)
        t += 0.05
        worst = min(worst, float(np.min(np.hypot(*(obs - P[0, :2]).T) - rad - 0.3)))
    assert worst < 0.0


def test_no_neighbours_at_all_packs_empty_and_changes_nothing() -> None:
    from formation_lib.avoidance import Neighbours, clear_commands, pack_neighbours, safe_speeds
    from formation_lib.controller import FleetController

    assert [a.shape for a in pack_neighbours([])] == [(0, 0, 2), (0, 0, 2), (0, 0), (0, 0)]
    empty = Neighbours(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))
    P, v = np.zeros((2, 3)), np.array([1.0, 0.5])
    prm = AvoidanceParams()
    both = pack_neighbours([empty, empty])
    assert clear_commands(P, v, np.zeros(2), np.full(2, 0.25), both, prm).all()
    np.testing.assert_array_equal(safe_speeds(P, v, np.full(2, 0.25), both, prm), v)
    # A controller whose moving robots have no one near (as a robot process alone).
    ctrl = FleetController(2, TRK, 0.05, avoidance=prm)
    ctrl.set_command(0, _goto((5.0, 0.0, 0.0)), P[0], 0.0)
    ctrl.set_command(1, _goto((0.0, 5.0, 0.0)), P[1], 0.0)
    plain = FleetController(2, TRK, 0.05)
    plain.set_command(0, _goto((5.0, 0.0, 0.0)), P[0], 0.0)
    plain.set_command(1, _goto((0.0, 5.0, 0.0)), P[1], 0.0)
    args = (0.0, P, np.zeros((2, 2)), P, np.zeros((2, 2)), np.zeros(2, dtype=bool))
    v1, w1 = ctrl.step(*args, [empty, None])
    v0, w0 = plain.step(*args)
    np.testing.assert_array_equal(v1, v0)
    np.testing.assert_array_equal(w1, w0)
    assert v1.max() > 0 and not ctrl.avoided.any()


def _goto(target: tuple[float, float, float]) -> Any:
    from formation_lib.commands import Command

    return Command(law="goto", target=target)


def test_inside_the_clearance_a_robot_does_not_close_on_one_moving_away() -> None:
    # Two robots 0.52 m apart (radii 0.25, clearance 0.05): the one ahead drives away at
    # the speed the one behind asks for. Counting on that motion, the one behind closed
    # in at full speed, and when the one ahead braked for something of its own they
    # touched (a 50-robot column with avoidance, in pymunk). Inside the clearance it
    # does not close on it; backing off or driving clear is free.
    from formation_lib.avoidance import safe_speed

    args: dict[str, Any] = dict(obstacles=[[0.52, 0.0]], obstacle_radii=[0.25],
                                obstacle_vel=[[1.0, 0.0]])
    assert safe_speed([0.0, 0.0, 0.0], 1.0, 0.25, **args) == 0.0
    assert safe_speed([0.0, 0.0, math.pi], 1.0, 0.25, **args) == 1.0
    assert safe_speed([0.0, 0.0, 0.6 * math.pi], 1.0, 0.25, **args) == 1.0
    # Outside it, a neighbour moving away at that speed is no threat, as before.
    far = dict(args, obstacles=[[0.6, 0.0]])
    assert safe_speed([0.0, 0.0, 0.0], 1.0, 0.25, **far) == 1.0
