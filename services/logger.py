"""``formation logger``: every message of a fleet, recorded to MCAP.

Subscribes ``formation/<fleet>/**`` and the robots' liveliness tokens and writes
an MCAP file with the ``mcap`` library. Messages are stored as JSON with a JSON
Schema per channel (one channel per key), so Foxglove opens and plots them
(it does not decode msgpack). Chunks are small (64 KiB, about a second of a
demo) and SIGINT/SIGTERM finish the file (summary and index); after a SIGKILL
everything up to the last complete chunk is readable with
``mcap.reader.NonSeekingReader``.
"""

from __future__ import annotations

import errno
import fcntl
import json
import logging
import os
import queue
import stat
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh
from mcap.writer import CompressionType, Writer

from . import keys
from .messages import MessageError, to_json, unpack
from .routes import DeclaredKeys
from .scene import Scene

__all__ = ["SCHEMAS", "McapLog", "main", "schema_for"]

log = logging.getLogger("formation.logger")

_NUM = {"type": "number"}
_POSE = {"type": "object", "title": "formation.Pose", "properties": {
    "id": {"type": "string"}, "seq": {"type": "integer"}, "t": _NUM, "x": _NUM, "y": _NUM,
    "theta": _NUM, "v": _NUM, "omega": _NUM, "mode": {"type": "string"}}}
SCHEMAS: dict[str, dict[str, Any]] = {
    "pose": _POSE,
    "cmd": {"type": "object", "title": "formation.Command", "properties": {
        "version": {"type": "integer"}, "law": {"type": "string"},
        "leader": {"type": ["string", "null"]}, "range": _NUM, "angle": _NUM,
        "target": {"type": ["array", "null"]}, "params": {"type": "object"}}},
    "clock": {"type": "object", "title": "formation.Clock", "properties": {
        "step": {"type": "integer"}, "t": _NUM, "dt": _NUM, "changed": {"type": "object"},
        "version": {"type": "integer"}, "stop": {"type": "boolean"},
        "poses": {"type": "object", "additionalProperties": _POSE}}},
    "events": {"type": "object", "title": "formation.Event", "properties": {
        "t": _NUM, "kind": {"type": "string"}, "version": {"type": "integer"},
        "detail": {"type": "object"}}},
    "telemetry": {"type": "object", "title": "formation.Telemetry", "properties": {
        "t": _NUM, "step": {"type": "integer"}, "version": {"type": "integer"},
        "edges": {"type": "array"}, "robots": {"type": "array"}}},
    "alive": {"type": "object", "title": "formation.Liveliness", "properties": {
        "id": {"type": "string"}, "alive": {"type": "boolean"}}},
    "raw": {"type": "object", "title": "formation.Undecoded", "properties": {
        "bytes": {"type": "integer"}, "error": {"type": "string"}}},
}


def schema_for(key: str) -> str:
    """Which schema a key's messages follow."""
    last = key.rsplit("/", 1)[-1]
    return last if last in SCHEMAS else "raw"


_SCALARS = frozenset({str, int, float, bool, type(None)})


def _jsonable(obj: Any) -> Any:
    """``obj`` with its bytes as ``{"bytes": n}`` and its keys as strings, for JSON."""
    if type(obj) is dict:
        # Most messages (every pose) are flat maps of scalars under string keys: taken
        # as they are, without a copy (the walk below was a third of a pose's write).
        for k, v in obj.items():
            if type(k) is not str or type(v) not in _SCALARS:
                break
        else:
            return obj
    if isinstance(obj, bytes):
        return {"bytes": len(obj)}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    return obj


