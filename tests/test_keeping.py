"""Formation keeping: deviated pursuit (eqs. 21-23) and proportional angle (eqs. 24-25).

The invariants are checked on the paper's idealised model (the follower's heading
equals the commanded one), integrated with RK4 at dt = 0.01 s.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from formation_lib import ParameterError, relative_geometry, relative_rates, wrap
from formation_lib.proportional import proportional_angle, proportional_angle_printed
from formation_lib.pursuit import PursuitParams, deviated_pursuit

Law = Callable[[np.ndarray, np.ndarray, float], tuple[np.ndarray, np.ndarray]]


def integrate_pair(law: Law, leader0: np.ndarray, follower0: np.ndarray,
                   v_i: Callable[[float], float], w_i: Callable[[float], float],
                   T: float, dt: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """RK4 on (leader pose, follower position); the follower's heading is the law's."""

    def f(x: np.ndarray, t: float) -> np.ndarray:
        li, fj = x[:3], x[3:5]
        vj, thj = law(np.r_[fj, 0.0], li, v_i(t))
        return np.array([v_i(t) * np.cos(li[2]), v_i(t) * np.sin(li[2]), w_i(t),
                         vj * np.cos(thj), vj * np.sin(thj)])

    x = np.r_[leader0, follower0[:2]]
    n = int(round(T / dt))
    out = np.empty((n + 1, 5))
    out[0] = x
    t = 0.0
    for k in range(n):
        k1 = f(x, t)
        k2 = f(x + dt / 2 * k1, t + dt / 2)
        k3 = f(x + dt / 2 * k2, t + dt / 2)
        k4 = f(x + dt * k3, t + dt)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += dt
        out[k + 1] = x
    ts = np.arange(n + 1) * dt
    return ts, out


def _geom(out: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return relative_geometry(out[:, :3], np.c_[out[:, 3:5], np.zeros(len(out))])


def test_deviated_pursuit_keeps_range_on_a_curving_leader() -> None:
    c0 = 0.4
    _, out = integrate_pair(lambda f, li, vi: deviated_pursuit(f, li, vi, c0=c0),
                            np.array([0.0, 0.0, 0.3]), np.array([-3.0, -1.0]),
                            lambda t: 1.0 + 0.2 * np.sin(t), lambda t: 0.3 * np.cos(0.7 * t), 20.0)
    s, _ = _geom(out)
    assert_allclose(s, s[0], rtol=1e-9)  # s_ij' = 0 (eq. 22)


@settings(max_examples=40, deadline=None)
@given(c0=st.floats(-1.3, 1.3), gx=st.floats(-5, 5), gy=st.floats(-5, 5),
       th_i=st.floats(-np.pi, np.pi), v_i=st.floats(0.1, 3))
def test_deviated_pursuit_range_rate_is_zero_eq8(c0: float, gx: float, gy: float,
                                                 th_i: float, v_i: float) -> None:
    leader = np.array([gx, gy, th_i])
    follower = np.array([0.0, 0.0, 0.0])
    if np.hypot(gx, gy) < 0.1:
        return
    vj, thj = deviated_pursuit(follower, leader, v_i, c0=c0)
    s, g = relative_geometry(leader, follower)
    sdot, _ = relative_rates(s, g, v_i, th_i, vj, thj)
    assert_allclose(sdot, 0.0, atol=1e-12)
    # A controller hands over the cosine it keeps per command: the same bits.
    kept = deviated_pursuit(follower, leader, v_i, c0=c0, cos_c0=np.cos(c0))
    assert kept[0] == vj and kept[1] == thj


@pytest.mark.parametrize("beta", [0.0, 0.5, -0.9])
def test_deviated_pursuit_bearing_converges_behind_straight_leader(beta: float) -> None:
    c0 = -beta  # a desired bearing beta of the leader in its own frame
    _, out = integrate_pair(lambda f, li, vi: deviated_pursuit(f, li, vi, c0=c0),
                            np.array([0.0, 0.0, 0.2]), np.array([-2.0, 1.5]),
                            lambda t: 1.0, lambda t: 0.0, 60.0)
    _, g = _geom(out)
    assert_allclose(wrap(g[-1] - (0.2 - c0)), 0.0, atol=1e-4)  # gamma -> theta_i - c0


def test_deviated_pursuit_range_term_converges_exponentially() -> None:
    k_s, s_des = 0.5, 2.0
    ts, out = integrate_pair(
        lambda f, li, vi: deviated_pursuit(f, li, vi, c0=0.3, k_s=k_s, s_des=s_des),
        np.array([0.0, 0.0, 0.0]), np.array([-5.0, -1.0]), lambda t: 1.0,
        lambda t: 0.1, 30.0)
    s, _ = _geom(out)
    # s' = -k_s (s - s_des) exactly.
    assert_allclose(s - s_des, (s[0] - s_des) * np.exp(-k_s * ts), atol=1e-8)


def test_deviated_pursuit_rejects_c0_at_right_angle() -> None:
    with pytest.raises(ParameterError, match="pi/2"):
        PursuitParams(c0=np.pi / 2)
    with pytest.raises(ParameterError, match="pi/2"):
        deviated_pursuit([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], 1.0, c0=[0.1, -1.6])
    with pytest.raises(ParameterError, match="s_des"):
        PursuitParams(c0=0.1, k_s=1.0)


@pytest.mark.parametrize("K", [1.0, 1.3, 2.0])
def test_proportional_angle_derived_law_keeps_range(K: float) -> None:
    _, out = integrate_pair(lambda f, li, vi: proportional_angle(f, li, vi, K=K),
                            np.array([0.0, 0.0, 0.4]), np.array([-3.0, -0.5]),
                            lambda t: 1.0, lambda t: 0.05, 15.0)
    s, g = _geom(out)
    assert np.all(np.abs((K - 1) * g) < np.pi / 2 - 0.05)  # the floor never engaged
    assert_allclose(s, s[0], rtol=1e-9)


def test_proportional_angle_printed_law_does_not_keep_range() -> None:
    # Erratum: eq. 25 divides by cos(K gamma) instead of cos((K-1) gamma).
    K = 1.5
    follower = np.array([-3.0, -0.5, 0.0])
    leader = np.array([0.0, 0.0, 0.4])
    vj, thj = proportional_angle_printed(follower, leader, 1.0, K=K)
    s, g = relative_geometry(leader, follower)
    sdot, _ = relative_rates(s, g, 1.0, leader[2], vj, thj)
    assert abs(float(sdot)) > 0.01
    _, out = integrate_pair(lambda f, li, vi: proportional_angle_printed(f, li, vi, K=K),
                            leader, follower[:2], lambda t: 1.0, lambda t: 0.05, 5.0)
    s_t, _ = _geom(out)
    assert np.ptp(s_t) > 0.05


def test_proportional_angle_range_term_and_bounds() -> None:
    _, out = integrate_pair(
        lambda f, li, vi: proportional_angle(f, li, vi, K=1.2, k_s=1.0, s_des=1.5),
        np.array([0.0, 0.0, 0.0]), np.array([-4.0, 0.3]), lambda t: 1.0, lambda t: 0.0, 20.0)
    s, _ = _geom(out)
    assert_allclose(s[-1], 1.5, atol=1e-6)
    with pytest.raises(ParameterError, match="1 <= K <= 2"):
        proportional_angle([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], 1.0, K=2.5)


@pytest.mark.parametrize(("K", "theta_i"), [(1.5, 0.6), (1.2, -0.9), (2.0, 0.3)])
def test_proportional_angle_line_of_sight_behind_a_straight_leader(K: float,
                                                                   theta_i: float) -> None:
    """Proportional angle holds the range, not the angle Gamma: with the range held, the
    follower must end with its leader's velocity, so theta_j = K gamma_ij = theta_i and
    gamma_ij -> theta_i / K - a bearing (gamma - theta_i) in the leader's frame set by the
    leader's heading alone, whatever the start (docs/laws.md). That is eq. 24 in the
    fixed frame; in the leader's frame the follower ends straight behind."""
    _, out = integrate_pair(lambda f, li, vi: proportional_angle(f, li, vi, K=K, frame="world"),
                            np.array([0.0, 0.0, theta_i]), np.array([-2.5, 0.8]),
                            lambda t: 1.0, lambda t: 0.0, 120.0, dt=0.05)
    s, g = _geom(out)
    assert_allclose(s, s[0], rtol=1e-7)  # (RK4 at 0.05 s; the range's own test: 1e-9)
    assert_allclose(wrap(g[-1] - theta_i / K), 0.0, atol=1e-4)
    _, out = integrate_pair(lambda f, li, vi: proportional_angle(f, li, vi, K=K),
                            np.array([0.0, 0.0, theta_i]), np.array([-2.5, 0.8]),
                            lambda t: 1.0, lambda t: 0.0, 120.0, dt=0.05)
    s, g = _geom(out)
    assert_allclose(s, s[0], rtol=1e-7)
    assert_allclose(wrap(g[-1] - theta_i), 0.0, atol=1e-4)  # straight behind


