"""Poses that must not poison the coordinator's view of a robot (real time): a seq far
ahead is dropped, a stream of the robot's own re-bases after one stray pose, a token
with no pose is not attached."""

from __future__ import annotations

import time

from services import keys
from services.config import Clock, CoordinatorConfig
from services.coordinator import SEQ_STREAK, Coordinator, open_formation
from services.messages import encode_pose

from .zfix import hub, joins

FLEET = "hp"


def _pose(c: Coordinator, seq: int, x: float = 0.0) -> None:
    c.handle("pose", (keys.pose(FLEET, "a"), encode_pose("a", seq, 0.0, (x, 0.0, 0.0), 0.0,
                                                         0.0, "hold"), time.monotonic()))


def test_a_seq_far_ahead_is_dropped_and_the_real_poses_go_on() -> None:
    with hub() as h:
        c = Coordinator(h.open(), FLEET, open_formation("column", 2.0),
                        config=CoordinatorConfig(clock=Clock.REALTIME))
        try:
            c.started = True
            joins(c, "a")
            c.drain(0.0)
            for k in range(1, 6):
                _pose(c, k)
            _pose(c, 2**64 - 1, x=99.0)  # forged
            assert c.poses["a"]["seq"] == 5 and c.dropped["seq_ahead"] == 1
            _pose(c, 6, x=1.0)
            assert c.poses["a"]["seq"] == 6 and c.poses["a"]["x"] == 1.0
            _pose(c, 2, x=98.0)  # one stale pose: dropped, and nothing re-based
            _pose(c, 7, x=2.0)
            assert c.poses["a"]["seq"] == 7 and c.dropped["out_of_order"] == 1
        finally:
            c.close()


def test_a_stray_pose_taken_before_the_real_ones_is_left_behind() -> None:
    """A robot's first pose heard is a forged one far ahead (nothing to judge it by): its
    own poses then all go back from it; SEQ_STREAK of them in a row re-base on them."""
    with hub() as h:
        c = Coordinator(h.open(), FLEET, open_formation("column", 2.0),
                        config=CoordinatorConfig(clock=Clock.REALTIME))
        try:
            c.started = True
            joins(c, "a", pose=None)
            c.drain(0.0)
            _pose(c, 2**62, x=99.0)
            for k in range(1, SEQ_STREAK):
                _pose(c, k, x=float(k))
                assert c.poses["a"]["seq"] == 2**62
            _pose(c, SEQ_STREAK, x=3.0)
            assert c.poses["a"]["seq"] == SEQ_STREAK and c.poses["a"]["x"] == 3.0
            assert c.dropped["seq_rebased"] == 1
        finally:
            c.close()


def test_a_token_alone_is_not_attached_until_its_robot_speaks() -> None:
    with hub() as h:
        c = Coordinator(h.open(), FLEET, open_formation("column", 2.0),
                        config=CoordinatorConfig(clock=Clock.REALTIME))
        try:
            c.started = True
            joins(c, "a", pose=None)
            joins(c, "b", pose=None)
            c.drain(0.0)
            assert c.director.graph.ids == ()
            c.inbox.put(("pose", (keys.pose(FLEET, "a"), encode_pose(
                "a", 0, 0.0, (0.0, 0.0, 0.0), 0.0, 0.0, "hold"), time.monotonic())))
            c.drain(0.0)
            assert c.director.graph.ids == ("a",)
            c.inbox.put(("alive", (keys.alive(FLEET, "b"), False)))  # b never spoke: gone
            c.drain(0.0)
            assert c.director.graph.ids == ("a",) and c.roster["b"].wait is None
        finally:
            c.close()
