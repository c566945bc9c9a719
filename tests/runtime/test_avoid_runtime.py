"""Robots in separate sessions see each other (ghosts, collision cone): a head-on swap."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
import zenoh

from formation_lib.avoidance import AvoidanceParams
from formation_lib.engine import simulate
from formation_lib.scenario import parse_scenario
from formation_lib.spec import RobotSpec
from services import keys
from services.messages import encode_pose, unpack
from services.robot import Host

from .zfix import fleet, hub, until

SWAP = """
name = "swap"
dt = 0.05
duration = 40.0
[defaults]
radius = 0.25
v_max = 1.0
[[robots]]
id = "A"
pose = [-5.0, 0.0, 0.0]
[[robots]]
id = "B"
pose = [5.0, 0.0, 3.141592653589793]
[formation]
ids = ["A", "B"]
A = [[0, 1], [0, 0]]
D = [[0, 10.0], [0, 0]]
Gamma = [[0, 0.0], [0, 0]]
anchor = [5.0, 0.0, 0.0]
[init]
law = "lnf"
[avoidance]
enabled = true
horizon = 3.0
"""


@pytest.mark.parametrize("hosts", [0, 1])
def test_head_on_swap_over_zenoh_keeps_clear_and_matches_the_engine(hosts: int) -> None:
    # hosts=1: both robots in one host, each other's neighbours from the host's own state.
    sc = parse_scenario(SWAP)
    steps = 500
    ref = simulate(sc.setup, "pymunk")
    poses: dict[str, dict[int, tuple[float, float]]] = {"A": {}, "B": {}}
    with hub() as h, fleet(h, sc, f"swap{hosts}", hosts=hosts) as (coord, nodes, stop):
        w = h.open()

        def on_pose(s: Any) -> None:
            m = unpack(s.payload.to_bytes())
            poses[m["id"]][m["seq"]] = (m["x"], m["y"])

        sub = w.declare_subscriber(keys.all_poses(f"swap{hosts}"), on_pose)
        assert coord.run(stop, steps=steps)
        final = {n.id: n.pose().copy() for n in nodes}
        sub.undeclare()
    common = sorted(set(poses["A"]) & set(poses["B"]))
    gap = min(np.hypot(*(np.subtract(poses["A"][k], poses["B"][k]))) for k in common)
    assert gap >= 0.5  # never closer than r_A + r_B
    for k, rid in enumerate(ref.ids):
        assert np.abs(final[rid][:2] - ref.poses[steps, k, :2]).max() <= 1e-9
    assert threading.active_count() < 50


def test_twenty_robots_in_two_hosts_avoid_as_the_engine() -> None:
    # Each host sees its own robots, the other host's (as outside robots, from their
    # poses) and the discs: the start of the obstacle field, where robots cross to their
    # slots and deflect, equals the engine step for step.
    from pathlib import Path

    from formation_lib.engine import Simulation
    from formation_lib.scenario import load_scenario

    sc = load_scenario(Path(__file__).resolve().parents[2] / "examples"
                       / "obstacle_field_20.toml")
    steps = 40
    ref = Simulation(sc.setup, "pymunk")
    deflected = np.zeros(len(ref.ids), dtype=bool)
    for _ in range(steps):
        ref.step()
        deflected |= ref.ctrl.avoided
    assert deflected.sum() >= 3  # (else this tests little)
    with hub() as h, fleet(h, sc, "field2", hosts=2) as (coord, nodes, stop):
        assert coord.run(stop, steps=steps)
        final = {n.id: n.pose().copy() for n in nodes}
    P = ref.poses()
    for k, rid in enumerate(ref.ids):
        assert np.abs(final[rid][:2] - P[k, :2]).max() <= 1e-9, rid


@dataclass
class _Avoider:
    """A lone lockstep robot ``A`` with avoidance (its steps run by the test) and a
    session that speaks for its neighbours."""

    host: Host
    test: zenoh.Session
    fleet: str
    stop: threading.Event

    def put(self, rid: str, seq: int) -> None:
        self.test.put(keys.pose(self.fleet, rid), encode_pose(
            rid, seq, 0.05 * seq, (float(seq), 1.0, 0.0), 0.5, 0.0, "keep"))

    def until(self, pred: Any, what: str) -> None:
        end = time.monotonic() + 5.0
        while not pred():
            assert time.monotonic() < end, f"timed out waiting for {what}"
            self.stop.wait(0.01)

    def step_from(self, want: int) -> tuple[threading.Thread, list[Any]]:
        """``A``'s view of its neighbours as of step ``want``, worked out in a thread."""
        got: list[Any] = []
        th = threading.Thread(target=lambda: got.append(self.host._neighbours_of(want,
                                                                                 self.stop)))
        th.start()
        return th, got


