"""Fuzz a live coordinator: thousands of generated bad queries on every queryable.

Each must get ``reply_err`` with a clear message (reads may succeed), and neither the
graph nor its version may change; the coordinator answers normally afterwards. A payload
that gets past every check and is refused only by a Python exception (the coordinator
logs "unchecked bad input") fails the test: its message would be Python's, not ours.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from runtime.zfix import fleet, hub

from formation_lib.scenario import load_scenario
from formation_lib.shapes import SHAPES
from services import keys
from services.client import ask
from services.messages import MessageError, decode_payload, pack, unpack

ROOT = Path(__file__).resolve().parents[2]
FLEET = "fuzz"
ROBOTS = ["r1", "r2", "r3", "r4"]
FIELDS = {"graph": ["ids", "A", "D", "Gamma", "G"], "graph/set": ["ids", "A", "D", "Gamma", "G"],
          "robots": [], "sim/control": ["action", "steps"],
          "shape": ["shape", "spacing", "architecture", "order", "angle", "sides", "cols"],
          "split": ["at", "motion"], "rejoin": ["sub_leader", "leader", "range", "angle"],
          "add": ["id", "leader", "range", "angle"], "remove": ["id"],
          "leader": ["follower", "leader", "range", "angle"], "sim": ["action", "steps"]}
MALICIOUS = ["*", "**", "a/b", "$*", "", "x" * 10_000, "r1/../r2", " r1", "r1\n", "é",
             "@/local", "robots/*/pose", "r9", "R1"]

bad_ids = st.sampled_from(MALICIOUS) | st.text(max_size=70).filter(lambda s: s not in ROBOTS)
numbers = (st.sampled_from([math.nan, math.inf, -math.inf, -1.0, 0.0, -1e-9, 1e308, -0.0])
           | st.floats(allow_nan=True, allow_infinity=True)
           | st.integers(min_value=-2**63, max_value=2**64 - 1))
leaf = st.none() | st.booleans() | numbers | st.text(max_size=16) | st.binary(max_size=16)
values = st.recursive(leaf | bad_ids, lambda ch: st.lists(ch, max_size=6)
                      | st.dictionaries(st.text(max_size=8), ch, max_size=4), max_leaves=24)


def _payload(name: str) -> st.SearchStrategy[dict[str, Any]]:
    names = st.sampled_from(FIELDS[name] + ["expect_version", "bogus", "__proto__"]) | st.text(
        max_size=12)
    return st.dictionaries(names, values, max_size=6)


def _graph_corruptions(g: dict[str, Any]) -> list[dict[str, Any]]:
    """Well-typed graphs that break a rule: a cycle, two leaders, a self-loop, ranges <= 0
    or not finite, angles off the circle, shapes that do not match."""
    n = len(g["ids"])
    out = []

    def mod(f: Any) -> None:
        d = json.loads(json.dumps({k: g[k] for k in ("ids", "A", "D", "Gamma")}))
        f(d)
        out.append(d)

    mod(lambda d: d["A"][0].__setitem__(0, 1))                          # self-loop
    mod(lambda d: d["A"][n - 1].__setitem__(0, 1))                      # cycle / two leaders
    mod(lambda d: [row.__setitem__(1, 0) for row in d["A"]])            # r2 leaderless
    for bad in (-1.0, 0.0, math.nan, math.inf):
        mod(lambda d, b=bad: [row.__setitem__(j, b) for row in d["D"]
                              for j in range(n) if row[j] != 0])
    mod(lambda d: [row.__setitem__(j, 99.0) for row in d["Gamma"] for j in range(n)
                   if row[j] != 0])
    mod(lambda d: d["A"].pop())                                          # not square
    mod(lambda d: d.__setitem__("A", "not a matrix"))
    mod(lambda d: d.__setitem__("ids", ROBOTS[:3] + ["*"]))
    mod(lambda d: d.__setitem__("ids", ROBOTS[:3] + ["r1"]))             # duplicate id
    mod(lambda d: d.__setitem__("D", [[0.0] * 200_000]))                # huge array
    return out


class _Unchecked(logging.Handler):
    """The coordinator's "unchecked bad input" warnings."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.seen: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if "unchecked bad input" in record.getMessage():
            self.seen.append(record.getMessage())


UNCHECKED = _Unchecked()


