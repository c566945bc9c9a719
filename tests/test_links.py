"""The network's faults as a pure state machine (services/links.py): which robots whose
tokens went (or who fell silent) went with a link, and are held, and which are lost."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from services.links import SILENT, LinkHold, Timing

ALL = {"r1", "r2", "r3", "r4"}


def member(_rid: str) -> bool:
    return True


def test_a_token_gone_on_its_own_is_a_robot_lost_once_it_settles() -> None:
    h = LinkHold()
    h.token_down("r2", 5.0)
    assert h.settle(5.1, member, ALL) == []  # (the link's loss may follow it)
    assert h.settle(5.31, member, ALL) == [("lost", "r2", None)]
    assert not h.pending()


def test_a_robot_outside_the_graph_is_decided_at_once() -> None:
    h = LinkHold()
    h.token_down("r9", 5.0)
    assert h.settle(5.0, lambda r: False, ALL | {"r9"}) == [("lost", "r9", None)]


def test_tokens_gone_with_our_own_link_are_held_until_it_is_back_and_grace() -> None:
    h = LinkHold()
    for r in ("r1", "r2"):
        h.token_down(r, 5.0)
    h.link_event(went=True, at=5.001)
    assert h.set_connected(False, 5.002) is None
    assert h.settle(6.0, member, ALL) == [("held", "r1", "a link of ours went"),
                                          ("held", "r2", "a link of ours went")]
    assert h.settle(60.0, member, ALL) == []  # (no decision while our link is down)
    assert h.set_connected(True, 62.0) == 62.0 - 5.002
    assert h.token_up("r1", 62.5) is True  # back: it keeps its slot
    assert h.settle(64.0, member, ALL) == []  # (r2: within the grace)
    assert h.settle(65.1, member, ALL) == [("lost", "r2", None)]


def test_a_client_failing_over_at_once_is_still_a_link_lost() -> None:
    """Connected all along (the second router took over within ms): the tokens gone
    within a second of our transport's loss went with it."""
    h = LinkHold()
    h.token_down("r3", 10.0)
    h.link_event(went=True, at=10.002)
    h.link_event(went=False, at=10.01)
    assert h.settle(10.5, member, ALL) == [("held", "r3", "a link of ours went")]
    assert h.token_up("r3", 10.02)


def test_robots_behind_a_router_are_held_while_it_is_away() -> None:
    h = LinkHold(Timing(held_max=30.0, grace=3.0))
    h.token_down("r3", 20.0)
    h.token_down("r4", 20.0)
    h.router("zB", up=False, at=20.001)
    assert [d[0] for d in h.settle(20.4, member, ALL)] == ["held", "held"]
    assert h.settle(45.0, member, ALL) == []  # (its router is still away)
    h.router("zB", up=True, at=46.0)
    assert h.token_up("r3", 46.1)
    assert h.settle(48.0, member, ALL) == []
    assert h.settle(49.5, member, ALL) == [("lost", "r4", None)]  # (grace over)


def test_a_router_that_never_comes_back_loses_its_robots_after_held_max() -> None:
    h = LinkHold(Timing(held_max=30.0))
    h.token_down("r3", 0.0)
    h.router("zB", up=False, at=0.0)
    h.settle(0.5, member, ALL)
    assert h.settle(29.0, member, ALL) == []
    assert h.settle(30.5, member, ALL) == [("lost", "r3", None)]


def test_several_falling_silent_together_is_a_cut_one_alone_is_a_hang() -> None:
    h = LinkHold()
    assert h.silent({"r3": 10.0}, 3, 13.0) == []  # (one: hung by the caller)
    assert h.silent({"r3": 10.0, "r4": 12.0}, 2, 13.0) == []  # (not together)
    assert h.silent({"r3": 10.0, "r4": 10.2}, 2, 13.0) == ["r3", "r4"]
    assert h.silent({"r1": 10.0, "r2": 10.1}, 0, 13.0) == []  # (no one speaks: ours)
    assert h.held["r3"] == (13.0, SILENT)
    assert h.spoke("r3") and not h.spoke("r3")  # its pose releases it, once
    assert h.settle(44.0, member, ALL) == [("hung", "r4", 31.0)]


def test_one_late_robot_waits_for_others_cut_off_with_it_before_it_is_hung() -> None:
    h = LinkHold(Timing(together=0.5))
    # r4's last pose came a step before r3's: at the deadline it is late alone.
    late = {"r4": 10.0}
    assert h.silent(late, 3, 12.01) == [] and h.alone(late, 12.01, 2.0) == []
    late = {"r4": 10.0, "r3": 10.05}  # a step on, r3 too: a cut, both held
    assert h.silent(late, 2, 12.06) == ["r3", "r4"]
    # One alone, silent past the deadline and the margin: hung.
    assert LinkHold(Timing(together=0.5)).alone({"r1": 10.0}, 12.6, 2.0) == ["r1"]
    # Two not together: each hung once its own margin is over.
    assert h.alone({"r1": 10.0, "r2": 11.0}, 12.6, 2.0) == ["r1"]


@given(at=st.floats(0, 1e6), gap=st.floats(0.001, 100))
def test_set_connected_reports_the_gap_once(at: float, gap: float) -> None:
    h = LinkHold()
    assert h.set_connected(True, at) is None  # (no change)
    assert h.set_connected(False, at) is None
    assert h.set_connected(False, at + gap / 2) is None
    assert abs((h.set_connected(True, at + gap) or 0.0) - gap) <= 1e-9 * max(1.0, at)
    assert h.set_connected(True, at + 2 * gap) is None
