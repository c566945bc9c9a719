"""The one fleet step (:mod:`formation_lib.stepper`), without Zenoh: its float lane
gives the general path's bits, its neighbour table is what each robot sees alone, its
two neighbour searches agree, and a failed law holds the robots still."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_lib.avoidance import AvoidanceParams, make_neighbours
from formation_lib.body import World
from formation_lib.commands import Command
from formation_lib.controller import LOST, FleetController
from formation_lib.stepper import (
    FleetStepper,
    IndexedLeaders,
    LeaderInputs,
    LeaderState,
    Outside,
    _near_dense,
    _near_tree,
    neighbour_table,
    reach,
)
from formation_lib.tracking import TrackerParams
from services.feed import LeaderFeed

DT = 0.05


class _General:
    """A lone world that does not say so: its stepper takes the general array path."""

    lone = False

    def __init__(self, world: World) -> None:
        self.world = world

    def poses(self) -> np.ndarray:
        return self.world.poses()

    def step(self, v: object, omega: object, dt: float) -> None:
        self.world.step(v, omega, dt)  # type: ignore[arg-type]

    def pose1(self) -> tuple[float, float, float]:
        raise AssertionError("the general path reads no single pose")

    def step1(self, v: float, omega: float, dt: float) -> None:
        raise AssertionError("the general path takes no float step")


class _FromFeed:
    """One robot's leader, from a feed, at lockstep step ``want``."""

    def __init__(self, feed: LeaderFeed | None, want: int) -> None:
        self.feed, self.want = feed, want

    def one(self) -> LeaderState | None:
        return None if self.feed is None else self.feed.at(self.want)

    def arrays(self, P: np.ndarray, vel: np.ndarray) -> LeaderInputs:
        LP, LV, ok = P.copy(), np.zeros((1, 2)), np.zeros(1, dtype=bool)
        lead = self.one()
        if lead is not None:
            LP[0], LV[0], ok[0] = lead[:3], lead[3:], True
        return LP, LV, ok


commands = st.one_of(
    st.builds(lambda rng, ang, keep, init: Command(
        version=1, law="follow", leader="L", range=rng, angle=ang,
        params={"keep": keep, "init": init}),
        st.floats(0.5, 3.0), st.floats(-1.2, 1.2), st.sampled_from(["pursuit", "proportional"]),
        st.sampled_from(["none", "direct", "relative"])),
    st.builds(lambda sp, hd: Command(version=1, law="path",
                                     params={"motion": "straight", "speed": sp, "heading": hd}),
              st.floats(0.0, 1.2), st.floats(-3.0, 3.0)),
    st.builds(lambda sp, r: Command(version=1, law="path",
                                    params={"motion": "circle", "speed": sp, "radius": r}),
              st.floats(0.1, 1.0), st.floats(1.0, 6.0)),
    st.just(Command(version=1, law="hold")),
    st.just(Command(version=1, law="idle")),
)


@settings(max_examples=25, deadline=None)
@given(cmd=commands, pose=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3.1, 3.1)),
       a_max=st.sampled_from([None, 2.0]),
       speeds=st.lists(st.sampled_from([0.0, 0.4, 0.8, 1.0]), min_size=4, max_size=4),
       gone=st.sets(st.integers(0, 79), max_size=12))
