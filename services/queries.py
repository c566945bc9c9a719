"""The coordinator's REST-like queries, independent of ``zenoh.Query``.

Sans-I/O: a :class:`Request` (the queryable's name, the payload's bytes and encoding,
the selector's parameters) goes in; a :class:`Reply` (ok or error, its bytes, its
encoding) comes out. In between, the payload is decoded once into a typed change
(:mod:`formation_lib.changes`) or a clock action, checked, and handed to the
:class:`Fleet` that holds the formation. The coordinator's loop only moves the bytes.

Errors are replies: ``bad_payload`` (not a payload), ``too_large``, ``invalid`` (named
problems), ``conflict`` (``expect_version`` was not the graph's), ``internal`` (a bug:
counted, logged once per power of two, answered all the same).
"""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass
from typing import Any, Protocol

from formation_lib.changes import Change, decode_change
from formation_lib.errors import FormationError, ParameterError
from formation_lib.limits import MAX_SIM_STEPS

from .messages import MessageError, decode_payload, encode_reply, wants_json

__all__ = ["CHANGES", "MAX_PAYLOAD", "Fleet", "QueryAPI", "Reply", "Request", "SimAction",
           "decode_request", "sim_request"]

log = logging.getLogger("formation.coordinator")

#: Query name -> the kind of change it asks for: every change a coordinator may be asked
#: for, and only those (a ``change`` event names the kind, and ``formation compare``
#: replays it as a timed event).
CHANGES = {"shape": "reshape", "split": "split", "rejoin": "rejoin", "add": "add",
           "remove": "remove", "leader": "set_leader", "graph/set": "graph"}
#: Largest query payload accepted, bytes (a 500-robot graph in matrix form is ~1 MB).
MAX_PAYLOAD = 2 * 1024 * 1024
_SIM_FIELDS = ("action", "steps")


class SimAction(enum.Enum):
    """What a ``sim/control`` query asks of a lockstep clock."""

    START = "start"
    PAUSE = "pause"
    STEP = "step"  # ``steps`` of them, then paused again


@dataclass(frozen=True)
class Request:
    """A query as it came: ``name`` (under ``coordinator/``), its payload's bytes and
    encoding (None: none), its selector's parameters."""

    name: str
    payload: bytes | None = None
    encoding: str | None = None
    parameters: str = ""

    @property
    def as_json(self) -> bool:
        """Whether the querier wants JSON back (else msgpack)."""
        return wants_json(self.payload, self.encoding, self.parameters)


@dataclass(frozen=True)
class Reply:
    """What to answer: ``ok`` (a reply) or not (``reply_err``), the bytes, JSON or not."""

    ok: bool
    body: bytes
    as_json: bool

    @property
    def encoding(self) -> str:
        return "application/json" if self.as_json else "application/msgpack"


class Fleet(Protocol):
    """What the query API asks of the coordinator that holds the formation."""

    def robots_reply(self) -> dict[str, Any]: ...

    def graph_body(self, as_json: bool) -> bytes: ...

    def sim(self, action: SimAction | None, steps: int) -> dict[str, Any]: ...

    def change(self, name: str, change: Change, expect_version: int | None) -> None: ...

    def count_drop(self, why: str) -> bool: ...


