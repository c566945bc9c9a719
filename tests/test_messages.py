"""The pose codec: what it accepts round-trips, what it refuses names the bad field.

``decode_pose`` and ``decode_clock`` check a message against its schema (msgspec, in C)
and word a refusal from the decoder's own error; these tests hold them to the rules,
spelled out field by field, over random maps.
"""

from __future__ import annotations

import math
import re
from typing import Any

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_lib.controller import MODES
from formation_lib.ids import id_problem
from formation_lib.limits import MAX_COORD, MAX_SPEED, MAX_TURN_RATE
from services import messages
from services.messages import (
    MessageError,
    decode_clock,
    decode_payload,
    decode_pose,
    encode_clock,
    encode_pose,
    pack,
)

NUMS = ("t", "x", "y", "theta", "v", "omega")
#: The numbers with a largest size (formation_lib.limits).
LIMITS = {"x": MAX_COORD, "y": MAX_COORD, "v": MAX_SPEED, "omega": MAX_TURN_RATE}


def _good() -> dict[str, Any]:
    return {"id": "r1", "seq": 7, "t": 0.35, "x": 1.0, "y": -2.0, "theta": 0.5, "v": 0.4,
            "omega": -0.1, "mode": "keep"}


def _reference(d: Any, expect_id: str | None) -> str | None:
    """The rules spelled out one field at a time: the field at fault, or None."""
    if not isinstance(d, dict):
        return "map"
    for k in ("id", "seq", *NUMS, "mode"):
        if k not in d:
            return "misses"
    if id_problem(d["id"]) is not None:
        return "id"
    if expect_id is not None and d["id"] != expect_id:
        return "id"
    if isinstance(d["seq"], bool) or not isinstance(d["seq"], int) or d["seq"] < 0:
        return "seq"
    for k in NUMS:
        v = d[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            return k
        if abs(v) > LIMITS.get(k, math.inf):
            return k
    if not isinstance(d["mode"], str) or d["mode"] not in MODES:
        return "mode"
    return None


def test_a_pose_round_trips() -> None:
    data = encode_pose("r1", 7, 0.35, (1.0, -2.0, 0.5), 0.4, -0.1, "keep")
    assert decode_pose(data, expect_id="r1") == _good()
    assert decode_pose(data) == _good()


@pytest.mark.parametrize(("field", "value", "said"), [
    ("x", math.nan, "pose.x must be a finite number"),
    ("theta", math.inf, "pose.theta must be a finite number"),
    ("v", True, "pose.v must be a finite number"),
    ("omega", "fast", "pose.omega must be a finite number"),
    ("t", [1.0], "pose.t must be a finite number"),
    ("seq", -1, "pose.seq must be an integer >= 0"),
    ("seq", True, "pose.seq must be an integer >= 0"),
    ("seq", 1.0, "pose.seq must be an integer >= 0"),
    ("mode", ["keep"], "pose.mode must be one of"),
    ("mode", "run", "pose.mode must be one of"),
    ("id", "a/b", "pose.id: bad id"),
])
def test_a_bad_field_is_named(field: str, value: Any, said: str) -> None:
    d = _good() | {field: value}
    with pytest.raises(MessageError, match=said.replace("(", r"\(")):
        decode_pose(pack(d))


def test_missing_fields_and_a_foreign_id_are_refused() -> None:
    d = _good()
    del d["y"], d["mode"]
    with pytest.raises(MessageError, match=r"pose misses \['y', 'mode'\]"):
        decode_pose(pack(d))
    with pytest.raises(MessageError, match="does not match its key's robot 'r2'"):
        decode_pose(pack(_good()), expect_id="r2")
    with pytest.raises(MessageError, match="bad id"):
        decode_pose(pack(_good() | {"id": "*"}), expect_id="r1")


def test_integers_and_numbers_up_to_their_limits_are_numbers() -> None:
    """Integers are numbers (made floats); each number up to its limit passes, a time and
    a heading of any finite size."""
    d = decode_pose(pack(_good() | {"x": 3, "seq": 2**40}))
    assert d["x"] == 3.0 and type(d["x"]) is float
    big = _good() | {"t": 1e308, "theta": -1e308} | {k: -lim for k, lim in LIMITS.items()}
    assert decode_pose(pack(big)) == big


@pytest.mark.parametrize(("field", "value", "said"), [
    ("x", 1.0000001e7, "pose.x must be a finite number of at most 1e+07 m in size"),
    ("y", -1e308, "pose.y must be a finite number of at most 1e+07 m in size"),
    ("v", 1001.0, "pose.v must be a finite number of at most 1000 m/s in size"),
    ("omega", -2e3, "pose.omega must be a finite number of at most 1000 rad/s in size"),
])
def test_a_number_past_its_limit_is_refused_by_name(field: str, value: float, said: str) -> None:
    # A pose 1e308 m out passed and overflowed every distance taken from it.
    with pytest.raises(MessageError, match=re.escape(said)):
        decode_pose(pack(_good() | {field: value}))


@settings(max_examples=200, deadline=None)
@given(st.text(min_size=1, max_size=12), st.integers(min_value=0, max_value=2**64 - 1),
       st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=6, max_size=6),
       st.sampled_from(MODES))