@pytest.fixture(scope="module")
def live() -> Iterator[Any]:
    logging.getLogger("formation.coordinator").addHandler(UNCHECKED)
    sc = load_scenario(ROOT / "examples" / "compose.toml")
    with hub() as h, fleet(h, sc, FLEET, rtf=1.0) as (coord, _nodes, stop):
        th = threading.Thread(target=coord.run, args=(stop, 10**7), daemon=True)
        th.start()
        s = h.open()
        g0 = ask(s, FLEET, "graph", timeout=10.0)  # waits until the route is known
        assert sorted(g0["ids"]) == ROBOTS
        yield s, g0, coord
        stop.set()
        th.join(30)
        if th.is_alive():  # say where it is stuck
            import sys
            import traceback

            frame = sys._current_frames().get(th.ident or -1)
            raise AssertionError("the coordinator did not stop:\n"
                                 + "".join(traceback.format_stack(frame)))
    logging.getLogger("formation.coordinator").removeHandler(UNCHECKED)


def _ask(session: Any, name: str, raw: bytes) -> tuple[bool, Any]:
    kw: dict[str, Any] = {"timeout": 10.0}
    if raw:
        kw["payload"] = raw
    replies = []
    for _ in range(3):  # a query before the route is known gets no reply at all
        replies = list(session.get(keys.coordinator(FLEET, name), **kw))
        if replies:
            break
    assert len(replies) == 1, f"{name}: {len(replies)} replies"
    r = replies[0]
    ok = r.ok is not None
    body = (r.ok if ok else r.err).payload.to_bytes()
    # A JSON query gets a JSON answer.
    return ok, json.loads(body) if body[:1] == b"{" else unpack(body)


def _is_read(name: str, raw: bytes) -> bool:
    try:
        payload = decode_payload(raw or None)
    except MessageError:
        return False
    return (payload is None and name in ("graph", "robots", "sim")) or (
        name == "sim" and payload in ({}, {"action": None}))


def _check(live: Any, name: str, raw: bytes) -> None:
    session, g0, _ = live
    UNCHECKED.seen.clear()
    ok, body = _ask(session, name, raw)
    if ok:
        assert _is_read(name, raw), (name, raw[:200], body)
    else:
        assert isinstance(body, dict) and body["error"] in (
            "invalid", "bad_payload", "too_large", "conflict"), body
        assert isinstance(body["message"], str) and body["message"], body
        assert not UNCHECKED.seen, f"{name} {raw[:200]!r}: {UNCHECKED.seen}"
    ok, g = _ask(session, "graph", b"")
    assert ok and g == g0, "the graph or its version changed"


names = st.sampled_from(list(keys.QUERYABLES))
CFG = settings(max_examples=1000, deadline=None, derandomize=True,
               suppress_health_check=[HealthCheck.function_scoped_fixture,
                                      HealthCheck.too_slow, HealthCheck.data_too_large])


@CFG
@given(name=names, raw=st.binary(max_size=256))
def test_random_bytes(live: Any, name: str, raw: bytes) -> None:
    _check(live, name, raw)


@CFG
@given(data=st.data())
def test_wrong_types_missing_and_extra_fields(live: Any, data: st.DataObject) -> None:
    name = data.draw(names)
    payload = data.draw(_payload(name))
    if name == "shape" and isinstance(payload.get("shape"), str) and payload["shape"] in SHAPES:
        payload["shape"] = "no-such-shape"
    raw = (json.dumps(payload, default=repr).encode() if data.draw(st.booleans())
           else pack(payload))
    _check(live, name, raw)


@CFG
@given(data=st.data())
def test_bad_ids_ranges_and_angles(live: Any, data: st.DataObject) -> None:
    name = data.draw(st.sampled_from(["split", "rejoin", "add", "remove", "leader"]))
    payload: dict[str, Any] = {}
    for f in FIELDS[name]:
        if f in ("range", "angle"):
            payload[f] = data.draw(st.sampled_from([math.nan, math.inf, -1.0, "1", None]))
        elif f == "motion":
            continue
        else:
            payload[f] = data.draw(bad_ids)
    _check(live, name, pack(payload))


def test_broken_graphs_and_shapes(live: Any) -> None:
    _, g0, _ = live
    for g in _graph_corruptions(g0):
        _check(live, "graph/set", pack(g))
        _check(live, "graph", pack(g))  # (reads only: refused whatever it holds)
    for bad in ({"shape": "line", "spacing": math.nan}, {"shape": "line", "spacing": -2.0},
                {"shape": "line", "architecture": "ring"}, {"shape": "line", "order": ["*"]},
                {"shape": "polygon", "sides": 1}, {"shape": "line", "typo": 1},
                {"shape": "line", "expect_version": g0["version"] + 5},
                {"shape": "line", "expect_version": "1"}):
        _check(live, "shape", pack(bad))


