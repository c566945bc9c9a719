"""``formation coordinator``: holds the formation graph and changes it.

It runs a :class:`formation_lib.director.Director` (the same one the in-process
engines run), answers REST-like queries under ``formation/<fleet>/coordinator/``,
pushes each robot its ``cmd``, watches liveliness (a lost robot is removed and
its followers re-attached), announces every change on ``events``, publishes
``telemetry``, and in lockstep drives the clock: tick k goes out once every live
robot's pose of step k-1 is in. Zenoh callbacks only queue what arrives; queries
are answered from the coordinator's own loop, so the graph has one writer.
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import sys
import threading
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from formation_lib.controller import goto_arrived
from formation_lib.director import Changes, Director
from formation_lib.errors import FormationError, ParameterError, finite_number
from formation_lib.ids import id_problem
from formation_lib.limits import MAX_SIM_STEPS
from formation_lib.metrics import edge_errors, slot_errors
from formation_lib.scenario import Scenario

from . import keys
from .links import LinkHold
from .messages import (
    MessageError,
    check_depth,
    decode_payload,
    decode_pose,
    encode_clock,
    encode_cmd,
    encode_event,
    encode_reply,
    encode_telemetry,
    recent_poses,
    robot_body,
    unpack,
    wants_json,
)
from .pacing import Pacer
from .paths import write_problem
from .routes import DeclaredKeys

__all__ = ["Coordinator", "main", "open_formation"]

log = logging.getLogger("formation.coordinator")

#: Query name -> the director's change: every change it may be asked for, and only those
#: (a ``change`` event names one, and ``formation compare`` replays it as a timed event).
_CHANGE = {"shape": "reshape", "split": "split", "rejoin": "rejoin", "add": "add",
           "remove": "remove", "leader": "set_leader", "graph/set": "graph"}
_REQUIRED = {"split": ("at",), "rejoin": ("sub_leader", "leader", "range", "angle"),
             "add": ("id",), "remove": ("id",), "leader": ("follower", "leader", "range", "angle"),
             "shape": ("shape",), "graph/set": ("ids", "A", "D", "Gamma")}
#: Fields each query may carry (``shape`` also takes its shape's own options).
_ALLOWED = {"split": {"at", "motion"}, "rejoin": {"sub_leader", "leader", "range", "angle"},
            "add": {"id", "leader", "range", "angle"}, "remove": {"id"},
            "leader": {"follower", "leader", "range", "angle"},
            "graph/set": {"ids", "A", "D", "Gamma", "G"}, "sim": {"action", "steps"},
            "sim/control": {"action", "steps"}}
_ID_FIELDS = ("id", "at", "sub_leader", "leader", "follower")
#: Longest a change waits for its lockstep step's end, s: a step stuck on a robot that
#: does not answer must not hold the change past the querier's timeout (then it is made
#: at once, on poses of two steps).
HOLD_MAX = 1.0
#: Largest query payload accepted, bytes (a 500-robot graph in matrix form is ~1 MB).
MAX_PAYLOAD = 2 * 1024 * 1024
#: Real time: how far a robot's pose seq may run ahead of its last one, beyond twice
#: the steps the time between them allows at the fleet's rate. A pose further ahead is
#: dropped (one forged or corrupt seq must not become the robot's newest for good).
SEQ_SLACK = 50
#: Poses in a row, each going on from the one before, that make a stream the robot's
#: own when they disagree with the seq it had (a stray far-ahead pose taken before them,
#: or a process that counts anew): the coordinator re-bases on them.
SEQ_STREAK = 3


def open_formation(shape: str = "column", spacing: float = 2.0, dt: float = 0.05,
                   architecture: str = "local") -> Scenario:
    """A scenario with no robots yet: robots that join are attached to the next free slot
    of ``shape``, the first one leading and holding still. ``architecture``: ``local``
    (each follows a neighbour) or ``global`` (all follow the first)."""
    from formation_lib.commands import LawConfig
    from formation_lib.engine import Setup
    from formation_lib.graph import FormationGraph
    from formation_lib.shapes import make_shape

    make_shape(shape, 2, spacing=spacing, architecture=architecture)  # a bad one: refused now
    setup = Setup(robots=(), graph=FormationGraph([], {}),
                  laws=LawConfig(motion={"motion": "stationary"}, init="relative",
                                 keep="direct"),
                  dt=dt, duration=1e9, name="open",
                  shape={"shape": shape, "spacing": spacing, "architecture": architecture})
    return Scenario(name="open", setup=setup, engine="pymunk")


class Coordinator:
    """The coordinator's state and loop (``main`` wraps it in a session)."""

    def __init__(self, session: zenoh.Session, fleet: str, scenario: Scenario, *,
                 clock: str = "lockstep", rate: float = 20.0, telemetry_every: int = 10,
                 join_timeout: float = 30.0, barrier_timeout: float = 10.0,
                 autostart: bool = True, rtf: float | None = None,
                 deadline: float = 2.0, state: str | Path | None = None,
                 relay: bool = False,
                 on_status: Callable[[dict[str, Any]], None] | None = None) -> None:
        self.session = session
        self.fleet = fleet
        self.scenario = scenario
        self.setup = scenario.setup
        self.clock_mode = clock
        self.rate = rate
        self.rtf = rtf  # lockstep paced to this real-time factor (None: as fast as it goes)
        self.dt = self.setup.dt
        self.telemetry_every = telemetry_every
        self.join_timeout = join_timeout
        self.barrier_timeout = barrier_timeout
        self.director = Director(self.setup)
        self.expected = [r.id for r in self.setup.robots]
        self.alive: set[str] = set()
        self.poses: dict[str, dict[str, Any]] = {}
        # Robots whose token went, until a pose of theirs goes back: a process started
        # again under the id counts its steps from 0 (real time), so its first pose
        # must not be judged against the last life's seq (every pose until it passed
        # that would have been dropped as out of order, and the robot called hung).
        # Neither the token nor the first pose marks the new life: Zenoh can deliver
        # the old life's last poses after the token's delete, and the new life's first
        # pose ahead of its token (both seen). A pose going on from the last is taken
        # as always; the first going back is the new life's. (A robot cut off by its
        # lease and back goes on counting: at worst one stale pose is taken later.)
        self.ended: set[str] = set()
        # Lockstep: seq -> robot -> its pose of that step, as it came (the barrier's roll
        # call, and what a relaying tick carries), from step - 1 on
        self.by_seq: dict[int, dict[str, bytes]] = {}
        # Lockstep: each tick carries the leaders' poses of the step before, so a robot
        # takes one message a step (the tick) instead of two (the tick and its leader's
        # pose).
        self.relay = relay
        if relay and clock != "lockstep":
            log.warning("coordinator: relay applies to lockstep ticks; in real time there "
                        "are none, and robots listen to their leaders' keys")
        self.removed: set[str] = set()
        # Removed on request (not lost): they stay out, at the start and after a restart
        # of ours too, until they are added.
        self.asked_out: set[str] = set()
        self.changed: dict[str, int] = {}  # robot -> version of its newest command
        self.inbox: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self.step = 0
        self.joined_at: dict[str, int] = {}  # robots attached mid-run: step they joined at
        self.started = False
        self.running = autostart
        self.budget: int | None = None  # steps allowed while paused ("step" action)
        # Lockstep: between a tick and the last pose of its step the robots' poses are of
        # two steps. A change asked for then waits for the step's end (``deferred``), so
        # that it sees one step's poses, as a timed event does, and a run steered by hand
        # can be replayed in-process (``formation compare``).
        self.boundary = True
        self.deferred: list[tuple[str, zenoh.Query, float]] = []
        self.deadline = deadline  # real time: a pose older than this means hung, s
        # robot -> monotonic time its newest pose arrived (in the callback, not when the
        # loop got to it: a loop behind its inbox must not see robots as silent)
        self.seen: dict[str, float] = {}
        self.heard = 0.0  # arrival time of the newest pose handled
        self.hung: set[str] = set()  # alive but silent past the deadline: removed
        self.checked: float | None = None  # monotonic time of the last deadline check
        self.stalls = 0  # checks that found the coordinator itself had not run
        # Each live robot's clock as its stats report it (None: it did not say). A robot
        # on the other clock never steps with this coordinator: a lockstep barrier
        # would wait for it forever, a real-time run would go on with it standing still.
        self.clocks: dict[str, str | None] = {}
        self.dropped: dict[str, int] = {}
        self.state = None if state is None else Path(state)
        self.restored = False
        self.joining: dict[str, str] = {}  # robot -> slot kind: attached after this drain
        # robot -> slot kind: attached once its stats have said its clock and its size
        # (or it did not answer them): a slot its body does not fit is refused, not given
        self.unheard: dict[str, str] = {}
        # Robots heard from (a valid pose) since their token came: only they are attached.
        # A token alone says nothing of where a robot is, and anyone can hold one.
        self.posed: set[str] = set()
        self.unposed: dict[str, str] = {}  # robot -> slot kind: attached on its first pose
        # Real time, robot -> (last seq, arrival, count) of poses that disagree with its
        # newest but go on from each other (see SEQ_STREAK)
        self.streak: dict[str, tuple[int, float, int]] = {}
        self.pacer = Pacer(self.dt, rtf)
        # The network: a token that goes with a link is not a robot lost (services/links)
        self.links = LinkHold()
        self._last_tick: bytes | None = None
        # After a link came back: until then, the barrier sends its tick again when it
        # asks for missing poses (a robot that was still away missed it)
        self._resync_until = -math.inf
        self._announce: list[tuple[float, str, dict[str, Any]]] = []  # (due, kind, detail)
        # Where the run is, handed to the caller now and then (a status line); no-op
        # when None.
        self.on_status = on_status
        self._reported = -math.inf
        # robot -> (slot kind, why): alive, but no slot of the formation fitted it when it
        # joined. Tried again after each change of the graph (a new spacing or shape, a
        # robot gone may make room); the error is announced again only when why changes.
        self.left_out: dict[str, tuple[str, str]] = {}
        self._left_tried = -1  # graph version the left-out robots were last tried at
        self._graph_cache: tuple[tuple[int, bool] | None, bytes] = (None, b"")
        self._stirred = True  # something other than a pose came in since the barrier looked
        self._saved_at = 0.0
        self._logged = 0
        self.t0 = time.monotonic()
        block = zenoh.CongestionControl.BLOCK  # a lost tick or command stalls the run
        self.pub_clock = session.declare_publisher(keys.clock(fleet), express=True,
                                                   congestion_control=block)
        self.pub_events = session.declare_publisher(keys.events(fleet))
        self.pub_tel = session.declare_publisher(keys.telemetry(fleet))
        self._decls: list[Any] = [
            session.declare_subscriber(keys.all_poses(fleet), lambda s: self.inbox.put(
                ("pose", (str(s.key_expr), s.payload.to_bytes(), time.monotonic())))),
            session.liveliness().declare_subscriber(
                keys.all_alive(fleet), lambda s: self.inbox.put(
                    ("alive", (str(s.key_expr), s.kind == zenoh.SampleKind.PUT))), history=True),
        ]
        self._decls.append(session.liveliness().declare_subscriber(
            keys.all_routers(), lambda s: self.inbox.put(
                ("router", (str(s.key_expr).rsplit("/", 1)[-1],
                            s.kind == zenoh.SampleKind.PUT))), history=True))
        self._decls.append(session.info.declare_transport_events_listener(
            lambda e: self.inbox.put(("link", e.kind == zenoh.SampleKind.DELETE))))
        for name in keys.QUERYABLES:
            self._decls.append(session.declare_queryable(
                keys.coordinator(fleet, name), partial(self._post_query, name)))
        # Live robots' poses are routed from a cache (services/routes.py).
        self.routes = DeclaredKeys(session)
        if self.state is not None and self.state.exists():
            self._restore()

    # ----------------------------------------------------------------- state file
    def _post_query(self, name: str, query: zenoh.Query) -> None:
        self.inbox.put(("query", (name, query)))

    def _restore(self) -> None:
        assert self.state is not None
        try:
            snap = json.loads(self.state.read_text())
            check_depth(snap, "the state file")
            if snap.get("fleet") != self.fleet:
                raise FormationError("snapshot of another fleet", [
                    f"{self.state} holds fleet {snap.get('fleet')!r}, not {self.fleet!r}"])
            self.director.restore(snap["director"])
            self.step = int(snap["step"])
            removed = snap.get("removed", [])
            if not isinstance(removed, list) or any(id_problem(r) for r in removed):
                raise ValueError(f"removed must list robot ids, got {removed!r:.100}")
            self.removed = set(removed)
            asked_out = snap.get("asked_out", [])
            if not isinstance(asked_out, list) or any(id_problem(r) for r in asked_out):
                raise ValueError(f"asked_out must list robot ids, got {asked_out!r:.100}")
            self.asked_out = set(asked_out)
            self.t0 = time.monotonic() - (time.time() - float(snap["wall0"]))
        except RecursionError:
            raise FormationError("cannot restore the coordinator", [
                f"{self.state}: nested too deep to be a state file"]) from None
        except (OSError, ValueError, KeyError, TypeError, AttributeError,
                OverflowError) as exc:
            raise FormationError("cannot restore the coordinator", [
                f"{self.state}: {exc}"]) from None
        self._logged = len(self.director.log)
        self.restored = True
        log.info("coordinator restored version %d at step %d from %s",
                 self.director.graph.version, self.step, self.state)

    def save(self) -> None:
        """Write the state file atomically (temp file, fsync, rename): a crash leaves the
        previous snapshot or the new one, never half of one."""
        if self.state is None:
            return
        snap = {"fleet": self.fleet, "clock": self.clock_mode, "step": self.step,
                "wall0": time.time() - (time.monotonic() - self.t0),
                "removed": sorted(self.removed), "asked_out": sorted(self.asked_out),
                "director": self.director.snapshot(self.t)}
        tmp = self.state.with_name(self.state.name + ".tmp")
        try:
            tmp.parent.mkdir(parents=True, exist_ok=True)
            with open(tmp, "w") as fh:
                json.dump(snap, fh)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.state)
        except OSError as exc:
            # A full disk must not take the formation down: it runs on, and the last
            # snapshot that was written stays the one a restart takes back.
            if self._drop("state_not_saved"):
                log.warning("coordinator could not write its state file %s (%d so far): %s",
                            self.state, self.dropped["state_not_saved"], exc)
            return
        self._saved_at = time.monotonic()

    def _save_every(self, period: float) -> None:
        """Also snapshot now and then between changes (the step moves on)."""
        if time.monotonic() - self._saved_at > period:
            self.save()

    def _drop(self, why: str) -> bool:
        """Count one; True for the 1st, 2nd, 4th, 8th... of a reason (worth a log line)."""
        n = self.dropped.get(why, 0) + 1
        self.dropped[why] = n
        return n & (n - 1) == 0

    # ----------------------------------------------------------------- helpers
    @property
    def t(self) -> float:
        if self.clock_mode == "lockstep":
            return self.step * self.dt
        return time.monotonic() - self.t0

    def pose_of(self, rid: str) -> tuple[float, float, float]:
        p = self.poses.get(rid)
        if p is None:
            spec = next((r for r in self.setup.robots if r.id == rid), None)
            if spec is None:
                raise FormationError("no pose", [f"robot {rid!r} has not published a pose"])
            return spec.pose
        return (p["x"], p["y"], p["theta"])

    def _pose_or_nan(self, rid: str) -> tuple[float, float, float]:
        try:
            return self.pose_of(rid)
        except FormationError:
            return (math.nan, math.nan, math.nan)

    def live(self) -> list[str]:
        """Robots of the graph that are alive."""
        return [r for r in self.director.graph.ids if r in self.alive and r not in self.removed]

    def event(self, kind: str, **detail: Any) -> None:
        self.pub_events.put(encode_event(self.t, kind, self.director.graph.version, detail))
        _say(kind, self.t, self.director.graph.version, detail)

    def _flush_log(self) -> None:
        for e in self.director.log[self._logged:]:
            self.pub_events.put(encode_event(e["t"], e["kind"], e["version"], e["detail"]))
            _say(e["kind"], e["t"], e["version"], e["detail"])
        self._logged = len(self.director.log)

    def _report(self, force: bool = False) -> None:
        """Hand ``on_status`` where the run is, at most twice a second."""
        if self.on_status is None:
            return
        now = time.monotonic()
        if not force and now - self._reported < 0.5:
            return
        self._reported = now
        self.on_status({"step": self.step, "t": self.t, "clock": self.clock_mode,
                        "running": self.running, "alive": len(self.live()),
                        "members": len(self.director.graph),
                        "version": self.director.graph.version})

    def push(self, ch: Changes) -> None:
        self._stirred = True
        for rid in ch.removed:
            self.removed.add(rid)
        # Batched, not express: a change sends a command to each robot it moves, and
        # express puts each its own write (and the router's read). 100 robots reshaped
        # through a router: 25 -> 10 ms a change. A batch leaves at once when the link
        # is free, and the tick that names the change goes after it on the same link.
        for rid, cmd in ch.commands.items():
            self.session.put(keys.cmd(self.fleet, rid), encode_cmd(cmd), express=False,
                             congestion_control=zenoh.CongestionControl.BLOCK)
            self.changed[rid] = cmd.version
        self._flush_log()
        if ch.commands or ch.removed:
            self.save()

    # ----------------------------------------------------------------- inbox
    def handle(self, kind: str, item: Any) -> None:
        if kind != "pose":
            self._stirred = True  # membership may have changed: the barrier looks again
        if kind == "pose":
            key, data, heard = item
            rid = keys.robot_of(key)
            try:
                msg = decode_pose(data, expect_id=rid)
            except MessageError as exc:
                if self._drop("pose"):
                    log.warning("coordinator dropped a pose on %s (%d so far): %s", key,
                                self.dropped["pose"], exc)
                return
            rid = msg["id"]
            lockstep = self.clock_mode == "lockstep"
            if lockstep and msg["seq"] > self.step + 1 and (self.started or not self.restored):
                # A robot steps only on our ticks: no pose of it can be of a step we have
                # not sent (after a restart of ours, until we relearn, robots may be ahead
                # by what the snapshot missed).
                if self._drop("seq_ahead"):
                    log.warning("coordinator dropped a pose of %s at seq %d, ahead of the "
                                "clock at step %d (%d so far)", rid, msg["seq"], self.step,
                                self.dropped["seq_ahead"])
                return
            # The barrier's roll call, emptied step by step. Only lockstep has one: in real
            # time every pose kept there was kept for good (≈ 370 bytes a pose, 2.6 GB an
            # hour at 100 robots and 20 Hz); nor is a step already past kept.
            roll_call = lockstep and msg["seq"] >= self.step - 1
            old = self.poses.get(rid)
            back = old is not None and msg["seq"] < old["seq"]
            if not lockstep and old is not None and rid not in self.ended and (
                    back or self._too_far_ahead(old["seq"], self.seen.get(rid, heard),
                                                msg["seq"], heard)):
                if not self._rebases(rid, msg["seq"], heard):
                    self._drop("out_of_order" if back else "seq_ahead")
                    return
                back = False  # (its own stream: taken as the robot's newest)
            elif back and rid not in self.ended:
                # History we asked for fills the barrier; anything else going back is stale.
                if not roll_call:
                    self._drop("out_of_order")
                    return
                self.by_seq.setdefault(msg["seq"], {})[rid] = data
                return
            self.streak.pop(rid, None)
            self.poses[rid] = msg
            if back:
                self.ended.discard(rid)  # the new life's first pose
            self.seen[rid] = heard
            self.heard = max(self.heard, heard)
            if roll_call:
                self.by_seq.setdefault(msg["seq"], {})[rid] = data
            self.posed.add(rid)
            if self.links.spoke(rid):
                self.event("back", robot=rid)
            if rid in self.unposed and rid in self.alive:
                self._stirred = True
                self.attach(rid, self.unposed.pop(rid))
            if rid in self.hung and rid in self.alive:
                # It hung and was removed; it speaks again: a new member.
                self.hung.discard(rid)
                self._stirred = True
                self.event("rejoined", robot=rid)
                self.attach(rid, slot="nearest")
        elif kind == "alive":
            key, up = item
            rid = keys.robot_of(key)
            if rid is None:
                return
            if up and self.links.token_up(rid, time.monotonic()):
                # Back with the link it went with: it keeps its slot and its command.
                self.event("back", robot=rid)
                self._resync_until = time.monotonic() + 60.0
                self._ask_clock(rid)
                cmd = self.director.commands.get(rid)
                if cmd is not None:
                    self.push(Changes(commands={rid: cmd}))
            elif up:
                self.routes.robot(self.fleet, rid, alive=True)
                self.alive.add(rid)
                self.event("joined", robot=rid)
                self._ask_clock(rid)
                if self.started and rid not in self.director.graph:
                    self.attach(rid)
            elif rid in self.alive and rid not in self.links.held:
                # Decided when what came with it (a router's own token, our link's loss)
                # has been handled: _settle_downs.
                self.ended.add(rid)
                self.links.token_down(rid, time.monotonic())
        elif kind == "router":
            zid, up = item
            self.links.router(zid, up=up, at=time.monotonic())
        elif kind == "link":
            # One of our own links went (or came): the tokens that went with it are held,
            # even when another link took over at once (a client failing over to a
            # second router is never seen without one).
            self.links.link_event(went=item, at=time.monotonic())
            self._check_link()
        elif kind == "clock_of":
            rid, replies = item
            if not replies and rid in self.clocks:
                return  # (no answer says nothing new: a second ask of one life)
            clock, body = None, None
            for data in replies:
                try:
                    st = unpack(data)
                    if isinstance(st, dict) and st.get("clock") in ("lockstep", "realtime"):
                        clock = st["clock"]  # (kept when its body is said wrong)
                    body = robot_body(st) or body
                except MessageError as exc:
                    if self._drop("malformed"):
                        log.warning("coordinator: robot %r's stats: %s", rid, exc)
            if rid not in self.alive:
                return  # (gone meanwhile)
            self.clocks[rid] = clock
            if body is not None:
                self.director.learn(rid, radius=body[0], v_max=body[1])
            slot = self.unheard.pop(rid, None)
            if self._on_other_clock(rid) and self.started:
                # (Before the start, join() refuses the run instead.)
                why = self.clock_problem(rid) + "; it is left out of the formation"
                log.error("coordinator: %s", why)
                self.event("error", message=why)
                self.joining.pop(rid, None)
                self.lose(rid)
            elif slot is not None:
                self.attach(rid, slot)
            elif (self.started and body is not None and rid in self.director.graph
                  and (problems := self.director.problems())):
                # (A robot of the formation when we restarted, say: it keeps its slot.)
                why = (f"robot {rid!r} says {self.body_said(rid)} and cannot hold the "
                       f"formation: " + "; ".join(problems))
                log.error("coordinator: %s", why)
                self.event("error", message=why)
        elif kind == "query":
            name, query = item
            if not self.boundary and name in _CHANGE:
                self.deferred.append((name, query, time.monotonic()))
                return
            self._answer_query(name, query)

    def _answer_query(self, name: str, query: zenoh.Query) -> None:
        self.attach_joining()  # a reader sees every robot that joined before it asked
        with query:
            try:
                self.answer(name, query)
            except Exception as exc:  # a bug must not take the formation down
                # (A line per reason, counted: a querier repeating it must not fill the log.)
                if self._drop("query_failed"):
                    log.exception("coordinator failed to answer %s (%d so far)", name,
                                  self.dropped["query_failed"])
                try:
                    as_json = self._read_query(query)[2]
                except Exception:
                    as_json = False
                query.reply_err(encode_reply({"error": "internal", "message": repr(exc)[:200],
                                              "problems": []}, as_json))

    def _release(self, older_than: float = 0.0) -> None:
        """Answer the changes held for the step's end (all of them; or, mid-step, only
        if the oldest has waited ``older_than`` s: a stuck step must not hold a change
        past its querier's timeout)."""
        if not self.deferred or time.monotonic() - self.deferred[0][2] < older_than:
            return
        held, self.deferred = self.deferred, []
        for name, query, _ in held:
            self._answer_query(name, query)

    def _body(self, rid: str) -> tuple[float, float] | None:
        """``(radius m, v_max m/s)`` the formation is checked with for ``rid``: what it
        said (:meth:`Director.learn`), or its scenario entry's; None: not known."""
        spec = self.director.specs.get(rid)
        return None if spec is None else (spec.radius, spec.tracker.v_max)

    def _body_differs(self, rid: str) -> bool:
        """Robot ``rid`` said a size or speed other than its scenario entry's."""
        spec = next((r for r in self.setup.robots if r.id == rid), None)
        return spec is not None and self._body(rid) != (spec.radius, spec.tracker.v_max)

    def _ask_clock(self, rid: str) -> None:
        """Ask a robot that joined which clock it runs (its stats); the answer, or none
        within 2 s, comes back through the inbox as ``clock_of``."""
        got: list[bytes] = []

        def on_reply(r: zenoh.Reply) -> None:
            if r.ok is not None:
                got.append(r.ok.payload.to_bytes())
        # The robot declares its stats queryable before its token: the route is there.
        self.session.get(keys.stats(self.fleet, rid), zenoh.handlers.Callback(
            on_reply, lambda: self.inbox.put(("clock_of", (rid, got)))), timeout=2.0)

    def _on_other_clock(self, rid: str) -> bool:
        """Robot ``rid`` said it runs on the other clock (one that did not say, or has not
        yet, is taken to run on ours)."""
        return self.clocks.get(rid) not in (None, self.clock_mode)

    def body_said(self, rid: str) -> str:
        radius, v_max = self._body(rid) or (math.nan, math.nan)
        return f"it has radius {radius:g} m and v_max {v_max:g} m/s"

    def clock_problem(self, rid: str) -> str:
        other = self.clocks.get(rid)
        return (f"robot {rid!r} runs on the {other} clock and this coordinator on "
                f"{self.clock_mode}: start both with the same --clock")

    def attach(self, rid: str, slot: str = "tail") -> None:
        """A robot outside the graph joined: it gets the next free slot of the shape
        (``slot="nearest"``: the slot nearest to where it is, for a robot coming back)
        once what came in with it is handled (:meth:`attach_joining`), so that robots
        that join together take one change between them, not one each (an attach
        costs O(n): joined one by one, 1 000 robots cost O(n^2))."""
        if self._on_other_clock(rid):
            return  # (refused when its clock came in)
        if rid not in self.posed:
            if rid not in self.unposed:
                self.event("waiting", robot=rid, reason="no pose heard from it yet: it is "
                           "attached once it publishes one")
            self.unposed[rid] = slot  # (attached on its first pose: handle)
            return
        if rid not in self.clocks:
            self.unheard[rid] = slot  # (attached when its stats come in: clock_of)
            return
        self.removed.discard(rid)
        self.asked_out.discard(rid)
        # It steps from the next tick on: its first pose due is the next step's.
        self.joined_at[rid] = self.step
        self.seen[rid] = time.monotonic()
        self.joining[rid] = slot

    def attach_joining(self) -> None:
        """Attach the robots :meth:`attach` queued: one change per kind of slot. A batch
        that cannot be made is tried robot by robot, so that one robot that cannot be
        attached does not keep the others out."""
        version = self.director.graph.version
        if self.left_out and version != self._left_tried:
            self._left_tried = version
            for rid, (slot, _) in self.left_out.items():
                self.attach(rid, slot)
        if not self.joining:
            return  # (every drain asks)
        joining, self.joining = self.joining, {}
        for slot in ("nearest", "tail"):
            rids = [r for r, s in joining.items() if s == slot and r not in self.director.graph]
            if len(rids) > 1 and self._attach_now(rids, slot) is None:
                for rid in rids:
                    self.left_out.pop(rid, None)
                continue
            for rid in rids:  # one, or a batch that could not be made: one by one
                why = self._attach_now([rid], slot)
                if why is None:
                    self.left_out.pop(rid, None)
                    continue
                if self.left_out.get(rid, ("", ""))[1] != why:
                    self.event("error", message=f"could not attach {rid!r}: {why}")
                self.left_out[rid] = (slot, why)

    def _attach_now(self, rids: list[str], slot: str) -> str | None:
        """One attach change for ``rids``; None, or why it could not be made."""
        try:
            self.push(self.director.change("attach", {"ids": rids, "slot": slot}, self.t,
                                           self.pose_of))
        except (FormationError, ParameterError) as exc:
            return str(exc)
        return None

    def lose(self, rid: str) -> None:
        self.joining.pop(rid, None)
        if rid not in self.director.graph or rid in self.removed:
            return
        try:
            self.push(self.director.change("remove", {"id": rid}, self.t, self.pose_of))
        except (FormationError, ParameterError) as exc:
            self.event("error", message=f"could not remove lost robot {rid!r}: {exc}")

    def drain(self, timeout: float, budget: float = 0.05) -> None:
        """Handle what has come in, waiting up to ``timeout`` for the first item; return
        after ``budget`` seconds even if more keeps coming (an overloaded machine can
        queue poses faster than they are handled: the loop must still see a stop and
        take its steps)."""
        try:
            kind, item = self.inbox.get(timeout=timeout)
        except queue.Empty:
            if self._settle_downs():  # (they ripen with time, messages or not)
                self.attach_joining()
            return
        self.handle(kind, item)
        end = time.monotonic() + budget
        while time.monotonic() < end:
            try:
                kind, item = self.inbox.get_nowait()
            except queue.Empty:
                break
            self.handle(kind, item)
        self._settle_downs()
        self.attach_joining()

    # ----------------------------------------------------------------- queries
    def graph_reply(self) -> dict[str, Any]:
        return self.director.graph.to_dict()

    def robots_reply(self) -> dict[str, Any]:
        g = self.director.graph
        out = {}
        for rid in sorted(set(g.ids) | self.alive | set(self.poses)):
            p, body = self.poses.get(rid), self._body(rid)
            out[rid] = {"alive": rid in self.alive, "in_graph": rid in g,
                        "leader": g.leader_of(rid) if rid in g else None,
                        "pose": None if p is None else [p["x"], p["y"], p["theta"]],
                        "seq": None if p is None else p["seq"],
                        "mode": None if p is None else p["mode"],
                        "clock": self.clocks.get(rid),
                        # (alive, outside the graph: why no slot fitted it when last tried)
                        "left_out": self.left_out[rid][1] if rid in self.left_out else None,
                        # (what the formation is checked with: said, or the scenario's)
                        "radius": None if body is None else body[0],
                        "v_max": None if body is None else body[1]}
        return out

    @staticmethod
    def _read_query(query: zenoh.Query) -> tuple[bytes | None, str | None, bool]:
        """A query's payload, its encoding, and whether the querier wants JSON back."""
        raw = query.payload.to_bytes() if query.payload is not None else None
        enc = str(query.encoding) if query.encoding is not None else None
        return raw, enc, wants_json(raw, enc, str(query.parameters))

    def answer(self, name: str, query: zenoh.Query) -> None:
        raw, enc, as_json = self._read_query(query)
        if raw is not None and len(raw) > MAX_PAYLOAD:
            self._err(query, "too_large", f"payload of {len(raw)} bytes; at most {MAX_PAYLOAD}",
                      [], as_json)
            return
        try:
            payload = decode_payload(raw, enc)
            if payload is not None:
                self._check_fields(name, payload)
        except MessageError as exc:
            self._err(query, "bad_payload", str(exc), [], as_json)
            return
        except FormationError as exc:
            self._err(query, "invalid", exc.summary, exc.problems, as_json)
            return
        try:
            if name == "robots":
                if payload is not None:
                    raise FormationError("robots is read-only", ["send no payload"])
                reply = self.robots_reply()
            elif name == "graph" and payload is None:
                reply = None  # the graph, answered from the cache below
            elif name == "graph":
                raise FormationError("graph only reads", [
                    "replace the graph on coordinator/graph/set (formation graph --set): "
                    "reads and commands have keys of their own, so that access control "
                    "can tell them apart"])
            elif name == "sim":
                if payload is not None and payload.get("action") is not None:
                    raise FormationError("sim only reads", [
                        "start, pause or step the clock on coordinator/sim/control "
                        "(formation sim ACTION): reads and commands have keys of their "
                        "own, so that access control can tell them apart"])
                reply = self.sim(payload or {})
            elif name == "sim/control":
                if payload is None or payload.get("action") is None:
                    raise FormationError("sim/control needs an action", [
                        "send {action: start | pause | step}; read the clock on "
                        "coordinator/sim"])
                reply = self.sim(payload)
            else:
                if payload is None:
                    raise FormationError(f"{name} changes the formation", ["send a payload"])
                self.change(name, payload)
                reply = None  # the new graph: encoded once, for this and the reads after
        except FormationError as exc:
            code = "conflict" if exc.summary == "version conflict" else "invalid"
            self._err(query, code, exc.summary, exc.problems, as_json)
            return
        except ParameterError as exc:
            self._err(query, "invalid", str(exc), [], as_json)
            return
        except (ValueError, TypeError, KeyError) as exc:
            # Bad input that got past every check: refused all the same, but the message
            # is Python's, not ours. Logged so that it gets a check of its own (the fuzz
            # test fails on this warning).
            if self._drop("unchecked_input"):  # (counted; a line for the 1st, 2nd, 4th...)
                log.warning("%s: unchecked bad input: %s: %s (%d so far)", name,
                            type(exc).__name__, exc, self.dropped["unchecked_input"])
            self._err(query, "invalid", f"{name}: {exc}", [], as_json)
            return
        body = self._graph_body(as_json) if reply is None else encode_reply(reply, as_json)
        query.reply(query.key_expr, body,
                    encoding="application/json" if as_json else "application/msgpack")

    def _graph_body(self, as_json: bool) -> bytes:
        """The encoded graph: reads dominate and a graph is immutable per version, so it is
        encoded once per version and format."""
        ck = (self.director.graph.version, as_json)
        if self._graph_cache[0] != ck:
            self._graph_cache = (ck, encode_reply(self.graph_reply(), as_json))
        return self._graph_cache[1]

    def _check_fields(self, name: str, payload: dict[str, Any]) -> None:
        """Refuse unknown fields and bad ids before anything else looks at them."""
        probs = []
        allowed = _ALLOWED.get(name)
        if allowed is not None:
            known = allowed if name.startswith("sim") else allowed | {"expect_version"}
            extra = sorted(str(k)[:64] for k in payload if k not in known)
            if extra:
                probs.append(f"unknown fields {extra}; {name} takes {sorted(allowed)}")
        for k in _ID_FIELDS:
            if k in payload and not (name == "add" and k == "leader" and payload[k] is None):
                why = id_problem(payload[k])
                if why is not None:
                    probs.append(f"{k}: {why}")
        if probs:
            raise FormationError(f"bad {name} request", probs)

    def _err(self, query: zenoh.Query, code: str, message: str, problems: list[str],
             as_json: bool) -> None:
        query.reply_err(encode_reply({"error": code, "message": message, "problems": problems},
                                     as_json))

    def change(self, name: str, payload: dict[str, Any]) -> None:
        args = dict(payload)
        expect = args.pop("expect_version", None)
        if expect is not None and (isinstance(expect, bool) or not isinstance(expect, int)):
            raise FormationError("bad expect_version", [f"must be an integer, got {expect!r}"])
        missing = [k for k in _REQUIRED.get(name, ()) if k not in args]
        if missing:
            raise FormationError(f"{name} needs {list(_REQUIRED[name])}",
                                 [f"missing field {k!r}" for k in missing])
        for k in ("range", "angle", "spacing"):
            if k in args:
                v = args[k]
                if not finite_number(v):
                    raise FormationError(f"bad {k}",
                                         [f"{k} must be a finite number, got {v!r:.64}"])
        if name == "graph/set":
            ids = args["ids"]
            if not isinstance(ids, list) or sorted(map(str, ids)) != sorted(
                    self.director.graph.ids):
                raise FormationError("graph keeps the robots", [
                    f"ids must be the formation's robots {sorted(self.director.graph.ids)}; "
                    "use add and remove to change who is in it"])
        if name == "add" and args["id"] not in self.alive:
            raise FormationError("cannot add", [f"robot {args['id']!r} is not alive: start its "
                                                "process first"])
        if (name == "remove" and args["id"] in self.left_out
                and args["id"] not in self.director.graph):
            # Outside the graph already: asked to stay out, it is no longer tried.
            self.left_out.pop(args["id"])
            self.asked_out.add(args["id"])
            return  # (no change event: the graph did not change, and a replay has no such robot)
        ch = self.director.change(_CHANGE[name], args, self.t, self.pose_of, expect)
        self.push(ch)
        if "id" in args:  # (out on request, or given a slot: no longer tried)
            self.left_out.pop(args["id"], None)
        if name == "remove":
            self.asked_out.add(args["id"])
        elif name == "add":
            self.asked_out.discard(args["id"])
            self.removed.discard(args["id"])
        # What was asked, as the timed event that would make the same change at this
        # step: a recording holds what it takes to replay the run.
        self.event("change", change=_CHANGE[name], args=args, step=self.step)

    def sim(self, payload: dict[str, Any]) -> dict[str, Any]:
        """Read the clock, or (lockstep) ``start``, ``pause``, ``step`` (``steps``, default
        1: then paused again; ``running`` is true until they are taken)."""
        action = payload.get("action")
        if action not in (None, "start", "pause", "step"):
            raise FormationError("bad action", [f"action must be start, pause or step, "
                                                f"got {str(action)[:64]!r}"])
        n = payload.get("steps", 1)
        if "steps" in payload and action != "step":
            raise FormationError("bad steps", ["steps goes with action 'step'"])
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_SIM_STEPS:
            raise FormationError("bad steps", [f"steps must be an integer >= 1 and at "
                                               f"most {MAX_SIM_STEPS}, got {n!r:.64}"])
        if action is not None and self.clock_mode != "lockstep":
            # Real-time robots keep their own time: nothing here could stop them.
            raise FormationError("not a lockstep run", [
                f"{action} needs a lockstep clock; this run is {self.clock_mode} (each robot "
                "steps on its own timer)"])
        if action == "start":
            self.running, self.budget = True, None
        elif action == "pause":
            self.running = False
        elif action == "step":
            self.running, self.budget = True, n
        return {"step": self.step, "t": self.t, "running": self.running, "clock": self.clock_mode,
                "version": self.director.graph.version, "dropped": dict(self.dropped)}

    # ----------------------------------------------------------------- loops
    def join(self, stop: threading.Event) -> bool:
        """Wait for every scenario robot to be alive and to have published a pose."""
        log.info("coordinator of fleet %r: %s clock, waiting up to %g s for %d robots: %s",
                 self.fleet, self.clock_mode, self.join_timeout, len(self.expected),
                 ", ".join(self.expected) or "none (an open formation: whoever joins)")
        end = time.monotonic() + self.join_timeout
        ask_at = time.monotonic() + 0.5
        while not stop.is_set() and time.monotonic() < end:
            if self.clock_mode == "lockstep" and time.monotonic() > ask_at:
                # A lockstep robot that started before us said where it was before we
                # listened (and says it again less and less often): ask. (In real time
                # robots speak every step.)
                self._recover([r for r in self.expected if r in self.alive
                               and r not in self.poses])
                ask_at = time.monotonic() + 1.0
            if all(r in self.alive and r in self.poses and r in self.clocks
                   for r in self.expected):
                wrong = [r for r in self.expected if self._on_other_clock(r)]
                if wrong:
                    why = "; ".join(self.clock_problem(r) for r in sorted(wrong))
                elif problems := self.director.problems():
                    # The formation is checked with what the robots say of their bodies:
                    # name those that say other than the scenario.
                    why = "; ".join([f"robot {r!r} says {self.body_said(r)}" for r in
                                     sorted(self.expected) if self._body_differs(r)] + problems)
                else:
                    log.info("coordinator: every robot joined; the run starts (steps of "
                             "%g s)", self.dt)
                    return True
                log.error("coordinator: the run cannot start: %s", why)
                self.event("error", message=f"the run cannot start: {why}")
                return False
            self.drain(0.05)
        missing = [r for r in self.expected if r not in self.alive or r not in self.poses]
        self.event("error", message=f"robots never joined: {missing}")
        return False

    def telemetry(self) -> None:
        try:
            self._telemetry()
        except Exception:  # a bug in a report must not take the formation down
            if self._drop("telemetry_failed"):
                log.exception("coordinator telemetry failed (%d so far)",
                              self.dropped["telemetry_failed"])

    def _telemetry(self) -> None:
        ids = self.live()
        if not ids:
            return
        g = self.director.graph
        # A robot attached a moment ago may have no pose yet: NaN, and left out below.
        P = np.array([self._pose_or_nan(r) for r in g.ids]).reshape(-1, 3)
        errs = {k: e for k, e in edge_errors(g, list(g.ids), P).items()
                if math.isfinite(e[0]) and math.isfinite(e[1])}
        anchor = self.setup.laws.anchor if self.director.laws.static else None
        slots = {k: e for k, e in slot_errors(g, list(g.ids), P, anchor).items()
                 if math.isfinite(e[0]) and math.isfinite(e[1])}
        self.pub_tel.put(encode_telemetry(self.t, self.step, g.version, errs, slots))

    def relearn(self, stop: threading.Event, settle: float = 1.0) -> None:
        """After a restart: who is alive (liveliness history), where they are, and
        which step the run is at; robots that died meanwhile are removed."""
        end = time.monotonic() + settle
        ids = self.director.graph.ids
        while not stop.is_set() and time.monotonic() < end:
            if all(r in self.alive and r in self.poses for r in ids):
                break
            self.drain(0.05)
        self.started = True
        for rid in [r for r in ids if r not in self.alive]:
            self.event("lost", robot=rid, reason="absent after restart")
            self.lose(rid)
        live = self.live()
        if self.clock_mode == "lockstep":
            self._recover([r for r in live if r not in self.poses])
            seqs = [self.poses[r]["seq"] for r in live if r in self.poses]
            if seqs:
                # The slowest robot is at min: it still waits for that tick. Robots
                # ahead ignore the tick they have already run.
                self.step = min(seqs)
                # No robot can be two steps past the slowest: a pose that is came from
                # no robot's clock (forged, or corrupt) and is forgotten.
                for r in [r for r, p in self.poses.items() if p["seq"] > self.step + 1]:
                    del self.poses[r]
                for k in [k for k in self.by_seq if k > self.step + 1]:
                    del self.by_seq[k]
        # Robots keep their last command; send it again in case one was lost with us.
        self._resend_commands(live)
        for rid in sorted(self.alive - set(self.director.graph.ids) - self.asked_out):
            self.attach(rid)
        self.attach_joining()
        self.event("restored", step=self.step, live=live)
        self.save()

    def run(self, stop: threading.Event, steps: int | None = None) -> bool:
        if self.restored:
            self.relearn(stop)
        else:
            if not self.join(stop):
                return False
            self.push(self.director.start(0.0, self.pose_of))
            self.started = True
            # Robots outside the graph join it, but for those removed before the start:
            # they stay out until they are added.
            for rid in sorted(self.alive - set(self.director.graph.ids) - self.asked_out):
                self.attach(rid)
            self.attach_joining()
            self.save()
        total = self.setup.steps if steps is None else steps
        if self.clock_mode == "lockstep":
            ok = self._lockstep(stop, total)
        else:
            ok = self._realtime(stop, total * self.dt)
        self.pub_clock.put(encode_clock(self.step + 1, self.t, self.dt, {},
                                        self.director.graph.version, stop=True))
        self.event("done", step=self.step, graph=self.director.graph.to_dict(), ok=ok)
        self._report(force=True)
        return ok

    def _advance(self, t: float) -> None:
        """Timed events and the plan at ``t``; a change that cannot be made now (a robot
        with no pose yet, say) is announced as an error, and the run goes on."""
        try:
            self.push(self.director.step(t, self.pose_of, self._arrivals()))
        except (FormationError, ParameterError) as exc:
            if self._drop("step_failed"):
                log.warning("coordinator step at t=%.2f failed: %s", t, exc)
            self.event("error", message=f"step at t={t:.2f}: {exc}")

    def _arrivals(self) -> set[str] | None:
        """Who is at their plan target (only while a plan runs)."""
        if not self.director.needs_arrivals:
            return None
        return {r for r in self.live()
                if goto_arrived(self.pose_of(r), self.director.commands.get(r))}

    def _recover(self, rids: list[str]) -> None:
        """Ask robots for their recent poses (a pose may have been lost on the way)."""
        for rid in rids:
            key = keys.pose(self.fleet, rid)
            try:
                for data in recent_poses(self.session, key, timeout=1.0):
                    self.handle("pose", (key, data, time.monotonic()))
            except (MessageError, zenoh.ZError) as exc:
                log.warning("coordinator could not recover %s's poses: %s", rid, exc)

    def _barrier(self, seq: int, stop: threading.Event) -> bool:
        end = time.monotonic() + self.barrier_timeout
        ask_at = time.monotonic() + 1.0
        need: list[str] = []
        self._stirred = True
        while not stop.is_set():
            have = self.by_seq.get(seq, {})
            # Who must answer changes only with membership (a join, a loss, a query):
            # with N robots, working it out again on every pose would cost O(N^2) a step.
            if self._stirred:
                need = [r for r in self.live() if self.joined_at.get(r, -1) < seq]
                self._stirred = False
            if len(have) >= len(need) and all(r in have for r in need):
                return True
            if time.monotonic() > ask_at:
                self._recover([r for r in need if r not in have])
                if self._last_tick is not None and time.monotonic() < self._resync_until:
                    self.pub_clock.put(self._last_tick)  # (one still away missed it)
                ask_at = time.monotonic() + 1.0
            if self.links.held or not self.links.connected:
                end = time.monotonic() + self.barrier_timeout  # (a cut is not a hang)
            if time.monotonic() > end:
                missing = [r for r in need if r not in have]
                self.event("error", message=f"step {seq}: no pose from {missing}")
                for r in missing:
                    self._hang(r)
                end = time.monotonic() + self.barrier_timeout
            self.drain(0.05)
            self._release(older_than=HOLD_MAX)
        return False

    def _lockstep(self, stop: threading.Event, total: int) -> bool:
        # Paced from where the run is: step 0, or the step it was restored at.
        self.pacer.anchor(self.step, time.monotonic())
        while self.step < total and not stop.is_set():
            if not self._barrier(self.step, stop):
                return False
            # The step's end: every pose of it is in, and the next tick not yet sent.
            self.boundary = True
            self._release()
            if not self.running:
                while not self.running and not stop.is_set():
                    self.drain(0.05)
                # Resumed: paced from here (the pause is no debt to catch up on).
                self.pacer.anchor(self.step, time.monotonic())
            if stop.is_set():
                break
            if self.rtf is not None:
                # Pace: simulated time may not run ahead of rtf x the wall time.
                due = self.pacer.due(self.step)
                while not stop.is_set() and time.monotonic() < due:
                    # In slices: a stop (or a query) is seen within 0.1 s.
                    self.drain(max(0.0, min(0.1, due - time.monotonic())))
            self.drain(0.0)  # queries and changes that came in: applied at this boundary
            t = self.step * self.dt
            self._advance(t)
            k = self.step + 1
            live = set(self.live())
            # A robot taken out of the formation still steps: it takes its idle here.
            changed = {r: v for r, v in self.changed.items() if r in self.alive}
            self.changed.clear()
            poses = None
            if self.relay:
                # The poses some robot follows (in the global architecture: the root's
                # alone). A robot whose leader is not in the tick listens to it instead.
                have = self.by_seq.get(self.step, {})
                leaders = {c.leader for c in self.director.commands.values()
                           if c.leader is not None}
                poses = {r: have[r] for r in leaders if r in live and r in have}
            self._last_tick = encode_clock(k, t, self.dt, changed,
                                           self.director.graph.version, poses=poses)
            self.pub_clock.put(self._last_tick)
            self.by_seq.pop(self.step - 1, None)
            self.step = k
            self.boundary = False
            if self.budget is not None:
                self.budget -= 1
                if self.budget == 0:  # stepped as asked: paused, and the clock says so
                    self.running, self.budget = False, None
            if self.step % self.telemetry_every == 0:
                self.telemetry()
                self._save_every(1.0)
                self._report()
        ok = self._barrier(self.step, stop)
        self.boundary = True
        self._release()
        return ok

    def _realtime(self, stop: threading.Event, duration: float) -> bool:
        period = 1.0 / self.rate
        if not self.restored:  # a restored run keeps its clock (t0 from the snapshot)
            self.t0 = time.monotonic()
        nxt = time.monotonic()
        self.checked = nxt
        while not stop.is_set() and self.t < duration:
            self.drain(max(0.0, nxt - time.monotonic()))
            if time.monotonic() < nxt:
                continue
            nxt += period
            self._check_deadline()
            self._advance(self.t)
            self.changed.clear()
            self.step += 1
            if self.step % self.telemetry_every == 0:
                self.telemetry()
                self._report()
            self._save_every(1.0)
        return True

    def _check_deadline(self) -> None:
        """Real time: a live robot whose newest pose is older than the deadline has hung
        (its liveliness token stays up while the process is stopped): remove it.

        Ages count to now when the inbox is empty, else to the arrival of the newest
        pose handled: a starved coordinator (100 real-time robot processes on 2 cores)
        runs seconds behind its inbox, and judged by its own clock it removed and
        re-attached robots that had never stopped (1 213 times in 100 s).

        A coordinator that did not run for more than half the deadline between two
        checks (the machine stalled, or its process was stopped) does not count the
        excess against anyone: on a shared machine a stall of a few seconds stops the
        robots too, and judged by the gap it removed every one of them."""
        clock = time.monotonic()
        if self.checked is not None:
            gap = clock - self.checked
            if gap > self.deadline / 2:
                self.stalls += 1
                excess = gap - self.deadline / 2
                self._forgive(excess)
                self.event("stalled", seconds=round(gap, 3))
                log.warning("coordinator did not run for %.2f s: the deadline does not "
                            "count %.2f s of it", gap, excess)
        self.checked = clock
        if not self.links.connected:
            return  # (no pose can come: nobody is judged by its silence)
        now = clock if self.inbox.empty() else self.heard
        live = [r for r in self.live() if r not in self.links.held]
        late = {r: self.seen[r] for r in live
                if r in self.seen and now - self.seen[r] > self.deadline}
        # Several fell silent at once while the rest speak: a link to them was cut (a
        # partitioned site). Held, in their slots, until they speak again.
        cut = self.links.silent(late, len(live) - len(late), clock)
        for rid in cut:
            self.event("held", robot=rid, reason=f"fell silent with {len(cut) - 1} "
                       "others: a cut link")
        if cut:
            return
        for rid, seen in late.items():
            self._hang(rid, age=round(now - seen, 3))

    def _forgive(self, seconds: float) -> None:
        """Robots' silence does not count ``seconds`` of it against the deadline."""
        for rid in self.seen:
            self.seen[rid] += seconds

    def _token_lost(self, rid: str) -> None:
        """A robot whose token went, and not with a link: lost."""
        self.routes.robot(self.fleet, rid, alive=False)
        self.alive.discard(rid)
        self.ended.add(rid)
        self.hung.discard(rid)
        self.clocks.pop(rid, None)
        self.unheard.pop(rid, None)
        self.posed.discard(rid)
        self.unposed.pop(rid, None)
        self.streak.pop(rid, None)
        self.left_out.pop(rid, None)
        self.event("lost", robot=rid)
        self.lose(rid)
        self.director.unlearn(rid)

    def _settle_downs(self) -> bool:
        """What the tokens gone and the robots held come to (services/links.py), and the
        link events due to be announced; False when there was nothing to settle."""
        if not (self.links.pending() or self._announce):
            return False  # (every drain asks: nothing to do, nothing built)
        now = time.monotonic()
        while self._announce and self._announce[0][0] <= now:
            _, kind, detail = self._announce.pop(0)
            self.event(kind, **detail)
        if self.links.downs:
            self._check_link()
        for what, rid, why in self.links.settle(now, lambda r: r in self.director.graph,
                                                self.alive):
            if what == "held":
                self.event("held", robot=rid, reason=why)
            elif what == "lost":
                self._token_lost(rid)
            else:
                self._hang(rid, age=why)
        return True

    def _check_link(self) -> None:
        """Our own link to the network: down when the session has no router and no peer.
        Back: the gap is announced, and what may have been lost meanwhile is sent again
        (the last tick, every live robot's command)."""
        info = self.session.info
        now = time.monotonic()
        was = self.links.connected
        gap = self.links.set_connected(bool(info.routers_zid() or info.peers_zid()), now)
        if was and not self.links.connected:
            log.warning("coordinator: its link to the network is down; robots' tokens that "
                        "go meanwhile are held, not lost")
        if gap is None:
            return
        self._resync_until = now + 60.0
        log.warning("coordinator: its link is back after %.2f s", gap)
        # Announced a second later: the logger and the rest reconnect on their own
        # schedule, and what is published before they are back reaches no one.
        self._announce += [(now + 1.0, "disconnected", {"seconds": round(gap, 3)}),
                           (now + 1.0, "reconnected", {"gap": round(gap, 3)})]
        # Ages do not count the gap (no pose could come), as after a stall of ours.
        self._forgive(gap)
        if self.checked is not None:
            self.checked = now
        if self._last_tick is not None:
            self.pub_clock.put(self._last_tick)  # (a robot that has it ignores it)
        self._resend_commands(self.live())

    def _resend_commands(self, rids: list[str]) -> None:
        """Send ``rids`` their current commands again (one may have been lost; a robot
        that has it keeps running it)."""
        self.push(Changes(commands={r: self.director.commands[r] for r in rids
                                    if r in self.director.commands}))

    def _too_far_ahead(self, last: int, then: float, seq: int, heard: float) -> bool:
        """Real time: ``seq`` (heard at ``heard``) runs further ahead of ``last`` (heard at
        ``then``) than twice the fleet's rate allows, plus :data:`SEQ_SLACK`."""
        return seq - last > SEQ_SLACK + 2.0 * self.rate * max(0.0, heard - then)

    def _rebases(self, rid: str, seq: int, heard: float) -> bool:
        """Real time: a pose that disagrees with the robot's newest seq (behind it, or too
        far ahead) counts towards a streak of poses going on from each other; True once
        :data:`SEQ_STREAK` of them came: that stream is the robot's own (one stray pose
        cannot make one, and is then what is left behind)."""
        last = self.streak.get(rid)
        if last is not None and last[0] < seq and not self._too_far_ahead(
                last[0], last[1], seq, heard):
            n = last[2] + 1
        else:
            n = 1
        if n < SEQ_STREAK:
            self.streak[rid] = (seq, heard, n)
            return False
        self.streak.pop(rid, None)
        if self._drop("seq_rebased"):
            log.warning("coordinator: %s's poses go on from seq %d, not from the seq it had "
                        "(%d re-based so far)", rid, seq, self.dropped["seq_rebased"])
        return True

    def _hang(self, rid: str, **detail: Any) -> None:
        """Alive but silent: lost (removed) until it speaks again, then a new member."""
        self.hung.add(rid)
        self.event("lost", robot=rid, reason="deadline", **detail)
        self.lose(rid)

    def close(self) -> None:
        held, self.deferred = self.deferred, []
        for name, query, _ in held:  # (a stop mid-step: refused, not left to time out)
            with query:
                self._err(query, "stopped", f"{name}: the coordinator stopped before the "
                          "step ended; nothing changed", [], self._read_query(query)[2])
        decls, self._decls = self._decls, []  # (closing twice is closing once)
        for d in decls:
            d.undeclare()
        self.routes.close()


