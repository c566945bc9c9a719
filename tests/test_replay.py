"""Reading a logger MCAP back: receive times, and the formation at one instant."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from services import keys
from services.logger import McapLog
from services.replay import read_recording

PERIOD = 0.05  # s
T0 = 1_000.0  # s, the logger's wall clock at the first pose


def _write(path: Path, runs: dict[str, tuple[float, int]], speed: float = 0.5) -> None:
    """Robots that drive along x at ``speed`` (m/s), each from its own start (s after
    T0) for its own number of steps, counting its steps from 0: as in real time, step k
    of two robots is not one instant. Each pose is logged at the instant it is of."""
    log = McapLog(path)
    rows = sorted((start + k * PERIOD, rid, k) for rid, (start, n) in runs.items()
                  for k in range(n))
    for t, rid, k in rows:
        log.write(keys.pose("f", rid), {"id": rid, "seq": k, "t": k * PERIOD,
                                        "x": speed * t, "y": 0.0, "theta": 0.0},
                  "pose", t_ns=round((T0 + t) * 1e9))
    log.close()


def test_receive_times_are_the_logger_clock_in_seconds(tmp_path: Path) -> None:
    _write(tmp_path / "r.mcap", {"a": (0.0, 4), "b": (0.12, 2)})
    rec = read_recording(tmp_path / "r.mcap")
    assert rec.ids == ["a", "b"] and rec.received.shape == (4, 2)
    assert_allclose(rec.received[:, 0], T0 + PERIOD * np.arange(4), atol=1e-6)
    assert_allclose(rec.received[:2, 1], T0 + 0.12 + PERIOD * np.arange(2), atol=1e-6)
    assert np.isnan(rec.received[2:, 1]).all()


def test_the_final_frame_is_one_instant_not_one_step(tmp_path: Path) -> None:
    # b started 3 periods after a, so at the end a's step k is 3 periods after b's.
    _write(tmp_path / "r.mcap", {"a": (0.0, 40), "b": (3 * PERIOD, 37)})
    rec = read_recording(tmp_path / "r.mcap")
    by_step = rec.poses[36]
    assert by_step[0, 0] - by_step[1, 0] == pytest.approx(-3 * PERIOD * 0.5)
    frame = rec.frame_at()
    # Both at the last instant each was heard from: t = 39 periods.
    assert_allclose(frame[:, 0], 0.5 * 39 * PERIOD, atol=1e-9)
    assert_allclose(frame[:, 1:], 0.0)


def test_frame_at_a_given_instant_takes_each_robots_newest_pose_by_then(tmp_path: Path) -> None:
    _write(tmp_path / "r.mcap", {"a": (0.0, 40), "b": (0.51, 10)})
    rec = read_recording(tmp_path / "r.mcap")
    frame = rec.frame_at(T0 + 0.53)  # a's newest is at 0.50, b's at 0.51
    assert_allclose(frame[:, 0], [0.25, 0.255], atol=1e-9)
    early = rec.frame_at(T0 + 0.2)  # b not heard from yet
    assert_allclose(early[0], [0.1, 0.0, 0.0], atol=1e-9)
    assert np.isnan(early[1]).all()


def test_a_robot_that_stopped_early_is_left_out_of_the_instant(tmp_path: Path) -> None:
    # b was killed at 0.5 s: the final instant is that of the robots still running.
    _write(tmp_path / "r.mcap", {"a": (0.0, 40), "b": (0.0, 11), "c": (0.01, 39)})
    rec = read_recording(tmp_path / "r.mcap")
    frame = rec.frame_at(among=["a", "c"])
    # c was last heard at 1.91 s: a at its newest by then (1.90 s), c at its last.
    assert_allclose(frame[[0, 2], 0], [0.5 * 1.90, 0.5 * 1.91], atol=1e-9)
    assert_allclose(frame[1, 0], 0.5 * 0.5, atol=1e-9)  # b's last pose
    # Over every robot, the instant is b's last.
    assert_allclose(rec.frame_at()[:, 0], [0.25, 0.25, 0.5 * 0.46], atol=1e-9)


def test_an_unknown_robot_is_named(tmp_path: Path) -> None:
    _write(tmp_path / "r.mcap", {"a": (0.0, 4)})
    rec = read_recording(tmp_path / "r.mcap")
    with pytest.raises(ValueError, match=r"no poses of \['zz'\]"):
        rec.frame_at(among=["a", "zz"])
