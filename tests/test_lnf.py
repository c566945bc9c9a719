"""Linear navigation functions (eqs. 9-16): closed forms, the planner and the proposition."""

from __future__ import annotations

import math

import numpy as np
import pytest
from closedloop import run
from numpy.testing import assert_allclose

from formation_lib import (
    LNFExecutor,
    ParameterError,
    PlannerParams,
    TrackerParams,
    lnf_command,
    lnf_constants,
    plan_lnf,
    plan_lnf_many,
    wrap,
)
from formation_lib.lnf import lnf_excursion_c0_zero, next_leg, plan_leg, predict_unit_path


def test_constants_satisfy_continuity_eq12() -> None:
    rng = np.random.default_rng(0)
    for _ in range(100):
        pose = np.r_[rng.uniform(-5, 5, 2), rng.uniform(-np.pi, np.pi)]
        tgt = rng.uniform(-5, 5, 2)
        thf = rng.uniform(-np.pi, np.pi)
        for k in (-1, 0, 1):
            c0, c1 = lnf_constants(pose, tgt, thf, k)
            _, th = lnf_command(pose, tgt, 0.0, m=1.0, a=1.0, c0=c0, c1=c1)
            assert_allclose(np.cos(th - pose[2]), 1.0, atol=1e-12)
            assert_allclose(c1, -thf)


@pytest.mark.parametrize("u0", [0.3, 1.2, 1.8, 2.5, 3.0, -2.9, -0.7])
def test_c0_zero_path_is_the_closed_form_arc(u0: float) -> None:
    # s = s0 |sin u| / |sin u0| with u = gamma_p + c1 (c0 = 0): check along the path.
    c1 = 0.4
    g0 = u0 - c1
    rel, smax, _ = predict_unit_path(g0, 0.0, c1, 1.0)
    s = np.hypot(rel[:, 0], rel[:, 1])
    g = np.arctan2(-rel[:, 1], -rel[:, 0])
    live = s > 1e-6
    # RK4 at dtau = 0.05: relative error ~1e-5 along the path.
    assert_allclose(s[live], np.abs(np.sin(g[live] + c1)) / abs(np.sin(u0)), rtol=1e-4, atol=1e-6)
    # The sampled maximum misses the flat peak by O(dtau^2).
    assert_allclose(smax, lnf_excursion_c0_zero(u0), rtol=1e-3)


@pytest.mark.parametrize(("g0", "c0", "c1", "alpha"), [
    (2.0, 1.3, -0.4, 1.0), (-1.0, -2.8, 0.9, 0.25), (0.4, 5.5, 2.0, 2.0), (3.0, -6.0, 0.0, 0.5),
    (1.0, 9.0, 0.3, 2.0)])
def test_path_with_c0_solves_eq11_to_fourth_order(g0: float, c0: float, c1: float,
                                                 alpha: float) -> None:
    # Eq. 11 as written, on the Cartesian position relative to the target: heading
    # theta = 2 gamma + c0 e^{-alpha tau} + c1 at speed s (units of s_0 and tau = m t),
    # gamma the line of sight, solved independently to 1e-12. The prediction is RK4:
    # its error must fall 16-fold when the step halves, and stay within the planner's
    # needs at the default step (the worst case here, c0 alpha = 11, is 8e-4).
    from scipy.integrate import solve_ivp

    def rhs(tau: float, r: np.ndarray) -> list[float]:
        s, g = np.hypot(r[0], r[1]), np.arctan2(-r[1], -r[0])
        th = 2.0 * g + c0 * np.exp(-alpha * tau) + c1
        return [s * np.cos(th), s * np.sin(th)]

    errs = []
    for dtau in (0.05, 0.025):
        rel, smax, _ = predict_unit_path(g0, c0, c1, alpha, tau_max=4.0, dtau=dtau)
        taus = dtau * np.arange(len(rel))
        ref = solve_ivp(rhs, (0.0, taus[-1]), [-np.cos(g0), -np.sin(g0)], t_eval=taus,
                        rtol=1e-12, atol=1e-14, method="DOP853").y.T
        errs.append(np.abs(rel - ref).max())
        assert smax == pytest.approx(np.hypot(ref[:, 0], ref[:, 1]).max(), abs=2 * errs[-1])
    assert errs[0] < 1e-3
    assert errs[0] / errs[1] > 12.0, errs