def test_the_wire_format_is_the_msgpack_map(rid: str, seq: int, nums: list[float],
                                            mode: str) -> None:
    """The encoder gives the bytes of the msgpack map of the fields in schema order."""
    t, x, y, th, v, w = nums
    data = encode_pose(rid, seq, t, (x, y, th), v, w, mode)
    assert data == msgpack.packb({"id": rid, "seq": seq, "t": t, "x": x, "y": y,
                                  "theta": th, "v": v, "omega": w, "mode": mode},
                                 use_bin_type=True)


def test_fields_outside_the_schema_are_left_out() -> None:
    assert decode_pose(pack(_good() | {"extra": [1, 2]})) == _good()


floats = st.floats(allow_nan=True, allow_infinity=True)
values = (floats | st.integers(min_value=-2**63, max_value=2**64 - 1) | st.booleans()
          | st.none() | st.text(max_size=6)
          | st.lists(st.integers(min_value=-9, max_value=9), max_size=2))


@settings(max_examples=400, deadline=None)
@given(st.dictionaries(st.sampled_from(["id", "seq", *NUMS, "mode", "extra"]),
                       values | st.sampled_from(["r1", "keep", "lost", 0.5, 3, math.nan,
                                                 math.inf, -math.inf, True, 2**64 - 1]),
                       max_size=10),
       st.sampled_from([None, "r1"]),
       st.booleans())
def test_decode_agrees_with_the_rules(d: dict[str, Any], expect_id: str | None,
                                      fill: bool) -> None:
    if fill:
        d = _good() | dict(list(d.items())[:2])  # well-formed but for one or two fields
    fault = _reference(d, expect_id)
    data = msgpack.packb(d, use_bin_type=True)
    try:
        fast: Any = messages._POSE_DECODER.decode(data)
    except Exception:
        fast = None
    if fault is None:
        out = decode_pose(data, expect_id=expect_id)
        assert all(type(out[k]) is float and math.isfinite(out[k]) for k in NUMS)
        assert out["id"] == d["id"] and out["seq"] == d["seq"]
        assert list(out) == list(messages.POSE_FIELDS)  # what is not in the schema is left out
        assert fast is not None  # (what the rules accept, the schema takes)
    else:
        # The schema refuses all the rules refuse, but for the id (checked after it).
        assert fast is None or fault == "id"
        with pytest.raises(MessageError):
            decode_pose(data, expect_id=expect_id)


# ------------------------------------------------------------------------------ clock
def _tick() -> dict[str, Any]:
    return {"step": 3, "t": 0.15, "dt": 0.05, "changed": {"r1": 4}, "version": 2}


def test_a_tick_round_trips_and_takes_the_schema() -> None:
    data = encode_clock(3, 0.15, 0.05, {"r1": 4}, 2)
    assert decode_clock(data) == _tick() | {"stop": False, "poses": {}}
    assert messages._CLOCK_DECODER.decode(data) is not None
    stop = encode_clock(3, 0.15, 0.05, {}, 2, stop=True)
    assert stop == pack(_tick() | {"changed": {}, "stop": True})
    assert decode_clock(stop)["stop"] is True


@pytest.mark.parametrize(("field", "value", "said"), [
    ("step", 0, "clock.step must be an integer >= 1"),
    ("step", True, "clock.step must be an integer >= 1"),
    ("t", math.inf, "clock.t must be a finite number"),
    ("dt", math.nan, "clock.dt must be a finite number"),
    ("dt", 0.0, "clock.dt must be > 0"),
    ("changed", {"a/b": 1}, "clock.changed must map robot ids"),
    ("changed", {"r1": True}, "clock.changed must map robot ids"),
    ("changed", [1], "clock.changed must map robot ids"),
    ("poses", [1], "clock.poses must map robot ids to pose messages"),
    ("poses", {1: {}}, "not msgpack"),  # (a map key that is not a string)
])
def test_a_bad_tick_field_is_named(field: str, value: Any, said: str) -> None:
    with pytest.raises(MessageError, match=said):
        decode_clock(pack(_tick() | {field: value}))


