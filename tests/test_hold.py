"""A follower at a slot at rest holds it, facing as its leader does.

Before, a follower that reached a slot whose leader held still kept steering by the
direction of a vanishing error (noise) and turned on the spot for good. In the local
architecture every slot is defined in its leader's frame, so each such turn swung its
followers' slots by range x turn: a static local grid of 12 robots had not formed
after 120 s (range errors of 8.5 m in the pymunk engine, 0.74 m in the vector engine
this test runs).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from formation_lib import TrackerParams, unicycle_step, wrap
from formation_lib.approach import slot_error
from formation_lib.commands import Command
from formation_lib.controller import HOLD_FRACTION, FleetController
from formation_lib.metrics import edge_error_series
from formation_lib.scenario import parse_scenario

TRK = TrackerParams(v_max=1.0, omega_max=2.0)
DT = 0.05
HANDOVER = 0.05  # the default
R_HOLD = HOLD_FRACTION * HANDOVER


def _follow(leader: tuple[float, float, float], leader_v: float, start: tuple[float, float, float],
            rng: float, ang: float, t_end: float, held_for: float | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One follower keeping a slot by the direct approach behind a leader driving straight
    at ``leader_v`` (0: holding still); its poses and turn rates, and the leader's poses.
    ``held_for`` (s): stop early once it has been within the hold radius that long."""
    ctrl = FleetController(1, TRK, DT)
    P = np.array([start], dtype=float)
    ctrl.set_command(0, Command(version=1, law="follow", leader="L", range=rng, angle=ang,
                                params={"init": "relative", "keep": "direct"}), P[0], 0.0)
    L = np.array([leader], dtype=float)
    V = np.zeros((1, 2))
    poses, leads, omegas = [P[0].copy()], [L[0].copy()], [0.0]
    inside = 0  # steps in a row within the hold radius
    for k in range(int(round(t_end / DT))):
        if held_for is not None:
            inside = inside + 1 if slot_error(P[0], L[0], range_=rng, angle=ang) <= R_HOLD else 0
            if inside * DT >= held_for:
                break
        v, w = ctrl.step(k * DT, P, V, L, np.array([[leader_v, 0.0]]), np.array([True]))
        P = unicycle_step(P, v, w, DT)
        L = unicycle_step(L, np.array([leader_v]), np.array([0.0]), DT)
        V = np.column_stack([v, w])
        poses.append(P[0].copy())
        leads.append(L[0].copy())
        omegas.append(float(w[0]))
    return np.array(poses), np.array(omegas), np.array(leads)


#: Longest the approach may take to reach a slot at rest and hold it, s (22 s at most in
#: 60 random cases of this test's ranges).
ARRIVE_MAX = 60.0


@settings(max_examples=10, deadline=None)
@given(lx=st.floats(-5, 5), ly=st.floats(-5, 5), lth=st.floats(-math.pi, math.pi),
       dist=st.floats(0.5, 6.0), bearing=st.floats(-math.pi, math.pi),
       th0=st.floats(-math.pi, math.pi), rng=st.floats(0.5, 3.0),
       ang=st.floats(-math.pi, math.pi, exclude_min=True))
def test_a_follower_holds_a_slot_at_rest_facing_as_its_leader(
        lx: float, ly: float, lth: float, dist: float, bearing: float, th0: float, rng: float,
        ang: float) -> None:
    start = (lx + dist * math.cos(bearing), ly + dist * math.sin(bearing), th0)
    # Until it has held the slot for 15 s: 5 s to come to face as its leader, then 10 s
    # to show it holds.
    poses, omegas, _ = _follow((lx, ly, lth), 0.0, start, rng, ang, ARRIVE_MAX + 15.0,
                               held_for=15.0)
    assert len(poses) < round((ARRIVE_MAX + 15.0) / DT), "it never came to hold its slot"
    tail = slice(-200, None)  # the last 10 s
    err = slot_error(poses[tail], (lx, ly, lth), range_=rng, angle=ang)
    assert np.all(err <= R_HOLD + 1e-9), float(err.max())
    # Facing as its leader does, and still: no turning on the spot, no drift.
    np.testing.assert_allclose(wrap(poses[-1, 2] - lth), 0.0, atol=1e-6)
    np.testing.assert_allclose(omegas[tail], 0.0, atol=1e-5)
    np.testing.assert_allclose(poses[tail, :2] - poses[-1, :2], 0.0, atol=1e-9)


def test_a_slot_that_moves_is_kept_closer_than_the_hold_radius() -> None:
    """The hold is for slots at rest only: behind a moving leader the approach keeps
    correcting, far below the hold radius."""
    poses, _, leads = _follow((0.0, 0.0, 0.3), 0.5, (-4.0, 3.0, -2.0), 1.5, 0.4, 60.0)
    err = slot_error(poses[-200:], leads[-200:], range_=1.5, angle=0.4)
    assert err.max() < 0.1 * R_HOLD, float(err.max())


def _grid(architecture: str) -> str:
    rnd = np.random.default_rng(3)
    robots = "".join(f'[[robots]]\nid = "s{k}"\npose = [{x:.2f}, {y:.2f}, {th:.2f}]\n'
                     for k, (x, y, th) in enumerate(zip(rnd.uniform(-8, 8, 12),
                                                        rnd.uniform(-8, 8, 12),
                                                        rnd.uniform(-3, 3, 12), strict=True)))
    return (f'name = "grid"\ndt = {DT}\nduration = 120.0\nengine = "vector"\n'
            f'[defaults]\nradius = 0.25\n{robots}'
            f'[formation]\nshape = "grid"\nspacing = 1.5\narchitecture = "{architecture}"\n'
            '[leader]\nmotion = "stationary"\n[init]\nlaw = "relative"\n[keep]\nlaw = "direct"\n')


