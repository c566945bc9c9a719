"""Queries to the coordinator, and a live view of a fleet's traffic, for people and
scripts (``formation graph``, ``formation watch``, ...)."""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import zenoh

from . import keys
from .messages import MessageError, pack, unpack

__all__ = ["QueryError", "WATCHABLE", "alive_robots", "ask", "queryable_for", "robot_stats",
           "watch"]

#: What ``watch`` can follow: name -> the fleet's key expression for it.
WATCHABLE: dict[str, Callable[[str], str]] = {
    "events": keys.events, "telemetry": keys.telemetry, "clock": keys.clock,
    "poses": keys.all_poses, "commands": keys.all_cmds}


class QueryError(RuntimeError):
    """The coordinator refused a request (``reply`` holds its error) or did not answer."""

    def __init__(self, message: str, reply: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.reply = reply or {}


def robot_stats(session: zenoh.Session, fleet: str, rid: str, *, timeout: float = 5.0
                ) -> dict[str, Any] | None:
    """A robot's ``stats`` (drops by reason, step, command, late steps), or None if it
    did not answer."""
    for r in _replies(session, keys.stats(fleet, rid), timeout):
        if r.ok is not None:
            return unpack(r.ok.payload.to_bytes())  # type: ignore[no-any-return]
    return None


def alive_robots(session: zenoh.Session, fleet: str, *, timeout: float = 5.0) -> list[str]:
    """The ids of the fleet's robots whose processes hold their liveliness tokens."""
    found = {keys.robot_of(str(r.ok.key_expr))
             for r in session.liveliness().get(keys.all_alive(fleet), timeout=timeout)
             if r.ok is not None}
    return sorted(r for r in found if r is not None)


def _decode(data: bytes) -> Any:
    try:
        return json.loads(data) if data.lstrip()[:1] in (b"{", b"[") else unpack(data)
    except (MessageError, json.JSONDecodeError, UnicodeDecodeError):
        return {"raw": data.hex()}


def _matching(querier: zenoh.Querier) -> bool:
    """Whether a queryable matches: ``matching_status`` is a ``MatchingStatus``, always
    true as a bool (zenoh's stub says it is the bool), so read its ``matching``."""
    status: Any = querier.matching_status
    return bool(getattr(status, "matching", status))


def _replies(session: zenoh.Session, key: str, timeout: float, **kw: Any) -> list[Any]:
    """The replies to one get on ``key``, sent once a queryable is known to match."""
    deadline = time.monotonic() + timeout
    querier = session.declare_querier(key, timeout=timeout)
    try:
        # A fresh session learns about a queryable a moment after it connects: wait for
        # the match (an event), not for a reply that cannot come.
        matched = threading.Event()
        listener = querier.declare_matching_listener(
            lambda st: matched.set() if st.matching else None)
        if not _matching(querier):
            matched.wait(timeout)
        listener.undeclare()
    finally:
        querier.undeclare()
    # A query sent before the route is complete comes back with no reply at all (not an
    # error): ask again until the deadline. Use expect_version to make a change safe
    # against the rare repeat whose first reply was lost.
    replies: list[Any] = []
    while not replies:
        replies = list(session.get(key, **{**kw, "timeout": max(0.1, deadline
                                                                - time.monotonic())}))
        if replies or time.monotonic() >= deadline:
            break
        matched.wait(0.1)
    return replies


def queryable_for(name: str, payload: dict[str, Any] | None) -> str:
    """The coordinator queryable a request goes to: ``graph`` and ``sim`` read on their
    own keys and command on ``graph/set`` and ``sim/control`` (keys.COMMANDS)."""
    if name == "graph" and payload is not None:
        return "graph/set"
    if name == "sim" and payload is not None and payload.get("action") is not None:
        return "sim/control"
    return name


def ask(session: zenoh.Session, fleet: str, name: str, payload: dict[str, Any] | None = None,
        *, timeout: float = 5.0, as_json: bool = False) -> Any:
    """Send one query; returns the decoded reply or raises :class:`QueryError`.

    ``name``: one of ``keys.QUERYABLES``; a ``graph`` with a payload goes to
    ``graph/set``, a ``sim`` with an action to ``sim/control``."""
    key = keys.coordinator(fleet, queryable_for(name, payload))
    body: bytes | None = None
    if payload is not None:
        body = json.dumps(payload).encode() if as_json else pack(payload)
    kw: dict[str, Any] = {}
    if body is not None:
        kw["payload"] = body
        kw["encoding"] = "application/json" if as_json else "application/msgpack"
    replies = _replies(session, key, timeout, **kw)
    for r in replies:
        if r.ok is not None:
            return _decode(r.ok.payload.to_bytes())
        err = _decode(r.err.payload.to_bytes())
        msg = err.get("message", "error") if isinstance(err, dict) else str(err)
        probs = err.get("problems", []) if isinstance(err, dict) else []
        raise QueryError(msg + "".join(f"\n  - {p}" for p in probs), err)
    raise QueryError(f"no coordinator answered on {key} within {timeout} s")


def watch(session: zenoh.Session, fleet: str, topics: Sequence[str],
          on_message: Callable[[dict[str, Any]], None], *, stop: threading.Event,
          count: int | None = None, duration: float | None = None) -> int:
    """Hand each message on ``topics`` (names of :data:`WATCHABLE`) to ``on_message`` as
    ``{"topic", "key", "message"}``, decoded (a message that does not decode comes as
    ``{"raw": hex}``), until ``stop`` is set, ``count`` messages came or ``duration``
    seconds passed. Returns how many came. ``on_message`` runs in the caller's thread,
    never in a Zenoh callback."""
    unknown = [t for t in topics if t not in WATCHABLE]
    if unknown or not topics:
        raise ValueError(f"unknown topics {unknown}; watch one or more of {sorted(WATCHABLE)}")
    inbox: queue.SimpleQueue[tuple[str, str, bytes]] = queue.SimpleQueue()

    def post(topic: str, sm: zenoh.Sample) -> None:
        inbox.put((topic, str(sm.key_expr), sm.payload.to_bytes()))
    subs = [session.declare_subscriber(WATCHABLE[t](fleet), partial(post, t)) for t in topics]
    end = None if duration is None else time.monotonic() + duration
    n = 0
    try:
        while not stop.is_set() and (count is None or n < count):
            wait = 0.1 if end is None else min(0.1, end - time.monotonic())
            if wait <= 0:
                break
            try:
                topic, key, data = inbox.get(timeout=wait)
            except queue.Empty:
                continue
            on_message({"topic": topic, "key": key, "message": _decode(data)})
            n += 1
    finally:
        for sub in subs:
            sub.undeclare()
    return n
