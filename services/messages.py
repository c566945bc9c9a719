"""Every wire message: msgpack maps with string keys, checked on the way in.

``decode_*`` raise :class:`MessageError` (a ``ValueError``) with what is wrong;
the services drop and count what they cannot decode and never crash on it.
Query payloads may also be JSON (recognised by the encoding or a leading ``{``).
"""

from __future__ import annotations

import json
import re
import sys
from collections.abc import Callable, Sequence
from typing import Annotated, Any, Literal

import msgpack
import msgspec

from formation_lib.commands import Command
from formation_lib.controller import MODES
from formation_lib.errors import ParameterError, finite_number
from formation_lib.ids import id_problem
from formation_lib.limits import MAX_COORD, MAX_RANGE, MAX_SPEED, MAX_TURN_RATE

__all__ = ["MessageError", "pack", "unpack", "encode_pose", "decode_pose", "encode_cmd",
           "decode_cmd", "encode_clock", "decode_clock", "encode_event", "encode_telemetry",
           "decode_payload", "check_depth", "MAX_DEPTH", "encode_reply", "to_json",
           "wants_json", "recent_poses", "recent_poses_by_key", "history_replies"]


class MessageError(ValueError):
    """A message could not be decoded or is invalid."""


def _plain(obj: Any) -> Any:
    # What msgpack-python would also take: a float subclass (numpy.float64) as a float.
    if isinstance(obj, float):
        return float(obj)
    raise TypeError(f"cannot encode {type(obj).__name__} in a message")


# msgpack-python's packb(use_bin_type=True) bytes, at a fraction of its cost (a graph of
# 100 robots, three 100 x 100 matrices: 1.9 -> 0.27 ms); JSON likewise, 8.6 -> 0.45 ms.
_PACKER = msgspec.msgpack.Encoder(enc_hook=_plain)
_JSON = msgspec.json.Encoder(enc_hook=_plain)


def pack(obj: Any) -> bytes:
    return _PACKER.encode(obj)


def to_json(obj: Any) -> bytes:
    """Strict JSON (RFC 8259): a NaN or an infinity, which JSON has no number for, is
    ``null``, as JavaScript writes it (``json.dumps`` would write ``NaN``, which a JSON
    reader such as Foxglove's refuses)."""
    return _JSON.encode(obj)


def unpack(data: bytes) -> Any:
    try:
        return msgpack.unpackb(data, raw=False, strict_map_key=True)
    except msgpack.StackError:
        raise MessageError(f"not msgpack: nested too deep (at most {MAX_DEPTH} levels "
                           "are taken)") from None
    except Exception as exc:  # msgpack raises several types; all mean "not a message"
        raise MessageError(f"not msgpack: {type(exc).__name__}: {exc}") from None


def _map(obj: Any, what: str) -> dict[str, Any]:
    if not isinstance(obj, dict):
        raise MessageError(f"{what} must be a map, got {type(obj).__name__}")
    return obj


def _num(d: dict[str, Any], key: str, what: str) -> float:
    v = d.get(key)
    if not finite_number(v):
        raise MessageError(f"{what}.{key} must be a finite number, got {v!r:.64}")
    return float(v)


def robot_body(stats: Any) -> tuple[float, float] | None:
    """``(radius, v_max)`` (m, m/s) a robot's ``stats`` reply says it has, or None when it
    says neither (a robot from before they were in its stats).

    >>> robot_body({"id": "r1", "radius": 0.3, "v_max": 1.5}), robot_body({"id": "r1"})
    ((0.3, 1.5), None)

    Raises
    ------
    MessageError
        When it says them wrong: not numbers, not finite, not > 0, or one of the two.
    """
    st = _map(stats, "stats")
    if "radius" not in st and "v_max" not in st:
        return None
    radius, v_max = _num(st, "radius", "stats"), _num(st, "v_max", "stats")
    if radius <= 0 or v_max <= 0:
        raise MessageError(f"stats: radius and v_max must be > 0, got {radius:g} and {v_max:g}")
    if radius > MAX_RANGE or v_max > MAX_SPEED:
        raise MessageError(f"stats: radius and v_max must be at most {MAX_RANGE:g} m and "
                           f"{MAX_SPEED:g} m/s, got {radius:g} and {v_max:g}")
    return radius, v_max