def _say(kind: str, t: float, version: int, detail: dict[str, Any]) -> None:
    """An event as a log line for the person watching the coordinator's stderr."""
    shown = {k: v for k, v in detail.items() if k != "graph"}
    text = " ".join(f"{k}={v}" for k, v in shown.items())
    level = logging.WARNING if kind == "error" else logging.INFO
    log.log(level, "t=%.2f v%d %s %s", t, version, kind, text[:300])


def _state_problem(state: str | Path | None) -> str | None:
    """Why the state file could never be written (tried before the run starts)."""
    if state is None:
        return None
    problem = write_problem(state)
    return None if problem is None else f"--state {state}: {problem}"


def main(config: zenoh.Config, *, fleet: str, scenario: Scenario, clock: str = "lockstep",
         rate: float = 20.0, steps: int | None = None, join_timeout: float = 30.0,
         rtf: float | None = None, deadline: float = 2.0, state: str | Path | None = None,
         relay: bool = False, paused: bool = False, stop: threading.Event | None = None,
         on_status: Callable[[dict[str, Any]], None] | None = None) -> int:
    """Run the coordinator for the scenario's duration (or ``steps``).

    With ``state``, the graph is snapshotted to that file on every change and a
    coordinator started again with the same file carries on from it. With ``relay``
    (lockstep), each tick carries the poses of the step before of the live robots that
    others follow, and the robots drop their subscriptions to their leaders' keys while
    it does. With ``paused`` (lockstep), the run waits at step 0, every robot joined,
    for a ``sim`` ``start`` or ``step``.
    """
    stop = stop or threading.Event()
    problem = _state_problem(state)
    if problem is not None:
        print(f"formation coordinator: {problem}", file=sys.stderr)
        return 2
    # Attaching a robot assigns slots with scipy (formation_lib.plans): imported on
    # first use, that is 0.7 s here - a real-time loop stalled that long mid-run.
    import scipy.optimize  # noqa: F401
    with zenoh.open(config) as session:
        # One coordinator per fleet: a second would tick and command the same robots.
        # (A check at start, exact through a router, as the robots' id check.)
        token_key = keys.coordinator_alive(fleet)
        if any(r.ok is not None for r in session.liveliness().get(token_key, timeout=2.0)):
            print(f"formation coordinator: a coordinator is already running for fleet "
                  f"{fleet!r} (another process holds {token_key})", file=sys.stderr)
            return 2
        token = session.liveliness().declare_token(token_key)
        try:
            c = Coordinator(session, fleet, scenario, clock=clock, rate=rate,
                            join_timeout=join_timeout, rtf=rtf, deadline=deadline,
                            state=state, relay=relay, autostart=not paused,
                            on_status=on_status)
        except FormationError as exc:  # a state file it cannot take back
            print(f"formation coordinator: {exc}", file=sys.stderr)
            return 2
        try:
            ok = c.run(stop, steps)
        finally:
            c.close()
            token.undeclare()
    return 0 if ok else 1
