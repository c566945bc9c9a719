"""Reading a logger MCAP back: receive times, and the formation at one instant."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from services import keys
from services.logger import McapLog
from services.replay import STEP_DENSITY, STEP_SLACK, _step_layout, read_recording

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
    assert rec.received is not None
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


def test_a_file_that_is_no_mcap_is_refused_by_name_and_recover_leaves_nothing(
        tmp_path: Path) -> None:
    from services.replay import RecordingError, recover_mcap

    junk = tmp_path / "junk.mcap"
    junk.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(RecordingError, match="junk.mcap is not an MCAP recording"):
        read_recording(junk)
    with pytest.raises(RecordingError):
        recover_mcap(junk, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()
    with pytest.raises(FileNotFoundError):
        recover_mcap(tmp_path / "none.mcap", tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()
    # A logger killed as it started (the magic and nothing whole): an empty recording.
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(b"\x89MCAP0\r\n")
    rec = read_recording(cut)
    assert rec.ids == [] and not rec.complete


def test_messages_that_are_not_the_loggers_are_left_out_and_counted(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "mixed.mcap"
    with path.open("wb") as fh:
        w = Writer(fh)
        w.start()
        pose = w.register_channel(keys.pose("f", "a"), "json", 0)
        events = w.register_channel(keys.events("f"), "json", 0)
        good = [{"id": "a", "seq": k, "t": 0.1 * k, "x": float(k), "y": 0.0, "theta": 0.0}
                for k in range(3)]
        bad = [b"\x93not json", b"[1, 2]", b'{"id": "a", "seq": -1, "t": 0, "x": 0, "y": 0, '
               b'"theta": 0}', b'{"id": "a", "seq": "4", "t": 0, "x": 0, "y": 0, "theta": 0}',
               b'{"id": "a", "seq": 5, "t": 0, "x": NaN, "y": 0, "theta": 0}',
               b'{"id": 7, "seq": 6, "t": 0, "x": 0, "y": 0, "theta": 0}',
               b'{"id": "a", "seq": 7, "t": 0, "y": 0, "theta": 0}']
        for k, data in enumerate([json.dumps(g).encode() for g in good] + bad):
            w.add_message(pose, k, data, k)
        w.add_message(events, 99, b'{"t": 1, "kind": "graph", "detail": {"graph": {"A": 1}}}',
                      99)
        w.add_message(events, 100, b'{"t": 1, "kind": "joined", "detail": 3}', 100)
        w.finish()
    rec = read_recording(path)
    assert rec.ids == ["a"] and rec.skipped == len(bad) + 1
    assert_allclose(rec.poses[:, 0, 0], [0.0, 1.0, 2.0])
    assert len(rec.events) == 2 and rec.graph is None


def test_a_logged_nan_is_strict_json_null_and_the_pose_is_left_out(tmp_path: Path) -> None:
    """What a bad robot sends is recorded as it came, as JSON that any reader takes:
    JSON has no NaN or infinity (Foxglove's reader refuses the ``NaN`` json.dumps
    writes), so they are null."""
    from mcap.reader import make_reader

    path = tmp_path / "nan.mcap"
    log = McapLog(path)
    msgs = [{"id": "a", "seq": 0, "t": 0.0, "x": 1.0, "y": 0.0, "theta": 0.0},
            {"id": "a", "seq": 1, "t": 0.05, "x": float("nan"), "y": float("inf"),
             "theta": -float("inf"), "extra": {3: b"\x00\x01", "l": (1.5, None)}}]
    for k, m in enumerate(msgs):
        log.write(keys.pose("f", "a"), m, "pose", t_ns=k)
    log.close()

    def refuse(token: str) -> None:
        raise AssertionError(f"not strict JSON: {token}")
    with path.open("rb") as fh:
        got = [json.loads(m.data, parse_constant=refuse)
               for _, _, m in make_reader(fh).iter_messages()]
    assert got[0] == msgs[0]
    assert got[1] == {"id": "a", "seq": 1, "t": 0.05, "x": None, "y": None, "theta": None,
                      "extra": {"3": {"bytes": 2}, "l": [1.5, None]}}
    rec = read_recording(path)
    assert rec.skipped == 1 and int((~np.isnan(rec.poses[:, 0, 0])).sum()) == 1


def test_formation_plot_says_why_it_cannot_plot(tmp_path: Path) -> None:
    import subprocess
    import sys

    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    empty = tmp_path / "empty.mcap"
    log = McapLog(empty)
    log.close()
    for path, said in ((junk, "is not an MCAP recording"), (empty, "no robot poses in"),
                       (tmp_path / "none.mcap", "No such file")):
        res = subprocess.run([sys.executable, "-m", "services.cli", "plot", str(path), "-o",
                              str(tmp_path / "p.png")], capture_output=True, text=True,
                             timeout=120)
        assert res.returncode == 2 and said in res.stderr, res.stderr
        assert "Traceback" not in res.stderr
    assert not (tmp_path / "p.png").exists()


def _log_poses(path: Path, rows: Sequence[tuple[str, int, list[float]] | tuple[str, bool]]
               | Sequence[tuple[Any, ...]]) -> None:
    """Poses ``(robot, seq, (x, y, theta))`` and liveliness ``(robot, alive)`` logged in
    the given order, 1 ms apart, as the logger writes them."""
    log = McapLog(path)
    for i, row in enumerate(rows):
        if len(row) == 2:
            rid, up = row
            log.write(keys.alive("f", rid), {"id": rid, "alive": up}, "alive",
                      t_ns=i * 1_000_000)
            continue
        rid, seq, (x, y, th) = row
        log.write(keys.pose("f", rid), {"id": rid, "seq": seq, "t": seq * PERIOD, "x": x,
                                        "y": y, "theta": th}, "pose", t_ns=i * 1_000_000)
    log.close()


def test_a_robot_started_again_counting_from_0_gets_a_column_of_its_own(
        tmp_path: Path) -> None:
    """Real time: a process started again under its id counts its steps from 0, so its
    second life must not overwrite the first's rows."""
    first = [("a", k, [float(k), 0.0, 0.0]) for k in range(6)]
    second = [("a", k, [10.0 + k, 1.0, 0.0]) for k in range(3)]
    b = [("b", k, [float(k), 5.0, 0.0]) for k in range(10)]
    rows = [("a", True), ("b", True), *first, b[0], b[1],
            ("a", 4, [4.0, 0.0, 0.0]),  # a stale copy in the same life: not a new one
            ("a", False), ("a", 5, [5.0, 0.0, 0.0]),  # in flight when its token went
            *b[2:6], second[0], ("a", True), *second[1:], *b[6:]]  # (ahead of its token)
    _log_poses(tmp_path / "r.mcap", rows)
    rec = read_recording(tmp_path / "r.mcap")
    assert rec.ids == ["a", "a#2", "b"] and rec.skipped == 0
    assert rec.lives == {"a": ["a", "a#2"], "b": ["b"]}
    assert_allclose(rec.poses[:6, 0, 0], np.arange(6.0))
    assert_allclose(rec.poses[:3, 1], [[10.0, 1.0, 0.0], [11.0, 1.0, 0.0], [12.0, 1.0, 0.0]])
    assert np.isnan(rec.poses[3:, 1]).all()
    # The fleet when the second life was last heard from: a in it, b at its newest by
    # then, the first life gone from the frame.
    end = rec.frame_at()
    assert_allclose(end[1:, 0], [12.0, 5.0]) and np.isnan(end[0]).all()
    # Before the second life was heard from: the first life's last pose, no second.
    t_before = rows.index(second[0]) * 1e-3
    before = rec.frame_at(t_before - 1e-6)
    assert_allclose(before[0], [5.0, 0.0, 0.0]) and np.isnan(before[1]).all()


