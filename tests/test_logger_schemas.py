"""The JSON Schemas the logger writes into its MCAP files (what Foxglove reads to plot
the messages) describe the messages the services really send."""

from __future__ import annotations

from typing import Any

import jsonschema
import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_lib.commands import Command
from services import keys
from services.logger import SCHEMAS, _jsonable, schema_for
from services.messages import (
    encode_clock,
    encode_cmd,
    encode_event,
    encode_pose,
    encode_telemetry,
    to_json,
)

POSE = encode_pose("r1", 7, 0.35, (1.0, -2.0, 0.5), 0.4, -0.1, "keep")
MESSAGES: list[tuple[str, bytes]] = [
    (keys.pose("f", "r1"), POSE),
    (keys.cmd("f", "r1"), encode_cmd(Command(version=3, law="follow", leader="r0", range=2.0,
                                             angle=0.5, params={"keep": "pursuit"}))),
    (keys.clock("f"), encode_clock(4, 0.15, 0.05, {"r1": 3}, 2)),
    (keys.clock("f"), encode_clock(4, 0.15, 0.05, {}, 2, stop=True)),
    (keys.clock("f"), encode_clock(4, 0.15, 0.05, {"r1": 3}, 2, poses={"r1": POSE})),
    (keys.events("f"), encode_event(0.5, "lost", 2, {"robot": "r1"})),
    (keys.telemetry("f"), encode_telemetry(0.5, 10, 2, {("r0", "r1"): (0.1, -0.2)},
                                           {"r1": (0.3, 0.01)})),
]


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_each_schema_is_a_valid_json_schema(name: str) -> None:
    jsonschema.Draft202012Validator.check_schema(SCHEMAS[name])


@pytest.mark.parametrize(("key", "data"), MESSAGES,
                         ids=["pose", "cmd", "tick", "stop", "relaying tick", "event",
                              "telemetry"])
def test_what_the_services_send_follows_its_schema(key: str, data: bytes) -> None:
    msg: Any = msgpack.unpackb(data)
    schema = SCHEMAS[schema_for(key)]
    assert schema_for(key) != "raw"
    jsonschema.Draft202012Validator(schema).validate(msg)
    # Every field sent is described (a plot lists only what the schema names).
    assert set(msg) <= set(schema["properties"]), set(msg) - set(schema["properties"])


_LEAF = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1), st.floats(),
                  st.text(max_size=8), st.binary(max_size=8))
_TREE = st.recursive(_LEAF, lambda inner: st.one_of(
    st.lists(inner, max_size=4),
    st.dictionaries(st.one_of(st.text(max_size=8), st.binary(max_size=4)), inner,
                    max_size=4)), max_leaves=12)


def _walk(obj: Any) -> Any:
    """What the logger writes of a message, walked in full."""
    if isinstance(obj, bytes):
        return {"bytes": len(obj)}
    if isinstance(obj, dict):
        return {str(k): _walk(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_walk(v) for v in obj]
    return obj


@settings(max_examples=300, deadline=None)
@given(_TREE)
def test_the_logger_writes_any_message_as_its_full_walk(tree: Any) -> None:
    # (the logger skips the walk of a flat map of scalars: the same JSON either way)
    msg = msgpack.unpackb(msgpack.packb(tree), raw=False, strict_map_key=True)
    assert to_json(_jsonable(msg)) == to_json(_walk(msg))


def test_a_pose_is_written_as_it_came() -> None:
    msg = msgpack.unpackb(POSE, raw=False)
    assert _jsonable(msg) is msg
    assert _jsonable({"id": b"r1"}) == {"id": {"bytes": 2}}
