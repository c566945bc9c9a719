"""Which poses the coordinator takes, and who counts as hung (services/intake.py), and
the lockstep barrier (services/barrier.py): pure parts, without a router."""

from __future__ import annotations

from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from services.barrier import LockstepBarrier
from services.intake import SEQ_SLACK, SEQ_STREAK, Deadline, PoseIntake, Verdict, new_life


def _msg(rid: str, seq: int) -> dict[str, Any]:
    return {"id": rid, "seq": seq, "x": 0.0, "y": 0.0, "theta": 0.0, "mode": "keep"}


def test_new_life_needs_both_a_seq_going_back_and_the_robot_gone() -> None:
    assert new_life(True, 500, 0)
    assert not new_life(False, 500, 0)  # going back in one life: stale
    assert not new_life(True, 500, 501)  # going on: the same life, taken as always
    assert not new_life(True, None, 0)  # (nothing before it)


def test_real_time_a_restarted_robot_counts_anew_after_its_token_went() -> None:
    pi = PoseIntake(lockstep=False, rate=20.0)
    assert pi.take(_msg("r1", 500), 1.0, step=0, strict=True).verdict is Verdict.NEWEST
    took = pi.take(_msg("r1", 499), 1.0, step=0, strict=True)
    assert (took.verdict, took.reason) == (Verdict.DROPPED, "out_of_order")
    pi.went("r1")
    # The old life's last pose, delivered after the token's delete: going on, taken.
    assert pi.take(_msg("r1", 501), 1.1, step=0, strict=True).verdict is Verdict.NEWEST
    took = pi.take(_msg("r1", 0), 2.0, step=0, strict=True)  # the new life's first
    assert took.verdict is Verdict.NEWEST and took.new_life
    assert pi.poses["r1"]["seq"] == 0
    took = pi.take(_msg("r1", 501), 2.1, step=0, strict=True)  # (the old life, late)
    assert (took.verdict, took.reason) == (Verdict.DROPPED, "seq_ahead")


def test_real_time_a_forged_far_ahead_seq_is_dropped_and_a_stream_rebases() -> None:
    pi = PoseIntake(lockstep=False, rate=20.0)
    pi.take(_msg("a", 10), 0.0, step=0, strict=True)
    # 1 s later at 20 Hz: at most 40 + SEQ_SLACK ahead.
    assert pi.take(_msg("a", 10 + 40 + SEQ_SLACK), 1.0, step=0,
                   strict=True).verdict is Verdict.NEWEST
    far = 10**9
    assert pi.take(_msg("a", far), 1.0, step=0, strict=True).reason == "seq_ahead"
    assert pi.poses["a"]["seq"] == 100
    # A process that counts anew, stream going on from itself: re-based at the third.
    took = [pi.take(_msg("a", k), 1.0 + 0.05 * k, step=0, strict=True)
            for k in range(1, SEQ_STREAK + 1)]
    assert [t.verdict for t in took] == [Verdict.DROPPED] * (SEQ_STREAK - 1) + [Verdict.NEWEST]
    assert took[-1].reason == "seq_rebased" and pi.poses["a"]["seq"] == SEQ_STREAK


def test_lockstep_no_pose_is_ahead_of_the_clock_and_history_fills_the_roll_call() -> None:
    pi = PoseIntake(lockstep=True, rate=20.0)
    assert pi.take(_msg("a", 42), 0.0, step=40, strict=True).reason == "seq_ahead"
    assert pi.take(_msg("a", 42), 0.0, step=40, strict=False).verdict is Verdict.NEWEST
    took = pi.take(_msg("a", 39), 0.0, step=40, strict=True)  # history asked for
    assert took.verdict is Verdict.HISTORY and took.roll_call
    took = pi.take(_msg("a", 20), 0.0, step=40, strict=True)  # too old to be needed
    assert took.reason == "out_of_order"
    took = pi.take(_msg("b", 5), 0.0, step=40, strict=True)  # a late joiner's first
    assert took.verdict is Verdict.NEWEST and not took.roll_call


def test_silence_is_judged_by_arrival_and_a_stall_is_forgiven() -> None:
    pi = PoseIntake(lockstep=False, rate=20.0)
    d = Deadline(2.0)
    pi.take(_msg("r0", 1), 7.0, step=0, strict=True)
    pi.take(_msg("r1", 1), 7.0, step=0, strict=True)
    # 3 s later by the clock, but a pose of r0 arrived at 10.0 waits in the inbox: the
    # coordinator is behind, not the robots.
    pi.take(_msg("r0", 2), 10.0, step=0, strict=True)
    assert d.reference(10.05, inbox_empty=False, heard=8.0) == 8.0
    assert pi.late(["r0", "r1"], 8.0, d.deadline) == {}
    assert pi.late(["r0", "r1"], d.reference(10.05, True, pi.heard), d.deadline) == {"r1": 7.0}
    assert d.check(10.4) is None
    gap = d.check(13.0)  # 2.6 s since the last check: a stall of the coordinator's
    assert gap is not None and abs(gap - 2.6) < 1e-12 and d.stalls == 1
    pi.forgive(d.excess(gap))
    assert abs(pi.seen["r0"] - (10.0 + 1.6)) < 1e-12


def test_the_barrier_asks_the_missing_each_second_and_hangs_them_at_its_timeout() -> None:
    b: LockstepBarrier[str] = LockstepBarrier(timeout=10.0)
    b.begin(now=100.0)
    b.add(5, "a", b"a5")
    assert b.poll(5, ["a", "b"], 100.5).ask == []
    assert b.poll(5, ["a", "b"], 101.1).ask == ["b"]
    assert b.poll(5, ["a", "b"], 101.5).ask == []  # (once a second)
    assert b.poll(5, ["a", "b"], 109.0, excused=True).hung == []  # (a cut: starts over)
    assert b.poll(5, ["a", "b"], 118.0).hung == []
    p = b.poll(5, ["a", "b"], 119.5)
    assert p.hung == ["b"] and not p.done
    assert b.poll(5, ["a"], 119.6).done  # (b hung: no longer needed)
    b.add(4, "a", b"a4")
    b.add(6, "a", b"a6")
    b.ticked(5)
    assert sorted(b.by_seq) == [5, 6] and not b.boundary
    b.forget_after(4)
    assert sorted(b.by_seq) == [5]


def test_a_change_held_mid_step_waits_for_the_end_or_hold_max() -> None:
    b: LockstepBarrier[str] = LockstepBarrier(timeout=10.0, hold_max=1.0)
    b.hold("shape", 10.0)
    b.hold("split", 10.5)
    assert b.overdue(10.9) == []
    assert b.overdue(11.0) == ["shape", "split"]  # (the oldest waited 1 s: all go)
    b.hold("remove", 12.0)
    assert b.release(12.1) == ["remove"] and b.held == []


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from("ab"), st.integers(0, 60), st.booleans()),
                max_size=80))
def test_real_time_the_newest_never_goes_back_within_a_life(
        feed: list[tuple[str, int, bool]]) -> None:
    """Whatever arrives (seqs in any order, tokens going), a robot's newest seq goes
    back only at a new life (its token went) or a re-base on a stream of its own."""
    pi = PoseIntake(lockstep=False, rate=20.0)
    t = 0.0
    for rid, seq, token_went in feed:
        if token_went:
            pi.went(rid)
        before = pi.poses.get(rid, {}).get("seq")
        t += 0.05
        took = pi.take(_msg(rid, seq), t, step=0, strict=True)
        after = pi.poses.get(rid, {}).get("seq")
        if before is not None and after is not None and after < before:
            assert took.new_life or took.reason == "seq_rebased"
