"""Followers stop with their leader.

A follower that kept its slot while its leader drove sees the leader stop one step
late, and is then that step's travel (v dt) past its slot. Before, it went back to the
slot by its law: the direct approach comes about on a loop (the tracker does not
reverse), and in the local architecture each loop swung the next follower's slot
(range x turn), which it chased in turn. A 4-robot echelon kept directly travelled 13
and 32 m in loops after its root stopped, through each other (6 contacts, bodies
0.38 m deep in each other). Now such a follower stops where it is and turns to its
leader's heading; it keeps its slot again once the leader drives on.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from formation_lib import TrackerParams, unicycle_step
from formation_lib.approach import slot_error, slot_point
from formation_lib.commands import Command
from formation_lib.controller import REST_SPEED, FleetController
from formation_lib.scenario import parse_scenario

DT = 0.05
RUN_UP = 90.0  # s the root drives before it stops: every follower keeps its slot by then

SCENARIO = """
name = "stop"
angles = "degrees"
dt = 0.05
duration = {duration}
engine = "vector"

[defaults]
radius = 0.25
v_max = 1.5
omega_max = 2.0

[[robots]]
id = "R1"
pose = [0.0, 0.0, 0.0]
[[robots]]
id = "R2"
pose = [-3.0, 4.0, 30.0]
[[robots]]
id = "R3"
pose = [-6.0, 1.0, -20.0]
[[robots]]
id = "R4"
pose = [-8.0, 6.0, 10.0]

[formation]
shape = "{shape}"
spacing = 2.0
architecture = "{architecture}"
{options}

[leader]
motion = "waypoints"
speed = {speed}
waypoints = [[{end}, 0.0]]

[init]
law = "none"