@settings(max_examples=60, deadline=None)
@given(K=st.floats(1.0, 2.0), alpha=st.floats(-math.pi, math.pi),
       follower=st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-3.1, 3.1)),
       leader=st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-3.1, 3.1)),
       v=st.floats(0.0, 2.0))
def test_proportional_angle_in_the_leaders_frame_turns_with_the_scene(
        K: float, alpha: float, follower: tuple[float, float, float],
        leader: tuple[float, float, float], v: float) -> None:
    """Turn the whole scene by alpha: the commanded speed is the same and the heading
    turns by alpha (eq. 24 in the fixed frame does neither for K != 1)."""
    assume(math.dist(follower[:2], leader[:2]) > 0.1)
    gamma = math.atan2(leader[1] - follower[1], leader[0] - follower[0])
    # (Its one jump: where the follower is straight ahead of its leader.)
    assume(abs(float(wrap(gamma - leader[2]))) < math.pi - 0.01)
    c, s_ = math.cos(alpha), math.sin(alpha)

    def turned(p: tuple[float, float, float]) -> list[float]:
        return [c * p[0] - s_ * p[1], s_ * p[0] + c * p[1], p[2] + alpha]
    v0, th0 = proportional_angle(list(follower), list(leader), v, K=K, k_s=0.5, s_des=1.0)
    v1, th1 = proportional_angle(turned(follower), turned(leader), v, K=K, k_s=0.5,
                                 s_des=1.0)
    assert_allclose(float(v1), float(v0), rtol=1e-9, atol=1e-9)
    assert abs(float(wrap(float(th1) - float(th0) - alpha))) < 1e-9