def test_huge_payloads(live: Any) -> None:
    _check(live, "graph", b"\x00" * (3 * 1024 * 1024))
    _check(live, "shape", pack({"shape": "line", "order": ["r1"] * 100_000}))
    _check(live, "remove", msgpack.packb({"id": "x" * 1_000_000}))


@pytest.mark.parametrize("name", ["shape", "rejoin", "graph", "graph/set", "sim",
                                  "sim/control", "add"])
def test_json_integers_past_64_bits_are_refused_as_msgpack_would_be(live: Any,
                                                                   name: str) -> None:
    # Complete requests, so that only the number is wrong: it used to reach float()
    # (an OverflowError, answered "internal") or, past 4300 digits, break int() itself.
    g0 = live[1]
    big = "__BIG__"
    payload = {"shape": {"shape": "line", "spacing": big},
               "rejoin": {"sub_leader": "r3", "leader": "r1", "range": big, "angle": 0.0},
               "graph": {k: g0[k] for k in ("ids", "A", "Gamma")}
               | {"D": [[big if x else x for x in row] for row in g0["D"]]},
               "sim": {"action": "step", "steps": big},
               "sim/control": {"action": "step", "steps": big},
               "graph/set": {k: g0[k] for k in ("ids", "A", "Gamma")}
               | {"D": [[big if x else x for x in row] for row in g0["D"]]},
               "add": {"id": "r1", "leader": "r2", "range": 1.0, "angle": big}}[name]
    for digits in ("1" + "0" * 400, "9" * 5000):
        raw = json.dumps(payload).replace(f'"{big}"', digits).encode()
        _check(live, name, raw)
        ok, body = _ask(live[0], name, raw)
        assert not ok and body["error"] == "bad_payload", body
        assert "out of range: at most 64 bits" in body["message"], body


def _clock_moves(session: Any, coord: Any, steps: int = 10, timeout: float = 30.0) -> None:
    """The run goes on: ``steps`` more ticks, and every robot took each one (the seqs the
    coordinator holds follow its clock)."""
    k0 = _ask(session, "sim", b"")[1]["step"]
    ticks: list[int] = []
    cond = threading.Condition()

    def on(s: Any) -> None:
        with cond:
            ticks.append(unpack(s.payload.to_bytes())["step"])
            cond.notify_all()
    sub = session.declare_subscriber(keys.clock(FLEET), on)
    try:
        with cond:
            assert cond.wait_for(lambda: len([t for t in ticks if t > k0]) >= steps, timeout), \
                f"the clock stopped at {k0} (ticks {ticks[-5:]})"
    finally:
        sub.undeclare()
    # (The clock runs on between the queries: the seqs are read between two steps.)
    before = _ask(session, "sim", b"")[1]["step"]
    ok, robots = _ask(session, "robots", b"")
    step = _ask(session, "sim", b"")[1]["step"]
    assert ok and all(before - 2 <= r["seq"] <= step for r in robots.values()
                      if r["in_graph"]), (before, step, robots)


