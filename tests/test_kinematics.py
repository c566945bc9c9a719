"""Unicycle (eq. 1), polar model (eqs. 3-6) and relative kinematics (eq. 8)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from formation_lib import (
    chord_velocity,
    polar,
    polar_rates,
    relative_geometry,
    relative_rates,
    unicycle_step,
    wrap,
)

finite = st.floats(-50, 50, allow_nan=False)


def test_wrap_interval_and_idempotence() -> None:
    a = np.linspace(-20, 20, 2001)
    w = wrap(a)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    assert_allclose(wrap(w), w, atol=0)
    assert wrap(-np.pi) == np.pi


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(st.floats(-1e6, 1e6), st.sampled_from(
    [np.pi, -np.pi, 3 * np.pi, -3 * np.pi, np.pi / 2, 0.0, -0.0, np.inf, np.nan])),
    min_size=1, max_size=12))
def test_wrap_small_arrays_equal_the_vector_path_bit_for_bit(xs: list[float]) -> None:
    # A robot process wraps one angle at a time in Python floats, an engine wraps
    # arrays in numpy: the same angle must give the same bits either way.
    a = np.array(xs)
    with np.errstate(invalid="ignore"):  # inf wraps to nan on both paths
        whole = wrap(np.concatenate([a, np.zeros(8)]))[: len(a)]  # > 4 elements: numpy
    each = np.array([wrap(x) for x in a])  # one at a time: the Python path
    assert np.array_equal(whole, each, equal_nan=True)
    assert wrap(a[0]).shape == ()


def test_unicycle_full_circle_returns_home() -> None:
    # omega * T = 2 pi: a closed circle of radius v/omega.
    p = unicycle_step([1.0, 2.0, 0.3], 2.0, 0.5, 4 * np.pi)
    assert_allclose(p, [1.0, 2.0, 0.3], atol=1e-12)


def test_unicycle_straight_line() -> None:
    p = unicycle_step([0.0, 0.0, np.pi / 6], 2.0, 0.0, 3.0)
    assert_allclose(p, [6 * np.cos(np.pi / 6), 6 * np.sin(np.pi / 6), np.pi / 6], atol=1e-12)


@given(x=finite, y=finite, th=st.floats(-np.pi, np.pi), v=st.floats(0, 5),
       w=st.floats(-3, 3), dt=st.floats(1e-3, 2.0))
def test_unicycle_step_composes(x: float, y: float, th: float, v: float, w: float,
                                dt: float) -> None:
    # Exact integration: two half steps equal one full step.
    p0 = np.array([x, y, th])
    one = unicycle_step(p0, v, w, dt)
    two = unicycle_step(unicycle_step(p0, v, w, dt / 2), v, w, dt / 2)
    assert_allclose(one[:2], two[:2], atol=1e-9)
    assert_allclose(np.cos(one[2] - two[2]), 1.0, atol=1e-12)


def test_unicycle_vectorised_matches_scalar() -> None:
    rng = np.random.default_rng(3)
    P = np.column_stack([rng.normal(size=(50, 2)), rng.uniform(-np.pi, np.pi, 50)])
    v = rng.uniform(0, 2, 50)
    w = rng.uniform(-2, 2, 50)
    w[::7] = 0.0
    vec = unicycle_step(P, v, w, 0.1)
    for i in range(50):
        assert_allclose(vec[i], unicycle_step(P[i], v[i], w[i], 0.1), atol=0)


def test_unicycle_matches_fine_quadrature() -> None:
    # The closed form against a 1e5-step Euler integration of eq. 1.
    p = np.array([0.5, -1.0, 2.0])
    v, w, T = 1.3, -0.7, 2.5
    n = 100_000
    q = p.copy()
    h = T / n
    # Midpoint sums of eq. 1 with the heading known in closed form (theta0 + w t).
    xs = q[0] + np.cumsum(np.full(n, v * h) * np.cos(q[2] + w * h * (np.arange(n) + 0.5)))
    ys = q[1] + np.cumsum(np.full(n, v * h) * np.sin(q[2] + w * h * (np.arange(n) + 0.5)))
    exact = unicycle_step(p, v, w, T)
    assert_allclose(exact[:2], [xs[-1], ys[-1]], atol=1e-8)


def test_chord_velocity_lands_on_arc_end() -> None:
    rng = np.random.default_rng(4)
    P = np.column_stack([rng.normal(size=(20, 2)), rng.uniform(-np.pi, np.pi, 20)])
    v = rng.uniform(0, 2, 20)
    w = rng.uniform(-3, 3, 20)
    dt = 0.1
    vel = chord_velocity(P[:, 2], v, w, dt)
    assert_allclose(P[:, :2] + vel * dt, unicycle_step(P, v, w, dt)[:, :2], atol=1e-13)


def test_polar_model_reproduces_cartesian_trajectory() -> None:
    # Integrate eq. 6 (RK4 on s, gamma) under the same inputs as eq. 1 and compare.
    v = lambda t: 1.0 + 0.3 * np.sin(t)  # noqa: E731
    w = lambda t: 0.4 * np.cos(0.5 * t)  # noqa: E731
    dt, n = 1e-3, 5000
    pose = np.array([3.0, 1.0, 0.2])
    s, g = polar(pose[:2])
    state = np.array([float(s), float(g), pose[2]])

    def f(st_: np.ndarray, t: float) -> np.ndarray:
        sd, gd = polar_rates(st_[0], st_[1], v(t), st_[2])
        return np.array([sd, gd, w(t)])

    t = 0.0
    cart = pose.copy()
    for _ in range(n):
        k1 = f(state, t)
        k2 = f(state + dt / 2 * k1, t + dt / 2)
        k3 = f(state + dt / 2 * k2, t + dt / 2)
        k4 = f(state + dt * k3, t + dt)
        state = state + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        # Cartesian eq. 1 by RK4 too (inputs vary inside a step).
        def fc(c: np.ndarray, tt: float) -> np.ndarray:
            return np.array([v(tt) * np.cos(c[2]), v(tt) * np.sin(c[2]), w(tt)])
        c1 = fc(cart, t)
        c2 = fc(cart + dt / 2 * c1, t + dt / 2)
        c3 = fc(cart + dt / 2 * c2, t + dt / 2)
        c4 = fc(cart + dt * c3, t + dt)
        cart = cart + dt / 6 * (c1 + 2 * c2 + 2 * c3 + c4)
        t += dt
    assert_allclose(state[0] * np.cos(state[1]), cart[0], atol=1e-9)
    assert_allclose(state[0] * np.sin(state[1]), cart[1], atol=1e-9)


@settings(max_examples=200)
@given(xi=finite, yi=finite, xj=finite, yj=finite, ti=st.floats(-np.pi, np.pi),
       tj=st.floats(-np.pi, np.pi), vi=st.floats(0, 3), vj=st.floats(0, 3),
       wi=st.floats(-1, 1), wj=st.floats(-1, 1))
def test_relative_rates_equal_finite_differences(xi: float, yi: float, xj: float, yj: float,
                                                 ti: float, tj: float, vi: float, vj: float,
                                                 wi: float, wj: float) -> None:
    pi_ = np.array([xi, yi, ti])
    pj = np.array([xj, yj, tj])
    s, g = relative_geometry(pi_, pj)
    if s < 1.0:
        return  # central differences of the angle are ill-conditioned at tiny ranges
    h = 1e-5
    sp, gp = relative_geometry(unicycle_step(pi_, vi, wi, h), unicycle_step(pj, vj, wj, h))
    sm, gm = relative_geometry(unicycle_step(pi_, vi, wi, -h), unicycle_step(pj, vj, wj, -h))
    sd, gd = relative_rates(s, g, vi, ti, vj, tj)
    # Central differences: O(h^2) truncation plus ~1e-11 rounding.
    assert_allclose(sd, (sp - sm) / (2 * h), atol=1e-6)
    assert_allclose(gd, wrap(gp - gm) / (2 * h), atol=1e-6)