def test_a_relaying_tick_carries_each_pose_as_its_own_map() -> None:
    """The poses a tick relays are the pose messages themselves, embedded (a log reader
    sees maps, not bytes); decoded, each entry is the pose's own bytes again."""
    poses = {r: encode_pose(r, 2, 0.1, (k, -k, 0.5), 0.4, 0.0, "keep")
             for k, r in enumerate(["r0", "r1", "r7"])}
    data = encode_clock(3, 0.15, 0.05, {"r1": 4}, 2, poses=poses)
    assert data == pack(_tick() | {"poses": {r: msgpack.unpackb(p) for r, p in poses.items()}})
    out = decode_clock(data)
    assert {r: bytes(p) for r, p in out["poses"].items()} == poses
    assert decode_pose(out["poses"]["r7"], expect_id="r7")["x"] == 2.0
    assert decode_clock(encode_clock(3, 0.15, 0.05, {}, 2))["poses"] == {}


def test_a_relayed_entry_is_checked_where_it_is_used() -> None:
    """A tick's entries are left encoded: one that is not a pose passes with the tick
    and is refused, named, when its follower decodes it."""
    bad = pack(_good() | {"x": math.nan})
    data = pack(_tick() | {"poses": {"r1": msgpack.unpackb(bad), "r2": 5}})
    tick = decode_clock(data)
    with pytest.raises(MessageError, match="pose.x must be a finite number"):
        decode_pose(tick["poses"]["r1"], expect_id="r1")
    with pytest.raises(MessageError, match="pose must be a map"):
        decode_pose(tick["poses"]["r2"], expect_id="r2")


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(["step", "t", "dt", "changed", "version", "stop",
                                        "poses"]),
                       values | st.sampled_from([0, 1, 5, 0.05, -0.05, math.nan, math.inf,
                                                 True, {}, {"r2": 1}, {"*": 1},
                                                 {"r2": True}]),
                       max_size=2))
def test_the_tick_schema_agrees_with_the_rules(d: dict[str, Any]) -> None:
    """What the rules take, decode_clock takes, as it was; what they refuse, it refuses,
    naming the field."""
    d = _tick() | d
    data = msgpack.packb(d, use_bin_type=True)
    faults = _tick_faults(d)
    if not faults:
        out = decode_clock(data)
        assert (out["step"], out["changed"]) == (d["step"], d.get("changed", {}))
        assert (out["t"], out["dt"]) == (float(d["t"]), float(d["dt"]))
        assert out["stop"] is d.get("stop", False)
    else:
        with pytest.raises(MessageError, match=r"clock\.(\w+)") as err:
            decode_clock(data)
        named = re.match(r"clock\.(\w+)", str(err.value))
        assert named is not None and named.group(1) in faults, (str(err.value), faults)


def _tick_faults(d: dict[str, Any]) -> list[str]:
    """The tick's rules one field at a time: the fields at fault."""
    def integer(v: Any) -> bool:
        return isinstance(v, int) and not isinstance(v, bool)

    def finite(v: Any) -> bool:
        return (isinstance(v, (int, float)) and not isinstance(v, bool)
                and math.isfinite(v))

    ch = d.get("changed", {})
    ok = {"step": integer(d["step"]) and d["step"] >= 1, "t": finite(d["t"]),
          "dt": finite(d["dt"]) and d["dt"] > 0,
          "changed": isinstance(ch, dict) and all(id_problem(k) is None and integer(v)
                                                  for k, v in ch.items()),
          "version": integer(d.get("version", 0)),
          "stop": isinstance(d.get("stop", False), bool),
          "poses": isinstance(d.get("poses", {}), dict)}
    return [k for k, good in ok.items() if not good]


@pytest.mark.parametrize("text", [str(2**64), str(-2**63 - 1), "1" + "0" * 400, "9" * 5000],
                         ids=["2^64", "-2^63-1", "401 digits", "5000 digits"])