_FINITE = Annotated[float, msgspec.Meta(ge=-sys.float_info.max, le=sys.float_info.max)]
# (limits.py: what no robot of a run can have; past them the arithmetic of a pose loses
# its centimetres, or overflows)
_COORD = Annotated[float, msgspec.Meta(ge=-MAX_COORD, le=MAX_COORD)]
_SPEED = Annotated[float, msgspec.Meta(ge=-MAX_SPEED, le=MAX_SPEED)]
_TURN = Annotated[float, msgspec.Meta(ge=-MAX_TURN_RATE, le=MAX_TURN_RATE)]


class _Pose(msgspec.Struct, frozen=True):
    """The pose message, as msgspec decodes and checks it in one call (NaN and the
    infinities fail the bounds). Encoded, the same bytes as the msgpack map of the
    same fields in this order."""

    id: str
    seq: Annotated[int, msgspec.Meta(ge=0)]
    t: _FINITE
    x: _COORD
    y: _COORD
    theta: _FINITE
    v: _SPEED
    omega: _TURN
    mode: Literal[MODES]  # type: ignore[valid-type]


POSE_FIELDS = _Pose.__struct_fields__
# Every robot encodes its pose and decodes its leader's every step, and the coordinator
# decodes them all: msgspec does either in ~0.6 us against ~3 and ~5 us for msgpack
# with the checks in Python (the wire format is unchanged).
_POSE_DECODER = msgspec.msgpack.Decoder(_Pose)


def encode_pose(rid: str, seq: int, t: float, pose: Any, v: float, omega: float,
                mode: str) -> bytes:
    return _PACKER.encode(_Pose(rid, int(seq), float(t), float(pose[0]), float(pose[1]),
                                 float(pose[2]), float(v), float(omega), mode))


def _finite(v: Any) -> str:
    return f" must be a finite number, got {v!r:.64}"


def _within(limit: float, unit: str) -> Callable[[Any], str]:
    return lambda v: f" must be a finite number of at most {limit:g} {unit} in size, got {v!r:.64}"


#: What each pose field must be, as a refusal says it (given the value it got).
_POSE_RULES: dict[str, Callable[[Any], str]] = {
    "id": lambda v: f": {id_problem(v)}",
    "seq": lambda v: f" must be an integer >= 0, got {v!r:.64}",
    **{k: _finite for k in ("t", "theta")},
    **{k: _within(MAX_COORD, "m") for k in ("x", "y")},
    "v": _within(MAX_SPEED, "m/s"), "omega": _within(MAX_TURN_RATE, "rad/s"),
    "mode": lambda v: f" must be one of {MODES}, got {v!r:.64}",
}


def decode_pose(data: bytes, expect_id: str | None = None) -> dict[str, Any]:
    """A pose message; ``expect_id``: the id of the key it came on (must match).

    Fields not in the message schema are left out."""
    try:
        p = _POSE_DECODER.decode(data)
    except msgspec.MsgspecError as exc:
        raise _refusal("pose", data, exc, POSE_FIELDS, _POSE_RULES) from None
    # (An id equal to the key's robot is valid: keys are only built from valid ids.)
    if p.id != expect_id:
        problem = id_problem(p.id)
        if problem is not None:
            raise MessageError(f"pose.id: {problem}")
        if expect_id is not None:
            raise MessageError(f"pose.id {p.id!r} does not match its key's robot "
                               f"{expect_id!r}")
    return msgspec.structs.asdict(p)


_AT = re.compile(r"at `\$\.(\w+)")


def _refusal(what: str, data: bytes, exc: msgspec.MsgspecError, required: Sequence[str],
             rules: dict[str, Callable[[Any], str]]) -> MessageError:
    """Why the schema's decoder refused ``data``, in our words: not msgpack, not a map,
    the fields it misses, or the field its own error names, with the rule it broke."""
    d = _map(unpack(data), what)
    missing = [k for k in required if k not in d]
    if missing:
        return MessageError(f"{what} misses {missing}")
    at = _AT.search(str(exc))
    if at is None or at.group(1) not in rules:
        return MessageError(f"{what}: {exc}")
    return MessageError(what + "." + at.group(1) + rules[at.group(1)](d.get(at.group(1))))


