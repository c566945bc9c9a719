"""``formation view``: a live view of a running fleet in Foxglove (or Lichtblick).

A Zenoh subscriber of the fleet (one more, like the logger) that draws the same scene as
every recording (:mod:`services.scene`) and serves it over Foxglove's WebSocket protocol
(``foxglove-sdk``'s server, subprotocol ``foxglove.sdk.v1``) on ``127.0.0.1:8765`` by
default: open Foxglove, "Open connection", ``ws://127.0.0.1:8765``, and watch the
fleet move. It reads the graph from the coordinator when it starts and whenever the
graph's version changes, so a view opened mid-run draws the edges at once.

Zenoh callbacks only file what arrives; the view's own loop decodes and draws, at most
``rate`` times a second and then only each robot's newest pose: a lockstep run steps far
faster than anyone watches, and the view must not take the fleet's CPU to draw poses no
screen shows.
Clients that send garbage, subscribe to channels that do not exist or come and go are
the server's business (it answers them in the protocol's terms); none of them reaches
the fleet, which never hears of the view beyond one more subscriber.
"""

from __future__ import annotations

import logging
import queue
import sys
import threading
import time
from typing import Any

import foxglove
import zenoh
from foxglove import channels as fc

from formation_lib.graph import FormationGraph

from . import keys
from .logger import schema_for
from .messages import MessageError, unpack
from .scene import LOG, SCENE, TF, TRAILS, Scene

__all__ = ["View", "main"]

log = logging.getLogger("formation.view")


class View:
    """The fleet's scene, served live; :meth:`run` until ``stop``."""

    def __init__(self, session: zenoh.Session, fleet: str, scene: Scene, *,
                 host: str = "127.0.0.1", port: int = 8765, rate: float = 30.0) -> None:
        self.session, self.fleet, self.scene = session, fleet, scene
        self.inbox: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self.period = 1.0 / rate
        self.latest: dict[str, bytes] = {}  # pose key -> its newest pose, not yet drawn
        self.ctx = foxglove.Context()
        self.server = foxglove.start_server(host=host, port=port, context=self.ctx,
                                            name=f"formation {fleet}")
        self.port = self.server.port
        self.channels: dict[str, Any] = {
            TF: fc.FrameTransformsChannel(TF, context=self.ctx),
            SCENE: fc.SceneUpdateChannel(SCENE, context=self.ctx),
            LOG: fc.LogChannel(LOG, context=self.ctx)}
        self.dropped = 0
        self.version: int | None = None
        def post(s: zenoh.Sample) -> None:
            self.inbox.put(("sample", (str(s.key_expr), s.payload.to_bytes())))
        self._subs = [
            # (a dict store under the GIL: the newest pose of each robot wins)
            session.declare_subscriber(keys.all_poses(fleet), lambda s: self.latest.__setitem__(
                str(s.key_expr), s.payload.to_bytes())),
            session.declare_subscriber(keys.all_cmds(fleet), post),
            session.declare_subscriber(keys.events(fleet), post)]
        self._ask_graph()

    def _ask_graph(self) -> None:
        """The graph, from the coordinator (its answer comes back through the inbox)."""
        def on_reply(r: zenoh.Reply) -> None:
            if r.ok is not None:
                self.inbox.put(("graph", r.ok.payload.to_bytes()))
        self.session.get(keys.coordinator(self.fleet, "graph"),
                         zenoh.handlers.Callback(on_reply, lambda: None), timeout=5.0)

    def handle(self, kind: str, item: Any) -> None:
        now = time.time_ns()
        if kind == "graph":
            try:
                g = FormationGraph.from_dict(unpack(item))
            except (MessageError, ValueError, KeyError, TypeError):
                self.dropped += 1
                return
            self.scene.graph(g.edges.items())
            self.version = g.version
            return
        key, data = item
        try:
            msg = unpack(data)
            if not isinstance(msg, dict):
                raise MessageError("not a map")
        except MessageError:
            self.dropped += 1
            return
        what = schema_for(key)
        out = self.scene.take(what, keys.robot_of(key), msg, now)
        if what == "events" and msg.get("version") != self.version:
            self._ask_graph()  # (a new graph: read it)
        for topic, m in out:
            ch = self.channels.get(topic)
            if ch is None and topic.startswith(TRAILS):
                ch = self.channels[topic] = fc.PosesInFrameChannel(topic, context=self.ctx)
            if ch is not None:
                ch.log(m, log_time=now)

    def run(self, stop: threading.Event) -> None:
        nxt = time.monotonic()
        while not stop.is_set():
            try:
                kind, item = self.inbox.get(timeout=max(0.0, nxt - time.monotonic()))
                self._safely(kind, item)
                continue
            except queue.Empty:
                pass
            nxt = time.monotonic() + self.period
            poses, self.latest = self.latest, {}
            for key in sorted(poses):
                self._safely("sample", (key, poses[key]))

    def _safely(self, kind: str, item: Any) -> None:
        try:
            self.handle(kind, item)
        except Exception:  # a bug in a drawing must not end the view
            self.dropped += 1
            if self.dropped & (self.dropped - 1) == 0:
                log.exception("view: could not draw a message (%d so far)", self.dropped)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.server.stop()


def main(config: zenoh.Config, *, fleet: str, scene: Scene, host: str = "127.0.0.1",
         port: int = 8765, stop: threading.Event | None = None) -> int:
    """Serve the fleet's scene until ``stop``."""
    stop = stop or threading.Event()
    with zenoh.open(config) as session:
        try:
            view = View(session, fleet, scene, host=host, port=port)
        except RuntimeError as exc:  # (the port is taken, say)
            print(f"formation view: cannot serve on {host}:{port}: {exc}", file=sys.stderr)
            return 2
        log.info("view of fleet %r: open ws://%s:%d in Foxglove (Open connection)",
                 fleet, host, view.port)
        try:
            view.run(stop)
        finally:
            view.close()
    return 0