@pytest.mark.parametrize("late", [0, 5 * STEP_SLACK])
def test_a_life_that_goes_on_from_the_steps_before_stays_in_its_column(
        tmp_path: Path, late: int) -> None:
    # Lockstep: a robot started again says where it is (seq 0) until its first tick,
    # then takes the fleet's step; and a token cut off by its lease and back, the
    # process running on, goes on counting. (late: a logger started late in a long run.)
    rows = [("a", True), *[("a", late + k, [float(k), 0.0, 0.0]) for k in range(4)],
            ("a", False), ("a", True), ("a", 0, [6.5, 0.0, 0.0]), ("a", 0, [6.5, 0.0, 0.0]),
            *[("a", late + k, [float(k), 0.0, 0.0]) for k in range(7, 9)],
            ("a", False), ("a", True), ("a", late + 9, [9.0, 0.0, 0.0])]
    _log_poses(tmp_path / "r.mcap", rows)
    rec = read_recording(tmp_path / "r.mcap")
    assert rec.ids == ["a"] and rec.lives == {"a": ["a"]} and rec.outliers == 1
    assert rec.first_step == late
    assert_allclose(np.flatnonzero(np.isfinite(rec.poses[:, 0, 0])), [0, 1, 2, 3, 7, 8, 9])
    assert_allclose(rec.poses[[0, 7], 0, 0], [0.0, 7.0])  # step 0 is the first life's


