"""Mobile initialization: direct approach (eqs. 17-18) and relative approach (19-20)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from closedloop import run
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_lib import ParameterError, TrackerParams, lnf_constants, track, unicycle_step
from formation_lib.approach import (
    direct_command,
    plan_direct,
    plan_direct_many,
    relative_command,
    relative_command_printed,
    slot_error,
    slot_point,
)
from formation_lib.pursuit import deviated_pursuit

TRK = TrackerParams(v_max=1.5, omega_max=2.0)


def _straight(t: float) -> tuple[np.ndarray, np.ndarray]:
    V = np.array([0.6, 0.2])
    return np.array([2.0, 5.0]) + V * t, V


def _circle(t: float) -> tuple[np.ndarray, np.ndarray]:
    R, w = 4.0, 0.15
    return (R * np.array([np.cos(w * t), np.sin(w * t)]),
            R * w * np.array([-np.sin(w * t), np.cos(w * t)]))


@pytest.mark.parametrize("point", [_straight, _circle], ids=["straight", "circle"])
def test_direct_approach_converges_to_moving_point(point) -> None:  # type: ignore[no-untyped-def]
    pose = np.array([0.0, -6.0, 1.0])
    P0, V0 = point(0.0)
    leg = plan_direct(pose, P0, V0, v_max=TRK.v_max, omega_max=TRK.omega_max,
                      point_speed_max=float(np.hypot(*V0)))

    def law(X: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        P, V = point(t)
        return direct_command(X, P, V, t, m=leg.m, a=leg.a, c0=leg.c0, c1=leg.c1)

    r = run(law, pose, TRK, 1.5 * leg.duration, 0.05, feedforward=True)
    err = np.array([np.hypot(*(point(t)[0] - p[0, :2])) for t, p in zip(r.t, r.poses,
                                                                          strict=True)])
    assert err[-1] <= 1e-3 * leg.s0 + 1e-3
    assert r.v.max() <= TRK.v_max
    # It got there by approaching, not by luck at the end: the error shrinks.
    assert err[len(err) // 2] < 0.2 * err[0]


def test_direct_approach_requires_a_faster_robot() -> None:
    with pytest.raises(ParameterError, match="faster than the point"):
        plan_direct([0.0, 0.0, 0.0], [5.0, 0.0], [1.5, 0.0], v_max=1.5, omega_max=2.0)


def test_direct_approach_with_still_point_is_static_lnf() -> None:
    from formation_lib import lnf_command

    pose = np.array([1.0, 2.0, 0.3])
    v1, t1 = direct_command(pose, [4.0, -1.0], [0.0, 0.0], 0.7, m=0.2, a=1.0, c0=0.4, c1=-0.2)
    v2, t2 = lnf_command(pose, [4.0, -1.0], 0.7, m=0.2, a=1.0, c0=0.4, c1=-0.2)
    np.testing.assert_allclose(np.array([v1, np.cos(t1 - t2)]), [float(v2), 1.0], atol=1e-12)


def _leader_straight(t: float) -> tuple[np.ndarray, float, float]:
    return np.array([0.8 * t, 0.0, 0.0]), 0.8, 0.0


def _leader_circle(t: float) -> tuple[np.ndarray, float, float]:
    R, w = 6.0, 0.1
    return np.array([R * np.sin(w * t), R - R * np.cos(w * t), w * t]), R * w, w


@pytest.mark.parametrize("leader", [_leader_straight, _leader_circle],
                         ids=["straight", "circle"])
def test_relative_approach_reaches_slot_of_moving_leader(leader) -> None:  # type: ignore[no-untyped-def]
    rng_, ang = 2.0, 0.5
    pose = np.array([-4.0, 3.0, -1.0])
    L0, v0, w0 = leader(0.0)
    P0, V0 = slot_point(L0, v0, w0, range_=rng_, angle=ang)
    leg = plan_direct(pose, P0, V0, v_max=TRK.v_max, omega_max=TRK.omega_max,
                      point_speed_max=v0 + rng_ * w0)

    def law(X: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        L, v, w = leader(t)
        return relative_command(X, L, v, w, t, range_=rng_, angle=ang, m=leg.m, a=leg.a,
                                c0=leg.c0, c1=leg.c1)

    r = run(law, pose, TRK, 1.2 * leg.duration, 0.05, feedforward=True)
    e = [float(slot_error(p[0], leader(t)[0], range_=rng_, angle=ang))
         for t, p in zip(r.t, r.poses, strict=True)]
    assert e[-1] <= 2e-3

    # The printed law (eqs. 19-20) on the same start stops at s_des and falls behind.
    c0, c1 = lnf_constants(pose, L0[:2], L0[2] + ang)
    rp = run(lambda X, t: relative_command_printed(X, leader(t)[0], t, s_des=rng_, m=0.3,
                                                   a=1.0, c0=c0, c1=c1),
             pose, TRK, r.t[-1], 0.05)
    ep = float(slot_error(rp.poses[-1, 0], leader(rp.t[-1])[0], range_=rng_, angle=ang))
    assert ep > 100 * e[-1]


def test_printed_relative_approach_freezes_angle_behind_still_leader() -> None:
    # u = gamma + c1 has rate -m (1 - s_des/s) sin u: it stops turning at s = s_des.
    leader = np.array([0.0, 0.0, 0.0])
    pose = np.array([-5.0, -3.0, 0.0])
    g_des = 0.0
    c0, c1 = lnf_constants(pose, leader[:2], g_des)
    r = run(lambda X, t: relative_command_printed(X, leader, t, s_des=2.0, m=0.3, a=1.0,
                                                  c0=c0, c1=c1),
            pose, TrackerParams(v_max=1.5, omega_max=20.0, k_theta=15.0), 120, 0.02)
    f = r.poses[-1, 0]
    s = np.hypot(*(leader[:2] - f[:2]))
    g = np.arctan2(leader[1] - f[1], leader[0] - f[0])
    assert abs(s - 2.0) < 1e-2  # the range is reached
    assert abs(g - g_des) > 0.05  # the angle is not


def test_handover_to_deviated_pursuit_keeps_the_slot() -> None:
    # Approach a straight leader's slot, then keep it by deviated pursuit (c0 = -Gamma).
    rng_, ang = 2.0, 0.4
    pose = np.array([-6.0, 4.0, 0.0])
    L0, v0, w0 = _leader_straight(0.0)
    P0, V0 = slot_point(L0, v0, w0, range_=rng_, angle=ang)
    leg = plan_direct(pose, P0, V0, v_max=TRK.v_max, omega_max=TRK.omega_max)
    dt, t, X = 0.05, 0.0, pose.copy()
    mode, th_prev = "init", None
    errs = []
    while t < leg.duration + 60.0:
        L, v, w = _leader_straight(t)
        if mode == "init" and slot_error(X, L, range_=rng_, angle=ang) < 0.02:
            mode = "keep"
        if mode == "init":
            vc, thc = relative_command(X, L, v, w, t, range_=rng_, angle=ang, m=leg.m,
                                       a=leg.a, c0=leg.c0, c1=leg.c1)
        else:
            vc, thc = deviated_pursuit(X, L, v, c0=-ang, k_s=0.5, s_des=rng_)
        ff = 0.0 if th_prev is None else float(np.angle(np.exp(1j * (thc - th_prev)))) / dt
        th_prev = thc
        vv, ww = track(X[2], vc, thc, TRK, omega_ff=ff)
        X = unicycle_step(X, vv, ww, dt)
        t += dt
        errs.append(float(slot_error(X, _leader_straight(t)[0], range_=rng_, angle=ang)))
    assert mode == "keep"
    assert errs[-1] < 5e-3


@settings(max_examples=20, deadline=None)
@given(x=st.floats(-10, 10), y=st.floats(-10, 10), th=st.floats(-3.1, 3.1),
       vx=st.floats(-0.5, 0.5), vy=st.floats(-0.5, 0.5), v0=st.floats(0.0, 1.0))
def test_direct_approach_planned_on_the_point(x: float, y: float, th: float, vx: float,
                                              vy: float, v0: float) -> None:
    """On the point the line of sight has no direction: the gains are those of a robot
    just behind it along its relative heading (they do not depend on how far behind),
    and the command is the point's velocity."""
    vp = np.array([vx, vy])
    leg = plan_direct([x, y, th], [x, y], vp, v_max=2.0, omega_max=2.0, v0=v0)
    rel = v0 * np.array([np.cos(th), np.sin(th)]) - vp
    h = float(np.arctan2(rel[1], rel[0])) if np.hypot(*rel) > 1e-12 else th
    for back in (1e-3, 0.1):
        behind = [x - back * np.cos(h), y - back * np.sin(h), th]
        ref = plan_direct(behind, [x, y], vp, v_max=2.0, omega_max=2.0, v0=v0)
        np.testing.assert_allclose([leg.m, leg.a], [ref.m, ref.a], rtol=1e-6)
        turn = np.angle(np.exp(1j * (np.array([leg.c0, leg.c1]) - [ref.c0, ref.c1])))
        np.testing.assert_allclose(turn, 0.0, atol=1e-8)  # (angles: ±pi alike)
    assert 0 < leg.s0 <= 2e-6  # (a start just behind the point)
    # A hair's breadth off the point (its line of sight rounding noise) is on it too.
    near = plan_direct([x + 1e-9, y, th], [x, y], vp, v_max=2.0, omega_max=2.0, v0=v0)
    np.testing.assert_allclose([near.m, near.a, near.c0, near.c1],
                               [leg.m, leg.a, leg.c0, leg.c1], rtol=1e-12, atol=1e-12)
    v, heading = direct_command([x, y, th], [x, y], vp, 0.0, m=leg.m, a=leg.a, c0=leg.c0,
                                c1=leg.c1)
    np.testing.assert_allclose(float(v), np.hypot(vx, vy), atol=1e-12)


