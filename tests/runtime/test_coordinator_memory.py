"""What a coordinator keeps per pose: nothing for good. A real-time run of hours must not
grow with its length (it kept every pose, ≈ 370 bytes each: 2.6 GB an hour at 100 robots
and 20 Hz)."""

from __future__ import annotations

import time
import tracemalloc

from services.config import Clock, CoordinatorConfig
from services.coordinator import Coordinator

from .test_deadline import _coordinator, _pose
from .test_hosted import _column
from .zfix import hub


def _feed(coord: Coordinator, seqs: range) -> None:
    for k in seqs:
        for rid in ("r0", "r1"):
            coord.handle("pose", _pose(rid, k, time.monotonic()))  # fresh bytes, as they come


def test_a_real_time_coordinator_keeps_nothing_per_pose() -> None:
    with _coordinator() as coord:
        _feed(coord, range(2_000))  # warm: every robot's state, the dicts' own sizes
        tracemalloc.start()
        try:
            before = tracemalloc.get_traced_memory()[0]
            _feed(coord, range(2_000, 22_000))
            grew = tracemalloc.get_traced_memory()[0] - before
        finally:
            tracemalloc.stop()
        assert coord.poses["r1"]["seq"] == 21_999 and not coord.barrier.by_seq
        assert grew < 200_000, f"{grew} bytes kept for 40 000 poses"


def test_a_lockstep_coordinator_keeps_poses_from_the_step_before_on() -> None:
    with hub() as h:
        coord = Coordinator(h.open(), "mem", _column(2),
                            config=CoordinatorConfig(clock=Clock.LOCKSTEP))
        try:
            for rid in ("r0", "r1"):
                coord.roster.token_up(rid)
            coord.step = 40  # the barrier waits for step 40's poses
            _feed(coord, range(0, 39))  # (a robot's first life, or one joining late)
            assert not coord.barrier.by_seq and coord.poses["r0"]["seq"] == 38
            _feed(coord, range(39, 42))
            assert sorted(coord.barrier.by_seq) == [39, 40, 41]
            assert sorted(coord.barrier.by_seq[40]) == ["r0", "r1"]
        finally:
            coord.close()