def test_a_stray_pose_of_a_far_step_is_left_out_not_laid_out(tmp_path: Path) -> None:
    """Any integer seq >= 0 is a valid pose on the wire; the rows are dense, so one pose of
    step 2**40 (24 TiB of rows) published on a robot's key must not cost the recording."""
    run = [(rid, k, [float(k), float(j), 0.0]) for k in range(5)
           for j, rid in enumerate(("a", "b"))]
    stray = [("a", 2**40, [9.0, 9.0, 0.0]), ("z", 2**62, [1.0, 1.0, 0.0]),
             ("b", 3 + 4 * 10 + STEP_SLACK, [7.0, 7.0, 0.0])]
    _log_poses(tmp_path / "r.mcap", run[:6] + stray + run[6:])
    rec = read_recording(tmp_path / "r.mcap")
    assert rec.ids == ["a", "b"] and rec.outliers == 3 and rec.skipped == 0
    assert rec.poses.shape == (5, 2, 3) and rec.first_step == 0
    assert_allclose(rec.poses[:, :, 0], np.repeat(np.arange(5.0)[:, None], 2, axis=1))
    assert_allclose(rec.steps, np.arange(5))


def test_a_late_logger_lays_out_the_steps_it_heard_from_the_first(tmp_path: Path) -> None:
    first = 5 * STEP_SLACK
    _log_poses(tmp_path / "r.mcap", [("a", first + k, [float(k), 0.0, 0.0]) for k in range(4)])
    rec = read_recording(tmp_path / "r.mcap")
    assert rec.first_step == first and rec.outliers == 0 and rec.poses.shape == (4, 1, 3)
    assert_allclose(rec.steps, first + np.arange(4))
    assert_allclose(rec.t, (first + np.arange(4)) * PERIOD)
    assert_allclose(rec.poses[:, 0, 0], np.arange(4.0))


def test_a_run_that_lost_most_of_its_poses_for_a_while_keeps_every_step(
        tmp_path: Path) -> None:
    # 40 steps, then 8 000 lost (the logger cut off), then 40 more: every step is kept.
    seqs = [*range(40), *range(8_040, 8_080)]
    _log_poses(tmp_path / "r.mcap", [("a", s, [float(s), 0.0, 0.0]) for s in seqs])
    rec = read_recording(tmp_path / "r.mcap")
    assert rec.outliers == 0 and len(rec.t) == 8_080
    assert_allclose(np.flatnonzero(np.isfinite(rec.poses[:, 0, 0])), seqs)


def test_a_late_joiner_in_a_late_logged_run_loses_only_its_pose_before_the_first_tick(
        tmp_path: Path) -> None:
    # A lockstep robot says where it is (seq 0) until its first tick, then is at step k-1.
    k = 3 * STEP_SLACK
    rows = [("a", k + i, [float(i), 0.0, 0.0]) for i in range(3)]
    _log_poses(tmp_path / "r.mcap", [rows[0], ("j", 0, [5.0, 5.0, 0.0]), *rows[1:],
                                     ("j", k + 2, [5.0, 5.0, 0.0])])
    rec = read_recording(tmp_path / "r.mcap")
    assert rec.first_step == k and rec.outliers == 1 and rec.ids == ["a", "j"]
    assert_allclose(rec.poses[:, 1, 0], [np.nan, np.nan, 5.0])