def encode_cmd(cmd: Command) -> bytes:
    return pack(cmd.to_dict())


def decode_cmd(data: bytes) -> Command:
    try:
        return Command.from_dict(_map(unpack(data), "cmd"))
    except ParameterError as exc:
        raise MessageError(str(exc)) from None


def encode_clock(step: int, t: float, dt: float, changed: dict[str, int], version: int,
                 stop: bool = False, poses: dict[str, bytes] | None = None) -> bytes:
    """A lockstep tick; ``changed``: robot -> the version of the new command it must apply
    at this tick (commands that did not change are not sent again, so a robot's command
    version can be older than the graph's); ``stop``: the run is over, robots stop;
    ``poses``: leader -> its encoded pose of step ``step - 1`` (relayed: a robot finds its
    leader's pose in the tick, embedded as the pose message's own map, and need not
    subscribe to the leader's key)."""
    d: dict[str, Any] = {"step": int(step), "t": float(t), "dt": float(dt),
                         "changed": {k: int(v) for k, v in changed.items()},
                         "version": int(version)}
    if poses:
        d["poses"] = {k: msgspec.Raw(v) for k, v in poses.items()}  # no decode, no copy
    if stop:
        d["stop"] = True
    return _PACKER.encode(d)  # (msgspec: the bytes msgpack.packb makes of d)


class _Clock(msgspec.Struct, frozen=True):
    """The lockstep tick as msgspec checks it (see :func:`encode_clock`)."""

    step: Annotated[int, msgspec.Meta(ge=1)]
    t: _FINITE
    dt: Annotated[float, msgspec.Meta(gt=0, le=sys.float_info.max)]
    changed: dict[str, int] = {}
    version: int = 0
    stop: bool = False
    poses: dict[str, msgspec.Raw] = {}  # each left encoded: a robot decodes its leader's


# Every robot decodes every tick (5.6 us with msgpack and the checks in Python, warm).
_CLOCK_DECODER = msgspec.msgpack.Decoder(_Clock)


_CLOCK_RULES: dict[str, Callable[[Any], str]] = {
    "step": lambda v: f" must be an integer >= 1, got {v!r:.64}",
    "t": _finite,
    "dt": lambda v: " must be > 0" if finite_number(v) else _finite(v),
    "changed": lambda v: " must map robot ids to command versions",
    "version": lambda v: f" must be an integer, got {v!r:.64}",
    "stop": lambda v: f" must be true or false, got {v!r:.64}",
    "poses": lambda v: " must map robot ids to pose messages",
}


def decode_clock(data: bytes) -> dict[str, Any]:
    """A lockstep tick (see :func:`encode_clock`); its ``poses`` map robot ids to encoded
    pose messages (bytes-like, not yet decoded: each is checked by :func:`decode_pose`
    where it is used, and most are not used by a given robot). Its keys are not checked
    as ids: a robot only looks its leaders up, so an entry no robot follows is never
    read (checking 100 of them took longer than decoding the tick)."""
    try:
        c = _CLOCK_DECODER.decode(data)
    except msgspec.MsgspecError as exc:
        raise _refusal("clock", data, exc, ("step", "t", "dt"), _CLOCK_RULES) from None
    if any(id_problem(x) is not None for x in c.changed):
        raise MessageError("clock.changed must map robot ids to command versions")
    return msgspec.structs.asdict(c)


def encode_telemetry(t: float, step: int, version: int,
                     edges: dict[tuple[str, str], tuple[float, float]],
                     robots: dict[str, tuple[float, float]]) -> bytes:
    """The coordinator's telemetry: each edge's (leader, follower) range and angle errors
    (m, rad) and each robot's slot and heading errors (m, rad)."""
    return pack({"t": float(t), "step": int(step), "version": int(version),
                 "edges": [{"leader": u, "follower": v, "range_error": float(e[0]),
                            "angle_error": float(e[1])} for (u, v), e in edges.items()],
                 "robots": [{"id": r, "slot_error": float(e[0]), "heading_error": float(e[1])}
                            for r, e in robots.items()]})


def encode_event(t: float, kind: str, version: int, detail: dict[str, Any]) -> bytes:
    return pack({"t": float(t), "kind": kind, "version": int(version), "detail": detail})


