"""The real-time pose deadline judges robots by when their poses arrived, not by when a
busy coordinator got to them."""

from __future__ import annotations

import time

from services import keys
from services.coordinator import Coordinator
from services.messages import encode_pose

from .test_hosted import _column
from .zfix import hub


def _pose(rid: str, seq: int, heard: float) -> tuple[str, bytes, float]:
    return (keys.pose("dl", rid), encode_pose(rid, seq, 0.05 * seq, (0.0, 0.0, 0.0), 0.0, 0.0,
                                             "keep"), heard)


def test_a_coordinator_behind_its_inbox_does_not_call_robots_hung() -> None:
    with hub() as h:
        coord = Coordinator(h.open(), "dl", _column(2), clock="realtime", deadline=2.0)
        try:
            coord.alive |= {"r0", "r1"}
            now = time.monotonic()
            # Both spoke 3 s ago; the loop is only now handling those poses, and r0's
            # newer one waits in the inbox: the coordinator is 3 s behind, not they.
            coord.handle("pose", _pose("r0", 1, now - 3.0))
            coord.handle("pose", _pose("r1", 1, now - 3.0))
            coord.inbox.put(("pose", _pose("r0", 2, now)))
            coord._check_deadline()
            assert coord.hung == set()
            # Caught up: r0 spoke just now, r1 has been silent for 3 s - hung.
            coord.drain(0.0)
            assert coord.inbox.empty()
            coord._check_deadline()
            assert coord.hung == {"r1"}
        finally:
            coord.close()
