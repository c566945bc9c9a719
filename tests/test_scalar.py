"""The one-robot fast paths equal the vectorised ones.

A robot process runs its law, tracker and body in Python floats (formation_lib.xp's
SCALAR namespace, ``FleetController.step1``, ``World`` with few bodies); the
in-process engines run the same formulas on numpy arrays. Over random
configurations both give the same numbers to rounding (libm and numpy may differ
in the last bit of a sine), and the lone controller keeps the same modes as the
same robot inside a fleet.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from formation_lib.approach import slot_point
from formation_lib.body import BodyParams, World
from formation_lib.commands import Command
from formation_lib.controller import FleetController
from formation_lib.kinematics import (
    chord_velocity,
    chord_velocity1,
    unicycle_step,
    unicycle_step1,
)
from formation_lib.proportional import proportional_law
from formation_lib.pursuit import pursuit_law
from formation_lib.tracking import TrackerParams, track_law
from formation_lib.xp import SCALAR, VECTOR

TOL: dict[str, Any] = {"rtol": 1e-12, "atol": 1e-12}
coord = st.floats(-20.0, 20.0)
angle = st.floats(-math.pi, math.pi)
speed = st.floats(0.0, 2.0)


def _both(fn, *args):  # type: ignore[no-untyped-def]
    """fn in floats and in one-element arrays."""
    s = fn(SCALAR, *args)
    v = fn(VECTOR, *(np.array([a]) if isinstance(a, float) else a for a in args))
    return np.array(s, dtype=float), np.array([np.asarray(x).item() for x in v])


@settings(max_examples=200, deadline=None)
@given(coord, coord, angle, coord, coord, speed, st.floats(-1.5, 1.5), st.floats(0, 2),
       st.floats(0.2, 3.0))
def test_pursuit_law_scalar_equals_vector(xi, yi, ti, xj, yj, vi, c0, ks, sd) -> None:  # type: ignore[no-untyped-def]
    s, v = _both(pursuit_law, xi, yi, ti, xj, yj, vi, c0, ks, sd)
    assert_allclose(s, v, **TOL)


@settings(max_examples=200, deadline=None)
@given(coord, coord, angle, coord, coord, speed, st.floats(1.0, 2.0), st.floats(0, 2),
       st.floats(0.2, 3.0))
def test_proportional_law_scalar_equals_vector(xi, yi, ti, xj, yj, vi, K, ks, sd) -> None:  # type: ignore[no-untyped-def]
    s, v = _both(proportional_law, xi, yi, ti, xj, yj, vi, K, ks, sd)
    assert_allclose(s, v, **TOL)


@settings(max_examples=200, deadline=None)
@given(angle, st.one_of(st.floats(-1.0, 3.0), st.just(math.nan)),
       st.one_of(st.floats(-10.0, 10.0), st.just(math.inf)), st.floats(-3, 3),
       st.floats(0.5, 8.0), st.floats(0.1, 3.0), st.floats(0.1, 2.0), speed,
       st.one_of(st.none(), st.floats(0.001, 1.0)), st.sampled_from([0.0, 0.3, 1.0]))
def test_tracker_scalar_equals_vector(th, vc, tc, ff, k, wmax, vmax, vp, dv, vr) -> None:  # type: ignore[no-untyped-def]
    s = track_law(SCALAR, th, vc, tc, ff, k, wmax, vmax, vp, dv, v_rev=vr)
    a = [np.array([x]) for x in (th, vc, tc, ff, k, wmax, vmax, vp)]
    v = track_law(VECTOR, a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7],
                  None if dv is None else np.array([dv]), v_rev=np.array([vr]))
    assert np.isfinite(s).all()  # a non-finite command brakes, it never leaks a NaN
    assert_allclose(s, [float(v[0][0]), float(v[1][0])], **TOL)


@settings(max_examples=200, deadline=None)
@given(angle, st.floats(-2.0, 2.0), st.floats(-4.0, 4.0), st.sampled_from([0.01, 0.05, 0.2]))
def test_chord_velocity1_equals_vector(th, v, w, dt) -> None:  # type: ignore[no-untyped-def]
    assert_allclose(chord_velocity1(th, v, w, dt), chord_velocity(th, v, w, dt), **TOL)


@settings(max_examples=200, deadline=None)
@given(coord, coord, st.floats(-10.0, 10.0), st.floats(-2.0, 2.0), st.floats(-4.0, 4.0),
       st.sampled_from([0.0, 1e-9, 0.01, 0.05, 0.5, 2.0]))
def test_unicycle_step1_equals_vector(x, y, th, v, w, dt) -> None:  # type: ignore[no-untyped-def]
    one = unicycle_step1(x, y, th, v, w, dt)
    vec = unicycle_step([x, y, th], v, w, dt)
    assert_allclose(one[:2], vec[:2], **TOL)
    # Headings wrapped to (-pi, pi]: compare on the circle.
    assert abs(math.remainder(one[2] - vec[2], 2 * math.pi)) < 1e-12
    assert -math.pi < one[2] <= math.pi


def _command(kind: str, rng: float, ang: float, K: float) -> Command:
    if kind in ("pursuit", "proportional"):
        return Command(version=1, law="follow", leader="L", range=rng, angle=ang,
                       params={"init": "none", "keep": kind, "K": K})
    if kind == "straight":
        return Command(version=1, law="path", params={"motion": "straight", "speed": 0.4,
                                                     "heading": ang})
    if kind == "circle":
        return Command(version=1, law="path", params={"motion": "circle", "speed": 0.4,
                                                     "radius": 2.0})
    return Command(version=1, law=kind)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(["pursuit", "proportional", "straight", "circle", "hold", "idle"]),
       coord, coord, angle, st.floats(0.5, 2.0), st.floats(-1.2, 1.2), st.floats(1.0, 2.0),
       st.one_of(st.none(), st.floats(0.2, 3.0)), st.floats(0.5, 4.0),
       st.lists(st.booleans(), min_size=30, max_size=30),
       st.lists(st.booleans(), min_size=30, max_size=30), st.booleans(),
       st.sampled_from([0.0, 0.8]))
def test_lone_controller_equals_fleet(kind, x, y, th, rng, ang, K, a_max, k_th,  # type: ignore[no-untyped-def]
                                      ok_steps, drives, at_slot, v_rev) -> None:
    """The lone robot's controller (fast path) against the same robot in a fleet of two
    (the general path), over 30 steps of a closed loop with its leader sometimes lost,
    sometimes stopped (``drives``), the follower starting anywhere or at its slot (where
    it stops with its leader)."""
    trk = TrackerParams(v_max=1.5, omega_max=2.0, k_theta=k_th, a_max=a_max, v_reverse=v_rev)
    dt = 0.05
    lone = FleetController(1, trk, dt)
    fleet = FleetController(2, trk, dt)
    pose = np.array([x, y, th])
    cmd = _command(kind, rng, ang, K)
    lone.set_command(0, cmd, pose, 0.0)
    for i in range(2):
        fleet.set_command(i, cmd, pose, 0.0)
    leader = np.array([x + 1.0, y - 0.5, th + 0.3])
    if at_slot:
        pose = np.array([*slot_point(leader, 0.3, 0.1, range_=rng, angle=ang)[0], leader[2]])
    P1, V1 = pose[None].copy(), np.zeros((1, 2))
    P2, V2 = np.repeat(pose[None], 2, axis=0), np.zeros((2, 2))
    for k, (ok, drive) in enumerate(zip(ok_steps, drives, strict=True)):
        t = k * dt
        LV = np.array([[0.3, 0.1]]) if drive else np.zeros((1, 2))
        v1, w1 = lone.step(t, P1, V1, leader[None], LV, [ok])
        v2, w2 = fleet.step(t, P2, V2, np.repeat(leader[None], 2, axis=0),
                            np.repeat(LV, 2, axis=0), [ok, ok])
        assert_allclose([v1[0], w1[0]], [v2[0], w2[0]], **TOL)
        assert lone.modes[0] == fleet.modes[0]
        P1 = unicycle_step(P1, v1, w1, dt)
        P2 = unicycle_step(P2, v2, w2, dt)
        P2[1] = P1[0]  # the fleet's copy follows the same trajectory
        V1, V2 = np.column_stack([v1, w1]), np.column_stack([v2, w2])
        leader = unicycle_step(leader, LV[0, 0], LV[0, 1], dt)


def test_lone_body_equals_bodies_in_a_fleet() -> None:
    """One body stepped on its own (Python floats, one space update a step: nothing to
    meet) lands where the same body does in a world of ten (numpy, four substeps), to
    rounding."""
    params = BodyParams(radius=0.25, mass=10.0)
    start = [(3.0 * k, 0.0, 0.1 * k) for k in range(10)]
    one = World(start[:1], params)
    many = World(start, params)
    rs = np.random.default_rng(3)
    for _ in range(200):
        v, w = rs.uniform(0, 1.5, 10), rs.uniform(-2, 2, 10)
        one.step(v[:1], w[:1], 0.05)
        many.step(v, w, 0.05)
    assert_allclose(one.poses()[0], many.poses()[0], rtol=0, atol=1e-9)


def test_both_namespaces_offer_the_same_functions() -> None:
    """A formula written against one namespace runs against the other."""
    assert vars(SCALAR).keys() == vars(VECTOR).keys()