#: The integers msgpack carries; a JSON payload is held to the same, so that no number
#: too large for a float (JSON allows any number of digits) gets past the decoder.
INT_RANGE = (-2**63, 2**64 - 1)


def _json_int(text: str) -> int:
    # (length first: int() of a 5 000-digit string is itself a ValueError)
    v = int(text) if len(text) <= 21 else None
    if v is None or not INT_RANGE[0] <= v <= INT_RANGE[1]:
        raise MessageError(f"payload integer {text[:24]}{'...' if len(text) > 24 else ''} "
                           "is out of range: at most 64 bits, as in msgpack")
    return v


def decode_payload(data: bytes | None, encoding: str | None = None) -> dict[str, Any] | None:
    """A query payload: ``None`` (a read), or a map from msgpack or JSON."""
    if data is None or len(data) == 0:
        return None
    stripped = data.lstrip()
    is_json = (encoding is not None and "json" in encoding) or stripped[:1] == b"{"
    if is_json:
        try:
            obj = json.loads(data.decode("utf-8"), parse_int=_json_int)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise MessageError(f"payload is not valid JSON: {exc}") from None
        except RecursionError:
            raise MessageError(f"payload is nested too deep: at most {MAX_DEPTH} "
                               "levels") from None
    else:
        obj = unpack(data)
    check_depth(obj, "payload")
    return _map(obj, "payload")


#: Deepest nesting of maps and lists a payload or a state file may have (a graph is 3).
MAX_DEPTH = 32


def check_depth(obj: Any, what: str, limit: int = MAX_DEPTH) -> None:
    """Raise :class:`MessageError` when ``obj`` nests maps and lists deeper than
    ``limit`` (walked without recursion: a hostile value must not exhaust the stack)."""
    level = [obj] if type(obj) in _CONTAINERS else []
    depth = 0
    while level:  # breadth first, containers only: a matrix row of numbers costs one pass
        depth += 1
        if depth > limit:
            raise MessageError(f"{what} is nested too deep: at most {limit} levels")
        nxt: list[Any] = []
        for o in level:
            nxt += [c for c in (o.values() if type(o) is dict else o) if type(c) in _CONTAINERS]
        level = nxt


_CONTAINERS = frozenset({dict, list, tuple})


def wants_json(payload: bytes | None, encoding: str | None, parameters: str) -> bool:
    """Reply in JSON when the query sent JSON or asked ``format=json``."""
    if "format=json" in parameters:
        return True
    if payload:
        return (encoding is not None and "json" in encoding) or payload.lstrip()[:1] == b"{"
    return False


def encode_reply(obj: Any, as_json: bool) -> bytes:
    """A query's reply, in JSON (:func:`to_json`) or msgpack."""
    return to_json(obj) if as_json else pack(obj)


def recent_poses(session: Any, key: str, timeout: float) -> list[bytes]:
    """Ask a robot's pose key for its recent poses (the robot answers with a msgpack list
    of encoded pose messages). Raises :class:`MessageError` on a malformed answer."""
    got, bad = recent_poses_by_key(session, key, timeout)
    if bad:
        raise MessageError(bad[0])
    return [data for _, data in got]


def recent_poses_by_key(session: Any, key: str, timeout: float
                        ) -> tuple[list[tuple[str, bytes]], list[str]]:
    """:func:`recent_poses` of every robot whose pose key matches ``key`` (a wildcard:
    the fleet's), each with the key it came on; and what was wrong with each malformed
    answer (left out: one bad answer must not cost the others)."""
    return history_replies(session.get(key, timeout=timeout))


def history_replies(replies: Any) -> tuple[list[tuple[str, bytes]], list[str]]:
    """:func:`recent_poses_by_key` of the replies of a get already sent (several robots
    asked at once: their gets in flight together)."""
    out: list[tuple[str, bytes]] = []
    bad: list[str] = []
    for r in replies:
        if r.ok is None:
            continue
        on = str(r.ok.key_expr)
        try:
            items = unpack(r.ok.payload.to_bytes())
        except MessageError as exc:
            bad.append(f"{on}: {exc}")
            continue
        if not isinstance(items, list) or not all(isinstance(x, bytes) for x in items):
            bad.append(f"{on}: a pose history is a list of encoded poses")
            continue
        out += [(on, x) for x in items]
    return out, bad
