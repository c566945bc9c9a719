"""The real-time pose deadline judges robots by when their poses arrived, not by when a
busy coordinator got to them."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

from services import keys
from services.config import Clock, CoordinatorConfig
from services.coordinator import Coordinator
from services.messages import encode_pose

from .test_hosted import _column
from .zfix import hub


@contextmanager
def _coordinator() -> Iterator[Coordinator]:
    """A real-time coordinator (2 s deadline) of a column of two, both robots alive."""
    with hub() as h:
        coord = Coordinator(h.open(), "dl", _column(2),
                            config=CoordinatorConfig(clock=Clock.REALTIME, deadline=2.0))
        try:
            for rid in ("r0", "r1"):
                coord.roster.token_up(rid)
            yield coord
        finally:
            coord.close()


def _pose(rid: str, seq: int, heard: float) -> tuple[str, bytes, float]:
    return (keys.pose("dl", rid), encode_pose(rid, seq, 0.05 * seq, (0.0, 0.0, 0.0), 0.0, 0.0,
                                             "keep"), heard)


def test_a_coordinator_behind_its_inbox_does_not_call_robots_hung() -> None:
    with _coordinator() as coord:
        now = time.monotonic()
        # Both spoke 3 s ago; the loop is only now handling those poses, and r0's
        # newer one waits in the inbox: the coordinator is 3 s behind, not they.
        coord.handle("pose", _pose("r0", 1, now - 3.0))
        coord.handle("pose", _pose("r1", 1, now - 3.0))
        coord.inbox.put(("pose", _pose("r0", 2, now)))
        coord._check_deadline()
        assert coord.roster.hung() == set()
        # Caught up: r0 spoke just now, r1 has been silent for 3 s - hung.
        coord.drain(0.0)
        assert coord.inbox.empty()
        coord._check_deadline()
        assert coord.roster.hung() == {"r1"}


def test_a_coordinator_that_did_not_run_does_not_count_its_stall() -> None:
    with _coordinator() as coord:
        now = time.monotonic()
        # Both spoke 2.5 s ago, and the last check was 2.6 s ago: the machine
        # stalled the coordinator with the robots. 2.6 - 1.0 s are not counted.
        coord.handle("pose", _pose("r0", 1, now - 2.5))
        coord.handle("pose", _pose("r1", 1, now - 2.5))
        coord.deadline.checked = now - 2.6
        coord._check_deadline()
        assert coord.roster.hung() == set()
        assert coord.deadline.stalls == 1
        for rid in ("r0", "r1"):
            # Charged for the second of the stall the deadline allows, no more.
            assert 0.9 - 0.01 <= time.monotonic() - coord.intake.seen[rid] <= 0.9 + 0.5
        # Back on schedule, r0 speaks and r1 stays silent: r1 is hung once its
        # counted silence passes the deadline and the margin a robot late alone is
        # given (2.5 s: here, 1.7 s more of it).
        coord.handle("pose", _pose("r0", 2, time.monotonic()))
        coord.intake.seen["r1"] -= 1.7
        coord._check_deadline()
        assert coord.deadline.stalls == 1
        assert coord.roster.hung() == {"r1"}


def test_a_stopped_robot_under_a_running_coordinator_is_hung() -> None:
    with _coordinator() as coord:
        now = time.monotonic()
        coord.handle("pose", _pose("r0", 1, now))
        coord.handle("pose", _pose("r1", 1, now - 2.7))  # (past the deadline and margin)
        coord.deadline.checked = now - 0.05  # the coordinator ran its checks on time
        coord._check_deadline()
        assert coord.deadline.stalls == 0
        assert coord.roster.hung() == {"r1"}