def test_a_static_local_grid_forms_and_faces_one_way() -> None:
    """12 robots from random starts into a grid whose every slot is in its leader's
    frame (a chain up to 6 deep), the root holding still: every edge ends within the
    hold radius and every robot faces as the root does."""
    res = parse_scenario(_grid("local")).run()
    root = res.ids.index(res.graph.roots[0])
    _, R, A = edge_error_series(res)
    assert np.abs(R[-1]).max() <= R_HOLD, np.abs(R[-1]).max()
    # A bearing error of e rad is e x range off the slot (range 1.5 m).
    assert (np.abs(A[-1]) * 1.5).max() <= R_HOLD, np.abs(A[-1]).max()
    np.testing.assert_allclose(wrap(res.poses[-1, :, 2] - res.poses[-1, root, 2]), 0.0, atol=1e-6)
    # Formed for good: nothing moves over the last 10 s.
    np.testing.assert_allclose(res.poses[-200:] - res.poses[-1], 0.0, atol=1e-6)


def test_the_slow_case_hypothesis_found_holds_once_there() -> None:
    """0.1 m from a slot at rest, facing away. The approach planned to arrive heading as
    the robot was, looped once round the slot and held it after 43 s (84 s planned); it
    now arrives along the line of sight, holding after 12 s."""
    poses, _, _ = _follow((0.0, 0.0, -0.375), 0.0, (1.8125, 0.0, 1.0), 1.75, -2.8125, 60.0,
                          held_for=1.0)
    assert (len(poses) - 1) * DT - 1.0 <= 25.0
    test_a_follower_holds_a_slot_at_rest_facing_as_its_leader.hypothesis.inner_test(  # type: ignore[attr-defined]
        lx=0.0, ly=0.0, lth=-0.375, dist=1.8125, bearing=0.0, th0=1.0, rng=1.75, ang=-2.8125)


@settings(max_examples=5, deadline=None)
@example(lth=0.0, rng=1.0, ang=0.0, off=0.099, bearing=0.0, th0=0.0)  # the slowest
@given(lth=st.floats(-math.pi, math.pi), rng=st.floats(0.5, 3.0),
       ang=st.floats(-math.pi, math.pi, exclude_min=True), off=st.floats(0.01, 0.1),
       bearing=st.floats(-math.pi, math.pi), th0=st.floats(-math.pi, math.pi))
def test_close_to_a_slot_at_rest_it_comes_straight_in(lth: float, rng: float, ang: float,
                                                      off: float, bearing: float,
                                                      th0: float) -> None:
    """Within 0.1 m of its slot at rest, facing any way, a follower holds it within 33 s:
    it arrives along the line of sight, not heading as it started (a loop round the slot:
    up to 43 s). The slowest start is the slot straight behind, a U-turn: 30.1 s at
    0.099 m, the worst of 440 starts near there (0.098 m, 30.05 s, failed a CI run against
    a bound of 30 s); 20 s at most in 30 random cases."""
    sx, sy = -rng * math.cos(lth + ang), -rng * math.sin(lth + ang)
    start = (sx + off * math.cos(bearing), sy + off * math.sin(bearing), th0)
    poses, _, _ = _follow((0.0, 0.0, lth), 0.0, start, rng, ang, 40.0, held_for=1.0)
    assert (len(poses) - 1) * DT - 1.0 <= 33.0, "not holding its slot 33 s on"
    err = slot_error(poses, (0.0, 0.0, lth), range_=rng, angle=ang)
    assert err.max() <= off + 0.05  # no loop away from it on the way


def test_a_point_is_approached_along_the_line_of_sight() -> None:
    from formation_lib.approach import plan_direct

    leg = plan_direct([1.0, 2.0, 2.5], [-2.0, -2.0], [0.0, 0.0], v_max=1.0, omega_max=2.0)
    assert math.isclose(leg.theta_f, math.atan2(-4.0, -3.0))
    # A moving point too (not along its heading, from behind): the relative velocity
    # vanishes at the end, so the robot ends up moving with the point either way.
    moving = plan_direct([1.0, 2.0, 2.5], [-2.0, -2.0], [0.0, 0.3], v_max=1.0, omega_max=2.0)
    assert math.isclose(moving.theta_f, math.atan2(-4.0, -3.0))
    # From rest the relative path starts on the line of sight (c0 = 0); moving, it
    # starts along the relative velocity it has.
    assert moving.c0 == 0.0
    going = plan_direct([1.0, 2.0, 2.5], [-2.0, -2.0], [0.0, 0.3], v_max=1.0, omega_max=2.0,
                        v0=0.5)
    rel = 0.5 * np.array([math.cos(2.5), math.sin(2.5)]) - [0.0, 0.3]
    start = going.c0 + going.c1 + 2 * math.atan2(-4.0, -3.0)  # theta_lnf at t = 0
    assert math.remainder(start - math.atan2(rel[1], rel[0]), 2 * math.pi) == pytest.approx(
        0.0, abs=1e-9)