class QueryAPI:
    """Requests -> typed changes -> the :class:`Fleet` -> replies."""

    def __init__(self, fleet: Fleet) -> None:
        self.fleet = fleet

    def answer(self, req: Request) -> Reply:
        """The reply to ``req`` (never raises for what a querier sends)."""
        as_json = req.as_json
        try:
            return self._answer(req, as_json)
        except Exception as exc:  # a bug must not take the formation down
            # (A line per reason, counted: a querier repeating it must not fill the log.)
            if self.fleet.count_drop("query_failed"):
                log.exception("coordinator failed to answer %s", req.name)
            return self.error("internal", repr(exc)[:200], [], as_json)

    @staticmethod
    def error(code: str, message: str, problems: list[str], as_json: bool) -> Reply:
        return Reply(False, encode_reply({"error": code, "message": message,
                                          "problems": problems}, as_json), as_json)

    def _answer(self, req: Request, as_json: bool) -> Reply:
        name, raw = req.name, req.payload
        if raw is not None and len(raw) > MAX_PAYLOAD:
            return self.error("too_large", f"payload of {len(raw)} bytes; at most "
                              f"{MAX_PAYLOAD}", [], as_json)
        try:
            payload = decode_payload(raw, req.encoding)
        except MessageError as exc:
            return self.error("bad_payload", str(exc), [], as_json)
        try:
            reply = self._dispatch(name, payload)
        except FormationError as exc:
            code = "conflict" if exc.summary == "version conflict" else "invalid"
            return self.error(code, exc.summary, exc.problems, as_json)
        except ParameterError as exc:
            return self.error("invalid", str(exc), [], as_json)
        except (ValueError, TypeError, KeyError) as exc:
            # Bad input that got past every check: refused all the same, but the message
            # is Python's, not ours. Logged so that it gets a check of its own (the fuzz
            # test fails on this warning).
            if self.fleet.count_drop("unchecked_input"):
                log.warning("%s: unchecked bad input: %s: %s", name, type(exc).__name__, exc)
            return self.error("invalid", f"{name}: {exc}", [], as_json)
        body = self.fleet.graph_body(as_json) if reply is None else encode_reply(reply, as_json)
        return Reply(True, body, as_json)

    def _dispatch(self, name: str, payload: dict[str, Any] | None) -> dict[str, Any] | None:
        """The reply's content (None: the graph, encoded once per version)."""
        if name == "robots":
            if payload is not None:
                raise FormationError("robots is read-only", ["send no payload"])
            return self.fleet.robots_reply()
        if name == "graph":
            if payload is not None:
                raise FormationError("graph only reads", [
                    "replace the graph on coordinator/graph/set (formation graph --set): "
                    "reads and commands have keys of their own, so that access control "
                    "can tell them apart"])
            return None
        if name in ("sim", "sim/control"):
            payload = payload or {}
            extra = sorted(str(k)[:64] for k in payload if k not in _SIM_FIELDS)
            if extra:
                raise FormationError(f"bad {name} request", [
                    f"unknown fields {extra}; {name} takes {sorted(_SIM_FIELDS)}"])
            if name == "sim" and payload.get("action") is not None:
                raise FormationError("sim only reads", [
                    "start, pause or step the clock on coordinator/sim/control "
                    "(formation sim ACTION): reads and commands have keys of their "
                    "own, so that access control can tell them apart"])
            if name == "sim/control" and payload.get("action") is None:
                raise FormationError("sim/control needs an action", [
                    "send {action: start | pause | step}; read the clock on "
                    "coordinator/sim"])
            return self.fleet.sim(*sim_request(payload))
        kind = CHANGES.get(name)
        if kind is None:
            raise FormationError("unknown query", [f"{name!r:.64}; known: "
                                                   f"{sorted(CHANGES)} and the reads"])
        if payload is None:
            raise FormationError(f"{name} changes the formation", ["send a payload"])
        change, expect = decode_request(name, payload)
        self.fleet.change(name, change, expect)
        return None  # the new graph: encoded once, for this and the reads after


def decode_request(name: str, payload: dict[str, Any]) -> tuple[Change, int | None]:
    """A change query's payload as its typed change and its ``expect_version``."""
    args = dict(payload)
    expect = args.pop("expect_version", None)
    if expect is not None and (isinstance(expect, bool) or not isinstance(expect, int)):
        raise FormationError("bad expect_version", [f"must be an integer, got {expect!r:.64}"])
    if name == "shape" and "shape" not in args:
        # (A timed reshape may give only D or Gamma; a query names the shape.)
        raise FormationError("shape needs ['shape']", ["missing field 'shape'"])
    # (A request names robots that exist elsewhere: it cannot bring a body.)
    without = ("pose", "radius") if name == "add" else ()
    return decode_change(CHANGES[name], args, what=name, without=without), expect


def sim_request(payload: dict[str, Any]) -> tuple[SimAction | None, int]:
    """A ``sim`` payload's action and steps (``steps``: with ``step`` only, default 1)."""
    raw = payload.get("action")
    try:
        action = None if raw is None else SimAction(raw)
    except (ValueError, TypeError):
        raise FormationError("bad action", [f"action must be start, pause or step, "
                                            f"got {str(raw)[:64]!r}"]) from None
    n = payload.get("steps", 1)
    if "steps" in payload and action is not SimAction.STEP:
        raise FormationError("bad steps", ["steps goes with action 'step'"])
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_SIM_STEPS:
        raise FormationError("bad steps", [f"steps must be an integer >= 1 and at "
                                           f"most {MAX_SIM_STEPS}, got {n!r:.64}"])
    return action, n