@pytest.mark.parametrize("bad", [
    {"pose": [np.nan, 0.0, 0.0]}, {"point": [1.0, np.inf]}, {"point_vel": [np.nan, 0.0]},
    {"pose": [0.0, 0.0]}])
def test_direct_approach_refuses_what_is_not_finite(bad: dict[str, Any]) -> None:
    # A NaN pose was reported as a robot on its target ("needs the robot away from its
    # target").
    kw: dict[str, Any] = {"pose": [0.0, 0.0, 0.0], "point": [1.0, 1.0], "point_vel": [0.0, 0.0],
                          **bad}
    with pytest.raises(ParameterError, match="must be finite"):
        plan_direct(kw["pose"], kw["point"], kw["point_vel"], v_max=1.0, omega_max=1.0)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-3.1, 3.1),
                          st.floats(-20, 20), st.floats(-20, 20), st.floats(-0.8, 0.8),
                          st.floats(-0.8, 0.8), st.floats(0.0, 1.5)), min_size=1, max_size=8))
def test_planning_many_at_once_plans_each_as_alone(rows: list[tuple[float, ...]]) -> None:
    """The controller plans every robot that starts an approach in one call: each leg is
    the one planned for that robot alone, to the bit."""
    R = np.array(rows)
    legs = plan_direct_many(R[:, :3], R[:, 3:5], R[:, 5:7], v_max=2.0, omega_max=1.5,
                            v0=R[:, 7])
    for r, leg in zip(rows, legs, strict=True):
        assert leg == plan_direct(r[:3], r[3:5], r[5:7], v_max=2.0, omega_max=1.5, v0=r[7])