def test_the_float_lane_gives_the_general_paths_bits(cmd, pose, a_max, speeds, gone) -> None:  # type: ignore[no-untyped-def]
    # A robot process's usual case (one robot, no collision cone, its body alone) runs in
    # Python floats; over random commands and leader motions - a leader that stops,
    # goes missing and comes back included, where the lane hands the step over - it
    # gives the bits of the general array path it stands in for.
    tracker = TrackerParams(v_max=1.5, a_max=a_max)
    fast = FleetStepper(FleetController(1, [tracker], DT), World([pose]))
    slow = FleetStepper(FleetController(1, [tracker], DT), _General(World([pose])))
    assert fast.lone and not slow.lone
    lanes = {True: 0, False: 0}
    lane = fast._step1

    def counted(t: float, lead: LeaderState | None) -> bool:
        took = lane(t, lead)
        lanes[took] += 1
        return took
    fast._step1 = counted  # type: ignore[method-assign]
    feeds = {}
    for s in (fast, slow):
        s.ctrl.set_command(0, cmd, np.array(pose), 0.0)
        feeds[id(s)] = LeaderFeed("L", realtime=False) if cmd.law == "follow" else None
    x, y, th = pose[0] + 2.0, pose[1], 0.3
    for k in range(80):
        # The leader drives in quarters of the run at these speeds, turning gently; in
        # the steps of `gone` its pose is missing.
        v = speeds[k // 20]
        om = 0.2 * math.sin(0.1 * k)
        msg = {"x": x, "y": y, "theta": th, "v": v, "omega": om, "seq": k}
        for s in (fast, slow):
            feed = feeds[id(s)]
            if feed is not None and k not in gone:
                feed.poses[k] = msg
            s.step(k * DT, _FromFeed(feed, k))
        assert fast.physics.pose1() == tuple(slow.physics.poses()[0].tolist()), k
        assert fast.vel.tolist() == slow.vel.tolist(), k
        assert fast.ctrl.modes == slow.ctrl.modes, k
        x, y = x + v * DT * math.cos(th), y + v * DT * math.sin(th)
        th += om * DT
    assert lanes[True] + lanes[False] == 80
    if cmd.law != "follow":
        assert lanes[True] == 80  # (hold, idle, straight and circular paths: always)
    elif cmd.params["init"] == "none" and speeds[0] > 0 and 0 not in gone:
        assert lanes[True] > 0


def test_the_neighbour_table_is_what_each_robot_sees_alone() -> None:
    # Robots of two radii, others outside (taken to be of the robot's own radius), one
    # of the fleet's robots lost, discs: each robot's neighbours, from the one table,
    # are those it was given one by one, to the bit.
    rng = np.random.default_rng(3)
    n = 6
    P = np.c_[rng.uniform(-8, 8, (n, 2)), rng.uniform(-3, 3, n)]
    radius = 0.25 + 0.1 * (np.arange(n) % 2).astype(float)
    v_max = np.ones(n)
    v = rng.uniform(0, 1.5, n)
    modes = np.full(n, 2)
    modes[2] = LOST
    discs = np.c_[rng.uniform(-10, 10, (5, 2)), rng.uniform(0.2, 1.0, 5)]
    Q = np.c_[rng.uniform(-12, 12, (6, 2)), rng.uniform(-3, 3, 6)]
    qv = rng.uniform(0, 1.5, 6)
    prm = AvoidanceParams()
    table = neighbour_table(P, v, radius, v_max, modes, prm, discs, Outside(Q, qv))
    far = reach(v_max, prm.horizon)
    for k in range(n):
        mates = [j for j in range(n) if j != k and modes[j] != LOST]
        Qi = np.concatenate((Q, P[mates]))
        vi = np.concatenate((qv, v[mates]))
        ri = np.concatenate((np.full(len(Q), radius[k]), radius[mates]))
        near = np.hypot(*(Qi[:, :2] - P[k, :2]).T) <= far
        dnear = np.hypot(*(discs[:, :2] - P[k, :2]).T) <= far
        want = make_neighbours(Qi[near], vi[near], ri[near], discs[dnear])
        got = table[k]
        assert got is not None and len(got.radii) > len(discs[dnear])
        np.testing.assert_array_equal(got.centres, want.centres)
        np.testing.assert_array_equal(got.velocities, want.velocities)
        np.testing.assert_array_equal(got.radii, want.radii)


@settings(max_examples=30, deadline=None)
@given(n=st.integers(0, 40), nq=st.integers(0, 10), nd=st.integers(0, 10),
       seed=st.integers(0, 2**31 - 1), far=st.floats(0.5, 20.0))
def test_the_tree_search_finds_what_the_dense_pass_finds(n: int, nq: int, nd: int, seed: int,
                                                         far: float) -> None:
    # Large fleets search with a KD-tree, small ones with one dense pass: the same rows.
    rng = np.random.default_rng(seed)
    P, Q, D = (np.c_[rng.uniform(-30, 30, (m, 2)), rng.uniform(0, 1, m)] for m in (n, nq, nd))
    lost = np.flatnonzero(rng.uniform(size=n) < 0.2)
    dense, tree = _near_dense(P, Q, D, far, lost), _near_tree(P, Q, D, far, lost)
    for k in range(n):
        for a, b in zip(dense, tree, strict=True):
            assert a(k) == b(k), k


def test_a_failed_law_holds_the_robots_still_or_raises() -> None:
    def fleet() -> FleetController:
        ctrl = FleetController(2, [TrackerParams()] * 2, DT)
        for i in range(2):
            ctrl.set_command(i, Command(version=1, law="path", params={
                "motion": "straight", "speed": 0.5, "heading": 0.0}), np.zeros(3), 0.0)
        return ctrl

    ctrl = fleet()
    real, broken = ctrl.step, [True]

    def flaky(*args: object) -> tuple[np.ndarray, np.ndarray]:
        if broken[0]:
            raise RuntimeError("a bug")
        return real(*args)  # type: ignore[arg-type]
    ctrl.step = flaky  # type: ignore[method-assign,assignment]
    failures: list[Exception] = []
    world = World([[0.0, 0.0, 0.0], [0.0, 3.0, 0.0]])
    held = FleetStepper(ctrl, world, on_failure=failures.append)
    nobody = IndexedLeaders(np.array([-1, -1]))
    held.step(0.0, nobody)
    assert held.failed and len(failures) == 1 and held.vel.tolist() == [[0.0, 0.0]] * 2
    np.testing.assert_array_equal(world.poses()[:, :2], [[0.0, 0.0], [0.0, 3.0]])
    broken[0] = False
    held.step(DT, nobody)  # the next step tries again
    assert not held.failed and len(failures) == 1 and held.vel[:, 0].tolist() == [0.5, 0.5]
    raising = fleet()
    raising.step = lambda *a: (_ for _ in ()).throw(RuntimeError("a bug"))  # type: ignore[method-assign]
    with pytest.raises(RuntimeError, match="a bug"):
        FleetStepper(raising, World([[0.0, 0.0, 0.0], [0.0, 3.0, 0.0]])).step(0.0, nobody)