class McapLog:
    """An MCAP file of JSON messages, one channel per key (created on first use)."""

    def __init__(self, path: str | Path, chunk_size: int = 64 * 1024) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # Locked before it is emptied: a second logger (or demo) given the same file
        # must not truncate the recording the first one is writing.
        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise OSError(errno.EBUSY, "another logger is writing it", str(self.path)) from None
        except OSError:
            os.close(fd)
            raise
        if stat.S_ISREG(os.fstat(fd).st_mode):  # (a pipe or a device is written as it is)
            os.ftruncate(fd, 0)
        self._fh = os.fdopen(fd, "wb")
        self.writer = Writer(self._fh, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self.writer.start(profile="", library="formation")
        self.schemas = {name: self.writer.register_schema(
            name=s["title"], encoding="jsonschema", data=json.dumps(s).encode())
            for name, s in SCHEMAS.items()}
        self.channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self._proto: dict[str, int] = {}  # Foxglove schema name -> its schema record
        self.closed = False

    def write(self, topic: str, message: Any, schema: str, t_ns: int | None = None) -> None:
        ch = self.channels.get(topic)
        if ch is None:
            ch = self.writer.register_channel(topic=topic, message_encoding="json",
                                              schema_id=self.schemas[schema])
            self.channels[topic] = ch
        now = time.time_ns() if t_ns is None else t_ns
        n = self.counts.get(topic, 0)
        # Strict JSON: a robot that sends a NaN gets null there, and the file stays
        # readable by any JSON reader.
        self.writer.add_message(ch, log_time=now, data=to_json(_jsonable(message)),
                                publish_time=now, sequence=n)
        self.counts[topic] = n + 1
        # A chunk the writer has finished goes to disk now, not when Python's buffer fills:
        # after a SIGKILL everything but the chunk being filled is readable.
        self._fh.flush()

    def write_proto(self, topic: str, message: Any, t_ns: int) -> None:
        """A Foxglove message (``foxglove.messages``: its schema and encoding its own),
        protobuf-encoded (services/scene.py)."""
        ch = self.channels.get(topic)
        if ch is None:
            schema = type(message).get_schema()
            sid = self._proto.get(schema.name)
            if sid is None:
                sid = self._proto[schema.name] = self.writer.register_schema(
                    name=schema.name, encoding=schema.encoding, data=bytes(schema.data))
            ch = self.channels[topic] = self.writer.register_channel(
                topic=topic, message_encoding="protobuf", schema_id=sid)
        n = self.counts.get(topic, 0)
        self.writer.add_message(ch, log_time=t_ns, data=message.encode(), publish_time=t_ns,
                                sequence=n)
        self.counts[topic] = n + 1

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            try:
                self.writer.finish()
            except OSError:
                pass  # (a full disk: the chunks written before stay readable)
            try:
                self._fh.close()
            except OSError:
                pass


class LoggerNode:
    """Subscriptions feeding one :class:`McapLog` from this process's own loop."""

    def __init__(self, session: zenoh.Session, fleet: str, out: str | Path | McapLog,
                 scene: Scene | None = None) -> None:
        self.log = out if isinstance(out, McapLog) else McapLog(out)
        # Foxglove's own schemas beside the raw channels, so that its 3D panel draws
        # the fleet (None: the raw channels only)
        self.scene = scene
        self.scene_failed = 0
        self.inbox: queue.Queue[tuple[str, bytes | None, bool]] = queue.Queue()
        self.undecoded = 0
        self.failed: OSError | None = None
        self._decls = [
            session.declare_subscriber(keys.everything(fleet), lambda s: self.inbox.put(
                (str(s.key_expr), s.payload.to_bytes(), True))),
            session.liveliness().declare_subscriber(keys.all_alive(fleet), lambda s: self.inbox.put(
                (str(s.key_expr), None, s.kind == zenoh.SampleKind.PUT)), history=True),
        ]
        # The fleet's own keys and every live robot's pose key are routed from a cache
        # (services/routes.py); the rarer keys (commands, stats) are matched as they come.
        self.fleet = fleet
        self.routes = DeclaredKeys(session)
        for key in (keys.clock(fleet), keys.events(fleet), keys.telemetry(fleet)):
            self.routes.declare(key)

    def handle(self, key: str, data: bytes | None, up: bool) -> None:
        if data is None:
            rid = keys.robot_of(key)
            if rid is not None:
                self.routes.robot(self.fleet, rid, alive=up)
            self.log.write(key, {"id": rid or "", "alive": up}, "alive")
            return
        now = time.time_ns()
        try:
            msg = unpack(data)
            if not isinstance(msg, dict):
                raise MessageError("not a map")
            self.log.write(key, msg, schema_for(key), t_ns=now)
        except MessageError as exc:
            self.undecoded += 1
            self.log.write(key, {"bytes": len(data), "error": str(exc)}, "raw", t_ns=now)
            return
        if self.scene is not None:
            self._draw(key, msg, now)

    def _draw(self, key: str, msg: dict[str, Any], now: int) -> None:
        """The scene's messages for one of the fleet's (a bad one must not cost the
        recording: counted, said once)."""
        assert self.scene is not None
        try:
            out = self.scene.take(schema_for(key), keys.robot_of(key), msg, now)
        except Exception:
            self.scene_failed += 1
            if self.scene_failed == 1:
                log.exception("logger: the scene could not be drawn from %s", key)
            return
        for topic, m in out:
            self.log.write_proto(topic, m, now)

    def run(self, stop: threading.Event) -> None:
        """Record until ``stop``; a write that fails (a full disk) ends the recording
        and is kept in :attr:`failed`."""
        try:
            while not stop.is_set():
                try:
                    item = self.inbox.get(timeout=0.1)
                except queue.Empty:
                    continue
                self.handle(*item)
            while True:  # what is queued still goes in
                try:
                    self.handle(*self.inbox.get_nowait())
                except queue.Empty:
                    break
        except OSError as exc:
            self.failed = exc

    def close(self) -> None:
        for d in self._decls:
            d.undeclare()
        self.routes.close()
        self.log.close()


def main(config: zenoh.Config, *, fleet: str, out: str | Path,
         stop: threading.Event | None = None, scene: Scene | None = None) -> int:
    """Record until ``stop`` (SIGINT/SIGTERM set it in the CLI), then finish the file."""
    stop = stop or threading.Event()
    try:
        log_file = McapLog(out)  # before the session: a path it cannot write is said plainly
    except OSError as exc:
        print(f"formation logger: cannot write {out}: {exc}", file=sys.stderr)
        return 2
    try:
        with zenoh.open(config) as session:
            node = LoggerNode(session, fleet, log_file, scene)
            log.info("logger of fleet %r: recording every message to %s", fleet, out)
            try:
                node.run(stop)
            finally:
                node.close()
                log.info("logger: %s finished", out)
    finally:
        log_file.close()  # (already closed unless the session never opened)
    if node.failed is not None:
        print(f"formation logger: stopped recording: cannot write {out}: "
              f"{node.failed.strerror or node.failed}; the chunks written before it stay "
              "readable (formation recover makes a finished file of them)", file=sys.stderr)
        return 1
    return 0