@contextmanager
def _avoider(fleet_name: str) -> Iterator[_Avoider]:
    with hub() as h:
        host = Host(h.open(), fleet_name, [RobotSpec(id="A", pose=(0.0, 0.0, 0.0))],
                    avoidance=AvoidanceParams())
        a = _Avoider(host, h.open(), fleet_name, threading.Event())
        try:
            yield a
        finally:
            a.stop.set()
            host.close()


def test_a_lockstep_step_sees_each_neighbour_as_of_the_step_before() -> None:
    """The engine steps k from every robot's pose of step k-1. Over Zenoh a neighbour's
    pose of step k can be in before a robot takes step k (it got the tick first), and
    one of k-1 after the tick (another path through the router): both were seen, and
    the robot took the wrong pose (a two-host run 6 mm off the engine)."""
    with _avoider("nbstep") as a:
        for rid, seq in (("B", 3), ("B", 4), ("B", 5), ("C", 3)):
            a.put(rid, seq)
        a.until(lambda: len(a.host.mail) == 4, "the four poses in the robot's mail")
        th, got = a.step_from(4)
        # C was at step 3, so it publishes step 4: the step waits for it.
        a.until(lambda: a.host.wake_on_others, "the step to wait for C")
        assert th.is_alive()
        a.put("C", 4)
        th.join(5.0)
        assert not th.is_alive() and got == [None]
        assert {r: m["seq"] for r, m in a.host.others.items()} == {"B": 4, "C": 4}
        assert a.host.others["B"]["x"] == 4.0


def test_a_neighbour_that_spoke_before_us_is_fetched_at_the_first_step() -> None:
    # B said where it is before A's subscription existed: at its first step A asks the
    # fleet's pose keys for their recent poses, and sees B as of step 0.
    fleet_name = "nbfirst"
    with hub() as h:
        b = Host(h.open(), fleet_name, [RobotSpec(id="B", pose=(2.0, 3.0, 0.5))])
        b.publish()
        # And a pose key that answers junk: it is counted, and costs no one else's answer.
        rogue = h.open().declare_queryable(keys.pose(fleet_name, "Z"),
                                           lambda q: q.reply(q.key_expr, b"\xc1"))
        a = Host(h.open(), fleet_name, [RobotSpec(id="A", pose=(0.0, 0.0, 0.0))],
                 avoidance=AvoidanceParams())
        try:
            assert a._neighbours_of(0, threading.Event()) is None
            m = a.others["B"]
            assert (m["seq"], m["x"], m["y"], m["theta"]) == (0, 2.0, 3.0, 0.5)
            assert a.others_fetched and len(a.others) == 1
            assert a.shared.dropped == {"history": 1}, a.shared.dropped
        finally:
            rogue.undeclare()
            a.close()
            b.close()