def test_proportional_angle_behind_a_leader_heading_west_is_continuous() -> None:
    """A leader heading west with its follower straight behind: the line of sight is at
    +-pi. In the fixed frame eq. 24 commands K pi on one side and -K pi on the other, a
    jump of 2 pi (K - 1); in the leader's frame the command is the leader's heading on
    both sides."""
    K = 1.5
    for side in (1e-6, -1e-6):
        follower = [2.0, side, math.pi]  # behind a leader at the origin heading -x
        _, th = proportional_angle(follower, [0.0, 0.0, math.pi], 1.0, K=K)
        assert abs(float(wrap(float(th) - math.pi))) < 1e-5
    _, a = proportional_angle([2.0, 1e-6, math.pi], [0.0, 0.0, math.pi], 1.0, K=K,
                              frame="world")
    _, b = proportional_angle([2.0, -1e-6, math.pi], [0.0, 0.0, math.pi], 1.0, K=K,
                              frame="world")
    assert abs(abs(float(wrap(float(a) - float(b)))) - 2 * math.pi * (K - 1)) < 1e-4


def _three(d2: float, d3: float, keep: str = "proportional"):  # type: ignore[no-untyped-def]
    from formation_lib import FormationGraph
    from formation_lib.commands import LawConfig
    from formation_lib.engine import RobotSpec, Setup

    g = FormationGraph(["L", "a", "b"], {("L", "a"): (d2, np.radians(30)),
                                         ("L", "b"): (d3, np.radians(-30))})
    robots = (RobotSpec(id="L", pose=(0.0, 0.0, 0.0)), RobotSpec(id="a", pose=(-2.0, -1.0, 0.0)),
              RobotSpec(id="b", pose=(-2.5, 1.5, 0.0)))
    laws = LawConfig(motion={"motion": "straight", "speed": 0.5, "heading": 0.0}, keep=keep,
                     init="none")
    return Setup(robots=robots, graph=g, laws=laws, dt=0.05, duration=120.0)


def test_proportional_angle_ends_each_formation_in_a_column_of_its_depths() -> None:
    # Behind a leader driving along +x (gamma -> 0 for every K): the followers end
    # straight behind it at their ranges, whatever their angles, 0.6 m apart here.
    from formation_lib.engine import simulate

    res = simulate(_three(2.0, 2.6), "vector")
    L, a, b = res.poses[-1]
    assert_allclose([a[1] - L[1], b[1] - L[1]], [0.0, 0.0], atol=2e-3)
    assert_allclose([L[0] - a[0], L[0] - b[0]], [2.0, 2.6], atol=2e-3)
    assert res.contacts == 0


@pytest.mark.parametrize("d3", [2.0, 2.3])
def test_proportional_angle_is_refused_where_its_column_would_overlap_two_bodies(
        d3: float) -> None:
    from formation_lib.director import Director
    from formation_lib.engine import simulate
    from formation_lib.errors import FormationError

    with pytest.raises(FormationError, match="keep = 'proportional' holds the ranges") as exc:
        simulate(_three(2.0, d3), "vector")
    assert f"'a' and 'b' would overlap in that column: {d3 - 2.0:.3g} m apart" in str(exc.value)
    Director(_three(2.0, d3, keep="direct"))  # the slots themselves are clear