@pytest.mark.parametrize("start", [[8.0, 3.0, np.pi], [8.0, 3.0, 0.0], [5.0, -6.0, 1.0]])
def test_a_robot_ahead_of_a_moving_point_comes_straight_back_to_it(start) -> None:  # type: ignore[no-untyped-def]
    """Ahead of a point moving +x, from rest: planned to arrive along the line of sight
    (the default) it reaches the point sooner than along the point's heading, which
    takes the relative field round a loop to come in from behind; and it gets no
    farther than it started (but for the turn of a robot facing away)."""
    vp, dt = np.array([0.4, 0.0]), 0.05

    def arrival(theta_f: float | None) -> tuple[float, float]:
        X = np.array(start)
        leg = plan_direct(X, [0.0, 0.0], vp, v_max=1.5, omega_max=2.0, theta_f=theta_f)
        t, th_prev, far = 0.0, None, 0.0
        while t < 120.0:
            vc, thc = direct_command(X, vp * t, vp, t, m=leg.m, a=leg.a, c0=leg.c0, c1=leg.c1)
            ff = 0.0 if th_prev is None else float(np.angle(np.exp(1j * (thc - th_prev)))) / dt
            th_prev = thc
            v, w = track(X[2], float(vc), float(thc), TRK, omega_ff=ff)
            X = unicycle_step(X, v, w, dt)
            t += dt
            err = float(np.hypot(*(vp * t - X[:2])))
            far = max(far, err)
            if err < 0.05:
                return t, far
        return np.inf, far

    t_los, far = arrival(None)
    t_heading, _ = arrival(0.0)
    assert t_los < 0.85 * t_heading
    assert far <= 1.02 * np.hypot(*start[:2])