def test_closed_loop_gamma_independent_of_range() -> None:
    # Eq. 14: gamma_p' = -m sin(theta - gamma_p) has no s_p in it, and neither has
    # the tracker, so starts at 0.5 m and 50 m along one ray share gamma_p(t).
    c0, c1, m, a = 0.9, -0.2, 0.3, 0.6
    P = np.zeros(2)
    hist = []
    for r0 in (0.5, 50.0):
        pose = np.array([-r0 * np.cos(1.0), -r0 * np.sin(1.0), wrap(2 * 1.0 + c0 + c1)])
        r = run(lambda X, t: lnf_command(X, P, t, m=m, a=a, c0=c0, c1=c1), pose,
                TrackerParams(v_max=1e6, omega_max=1.0, k_theta=5.0), 20.0, 0.01)
        hist.append(np.arctan2(P[1] - r.poses[:, 0, 1], P[0] - r.poses[:, 0, 0]))
    assert_allclose(wrap(hist[0] - hist[1]), 0.0, atol=1e-9)


def test_regression_speed_clipping_loops_out_planner_comes_straight_in() -> None:
    # From the issue: (5, -4, 2.5 rad) to P = (1, 1), theta_f = -45 deg, v_max = 1.
    pose = np.array([5.0, -4.0, 2.5])
    P = np.array([1.0, 1.0])
    thf = -np.pi / 4
    s0 = float(np.hypot(*(P - pose[:2])))
    c0, c1 = lnf_constants(pose, P, thf)
    fast = TrackerParams(v_max=1.0, omega_max=100.0, k_theta=50.0)
    printed = run(lambda X, t: lnf_command(X, P, t, m=0.5, a=1.0, c0=c0, c1=c1,
                                           s_stop=1e-4 * s0), pose, fast, 120, 0.01)
    sp = np.hypot(*(P - printed.poses[:, 0, :2]).T)
    assert 2.3 * s0 < sp.max() < 2.7 * s0  # loops out to about 16 m
    t_printed = printed.t[np.argmax(sp < 1e-2 * s0)]

    plan = plan_lnf(pose, P, thf, PlannerParams(v_max=1.0, omega_max=2.0))
    assert_allclose(plan.excursion, 1.0, atol=1e-9)  # here s_max = s0
    # The speed from the condition (m s_max < v_max) as the schedule's cap; m from the
    # turn limit, larger here: the robot drives at the cap while m s would exceed it.
    assert_allclose(plan.legs[0].v_cap, 0.98, rtol=1e-12)
    assert plan.legs[0].m > 0.98 / s0
    planned = run(LNFExecutor([plan]).command, pose, TrackerParams(v_max=1.0, omega_max=2.0),
                  1.2 * plan.duration, 0.05)
    s = np.hypot(*(P - planned.poses[:, 0, :2]).T)
    assert s.max() <= 1.01 * s0
    assert planned.v.max() <= 1.0
    assert planned.t[np.argmax(s < 1e-2 * s0)] < t_printed
    assert s[-1] <= 1e-3 * s0 + 1e-3
    assert abs(np.degrees(wrap(planned.poses[-1, 0, 2] - thf))) <= 0.5