@settings(max_examples=12, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(seq=st.sampled_from([2**64 - 1, 2**62, 10**9]) | st.integers(50, 2**64 - 1),
       ahead=st.sampled_from([2, 1000, 10**6]) | st.integers(2, 2**40))
def test_a_forged_pose_or_tick_far_ahead_does_not_take_the_run(live: Any, seq: int,
                                                               ahead: int) -> None:
    """Findings 2 and 3: one pose with a huge seq froze the coordinator's view of its
    robot; one tick far ahead made every robot jump and drop every real tick after it."""
    from services.messages import encode_clock, encode_pose

    session, g0, coord = live
    step = _ask(session, "sim", b"")[1]["step"]
    session.put(keys.pose(FLEET, "r1"), encode_pose("r1", seq, 0.0, (99.0, 99.0, 0.0), 0.0,
                                                    0.0, "keep"))
    session.put(keys.clock(FLEET), encode_clock(step + ahead, 0.0, 0.05, {}, g0["version"]))
    _clock_moves(session, coord, steps=5)
    ok, robots = _ask(session, "robots", b"")
    assert robots["r1"]["pose"][:2] != [99.0, 99.0]
    ok, g = _ask(session, "graph", b"")
    assert g == g0


def test_tokens_without_poses_attach_no_one(live: Any) -> None:
    """Finding 4: 200 liveliness tokens and no poses were all attached in one change; the
    barrier then waited for their poses, and their removals reshaped the formation."""
    session, g0, coord = live
    tokens = [session.liveliness().declare_token(keys.alive(FLEET, f"fake{k}"))
              for k in range(200)]
    try:
        deadline = threading.Event()
        while len(_ask(session, "robots", b"")[1]) < 204:  # every token heard
            assert not deadline.wait(0.05) and coord.step < 10**7
        _clock_moves(session, coord, steps=20)
        assert _ask(session, "graph", b"")[1] == g0
    finally:
        for t in tokens:
            t.undeclare()
    _clock_moves(session, coord, steps=5)
    assert _ask(session, "graph", b"")[1] == g0


@pytest.mark.parametrize("name,payload,says", [
    ("leader", {"follower": "r4", "leader": "r1", "range": 1e300, "angle": 0.0},
     "at most 10000 m"),
    ("shape", {"shape": "line", "spacing": 1e6}, "at most 10000 m"),
    ("shape", {"shape": "line", "spacing": 1e300}, "at most 10000 m"),
    ("sim/control", {"action": "step", "steps": 2**63}, "at most 100000000"),
    ("split", {"at": "r2", "motion": {"motion": "straight", "speed": 0.1, "sped": 2}},
     "unknown fields ['sped']"),
])
def test_absurd_numbers_and_unknown_keys_are_refused_by_name(live: Any, name: str,
                                                            payload: dict[str, Any],
                                                            says: str) -> None:
    """Finding 6: each was accepted (or refused with a misleading reason)."""
    _check(live, name, pack(payload))
    ok, body = _ask(live[0], name, pack(payload))
    assert not ok and says in " ".join([body["message"], *body["problems"]]), body


@pytest.mark.parametrize("name", ["shape", "graph/set", "sim"])
def test_deep_nesting_is_a_bad_payload_in_the_format_asked(live: Any, name: str) -> None:
    """Finding 6: a JSON payload nested 10 000 deep was answered "internal", in msgpack,
    with a traceback in the log for each query."""
    deep = b'{"shape": ' + b"[" * 10_000 + b"]" * 10_000 + b"}"
    for raw in (deep, b"\x81\xa5shape" + b"\x91" * 10_000 + b"\x90"):
        _check(live, name, raw)
        ok, body = _ask(live[0], name, raw)
        assert not ok and body["error"] == "bad_payload" and "deep" in body["message"], body
    session, _, _ = live
    reply = list(session.get(keys.coordinator(FLEET, name), payload=deep, timeout=10.0))[0]
    assert reply.err is not None and reply.err.payload.to_bytes()[:1] == b"{"  # JSON back


def test_a_paused_paced_run_resumes_at_its_pace(live: Any) -> None:
    """Finding 5: a paused --rtf run burst to about ten times its rate when started
    again (it caught up on the pause). The fuzz fleet runs at rtf 1 (20 steps a second):
    after a 1.5 s pause, the first second holds about 20 ticks, not 50."""
    session, g0, coord = live
    ticks: list[float] = []
    sub = session.declare_subscriber(keys.clock(FLEET), lambda _s: ticks.append(
        time.monotonic()))
    try:
        assert _ask(session, "sim/control", pack({"action": "pause"}))[0]
        paused = time.monotonic()
        while time.monotonic() - paused < 1.5:  # (the pause itself is the fault)
            _ask(session, "sim", b"")
        n0 = len(ticks)
        assert _ask(session, "sim/control", pack({"action": "start"}))[0]
        resumed = time.monotonic()
        while time.monotonic() - resumed < 1.0:
            _ask(session, "sim", b"")
        burst = len([t for t in ticks[n0:] if t - resumed <= 1.0])
        assert burst <= 1.5 * 20, f"{burst} ticks in the second after the resume"
    finally:
        sub.undeclare()
    assert _ask(session, "graph", b"")[1] == g0


def test_still_answers_and_runs_afterwards(live: Any) -> None:
    # (last: it changes the graph the others hold to)
    session, g0, coord = live
    ok, status = _ask(session, "sim", b"")
    assert ok and status["version"] == g0["version"]
    step = status["step"]
    ok, g = _ask(session, "shape", pack({"shape": "echelon", "spacing": 2.5, "angle": 0.6}))
    assert ok and g["version"] == g0["version"] + 1, g
    # The clock still moves (the robots apply the new commands first): wait for a tick.
    ticked = threading.Event()
    sub = session.declare_subscriber(keys.clock(FLEET), lambda _s: ticked.set())
    try:
        assert ticked.wait(20.0), "no clock tick after the change"
    finally:
        sub.undeclare()
    ok, status = _ask(session, "sim", b"")
    assert status["step"] > step