[keep]
law = "{keep}"
k_s = 0.5
"""


def _edges_off(graph, ids: list[str], P: np.ndarray) -> dict[tuple[str, str], float]:  # type: ignore[no-untyped-def]
    """Each follower's distance to its slot, in its leader's frame (m)."""
    out = {}
    for (a, b), (rng, ang) in graph.edges.items():
        out[(a, b)] = float(slot_error(P[ids.index(b)], P[ids.index(a)], range_=rng,
                                       angle=ang))
    return out


@pytest.mark.parametrize("architecture,keep,shape,speed", [
    ("local", "direct", "echelon", 0.5),
    ("local", "direct", "echelon", 1.0),
    ("local", "direct", "line", 0.5),
    ("global", "direct", "echelon", 0.5),
    ("local", "pursuit", "echelon", 0.5),
])
def test_a_formation_stops_in_shape_when_its_root_stops(architecture: str, keep: str,
                                                        shape: str, speed: float) -> None:
    options = 'options = { angle = 45.0 }' if shape == "echelon" else ""
    sc = parse_scenario(SCENARIO.format(duration=RUN_UP + 30.0, shape=shape,
                                        architecture=architecture, options=options,
                                        speed=speed, end=RUN_UP * speed, keep=keep))
    res = sc.run("vector")
    ids, P, v = list(res.ids), res.poses, res.v
    # The root's last step under way (its speed of step k is v[k], P[k + 1] after it).
    k_stop = int(np.flatnonzero(v[:, 0] > REST_SPEED).max()) + 1
    assert RUN_UP - 1.0 < k_stop * DT < RUN_UP + 1.0
    before = _edges_off(res.graph, ids, P[k_stop - 20])
    assert max(before.values()) < 1e-3, before  # the formation was kept up to the stop
    depth = {r: 0 for r in ids}
    for a, b in sorted(res.graph.edges, key=lambda e: res.graph.order().index(e[1])):
        depth[b] = depth[a] + 1
    step = speed * DT
    for r in ids[1:]:
        j = ids.index(r)
        d = np.diff(P[k_stop:, j, :2], axis=0)
        travel = float(np.hypot(d[:, 0], d[:, 1]).sum())
        # It drives on for the steps in which the stop had not reached it (one a link),
        # and no farther: no loop back to the slot.
        assert travel <= depth[r] * step + 1e-6, (r, travel)
        assert_allclose(v[-1, j], 0.0, atol=1e-12)
        assert_allclose(res.omega[-1, j], 0.0, atol=1e-9)
    # Each ends a step's travel farther from its slot than it was, facing as its leader.
    after = _edges_off(res.graph, ids, P[-1])
    for (a, b), off in after.items():
        assert off <= before[(a, b)] + step + 1e-9, (a, b, off, before[(a, b)])
        assert_allclose(math.remainder(P[-1, ids.index(b), 2] - P[-1, ids.index(a), 2],
                                       2 * math.pi), 0.0, atol=1e-6)
    assert res.contacts == 0


def _keep_behind(drive: list[bool], keep: str, speed: float = 0.5
                 ) -> tuple[np.ndarray, np.ndarray]:
    """One follower 2 m behind a leader heading +x that drives at ``speed`` at the steps
    ``drive`` says and stands still at the others; the follower's slot errors and
    speeds, step by step."""
    trk = TrackerParams(v_max=1.0, omega_max=2.0)
    ctrl = FleetController(1, trk, DT)
    leader = np.array([0.0, 0.0, 0.0])
    P = np.array([[-2.0, 0.0, 0.0]])
    ctrl.set_command(0, Command(version=1, law="follow", leader="L", range=2.0, angle=0.0,
                                params={"init": "none", "keep": keep}), P[0], 0.0)
    V = np.zeros((1, 2))
    lv = 0.0
    errs, speeds = [], []
    for k, on in enumerate(drive):
        v, w = ctrl.step(k * DT, P, V, leader[None], np.array([[lv, 0.0]]), [True])
        P = unicycle_step(P, v, w, DT)
        V = np.column_stack([v, w])
        lv = speed if on else 0.0
        leader = unicycle_step(leader, lv, 0.0, DT)
        errs.append(float(slot_error(P[0], leader, range_=2.0, angle=0.0)))
        speeds.append(float(v[0]))
    return np.array(errs), np.array(speeds)


@pytest.mark.parametrize("keep", ["direct", "pursuit", "proportional"])
def test_a_follower_stopped_with_its_leader_keeps_its_slot_again_when_it_drives_on(
        keep: str) -> None:
    # 20 s under way, 5 s still, 20 s under way again.
    drive = [True] * 400 + [False] * 100 + [True] * 400
    errs, speeds = _keep_behind(drive, keep)
    assert errs[395] < 1e-3
    # Still from the step after it saw the stop, a step's travel from its slot...
    assert_allclose(speeds[402:500], 0.0, atol=1e-12)
    assert errs[499] <= 0.5 * DT * (1 + 1e-6)
    # ... and keeping it again under way.
    assert speeds[505] > 0.4
    assert errs[-1] < 1e-3


@settings(max_examples=15, deadline=None)
@given(keep=st.sampled_from(["direct", "pursuit", "proportional"]),
       speed=st.floats(0.2, 1.0), turn=st.floats(-0.2, 0.2), rng=st.floats(1.0, 3.0),
       ang=st.floats(-1.2, 1.2), lth=st.floats(-math.pi, math.pi))
def test_a_follower_stops_within_its_last_step_wherever_its_slot(
        keep: str, speed: float, turn: float, rng: float, ang: float, lth: float) -> None:
    """A follower keeping a slot anywhere around a leader on a line or an arc: the
    leader stops, and the follower stops within the one step it drove late (its own
    speed times dt) farther from its slot than it was, facing as the leader, and stays."""
    trk = TrackerParams(v_max=1.5, omega_max=2.0)
    ctrl = FleetController(1, trk, DT)
    leader = np.array([0.0, 0.0, lth])
    slot, vel = slot_point(leader, speed, turn, range_=rng, angle=ang)
    P = np.array([[slot[0], slot[1], math.atan2(vel[1], vel[0])]])
    ctrl.set_command(0, Command(version=1, law="follow", leader="L", range=rng, angle=ang,
                                params={"init": "none", "keep": keep}), P[0], 0.0)
    V, LV = np.zeros((1, 2)), np.array([[speed, turn]])
    run_up, still = 200, 100
    after: list[float] = []  # its speeds from the step after it saw the stop
    for k in range(run_up + still):
        v, w = ctrl.step(k * DT, P, V, leader[None], LV, [True])
        if k == run_up:  # the step that saw the leader's last step under way
            err_before = float(slot_error(P[0], leader, range_=rng, angle=ang))
            late = float(v[0])
            at_stop = P[0, :2].copy()
        P = unicycle_step(P, v, w, DT)
        V = np.column_stack([v, w])
        if k >= run_up:
            LV = np.zeros((1, 2))  # stopped from here on
        leader = unicycle_step(leader, LV[0, 0], LV[0, 1], DT)
        if k > run_up:
            after.append(float(v[0]))
    # (Keeping, that is, near the slot as the leader stops: the laws that keep a range
    # and not a bearing may not be.)
    assume(err_before < 0.02)
    assert_allclose(after, 0.0, atol=1e-12)
    err = float(slot_error(P[0], leader, range_=rng, angle=ang))
    assert float(np.hypot(*(P[0, :2] - at_stop))) <= late * DT + 1e-9
    assert err <= err_before + late * DT + 1e-9
    assert_allclose(math.remainder(P[0, 2] - leader[2], 2 * math.pi), 0.0, atol=1e-6)
