"""The coordinator's query API (services/queries.py) and the typed changes it decodes
(formation_lib/changes.py), without a router: requests in, replies out."""

from __future__ import annotations

import json
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_lib.changes import (
    BY_KIND,
    Add,
    Change,
    Rejoin,
    Remove,
    SetLeader,
    Split,
    decode_change,
)
from formation_lib.director import ASKABLE
from formation_lib.errors import FormationError
from formation_lib.spec import Event
from services.messages import pack, unpack
from services.queries import CHANGES, MAX_PAYLOAD, QueryAPI, Request, SimAction


class _Fleet:
    """What a coordinator answers with, recorded."""

    def __init__(self) -> None:
        self.changes: list[tuple[str, Change, int | None]] = []
        self.sims: list[tuple[SimAction | None, int]] = []
        self.drops: dict[str, int] = {}
        self.broken = False

    def robots_reply(self) -> dict[str, Any]:
        if self.broken:
            raise RuntimeError("a bug")
        return {"a": {"alive": True}}

    def graph_body(self, as_json: bool) -> bytes:
        g = {"ids": ["a"], "version": 3}
        return json.dumps(g).encode() if as_json else pack(g)

    def sim(self, action: SimAction | None, steps: int) -> dict[str, Any]:
        self.sims.append((action, steps))
        return {"step": 7}

    def change(self, name: str, change: Change, expect_version: int | None) -> None:
        if isinstance(change, Remove) and change.id == "ghost":
            raise FormationError("cannot remove", ["'ghost' is not in the formation"])
        self.changes.append((name, change, expect_version))

    def count_drop(self, why: str) -> bool:
        self.drops[why] = self.drops.get(why, 0) + 1
        return True


def _ask(api: QueryAPI, name: str, payload: Any = None, *, as_json: bool = False,
         raw: bytes | None = None) -> tuple[bool, Any]:
    body = raw if raw is not None else (None if payload is None else (
        json.dumps(payload).encode() if as_json else pack(payload)))
    rep = api.answer(Request(name, body, "application/json" if as_json else None,
                             "format=json" if as_json else ""))
    assert rep.as_json == as_json
    return rep.ok, json.loads(rep.body) if as_json else unpack(rep.body)


def test_a_change_is_decoded_once_and_handed_over_typed() -> None:
    fleet = _Fleet()
    api = QueryAPI(fleet)
    ok, reply = _ask(api, "leader", {"follower": "c", "leader": "a", "range": 2,
                                     "angle": 0.5, "expect_version": 3})
    assert ok and reply == {"ids": ["a"], "version": 3}  # (the new graph)
    assert fleet.changes == [("leader", SetLeader(follower="c", leader="a", range=2.0,
                                                  angle=0.5), 3)]


@pytest.mark.parametrize("name,payload,code,words", [
    ("rejoin", {"sub_leader": "R2"}, "invalid", "missing field 'leader'"),
    ("remove", {"id": "*"}, "invalid", "bad id '*'"),
    ("split", {"at": "b", "speed": 1}, "invalid", "unknown fields ['speed']"),
    ("add", {"id": "n", "pose": [0, 0, 0]}, "invalid", "unknown fields ['pose']"),
    ("leader", {"follower": "c", "leader": "a", "range": "far", "angle": 0}, "invalid",
     "range must be a finite number"),
    ("split", {"at": "b", "expect_version": "3"}, "invalid", "must be an integer"),
    ("remove", {"id": "ghost"}, "invalid", "'ghost' is not in the formation"),
    ("shape", None, "invalid", "send a payload"),
    ("shape", {}, "invalid", "missing field 'shape'"),  # (not a new version of the same)
    ("robots", {"x": 1}, "invalid", "send no payload"),
    ("graph", {"ids": []}, "invalid", "graph/set"),
    ("sim", {"action": "pause"}, "invalid", "sim/control"),
    ("sim/control", {}, "invalid", "needs an action"),
    ("sim/control", {"action": "fly"}, "invalid", "start, pause or step"),
    ("sim/control", {"action": "pause", "steps": 2}, "invalid", "steps goes with"),
    ("sim/control", {"action": "step", "steps": 0}, "invalid", "steps must be"),
    ("sim", {"when": 1}, "invalid", "unknown fields ['when']"),
])
def test_bad_requests_are_refused_by_name_and_change_nothing(
        name: str, payload: Any, code: str, words: str) -> None:
    fleet = _Fleet()
    ok, err = _ask(QueryAPI(fleet), name, payload, as_json=True)
    assert not ok and err["error"] == code
    assert words in err["message"] + " ".join(err["problems"]), err
    assert fleet.changes == [] and fleet.sims == []


def test_what_is_not_a_payload_and_what_is_too_large_are_refused() -> None:
    api = QueryAPI(_Fleet())
    ok, err = _ask(api, "shape", raw=b"\xc1\xff")
    assert not ok and err["error"] == "bad_payload"
    ok, err = _ask(api, "shape", raw=b"\x00" * (MAX_PAYLOAD + 1))
    assert not ok and err["error"] == "too_large"


def test_reads_and_clock_actions() -> None:
    fleet = _Fleet()
    api = QueryAPI(fleet)
    assert _ask(api, "robots") == (True, {"a": {"alive": True}})
    assert _ask(api, "graph", as_json=True) == (True, {"ids": ["a"], "version": 3})
    assert _ask(api, "sim") == (True, {"step": 7})
    assert _ask(api, "sim/control", {"action": "step", "steps": 5})[0]
    assert fleet.sims == [(None, 1), (SimAction.STEP, 5)]


def test_a_bug_is_answered_as_internal_and_counted() -> None:
    fleet = _Fleet()
    fleet.broken = True
    ok, err = _ask(QueryAPI(fleet), "robots", as_json=True)
    assert not ok and err["error"] == "internal" and "a bug" in err["message"]
    assert fleet.drops == {"query_failed": 1}


def test_every_askable_change_has_a_query_and_a_record() -> None:
    assert sorted(CHANGES.values()) == sorted(ASKABLE)
    assert all(k in BY_KIND for k in ASKABLE)


def test_a_timed_event_decodes_to_the_same_record_as_a_query() -> None:
    ev = Event(t=3.0, kind="rejoin", args={"sub_leader": "b", "leader": "a", "range": 2.0,
                                           "angle": 0.0})
    assert ev.change == Rejoin(sub_leader="b", leader="a", range=2.0, angle=0.0)
    bad = Event(t=3.0, kind="split", args={"where": "b"})
    with pytest.raises(FormationError, match="bad split"):
        bad.change  # noqa: B018


_IDS = st.sampled_from(["a", "b", "R_2", "x-9"])
_NUM = st.floats(-1e3, 1e3, allow_nan=False)
_CHANGE = st.one_of(
    st.builds(Split, at=_IDS),
    st.builds(Rejoin, sub_leader=_IDS, leader=_IDS, range=_NUM, angle=_NUM),
    st.builds(SetLeader, follower=_IDS, leader=_IDS, range=_NUM, angle=_NUM),
    st.builds(Add, id=_IDS, leader=st.one_of(st.none(), _IDS), range=_NUM),
    st.builds(Remove, id=_IDS))


@settings(max_examples=200, deadline=None)
@given(_CHANGE)
def test_a_change_comes_back_from_its_args(change: Change) -> None:
    """What a ``change`` event records (``args``) decodes to the change that was made: a
    recording replays what was asked."""
    assert decode_change(change.kind, change.args()) == change