def test_a_lockstep_neighbour_that_left_is_forgotten_after_one_wait() -> None:
    """A neighbour heard at step k-2 whose pose of k-1 does not come within the wait
    has left (the coordinator no longer waits for it): it is forgotten, as the engine
    takes a removed body out, instead of standing as an obstacle where it ended; it is
    seen again as soon as it speaks."""
    with _avoider("nbleft") as a:
        for rid, seq in (("B", 3), ("B", 4), ("C", 3), ("C", 4)):
            a.put(rid, seq)
        a.until(lambda: len(a.host.mail) == 4, "the four poses in the robot's mail")
        th, got = a.step_from(5)
        a.until(lambda: a.host.wake_on_others, "the step to wait for B and C")
        a.put("C", 5)  # C goes on; B has gone
        th.join(5.0)
        assert not th.is_alive() and got == [None]
        assert {r: m["seq"] for r, m in a.host.others.items()} == {"C": 5}
        assert "B" not in a.host.others_steps
        a.put("B", 6)  # B speaks again (a new process, or one that was stopped)
        a.put("C", 6)
        a.until(lambda: len(a.host.mail) == 2, "the two poses in the robot's mail")
        th, got = a.step_from(6)
        th.join(5.0)
        assert not th.is_alive() and got == [None]
        assert {r: m["seq"] for r, m in a.host.others.items()} == {"B": 6, "C": 6}


PASS_REMOVED = """
name = "pass_removed"
dt = 0.05
duration = 10.0
engine = "pymunk"
[defaults]
radius = 0.25
v_max = 1.5
omega_max = 2.0
[[robots]]
id = "a"
pose = [0.0, 0.0, 0.0]
[[robots]]
id = "b"
pose = [-1.5, 0.0, 0.0]
[[robots]]
id = "c"
pose = [-3.0, 0.0, 0.0]
[formation]
shape = "column"
spacing = 1.5
architecture = "local"
[leader]
motion = "straight"
speed = 0.5
heading = 0.0
[init]
law = "none"
[keep]
law = "pursuit"
k_s = 0.5
[avoidance]
enabled = true
horizon = 3.0
[[events]]
t = 2.0
kind = "remove"
id = "b"
"""


def test_a_removed_robot_is_an_obstacle_where_it_stopped_as_in_the_engine() -> None:
    """``remove`` of the middle of a column: ``c`` is re-attached behind ``a``, its slot
    kept, so its way runs through the spot where ``b`` stopped. ``b``'s process stands
    there, an obstacle its neighbour's collision cone sees; the engine keeps ``b``'s
    body there too (it used to take it out, and ``c`` drove through it, 5 mm off its
    centre), so ``c`` steers round it in both, and the run equals the engine."""
    sc = parse_scenario(PASS_REMOVED)
    steps = 200
    ref = simulate(sc.setup, "pymunk")
    ib, ic = ref.ids.index("b"), ref.ids.index("c")
    stop_at = ref.poses[int(round(2.0 / sc.setup.dt)), ib]
    assert (ref.poses[41:, ib] == stop_at).all()  # (it stopped, and stands)
    gap = np.hypot(*(ref.poses[41:, ic, :2] - stop_at[:2]).T)
    assert 0.5 <= gap.min() < 0.7  # close by, and never closer than r_b + r_c
    assert ref.poses[steps, ic, 0] > stop_at[0] + 2  # (and it got past)
    path: dict[int, tuple[float, float]] = {}
    with hub() as h, fleet(h, sc, "pass-removed") as (coord, nodes, stop):
        w = h.open()

        def on_pose(s: Any) -> None:
            m = unpack(s.payload.to_bytes())
            if m["id"] == "c":
                path[m["seq"]] = (m["x"], m["y"])

        sub = w.declare_subscriber(keys.pose("pass-removed", "c"), on_pose)
        assert coord.run(stop, steps=steps)
        nb = next(n for n in nodes if n.id == "b")
        until(lambda: nb.seq >= steps, "b takes the last tick")  # (not waited on: out)
        final = {n.id: n.pose().copy() for n in nodes}
        sub.undeclare()
    for k, rid in enumerate(ref.ids):
        np.testing.assert_allclose(final[rid], ref.poses[steps, k], rtol=0, atol=1e-9,
                                   err_msg=rid)
    seen = sorted(q for q in path if 41 <= q <= steps)
    assert len(seen) >= steps - 45
    assert min(np.hypot(*np.subtract(path[q], stop_at[:2])) for q in seen) >= 0.5