@settings(max_examples=400, deadline=None)
@given(st.lists(st.one_of(st.integers(0, 3 * STEP_SLACK), st.integers(0, 2**64 - 1)),
                min_size=0, max_size=60),
       st.integers(0, 2 * STEP_SLACK), st.integers(0, 300))
def test_the_step_layout_is_bounded_and_keeps_a_window_as_long_as_any_whole_run(
        extra: list[int], start: int, n: int) -> None:
    run = set(range(start, start + n))
    seqs = run | set(extra)
    first, lo, stop = _step_layout(seqs)
    order = sorted(seqs)
    kept = [s for s in order if lo <= s < stop]
    assert stop - first <= STEP_DENSITY * len(seqs) + 2 * STEP_SLACK  # bounded rows
    if seqs:
        at = order.index(kept[0])
        assert kept == order[at:at + len(kept)] and kept[-1] == stop - 1  # a window
        assert first == (0 if lo <= STEP_SLACK else lo)
    assert len(kept) >= n  # the run alone would fit
    if not extra:
        assert kept == order  # a whole run keeps every step
    if all(s <= STEP_SLACK for s in seqs):
        assert kept == order and first == 0


def test_formation_plot_says_how_many_stray_poses_it_left_out(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from services.cli import main

    _log_poses(tmp_path / "r.mcap", [("a", k, [float(k), 0.0, 0.0]) for k in range(5)]
               + [("a", 2**40, [0.0, 0.0, 0.0])])
    assert main(["plot", str(tmp_path / "r.mcap"), "-o", str(tmp_path / "p.png")]) == 0
    assert "left out 1 poses of steps far from the run's others" in capsys.readouterr().err
    assert (tmp_path / "p.png").stat().st_size > 0


@pytest.mark.slow
def test_formation_compare_of_a_late_logger_compares_its_steps_by_number(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from formation_lib.scenario import load_scenario
    from services.cli import main

    toml = Path(__file__).parent.parent / "examples" / "ex3_mobile_line_dp.toml"
    sc = load_scenario(toml)
    first, n = STEP_SLACK + 7, 12
    ref = sc.run("vector", duration=(first + n - 1) * sc.setup.dt)
    rows = [(rid, k, list(ref.poses[k, j])) for k in range(first, first + n)
            for j, rid in enumerate(ref.ids)]
    _log_poses(tmp_path / "r.mcap", rows)
    assert main(["compare", str(tmp_path / "r.mcap"), str(toml), "--engine", "vector"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["first_step"] == first and got["steps"] == n
    assert all(d["steps_compared"] == n and d["max_position_m"] == 0.0
               for d in got["robots"].values())
    # One pose off by 1 mm at step first + 5: named by its step, not its row.
    bad = [(rid, k, [p[0] + 1e-3, *p[1:]] if (rid, k) == (ref.ids[1], first + 5) else p)
           for rid, k, p in rows]
    _log_poses(tmp_path / "bad.mcap", bad)
    assert main(["compare", str(tmp_path / "bad.mcap"), str(toml), "--engine", "vector"]) == 1
    got = json.loads(capsys.readouterr().out)
    assert got["robots"][ref.ids[1]]["first_over_tol"] == first + 5


@settings(max_examples=200, deadline=None)
@given(t=st.floats(0.0, 1000.0), dt=st.floats(1e-3, 0.5))
def test_due_step_is_the_step_the_director_applies_an_event_at(t: float, dt: float) -> None:
    from formation_lib.director import EVENT_SLACK, due_step

    k = due_step(t, dt)
    assert t <= k * dt + EVENT_SLACK  # due at step k ...
    assert k == 0 or t > (k - 1) * dt + EVENT_SLACK  # ... and not at the one before


def test_with_changes_orders_them_as_the_coordinator_makes_them() -> None:
    """At a step, the changes asked for, then the timed events due there: each at its
    step's own time, so that the director's stable sort by time keeps that order."""
    from formation_lib.commands import LawConfig
    from formation_lib.engine import Event, Setup
    from formation_lib.graph import FormationGraph
    from formation_lib.spec import RobotSpec
    from services.replay import with_changes

    ids = ["a", "b", "c"]
    setup = Setup(robots=tuple(RobotSpec(id=r, pose=(-2.0 * k, 0.0, 0.0))
                               for k, r in enumerate(ids)),
                  graph=FormationGraph.from_shape(ids, "column", spacing=1.0),
                  laws=LawConfig(), dt=0.05,
                  events=(Event(t=1.01, kind="split", args={"at": "b"}),
                          Event(t=0.5, kind="remove", args={"id": "c"})))
    asked = [Event(t=1.05, kind="set_leader", args={"follower": "c", "leader": "a",
                                                    "range": 1.0, "angle": 0.0}),
             Event(t=0.0, kind="rejoin", args={"sub_leader": "b", "leader": "a",
                                               "range": 1.0, "angle": 0.0})]
    got = with_changes(setup, asked)
    assert [(round(e.t / 0.05), e.kind) for e in got.events] == [
        (0, "rejoin"), (10, "remove"), (21, "set_leader"), (21, "split")]
    assert got.robots == setup.robots and got.graph is setup.graph


def test_asked_changes_are_the_change_events_well_formed() -> None:
    from services.replay import Recording, asked_changes

    def ev(detail: object) -> dict[str, object]:
        return {"t": 1.0, "kind": "change", "version": 1, "detail": detail}

    good = {"change": "split", "args": {"at": "r2"}, "step": 20}
    rec = Recording(ids=[], t=np.zeros(0), poses=np.zeros((0, 0, 3)), graph=None, counts={},
                    events=[ev(good), {"t": 1.0, "kind": "graph", "version": 1, "detail": {}},
                            ev({**good, "change": "attach"}), ev({**good, "step": -1}),
                            ev({**good, "step": True}), ev({**good, "args": [1]}), ev("x"),
                            ev({**good, "step": 30, "change": "remove", "args": {"id": "r4"}})])
    changes, bad = asked_changes(rec, 0.05)
    assert bad == 5
    assert [(e.t, e.kind, dict(e.args)) for e in changes] == [
        (20 * 0.05, "split", {"at": "r2"}), (30 * 0.05, "remove", {"id": "r4"})]


def test_every_change_a_coordinator_is_asked_for_is_one_compare_replays() -> None:
    # The coordinator names its changes in `change` events by the director's kinds; one it
    # could make but `asked_changes` did not know would be dropped as malformed.
    from formation_lib.director import ASKABLE, CHANGE_KINDS
    from services.queries import CHANGES

    assert sorted(CHANGES.values()) == sorted(ASKABLE)
    assert set(ASKABLE) <= set(CHANGE_KINDS)


def test_the_interpolated_frame_is_every_robot_at_one_instant(tmp_path: Path) -> None:
    # a publishes on the period, b 0.01 s off it: by frame_at each robot's newest pose is
    # up to a period old; interpolated, both stand where they were at that instant.
    _write(tmp_path / "r.mcap", {"a": (0.0, 40), "b": (0.51, 10)})
    rec = read_recording(tmp_path / "r.mcap")
    at = rec.frame_interpolated(T0 + 0.53)
    assert_allclose(at[:, 0], 0.5 * 0.53, atol=1e-9)
    assert_allclose(at[:, 1:], 0.0, atol=1e-12)
    assert np.isnan(rec.frame_interpolated(T0 + 0.2)[1]).all()  # b not heard from yet
    # By default: the last instant every robot had been heard from (b's last pose).
    assert_allclose(rec.frame_interpolated()[:, 0], 0.5 * (0.51 + 9 * PERIOD), atol=1e-9)


def test_an_interpolated_heading_goes_the_short_way_round() -> None:
    from services.replay import Recording

    poses = np.array([[[0.0, 0.0, 3.1]], [[1.0, 0.0, -3.1]]])
    rec = Recording(ids=["a"], t=np.zeros(2), poses=poses, events=[], graph=None, counts={},
                    received=np.array([[0.0], [1.0]]), lives={"a": ["a"]})
    x, _, th = rec.frame_interpolated(0.5)[0]
    assert x == pytest.approx(0.5) and abs(abs(th) - np.pi) < 1e-9