@settings(max_examples=60, deadline=None)
@given(rng=st.floats(0.5, 6.0), ang=st.floats(-3.1, 3.1), v=st.floats(0.1, 1.5),
       R=st.one_of(st.floats(1.0, 20.0), st.floats(-20.0, -1.0), st.just(math.inf)),
       v_max=st.floats(0.2, 3.0))
def test_speed_problems_flag_a_slot_faster_than_its_robot(rng: float, ang: float, v: float,
                                                          R: float, v_max: float) -> None:
    # The slot's speed, by finite differences of the slot along the root's own path
    # (eq. 1 on a circle or a line), against the robot's v_max.
    from formation_lib import FormationGraph
    from formation_lib.commands import LawConfig, speed_problems

    g = FormationGraph(["L", "f"], {("L", "f"): (rng, ang)})
    motion = ({"motion": "straight", "speed": v, "heading": 0.0} if math.isinf(R) else
              {"motion": "circle", "speed": v, "radius": R, "heading": 0.0})
    laws = LawConfig(motion=motion, keep="direct")

    def slot(t: float) -> np.ndarray:
        if math.isinf(R):
            pose = (v * t, 0.0, 0.0)
        else:
            th = v / R * t
            pose = (R * math.sin(th), R * (1 - math.cos(th)), th)
        return np.array(g.slots({"L": pose})["f"][:2])

    h = 1e-4
    speed = float(np.hypot(*(slot(h) - slot(-h)) / (2 * h)))
    assume(abs(speed - v_max) > 1e-5 and abs(v - v_max) > 1e-5)
    probs = speed_problems(g, laws, {"L": v_max, "f": v_max})
    assert any(p.startswith("'f' would need") for p in probs) == (speed > v_max), probs
    assert any(p.startswith("'L' is to drive") for p in probs) == (v > v_max), probs
    if speed > v_max:
        need = float(next(p for p in probs if p.startswith("'f'")).split()[3])
        assert_allclose(need, speed, rtol=5e-3)  # (printed to 3 digits)


# ----------------------------------------------------------------- backing up (v_reverse)
def test_the_tracker_backs_up_only_as_far_as_the_robot_can() -> None:
    from formation_lib.tracking import TrackerParams, track

    def v_of(v_cmd: float, **kw: float) -> float:
        return float(track(0.0, v_cmd, 0.0, TrackerParams(**kw))[0])
    assert v_of(-0.8) == 0.0  # a robot that does not reverse stops
    assert v_of(-0.8, v_reverse=0.5) == -0.5
    assert v_of(-0.3, v_reverse=0.5) == -0.3
    assert v_of(2.0, v_reverse=0.5) == 1.0  # (v_max)
    v, _ = track(0.0, -0.8, 0.0, TrackerParams(v_reverse=0.5, a_max=1.0), v_prev=0.2, dt=0.1)
    assert math.isclose(float(v), 0.1)  # the acceleration limit holds through zero
    for bad in (-0.1, math.nan, math.inf):
        with pytest.raises(ValueError, match="v_reverse"):
            TrackerParams(v_reverse=bad)


UTURN = """
name = "uturn"
dt = 0.05
duration = 60.0
engine = "vector"
[defaults]
radius = 0.25
v_max = 1.5
{rev}
[[robots]]
id = "L"
pose = [0.0, 0.0, 0.0]
[[robots]]
id = "F"
pose = [-2.0, 0.0, 0.0]
[formation]
shape = "column"
spacing = 2.0
[leader]
motion = "waypoints"
speed = 0.5
waypoints = [[20.0, 0.0], [20.0, 1.0], [-20.0, 1.0]]
[init]
law = "none"
[keep]
law = "pursuit"
"""


def test_a_follower_that_can_back_up_keeps_its_range_when_its_leader_turns_back() -> None:
    """The root turns back onto a lane 1 m to the side (at 40 s): deviated pursuit
    commands a negative speed while it comes past. Stopping, the follower is passed at
    1.46 m of its 2 m and is 0.54 m off after; backing up at up to 1 m/s it holds 1.85 m."""
    from formation_lib.scenario import parse_scenario

    def run(rev: str) -> tuple[float, float, float]:
        res = parse_scenario(UTURN.format(rev=rev)).run()
        P, t, v = np.asarray(res.poses), np.asarray(res.t), np.asarray(res.v)[:, 1]
        d = np.hypot(*(P[:, 0, :2] - P[:, 1, :2]).T)
        late = t > 30.0
        return float(d[late].min()), float(np.abs(d[late] - 2.0).max()), float(v.min())
    closest, worst, vmin = run("")
    assert vmin >= 0.0 and closest < 1.5 and worst > 0.5
    closest, worst, vmin = run("v_reverse = 1.0")
    assert -1.0 <= vmin < -0.5  # it did back up, within its limit
    assert closest > 1.8 and worst < 0.2