def _random_cases(n: int, seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    poses = np.column_stack([rng.uniform(-10, 10, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    tg = rng.uniform(-10, 10, (n, 2))
    thf = rng.uniform(-np.pi, np.pi, n)
    vmax = rng.uniform(0.5, 2.0, n)
    wmax = rng.uniform(0.5, 3.0, n)
    return poses, tg, thf, vmax, wmax


def _simulate(law, poses, tg, vmax, wmax, t_end, dt=0.05):  # type: ignore[no-untyped-def]
    trk = [TrackerParams(v_max=v, omega_max=w) for v, w in zip(vmax, wmax, strict=True)]
    steps = int(np.ceil(t_end.max() / dt))
    P = poses.copy()
    s0 = np.hypot(*(tg - P[:, :2]).T)
    smax = s0.copy()
    vmax_seen = np.zeros(len(P))
    end = P.copy()
    from formation_lib import unicycle_step

    kth = np.array([q.k_theta for q in trk])
    for k in range(steps):
        t = k * dt
        v_cmd, th_cmd = law(P, t)
        v = np.clip(np.where(np.isfinite(v_cmd), v_cmd, 0.0), 0.0, vmax)
        w = np.clip(kth * wrap(th_cmd - P[:, 2]), -wmax, wmax)
        P = unicycle_step(P, v, w, dt)
        smax = np.maximum(smax, np.hypot(*(tg - P[:, :2]).T))
        vmax_seen = np.maximum(vmax_seen, v)
        done = (t + dt >= t_end) & (t < t_end)
        end[done] = P[done]
    return end, s0, smax, vmax_seen


@pytest.mark.parametrize("n", [200, pytest.param(1000, marks=pytest.mark.slow)])
def test_proposition_over_random_starts(n: int) -> None:
    """The paper's proposition, under a turn-rate-limited unicycle, for the planner.

    Success: ``s_p <= 1e-3 s0 + 1 mm`` and heading error <= 0.5 deg at 1.2 x the
    planned duration, speed never above v_max, excursion <= 3 s0. The paper as
    printed (principal c0, a = 1/s, m = v_max/s0 from the start, speed clipped) is
    run on the same cases and its failures are listed. The default suite takes the
    200 starts of the same seed; the slow one (``-m slow``) 1 000.
    """
    poses, tg, thf, vmax, wmax = _random_cases(n, seed=2026)
    params = [PlannerParams(v_max=v, omega_max=w) for v, w in zip(vmax, wmax, strict=True)]
    plans = plan_lnf_many(poses, tg, thf, params)
    assert all(p.excursion <= 3.0 for p in plans)
    dur = np.array([p.duration for p in plans])
    end, s0, smax, vseen = _simulate(LNFExecutor(plans).command, poses, tg, vmax, wmax,
                                     1.2 * dur + 1.0)
    s = np.hypot(*(tg - end[:, :2]).T)
    herr = np.degrees(np.abs(wrap(end[:, 2] - thf)))
    ok = (s <= 1e-3 * s0 + 1e-3) & (herr <= 0.5) & (smax <= 3.0 * s0) & (vseen <= vmax)
    print(f"\nplanner: {ok.mean():.1%} of {n} succeed; max excursion {(smax / s0).max():.3f}; "
          f"waypoint plans {sum(len(p.legs) > 1 for p in plans)}")
    assert ok.all(), f"planner failures at {np.flatnonzero(~ok)[:20]}"

    c0, c1 = lnf_constants(poses, tg, thf)
    m = vmax / s0

    def printed(X: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        return lnf_command(X, tg, t, m=m, a=1.0, c0=c0, c1=c1, s_stop=1e-4 * s0)

    end_p, _, smax_p, _ = _simulate(printed, poses, tg, vmax, wmax, 1.2 * dur + 1.0)
    sp = np.hypot(*(tg - end_p[:, :2]).T)
    hp = np.degrees(np.abs(wrap(end_p[:, 2] - thf)))
    fail = ~((sp <= 1e-3 * s0 + 1e-3) & (hp <= 0.5) & (smax_p <= 3.0 * s0))
    print(f"paper as printed: {fail.sum()} of {n} fail in the same time "
          f"(worst excursion {(smax_p / s0).max():.1f}); first: {np.flatnonzero(fail)[:10]}")
    assert fail.any()  # the reason the planner exists


def test_waypoint_plan_bounds_a_tight_excursion() -> None:
    # Ahead of P facing away, one leg loops out to 1.17 s0; a bound of 1.1 s0 needs
    # a waypoint (driving off at once: turned first, the robot has no loop to bound).
    pose = np.array([6.0, 0.0, 0.0])
    P = np.zeros(2)
    assert plan_lnf(pose, P, 0.0, PlannerParams(v_max=1.0, omega_max=2.0,
                                                turn_first=False)).excursion > 1.15
    p = PlannerParams(v_max=1.0, omega_max=2.0, excursion_bound=1.1, turn_first=False)
    plan = plan_lnf(pose, P, 0.0, p)
    assert len(plan.legs) == 2
    assert plan.excursion <= 1.1
    r = run(LNFExecutor([plan]).command, pose, TrackerParams(v_max=1.0, omega_max=2.0),
            1.3 * plan.duration + 5, 0.05)
    s = np.hypot(*(P - r.poses[:, 0, :2]).T)
    s0 = s[0]
    assert s.max() <= 1.12 * s0  # the tracker lags the ideal path a little
    assert s[-1] <= 1e-3 * s0 + 1e-3
    assert abs(np.degrees(wrap(r.poses[-1, 0, 2]))) <= 0.5


def test_planner_rejects_bad_input() -> None:
    with pytest.raises(ParameterError, match="non-finite"):
        plan_lnf([np.nan, 0.0, 0.0], [1.0, 1.0], 0.0)
    with pytest.raises(ParameterError, match="s_0 > 0"):
        plan_lnf([1.0, 1.0, 0.0], [1.0, 1.0], 0.0)
    with pytest.raises(ParameterError, match="v_max"):
        PlannerParams(v_max=0.0)


def test_a_robot_facing_away_turns_in_place_first_and_arrives_sooner() -> None:
    """Ahead of P, facing away: from its own heading the plan's c0 is near pi and its
    turn-rate bound keeps m small (the robot crept round a loop); the plan turns in
    place first to the heading that makes c0 = 0 or near it, and arrives sooner, as
    predicted, driving only once it faces that heading."""
    pose = np.array([6.0, 0.0, 0.0])
    P = np.zeros(2)
    trk = TrackerParams(v_max=1.0, omega_max=2.0)
    slow = plan_lnf(pose, P, 0.0, PlannerParams(v_max=1.0, omega_max=2.0, turn_first=False))
    plan = plan_lnf(pose, P, 0.0, PlannerParams(v_max=1.0, omega_max=2.0))
    head = plan.legs[0].turn_to
    assert math.isfinite(head) and not math.isfinite(slow.legs[0].turn_to)
    assert plan.duration < 0.75 * slow.duration, (plan.duration, slow.duration)
    r = run(LNFExecutor([plan]).command, pose, trk, 1.2 * plan.duration + 1.0, 0.05)
    s = np.hypot(*(P - r.poses[:, 0, :2]).T)
    assert s[-1] <= 1e-3 * 6.0 + 1e-3
    assert abs(np.degrees(wrap(r.poses[-1, 0, 2]))) <= 0.5
    facing = np.flatnonzero(np.abs(wrap(r.poses[:, 0, 2] - head)) <= 0.02)[0]
    assert_allclose(r.poses[:facing + 1, 0, :2] - pose[:2], 0.0, atol=1e-12)


def test_a_slow_turner_closes_its_final_approach_at_the_tail_rate() -> None:
    """A robot that turns at 0.53 rad/s, 3 m from a pose nearly ahead (the shortest
    Dubins path takes 2.9 s): its ``m`` from the turn limit is 0.13/s, and at ``boost``
    times that its final approach to 1e-3 s0 took 20 s. The tail rate lets the schedule
    raise it to 0.66/s on that small-``c0`` leg: the same path (the schedule changes
    only the clock), arriving as predicted in 14 s."""
    pose = np.array([-3.0, 0.0, math.radians(14.0)])
    P, thf = np.zeros(2), math.radians(-41.0)
    trk = TrackerParams(v_max=1.09, omega_max=0.53)
    times, paths = [], []
    for tail in (0.0, 1.5):
        prm = PlannerParams(v_max=1.09, omega_max=0.53, tail_rate=tail)
        plan = plan_lnf(pose, P, thf, prm)
        r = run(LNFExecutor([plan]).command, pose, trk, 1.2 * plan.duration, 0.05)
        s = np.hypot(*(P - r.poses[:, 0, :2]).T)
        assert s[-1] <= 1e-3 * 3.0 + 1e-3
        assert abs(math.degrees(wrap(r.poses[-1, 0, 2] - thf))) <= 0.5
        assert r.v.max() <= 1.09
        times.append(plan.duration)
        paths.append(r.poses[:, 0, :2])
    assert times[1] < 0.75 * times[0], times
    # The same path: each point of the faster run lies on the slower one's (to 2 cm).
    gaps = np.min(np.hypot(*(paths[1][:, None, :] - paths[0][None, :, :]).transpose(2, 0, 1)),
                  axis=1)
    assert gaps.max() <= 0.02, gaps.max()


def test_planner_params_refuse_a_bad_tail() -> None:
    with pytest.raises(ParameterError, match="tail_rate"):
        PlannerParams(tail_rate=-1.0)
    with pytest.raises(ParameterError, match="tail_boost"):
        PlannerParams(tail_boost=0.5)


def test_a_short_leg_turned_first_keeps_a_tight_loop() -> None:
    # 0.57 m from its goal, turning radius 0.72 m: the soonest plan from the headings it
    # may turn to first looped out to 2.97 s0 (inside the bound of 3), and run by the
    # tracker, whose heading lags the law's, to 4.6 s0. A plan that turns first keeps
    # its loop within 2 s0; this one arrives 14 % later.
    pose = np.array([-9.691350460989934, 9.167000579905821, 3.1060104116920453])
    P = np.array([-9.94584510305524, 8.658761789531042])
    thf, v, w = 1.4505284602064208, 1.5453405172903285, 2.1394721761583666
    plan = plan_lnf(pose, P, thf, PlannerParams(v_max=v, omega_max=w))
    assert math.isfinite(plan.legs[0].turn_to) and plan.excursion <= 2.0
    r = run(LNFExecutor([plan]).command, pose, TrackerParams(v_max=v, omega_max=w),
            1.2 * plan.duration + 1.0, 0.05)
    s = np.hypot(*(P - r.poses[:, 0, :2]).T)
    assert s.max() <= 2.0 * s[0], s.max() / s[0]
    assert s[-1] <= 1e-3 * s[0] + 1e-3
    assert abs(math.degrees(wrap(r.poses[-1, 0, 2] - thf))) <= 0.5


def test_the_next_leg_is_planned_from_the_pose_at_the_switch() -> None:
    # Both executors (LNFExecutor and the controller's approach) switch legs through
    # next_leg: the planned waypoint and heading from the pose reached, switching on at
    # waypoint_switch but on the last leg, which runs to its arrival.
    pose = np.array([6.0, 0.0, 0.0])
    p = PlannerParams(v_max=1.0, omega_max=2.0, excursion_bound=1.1, turn_first=False)
    plan = plan_lnf(pose, np.zeros(2), 0.0, p)
    assert len(plan.legs) == 2
    at = np.array([4.0, 1.5, 2.0])
    nxt = next_leg(at, plan.legs, 1, p)
    assert nxt == plan_leg(at, plan.legs[1].target, plan.legs[1].theta_f, p)
    assert nxt.switch_range == 0.0
    first = next_leg(pose, plan.legs, 0, p)
    assert first.switch_range == pytest.approx(p.waypoint_switch * first.s0)
    assert_allclose(first.target, plan.legs[0].target)
