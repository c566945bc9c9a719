"""Membership as a pure state machine (services/roster.py): joins, losses, hangs, left-out
retries and requests, without a router."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from services.roster import Roster, Slot, Wait


def _ready(r: Roster, rid: str, clock: str | None = "lockstep") -> None:
    """A robot whose token, first pose and stats are in."""
    r.token_up(rid)
    r.posed(rid)
    r.stats(rid, clock)


def test_a_robot_waits_for_its_pose_then_its_stats_then_the_drain() -> None:
    r = Roster("lockstep")
    r.token_up("a")
    assert r.want("a", Slot.TAIL, step=7) is Wait.POSE
    assert r.due() == {Slot.NEAREST: [], Slot.TAIL: []}
    assert r.posed("a") is Slot.TAIL  # the slot it waited for: asked again now
    assert r.want("a", Slot.TAIL, step=7) is Wait.STATS
    assert r.stats("a", "lockstep") is Slot.TAIL
    assert r.want("a", Slot.TAIL, step=7) is Wait.DRAIN
    assert r.due() == {Slot.NEAREST: [], Slot.TAIL: ["a"]}
    assert r.due() == {Slot.NEAREST: [], Slot.TAIL: []}  # (taken once)
    assert r["a"].joined_at == 7
    assert not r.joined_before("a", 7) and r.joined_before("a", 8)


def test_robots_joining_together_come_out_in_one_batch_in_order() -> None:
    r = Roster("realtime")
    for rid in ("c", "a", "b"):
        _ready(r, rid, "realtime")
        r.want(rid, Slot.TAIL, step=0)
    _ready(r, "back", "realtime")
    r.want("back", Slot.NEAREST, step=0)
    assert r.due() == {Slot.NEAREST: ["back"], Slot.TAIL: ["c", "a", "b"]}


def test_a_robot_on_the_other_clock_is_refused() -> None:
    r = Roster("lockstep")
    _ready(r, "a", "realtime")
    assert r.on_other_clock("a")
    assert r.want("a", Slot.TAIL, step=0) is None
    _ready(r, "b", None)  # (said nothing: taken to run on ours)
    assert not r.on_other_clock("b") and r.want("b", Slot.TAIL, step=0) is Wait.DRAIN


def test_a_hung_robot_that_speaks_again_asks_for_the_nearest_slot() -> None:
    r = Roster("realtime")
    _ready(r, "a")
    r.hang("a")
    assert r.hung() == {"a"}
    assert r.posed("a") is Slot.NEAREST
    assert r.hung() == set() and r.posed("a") is None  # (once)


def test_a_lost_robot_forgets_this_life() -> None:
    r = Roster("realtime")
    _ready(r, "a", "realtime")
    r.want("a", Slot.TAIL, step=0)
    r.hang("a")
    r.token_lost("a")
    e = r["a"]
    assert not (e.alive or e.posed or e.said or e.hung) and e.wait is None
    assert r.due()[Slot.TAIL] == []  # (no longer queued)
    r.token_up("a")  # a new life: its pose and its stats again
    assert r.want("a", Slot.TAIL, step=3) is Wait.POSE


def test_a_token_from_no_one_who_spoke_is_never_attached() -> None:
    r = Roster("lockstep")
    r.token_up("a")
    r.want("a", Slot.TAIL, step=0)
    r.token_lost("a")  # it never spoke
    assert r.posed("a") is None  # (a pose after the token went: nothing to attach)


def test_a_robot_left_out_is_tried_once_per_version_until_asked_out() -> None:
    r = Roster("realtime")
    _ready(r, "big", "realtime")
    r.want("big", Slot.TAIL, step=0)
    assert r.due()[Slot.TAIL] == ["big"]
    assert r.unplaced("big", "radii 0.25 + 0.8 m") is True
    assert r.unplaced("big", "radii 0.25 + 0.8 m") is False  # (not news: no second error)
    assert r.left_out() == ["big"] and r.left_out_why("big") == "radii 0.25 + 0.8 m"
    r.retry(version=3, step=10)
    assert r.due()[Slot.TAIL] == ["big"] and r.left_out() == ["big"]
    r.unplaced("big", "radii 0.25 + 0.8 m")
    r.retry(version=3, step=11)  # (same version: not tried again)
    assert r.due()[Slot.TAIL] == []
    r.ask_out("big")
    assert r.left_out() == [] and r.asked_out() == ["big"]
    r.retry(version=4, step=12)
    assert r.due()[Slot.TAIL] == []


def test_placed_clears_what_was_left_out() -> None:
    r = Roster("realtime")
    _ready(r, "a")
    r.want("a", Slot.TAIL, step=0)
    r.due()
    r.unplaced("a", "no room")
    r.retry(version=1, step=1)
    r.due()
    r.placed("a")
    assert r.left_out() == [] and not r.any_left_out() and r.left_out_why("a") is None


def test_removed_and_asked_out_survive_a_snapshot_and_a_readmission() -> None:
    r = Roster("lockstep")
    r.mark_removed("lost")
    r.ask_out("out")
    r.mark_removed("out")
    s = Roster("lockstep")
    s.restore(r.removed(), r.asked_out())
    assert s.removed() == ["lost", "out"] and s.asked_out() == ["out"]
    s.readmit("out")
    assert s.removed() == ["lost"] and s.asked_out() == []
    _ready(s, "lost")
    s.want("lost", Slot.TAIL, step=5)  # taken back in at the drain
    assert not s.is_removed("lost")


EVENTS = st.lists(st.tuples(
    st.sampled_from(["up", "lost", "posed", "stats", "want", "due", "unplaced", "placed",
                     "retry", "hang", "ask_out", "drop"]),
    st.sampled_from(["a", "b", "c"])), max_size=60)


@settings(max_examples=300, deadline=None)
@given(EVENTS)
def test_the_queues_agree_with_the_entries(events: list[tuple[str, str]]) -> None:
    """Whatever comes in, in any order: a robot is queued for the drain exactly when its
    entry waits there, left out exactly when it waits for room, and only robots alive,
    heard from and on our clock are ever handed out to attach."""
    r = Roster("lockstep")
    version = 0
    for what, rid in events:
        if what == "up":
            r.token_up(rid)
        elif what == "lost":
            r.token_lost(rid)
        elif what == "posed":
            r.posed(rid)
        elif what == "stats":
            r.stats(rid, "lockstep")
        elif what == "want":
            r.want(rid, Slot.TAIL, step=0)
        elif what == "due":
            for rids in r.due().values():
                for x in rids:
                    e = r[x]
                    assert e.posed and e.said and not r.on_other_clock(x)
        elif what == "unplaced":
            r.unplaced(rid, "no room")
        elif what == "placed":
            r.placed(rid)
        elif what == "retry":
            version += 1
            r.retry(version, step=0)
        elif what == "hang":
            r.hang(rid)
        elif what == "ask_out":
            r.ask_out(rid)
        else:
            r.drop_wait(rid)
        for x, e in r.entries.items():
            assert (x in r._queued) == (e.wait is Wait.DRAIN)
            assert (x in r._room) == (e.wait is Wait.ROOM)