def test_a_json_payload_carries_the_integers_msgpack_does(text: str) -> None:
    # Past 64 bits JSON still parses, and the number then breaks float() deep inside
    # (OverflowError, not a ValueError) or, past 4300 digits, int() itself.
    with pytest.raises(MessageError, match="out of range: at most 64 bits"):
        decode_payload(b'{"range": ' + text.encode() + b'}')
    assert decode_payload(b'{"range": 18446744073709551615, "steps": -9223372036854775808}') \
        == {"range": 2**64 - 1, "steps": -2**63}
    assert decode_payload(b'{"range": 1e400}') == {"range": math.inf}  # refused later, named


# Plain message values: what pack and encode_reply are given (string keys, as every map
# on the wire has them; JSON has no bytes).
def _plain(scalars: st.SearchStrategy[Any]) -> st.SearchStrategy[Any]:
    return st.recursive(scalars, lambda inner: st.lists(inner, max_size=4)
                        | st.dictionaries(st.text(max_size=6), inner, max_size=4),
                        max_leaves=20)


_SCALARS = (st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1)
            | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=8))


@settings(max_examples=300, deadline=None)
@given(_plain(_SCALARS | st.binary(max_size=8)))
def test_pack_gives_msgpack_bytes(obj: Any) -> None:
    """pack (msgspec) writes what msgpack-python's packb writes, and it reads back."""
    assert pack(obj) == msgpack.packb(obj, use_bin_type=True)
    assert msgpack.unpackb(pack(obj), raw=False) == obj
    assert messages.encode_reply(obj, False) == pack(obj)


@settings(max_examples=300, deadline=None)
@given(_plain(_SCALARS))
def test_a_json_reply_reads_back_as_what_was_sent(obj: Any) -> None:
    import json

    assert json.loads(messages.encode_reply(obj, True)) == json.loads(json.dumps(obj))


def test_numpy_floats_pack_as_floats_and_other_types_are_refused() -> None:
    import numpy as np

    assert pack({"a": np.float64(1.5)}) == msgpack.packb({"a": 1.5})
    assert messages.encode_reply({"a": np.float64(1.5)}, True) == b'{"a":1.5}'
    with pytest.raises(TypeError, match="cannot encode int64"):
        pack({"a": np.int64(3)})
    with pytest.raises(TypeError, match="cannot encode complex"):
        messages.encode_reply({"a": 1j}, True)


def test_a_robots_body_is_read_from_its_stats_or_refused_by_name() -> None:
    from services.messages import robot_body

    assert robot_body({"id": "r1", "radius": 0.3, "v_max": 2}) == (0.3, 2.0)
    assert robot_body({"id": "r1", "clock": "lockstep"}) is None  # (a robot from before)
    for stats, said in [({"radius": 0.3}, "stats.v_max must be a finite number, got None"),
                     ({"radius": "big", "v_max": 1.0}, "stats.radius must be a finite"),
                     ({"radius": float("nan"), "v_max": 1.0}, "stats.radius must be a finite"),
                     ({"radius": True, "v_max": 1.0}, "stats.radius must be a finite"),
                     ({"radius": 0.3, "v_max": 0.0}, "must be > 0, got 0.3 and 0"),
                     ({"radius": -0.3, "v_max": 1.0}, "must be > 0, got -0.3 and 1"),
                     ({"radius": 0.3, "v_max": 1e308}, "at most 10000 m and 1000 m/s"),
                     ([0.3, 1.0], "stats must be a map, got list")]:
        with pytest.raises(MessageError, match=re.escape(said)):
            robot_body(stats)


def test_payloads_and_state_nested_too_deep_are_refused_not_raised() -> None:
    """A JSON payload nested 10 000 deep raised RecursionError (answered "internal", with a
    traceback per query); one that decodes must still be at most MAX_DEPTH deep."""
    from services.messages import MAX_DEPTH, check_depth, decode_payload

    deep_json = b'{"a": ' + b"[" * 10_000 + b"]" * 10_000 + b"}"
    deep_mp = b"\x81\xa1a" + b"\x91" * 10_000 + b"\x90"
    shallow_enough = b'{"a": ' + b"[" * (MAX_DEPTH - 1) + b"]" * (MAX_DEPTH - 1) + b"}"
    for raw in (deep_json, deep_mp, b'{"a": ' + b"[" * MAX_DEPTH + b"]" * MAX_DEPTH + b"}"):
        with pytest.raises(MessageError, match="nested too deep"):
            decode_payload(raw)
    assert decode_payload(shallow_enough) is not None
    check_depth({"A": [[0.0] * 50] * 50}, "graph")  # (a matrix: 3 levels)
    with pytest.raises(MessageError, match="the state file is nested too deep"):
        check_depth({"a": {"b": [[1]]}}, "the state file", limit=3)
