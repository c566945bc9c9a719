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

import logging
import math
import queue
import sys
import threading
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import zenoh

from formation_lib.changes import Add, Change, Remove, ReplaceGraph
from formation_lib.controller import goto_arrived
from formation_lib.director import Changes, Director
from formation_lib.errors import FormationError, ParameterError
from formation_lib.ids import some_ids
from formation_lib.metrics import edge_errors, slot_errors
from formation_lib.scenario import Scenario, open_formation

from . import keys
from .barrier import HOLD_MAX, LockstepBarrier
from .config import Clock, CoordinatorConfig, Ros2Config
from .intake import SEQ_SLACK, SEQ_STREAK, Deadline, PoseIntake, Verdict
from .links import LinkHold
from .messages import (
    MessageError,
    decode_pose,
    encode_clock,
    encode_cmd,
    encode_event,
    encode_reply,
    encode_telemetry,
    history_replies,
    robot_body,
    to_json,
    unpack,
)
from .pacing import Pacer
from .paths import write_problem
from .queries import CHANGES, QueryAPI, Request, SimAction
from .roster import Roster, Slot, Wait
from .routes import DeclaredKeys
from .snapshot import Snapshot, StateStore

__all__ = ["HOLD_MAX", "SEQ_SLACK", "SEQ_STREAK", "Coordinator", "main", "open_formation"]

if TYPE_CHECKING:
    from .ros2.formation import FormationTopics

log = logging.getLogger("formation.coordinator")

class Coordinator:
    """The coordinator's state and loop (``main`` wraps it in a session)."""

    def __init__(self, session: zenoh.Session, fleet: str, scenario: Scenario,
                 config: CoordinatorConfig | None = None, *,
                 on_status: Callable[[dict[str, Any]], None] | None = None,
                 ros2: Ros2Config | None = None) -> None:
        config = CoordinatorConfig() if config is None else config
        self.session = session
        self.fleet = fleet
        self.scenario = scenario
        self.setup = scenario.setup
        self.config = config
        self.clock_mode = clock = config.clock
        self.rate = rate = config.rate
        self.rtf = rtf = config.rtf  # lockstep paced to this real-time factor
        self.dt = self.setup.dt
        self.telemetry_every = config.telemetry_every
        self.join_timeout = config.join_timeout
        self.barrier_timeout = barrier_timeout = config.barrier_timeout
        relay, state, deadline = config.relay, config.state, config.deadline
        self.director = Director(self.setup)
        self.expected = [r.id for r in self.setup.robots]
        self.roster = Roster(clock)  # who is in the fleet, and on their way in
        self.intake = PoseIntake(lockstep=clock is Clock.LOCKSTEP, rate=rate)  # which poses count
        self.barrier: LockstepBarrier[tuple[str, zenoh.Query]] = LockstepBarrier(
            barrier_timeout)
        self.deadline = Deadline(deadline)  # real time: who is hung
        # Lockstep: each tick carries the leaders' poses of the step before, so a robot
        # takes one message a step (the tick) instead of two (the tick and its leader's
        # pose).
        self.relay = relay
        if relay and clock is not Clock.LOCKSTEP:
            log.warning("coordinator: relay applies to lockstep ticks; in real time there "
                        "are none, and robots listen to their leaders' keys")
        self.changed: dict[str, int] = {}  # robot -> version of its newest command
        self.inbox: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self.step = 0
        self.started = False
        self.running = not config.paused
        self.budget: int | None = None  # steps allowed while paused ("step" action)
        self.dropped: dict[str, int] = {}
        self.externals: set[str] = set()  # robots that said their body is elsewhere (ROS 2)
        self.store = None if state is None else StateStore(state, fleet)
        self.api = QueryAPI(self)
        self.restored = False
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
        self._graph_cache: tuple[tuple[int, bool] | None, bytes] = (None, b"")
        self._stirred = True  # something other than a pose came in since the barrier looked
        self._saved_at = 0.0
        self._logged = 0
        self.t0 = time.monotonic()
        block = zenoh.CongestionControl.BLOCK  # a lost tick or command stalls the run
        self.pub_clock = session.declare_publisher(keys.clock(fleet), express=True,
                                                   congestion_control=block)
        # Events are few and each matters (a graph, a loss, the end): dropped, a recorder
        # behind a busy link lost the final graph of a 1 000-robot run.
        self.pub_events = session.declare_publisher(keys.events(fleet), congestion_control=block)
        self.pub_tel = session.declare_publisher(keys.telemetry(fleet))
        self.ros: FormationTopics | None = None
        if ros2 is not None:
            from .ros2.formation import FormationTopics  # (only then: no ROS code otherwise)
            from .ros2.names import ros_names

            ros_names(r.id for r in self.setup.robots)  # two ids ROS cannot tell apart
            self.ros = FormationTopics(session, ros2)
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
        if self.store is not None and self.store.exists():
            self._restore(self.store)

    # ----------------------------------------------------------------- state file
    def _post_query(self, name: str, query: zenoh.Query) -> None:
        self.inbox.put(("query", (name, query)))

    def _restore(self, store: StateStore) -> None:
        snap = store.load()
        try:
            self.director.restore(snap.director)
        except FormationError as exc:
            raise store.refused(exc) from None
        self.step = snap.step
        self.roster.restore(snap.removed, snap.asked_out)
        self.t0 = time.monotonic() - (time.time() - snap.wall0)
        self._logged = len(self.director.log)
        self.restored = True
        log.info("coordinator restored version %d at step %d from %s",
                 self.director.graph.version, self.step, store.path)

    def save(self) -> None:
        """Snapshot the run to the state file (atomically: a crash leaves the previous
        snapshot or the new one, never half of one)."""
        if self.store is None:
            return
        try:
            self.store.save(Snapshot(
                fleet=self.fleet, clock=self.clock_mode.value, step=self.step,
                wall0=time.time() - (time.monotonic() - self.t0),
                removed=self.roster.removed(), asked_out=self.roster.asked_out(),
                director=self.director.snapshot(self.t)))
        except OSError as exc:
            # A full disk must not take the formation down: it runs on, and the last
            # snapshot that was written stays the one a restart takes back.
            if self._drop("state_not_saved"):
                log.warning("coordinator could not write its state file %s (%d so far): %s",
                            self.store.path, self.dropped["state_not_saved"], exc)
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
        if self.clock_mode is Clock.LOCKSTEP:
            return self.step * self.dt
        return time.monotonic() - self.t0

    @property
    def poses(self) -> dict[str, dict[str, Any]]:
        """Each robot's newest pose taken (decoded)."""
        return self.intake.poses

    def pose_of(self, rid: str) -> tuple[float, float, float]:
        p = self.intake.poses.get(rid)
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
        entries = self.roster.entries  # (read directly: a step asks this of every robot)
        return [r for r in self.director.graph.ids
                if (e := entries.get(r)) is not None and e.alive and not e.removed]

    def event(self, kind: str, **detail: Any) -> None:
        self._publish_event(self.t, kind, self.director.graph.version, detail)

    def _publish_event(self, t: float, kind: str, version: int, detail: dict[str, Any]) -> None:
        self.pub_events.put(encode_event(t, kind, version, detail))
        _say(kind, t, version, detail)
        if self.ros is not None:
            self.ros.event(to_json({"t": t, "kind": kind, "version": version,
                                    "detail": detail}))

    def _flush_log(self) -> None:
        for e in self.director.log[self._logged:]:
            self._publish_event(e["t"], e["kind"], e["version"], e["detail"])
        self._logged = len(self.director.log)

    def _report(self, force: bool = False) -> None:
        """Hand ``on_status`` where the run is, at most twice a second."""
        if self.on_status is None:
            return
        now = time.monotonic()
        if not force and now - self._reported < 0.5:
            return
        self._reported = now
        self.on_status({"step": self.step, "t": self.t, "clock": self.clock_mode.value,
                        "running": self.running, "alive": len(self.live()),
                        "members": len(self.director.graph),
                        "version": self.director.graph.version})

    def push(self, ch: Changes) -> None:
        self._stirred = True
        for rid in ch.removed:
            self.roster.mark_removed(rid)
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
        if kind == "pose":
            self._take_pose(*item)
            return
        self._stirred = True  # membership may have changed: the barrier looks again
        if kind == "alive":
            key, up = item
            rid = keys.robot_of(key)
            if rid is not None:
                self._token(rid, up)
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
            self._stats_in(*item)
        elif kind == "query":
            name, query = item
            if not self.barrier.boundary and name in CHANGES:
                self.barrier.hold((name, query), time.monotonic())
                return
            self._answer_query(name, query)

    def _take_pose(self, key: str, data: bytes, heard: float) -> None:
        rid = keys.robot_of(key)
        try:
            msg = decode_pose(data, expect_id=rid)
        except MessageError as exc:
            if self._drop("pose"):
                log.warning("coordinator dropped a pose on %s (%d so far): %s", key,
                            self.dropped["pose"], exc)
            return
        rid = msg["id"]
        took = self.intake.take(msg, heard, step=self.step,
                                strict=self.started or not self.restored)
        if took.verdict is Verdict.DROPPED:
            assert took.reason is not None
            if self._drop(took.reason) and took.reason == "seq_ahead" and self.intake.lockstep:
                log.warning("coordinator dropped a pose of %s at seq %d, ahead of step %d "
                            "(%d so far)", rid, msg["seq"], self.step,
                            self.dropped["seq_ahead"])
            return
        if took.roll_call:
            self.barrier.add(msg["seq"], rid, data)
        if took.verdict is Verdict.HISTORY:
            return
        if took.reason == "seq_rebased" and self._drop("seq_rebased"):
            log.warning("coordinator: %s's poses go on from seq %d, not from the seq it had "
                        "(%d re-based so far)", rid, msg["seq"], self.dropped["seq_rebased"])
        if self.links.spoke(rid):
            self.event("back", robot=rid)
        entry = self.roster.get(rid)  # (not hung(): a scan of every robot, on every pose)
        was_hung = entry is not None and entry.hung
        slot = self.roster.posed(rid)
        if slot is not None:
            self._stirred = True
            if was_hung:  # it hung and was removed; it speaks again: a new member
                self.event("rejoined", robot=rid)
            self.attach(rid, slot)

    def _token(self, rid: str, up: bool) -> None:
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
            self.roster.token_up(rid)
            self.event("joined", robot=rid)
            self._ask_clock(rid)
            if self.started and rid not in self.director.graph:
                self.attach(rid)
        elif self.roster.is_alive(rid) and rid not in self.links.held:
            # Decided when what came with it (a router's own token, our link's loss)
            # has been handled: _settle_downs.
            self.intake.went(rid)
            self.links.token_down(rid, time.monotonic())

    def _stats_in(self, rid: str, replies: list[bytes]) -> None:
        """A robot's stats came back (or none within their timeout): its clock and its
        body."""
        if not replies and self.roster.said(rid):
            return  # (no answer says nothing new: a second ask of one life)
        clock, body = None, None
        for data in replies:
            try:
                st = unpack(data)
                if isinstance(st, dict) and st.get("clock") in ("lockstep", "realtime"):
                    clock = st["clock"]  # (kept when its body is said wrong)
                if isinstance(st, dict) and st.get("external") is True:
                    self.externals.add(rid)
                body = robot_body(st) or body
            except MessageError as exc:
                if self._drop("malformed"):
                    log.warning("coordinator: robot %r's stats: %s", rid, exc)
        if not self.roster.is_alive(rid):
            return  # (gone meanwhile)
        if body is not None:
            self.director.learn(rid, radius=body[0], v_max=body[1])
        slot = self.roster.stats(rid, clock)
        if self.roster.on_other_clock(rid) and self.started:
            # (Before the start, join() refuses the run instead.)
            why = self.clock_problem(rid) + "; it is left out of the formation"
            log.error("coordinator: %s", why)
            self.event("error", message=why)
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

    def _answer_query(self, name: str, query: zenoh.Query) -> None:
        self.attach_joining()  # a reader sees every robot that joined before it asked
        with query:
            rep = self.api.answer(_request(name, query))
            if rep.ok:
                query.reply(query.key_expr, rep.body, encoding=rep.encoding)
            else:
                query.reply_err(rep.body, encoding=rep.encoding)

    def _release(self, held: list[tuple[str, zenoh.Query]]) -> None:
        """Answer the changes the barrier held for the step's end."""
        for name, query in held:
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

    def body_said(self, rid: str) -> str:
        radius, v_max = self._body(rid) or (math.nan, math.nan)
        return f"it has radius {radius:g} m and v_max {v_max:g} m/s"

    def clock_problem(self, rid: str) -> str:
        other = self.roster.clock_of(rid)
        if rid in self.externals and self.clock_mode is Clock.LOCKSTEP:
            return (f"robot {rid!r} is external (its body is a robot elsewhere, on ROS 2, "
                    "moving on its own time): it cannot be stepped on this coordinator's "
                    "lockstep ticks; run the fleet with --clock realtime")
        return (f"robot {rid!r} runs on the {other} clock and this coordinator on "
                f"{self.clock_mode}: start both with the same --clock")

    def attach(self, rid: str, slot: Slot = Slot.TAIL) -> None:
        """A robot outside the graph joined: it gets the next free slot of the shape
        (``Slot.NEAREST``: the slot nearest to where it is, for a robot coming back)
        once it has spoken, its stats are in and what came in with it is handled
        (:meth:`attach_joining`), so that robots that join together take one change
        between them, not one each (an attach costs O(n): joined one by one, 1 000
        robots cost O(n^2))."""
        before = self.roster[rid].wait
        wait = self.roster.want(rid, slot, self.step)
        if wait is Wait.POSE and before is not Wait.POSE:
            self.event("waiting", robot=rid, reason="no pose heard from it yet: it is "
                       "attached once it publishes one")
        elif wait is Wait.DRAIN:
            # It steps from the next tick on: its silence counts from now.
            self.intake.touch(rid, time.monotonic())

    def attach_joining(self) -> None:
        """Attach the robots :meth:`attach` queued: one change per kind of slot. A batch
        that cannot be made is tried robot by robot, so that one robot that cannot be
        attached does not keep the others out. Robots left out are tried again after
        each change of the graph (a new spacing or shape, a robot gone may make room)."""
        roster = self.roster
        if roster.any_left_out():
            roster.retry(self.director.graph.version, self.step)
        for slot, queued in roster.due().items():
            rids = []
            for rid in queued:
                if rid in self.director.graph:
                    roster.placed(rid)
                else:
                    rids.append(rid)
            if len(rids) > 1 and self._attach_now(rids, slot) is None:
                for rid in rids:
                    roster.placed(rid)
                continue
            for rid in rids:  # one, or a batch that could not be made: one by one
                why = self._attach_now([rid], slot)
                if why is None:
                    roster.placed(rid)
                elif roster.unplaced(rid, why):
                    self.event("error", message=f"could not attach {rid!r}: {why}")

    def _attach_now(self, rids: list[str], slot: Slot) -> str | None:
        """One attach change for ``rids``; None, or why it could not be made."""
        try:
            self.push(self.director.change("attach", {"ids": rids, "slot": slot.value},
                                           self.t, self.pose_of))
        except (FormationError, ParameterError) as exc:
            return str(exc)
        return None

    def lose(self, rid: str) -> None:
        self.roster.drop_wait(rid)
        if rid not in self.director.graph or self.roster.is_removed(rid):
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
        alive = self.roster.alive()
        for rid in sorted(set(g.ids) | alive | set(self.poses)):
            p, body = self.poses.get(rid), self._body(rid)
            out[rid] = {"alive": rid in alive, "in_graph": rid in g,
                        "leader": g.leader_of(rid) if rid in g else None,
                        "pose": None if p is None else [p["x"], p["y"], p["theta"]],
                        "seq": None if p is None else p["seq"],
                        "mode": None if p is None else p["mode"],
                        "clock": self.roster.clock_of(rid),
                        # (alive, outside the graph: why no slot fitted it when last tried)
                        "left_out": self.roster.left_out_why(rid),
                        # (what the formation is checked with: said, or the scenario's)
                        "radius": None if body is None else body[0],
                        "v_max": None if body is None else body[1]}
        return out

    def graph_body(self, as_json: bool) -> bytes:
        """The encoded graph: reads dominate and a graph is immutable per version, so it is
        encoded once per version and format."""
        ck = (self.director.graph.version, as_json)
        if self._graph_cache[0] != ck:
            self._graph_cache = (ck, encode_reply(self.graph_reply(), as_json))
        return self._graph_cache[1]

    def count_drop(self, why: str) -> bool:
        return self._drop(why)

    def change(self, name: str, change: Change, expect_version: int | None = None) -> None:
        """Make a change a query asked for (``name``: the query), and announce it as the
        timed event that would make the same change at this step."""
        if isinstance(change, ReplaceGraph):
            ids = change.ids
            if not isinstance(ids, list) or sorted(map(str, ids)) != sorted(
                    self.director.graph.ids):
                raise FormationError("graph keeps the robots", [
                    f"ids must be the formation's robots {sorted(self.director.graph.ids)}; "
                    "use add and remove to change who is in it"])
        if isinstance(change, Add) and not self.roster.is_alive(change.id):
            raise FormationError("cannot add", [f"robot {change.id!r} is not alive: start "
                                                "its process first"])
        if (isinstance(change, Remove) and self.roster.left_out_why(change.id) is not None
                and change.id not in self.director.graph):
            # Outside the graph already: asked to stay out, it is no longer tried.
            self.roster.ask_out(change.id)
            return  # (no change event: the graph did not change, and a replay has no such robot)
        self.push(self.director.apply(change, self.t, self.pose_of, expect_version))
        if isinstance(change, Remove):
            self.roster.ask_out(change.id)  # (out on request: no longer tried)
        elif isinstance(change, Add):
            self.roster.placed(change.id)  # (given a slot: no longer tried)
            self.roster.readmit(change.id)
        # What was asked, as the timed event that would make the same change at this
        # step: a recording holds what it takes to replay the run.
        self.event("change", change=change.kind, args=change.args(), step=self.step)

    def sim(self, action: SimAction | None = None, steps: int = 1) -> dict[str, Any]:
        """Read the clock, or (lockstep) ``START``, ``PAUSE``, ``STEP`` (``steps`` of them:
        then paused again; ``running`` is true until they are taken)."""
        if action is not None and self.clock_mode is not Clock.LOCKSTEP:
            # Real-time robots keep their own time: nothing here could stop them.
            raise FormationError("not a lockstep run", [
                f"{action.value} needs a lockstep clock; this run is {self.clock_mode} "
                "(each robot steps on its own timer)"])
        if action is SimAction.START:
            self.running, self.budget = True, None
        elif action is SimAction.PAUSE:
            self.running = False
        elif action is SimAction.STEP:
            self.running, self.budget = True, steps
        return {"step": self.step, "t": self.t, "running": self.running,
                "clock": self.clock_mode.value,
                "version": self.director.graph.version, "dropped": dict(self.dropped)}

    # ----------------------------------------------------------------- loops
    def join(self, stop: threading.Event) -> bool:
        """Wait for every scenario robot to be alive and to have published a pose."""
        log.info("coordinator of fleet %r: %s clock, waiting up to %g s for %d robots: %s",
                 self.fleet, self.clock_mode, self.join_timeout, len(self.expected),
                 some_ids(self.expected) or "none (an open formation: whoever joins)")
        end = time.monotonic() + self.join_timeout
        ask_at = time.monotonic() + 0.5
        while not stop.is_set() and time.monotonic() < end:
            if self.clock_mode is Clock.LOCKSTEP and time.monotonic() > ask_at:
                # A lockstep robot that started before us said where it was before we
                # listened (and says it again less and less often): ask. (In real time
                # robots speak every step.)
                self._recover([r for r in self.expected if self.roster.is_alive(r)
                               and r not in self.poses])
                ask_at = time.monotonic() + 1.0
            if all(self.roster.is_alive(r) and r in self.poses and self.roster.said(r)
                   for r in self.expected):
                wrong = [r for r in self.expected if self.roster.on_other_clock(r)]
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
        if stop.is_set():
            return False
        absent = [r for r in self.expected if not self.roster.is_alive(r)]
        silent = [r for r in self.expected if self.roster.is_alive(r) and r not in self.poses]
        unsaid = [r for r in self.expected if self.roster.is_alive(r) and r in self.poses
                  and not self.roster.said(r)]
        parts = [f"{len(group)} {what}: {some_ids(group)}" for group, what in (
            (absent, "never came alive (no liveliness token: not started, another fleet or "
                     "router, or refused at start)"),
            (silent, "alive but no pose yet"),
            (unsaid, "alive with a pose but never said what they are")) if group]
        why = (f"{len(absent) + len(silent) + len(unsaid)} of {len(self.expected)} robots did "
               f"not join within {self.join_timeout:g} s (--join-timeout): " + "; ".join(parts))
        log.error("coordinator: %s", why)
        self.event("error", message=why, missing=absent + silent + unsaid)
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
        if self.ros is not None:
            self._ros_state(g)

    def _ros_state(self, g: Any) -> None:
        """The graph (when new, and now and then) and the markers, on ROS 2."""
        assert self.ros is not None
        self.ros.graph(g.version, self.graph_body(True))
        poses = {r: (p["x"], p["y"], p["theta"], str(p.get("mode")))
                 for r in g.ids if (p := self.poses.get(r)) is not None}
        radii = {r: b[0] for r in poses if (b := self._body(r)) is not None}
        self.ros.markers(poses, [(u, v, d, a) for (u, v), (d, a) in g.edges.items()], radii)

    def relearn(self, stop: threading.Event, settle: float = 1.0) -> None:
        """After a restart: who is alive (liveliness history), where they are, and
        which step the run is at; robots that died meanwhile are removed."""
        end = time.monotonic() + settle
        ids = self.director.graph.ids
        while not stop.is_set() and time.monotonic() < end:
            if all(self.roster.is_alive(r) and r in self.poses for r in ids):
                break
            self.drain(0.05)
        self.started = True
        for rid in [r for r in ids if not self.roster.is_alive(r)]:
            self.event("lost", robot=rid, reason="absent after restart")
            self.lose(rid)
        live = self.live()
        if self.clock_mode is Clock.LOCKSTEP:
            self._recover([r for r in live if r not in self.poses])
            seqs = [self.poses[r]["seq"] for r in live if r in self.poses]
            if seqs:
                # The slowest robot is at min: it still waits for that tick. Robots
                # ahead ignore the tick they have already run.
                self.step = min(seqs)
                # No robot can be two steps past the slowest: a pose that is came from
                # no robot's clock (forged, or corrupt) and is forgotten.
                self.intake.forget_ahead(self.step)
                self.barrier.forget_after(self.step)
        # Robots keep their last command; send it again in case one was lost with us.
        self._resend_commands(live)
        self._attach_outsiders()
        self.attach_joining()
        self.event("restored", step=self.step, live=live)
        self.save()

    def _attach_outsiders(self) -> None:
        """Robots alive outside the graph join it, but for those removed on request:
        they stay out until they are added."""
        out = set(self.roster.asked_out()) | set(self.director.graph.ids)
        for rid in sorted(self.roster.alive() - out):
            self.attach(rid)

    def run(self, stop: threading.Event, steps: int | None = None) -> bool:
        if self.restored:
            self.relearn(stop)
        else:
            if not self.join(stop):
                return False
            self.push(self.director.start(0.0, self.pose_of))
            self.started = True
            self._attach_outsiders()
            self.attach_joining()
            self.save()
        total = self.setup.steps if steps is None else steps
        if self.clock_mode is Clock.LOCKSTEP:
            ok = self._lockstep(stop, total)
        else:
            ok = self._realtime(stop, total * self.dt)
        self.pub_clock.put(encode_clock(self.step + 1, self.t, self.dt, {},
                                        self.director.graph.version, stop=True))
        self.event("done", step=self.step, graph=self.director.graph.to_dict(), ok=ok)
        self._report(force=True)
        self._flush()
        return ok

    def _flush(self) -> None:
        """Before the session closes: ask a robot for its stats and wait for the answer
        (or FLUSH_WAIT s). One link is first in, first out, so the router has our last
        messages once the answer is back; closed at once behind a busy link, the run's
        end was lost (a 1 000-robot run's final event never reached its recorder)."""
        alive = [r for r in self.expected if self.roster.is_alive(r)] or self.live()
        if not alive:
            return
        for _ in self.session.get(keys.stats(self.fleet, alive[0]), timeout=FLUSH_WAIT):
            break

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
        """Ask robots for their recent poses (a pose may have been lost on the way): the
        gets in flight together (asked one after another, a thousand robots' answers took
        seconds, and the barrier waited for them)."""
        pending = []
        for rid in rids:
            key = keys.pose(self.fleet, rid)
            try:
                pending.append((rid, key, self.session.get(key, timeout=1.0)))
            except zenoh.ZError as exc:
                log.warning("coordinator could not recover %s's poses: %s", rid, exc)
        for rid, key, replies in pending:
            try:
                got, bad = history_replies(replies)
            except zenoh.ZError as exc:
                log.warning("coordinator could not recover %s's poses: %s", rid, exc)
                continue
            if bad:
                log.warning("coordinator could not recover %s's poses: %s", rid, bad[0])
                continue
            for _, data in got:
                self.handle("pose", (key, data, time.monotonic()))

    def _barrier(self, seq: int, stop: threading.Event) -> bool:
        """Wait until every robot that owes a pose of step ``seq`` has sent it."""
        self.barrier.begin(time.monotonic())
        need: list[str] = []
        self._stirred = True
        while not stop.is_set():
            # Who must answer changes only with membership (a join, a loss, a query):
            # with N robots, working it out again on every pose would cost O(N^2) a step.
            if self._stirred:
                need = [r for r in self.live() if self.roster.joined_before(r, seq)]
                self._stirred = False
            poll = self.barrier.poll(seq, need, time.monotonic(), excused=bool(
                self.links.held or not self.links.connected))  # (a cut is not a hang)
            if poll.done:
                return True
            if poll.ask:
                self._recover(poll.ask)
                if self._last_tick is not None and time.monotonic() < self._resync_until:
                    self.pub_clock.put(self._last_tick)  # (one still away missed it)
            if poll.hung:
                self.event("error", message=f"step {seq}: no pose from {poll.hung}")
                for r in poll.hung:
                    self._hang(r)
            self.drain(0.05)
            self._release(self.barrier.overdue(time.monotonic()))
        return False

    def _lockstep(self, stop: threading.Event, total: int) -> bool:
        # Paced from where the run is: step 0, or the step it was restored at.
        self.pacer.anchor(self.step, time.monotonic())
        while self.step < total and not stop.is_set():
            if not self._barrier(self.step, stop):
                return False
            # The step's end: every pose of it is in, and the next tick not yet sent.
            self.barrier.boundary = True
            self._release(self.barrier.release(time.monotonic()))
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
            changed = {r: v for r, v in self.changed.items() if self.roster.is_alive(r)}
            self.changed.clear()
            poses = None
            if self.relay:
                # The poses some robot follows (in the global architecture: the root's
                # alone). A robot whose leader is not in the tick listens to it instead.
                have = self.barrier.have(self.step)
                leaders = {c.leader for c in self.director.commands.values()
                           if c.leader is not None}
                poses = {r: have[r] for r in leaders if r in live and r in have}
            self._last_tick = encode_clock(k, t, self.dt, changed,
                                           self.director.graph.version, poses=poses)
            self.pub_clock.put(self._last_tick)
            self.barrier.ticked(self.step)
            self.step = k
            if self.budget is not None:
                self.budget -= 1
                if self.budget == 0:  # stepped as asked: paused, and the clock says so
                    self.running, self.budget = False, None
            if self.step % self.telemetry_every == 0:
                self.telemetry()
                self._save_every(1.0)
                self._report()
        ok = self._barrier(self.step, stop)
        self.barrier.boundary = True
        self._release(self.barrier.release(time.monotonic()))
        return ok

    def _realtime(self, stop: threading.Event, duration: float) -> bool:
        period = 1.0 / self.rate
        if not self.restored:  # a restored run keeps its clock (t0 from the snapshot)
            self.t0 = time.monotonic()
        nxt = time.monotonic()
        self.deadline.check(nxt)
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
        (its liveliness token stays up while the process is stopped): remove it. Judged
        by arrival times, a stall of the coordinator's own forgiven
        (:class:`~services.intake.Deadline`)."""
        clock = time.monotonic()
        gap = self.deadline.check(clock)
        if gap is not None:
            excess = self.deadline.excess(gap)
            self.intake.forgive(excess)
            self.event("stalled", seconds=round(gap, 3))
            log.warning("coordinator did not run for %.2f s: the deadline does not "
                        "count %.2f s of it", gap, excess)
        if not self.links.connected:
            return  # (no pose can come: nobody is judged by its silence)
        now = self.deadline.reference(clock, self.inbox.empty(), self.intake.heard)
        live = [r for r in self.live() if r not in self.links.held]
        late = self.intake.late(live, now, self.deadline.deadline)
        # Several fell silent at once while the rest speak: a link to them was cut (a
        # partitioned site). Held, in their slots, until they speak again.
        cut = self.links.silent(late, len(live) - len(late), clock)
        for rid in cut:
            self.event("held", robot=rid, reason=f"fell silent with {len(cut) - 1} "
                       "others: a cut link")
        if cut:
            return
        for rid in self.links.alone(late, now, self.deadline.deadline):
            self._hang(rid, age=round(now - late[rid], 3))

    def _token_lost(self, rid: str) -> None:
        """A robot whose token went, and not with a link: lost."""
        self.routes.robot(self.fleet, rid, alive=False)
        self.roster.token_lost(rid)
        self.intake.lost(rid)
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
                                                self.roster.alive()):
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
        self.intake.forgive(gap)
        if self.deadline.checked is not None:
            self.deadline.checked = now
        if self._last_tick is not None:
            self.pub_clock.put(self._last_tick)  # (a robot that has it ignores it)
        self._resend_commands(self.live())

    def _resend_commands(self, rids: list[str]) -> None:
        """Send ``rids`` their current commands again (one may have been lost; a robot
        that has it keeps running it)."""
        self.push(Changes(commands={r: self.director.commands[r] for r in rids
                                    if r in self.director.commands}))

    def _hang(self, rid: str, **detail: Any) -> None:
        """Alive but silent: lost (removed) until it speaks again, then a new member."""
        self.roster.hang(rid)
        self.event("lost", robot=rid, reason="deadline", **detail)
        self.lose(rid)

    def close(self) -> None:
        for name, query in self.barrier.release(time.monotonic()):
            # (A stop mid-step: refused, not left to time out.)
            with query:
                rep = QueryAPI.error("stopped", f"{name}: the coordinator stopped before the "
                                     "step ended; nothing changed", [],
                                     _request(name, query).as_json)
                query.reply_err(rep.body, encoding=rep.encoding)
        decls, self._decls = self._decls, []  # (closing twice is closing once)
        for d in decls:
            d.undeclare()
        self.routes.close()
        if self.ros is not None:
            self.ros.close()
            self.ros = None


def _request(name: str, query: zenoh.Query) -> Request:
    """A Zenoh query as the query API takes it."""
    return Request(name, query.payload.to_bytes() if query.payload is not None else None,
                   str(query.encoding) if query.encoding is not None else None,
                   str(query.parameters))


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


def main(zconfig: zenoh.Config, *, fleet: str, scenario: Scenario,
         config: CoordinatorConfig | None = None, steps: int | None = None,
         stop: threading.Event | None = None,
         on_status: Callable[[dict[str, Any]], None] | None = None,
         ros2: Ros2Config | None = None) -> int:
    """Run the coordinator for the scenario's duration (or ``steps``), as ``config``
    says (:class:`services.config.CoordinatorConfig`: the clock, the state file, relay,
    pacing, deadlines); ``ros2``: also publish the formation on ROS 2 topics
    (:mod:`services.ros2.formation`).
    """
    stop = stop or threading.Event()
    config = CoordinatorConfig() if config is None else config
    problem = _state_problem(config.state)
    if problem is not None:
        print(f"formation coordinator: {problem}", file=sys.stderr)
        return 2
    # Attaching a robot assigns slots with scipy (formation_lib.plans): imported on
    # first use, that is 0.7 s here - a real-time loop stalled that long mid-run.
    import scipy.optimize  # noqa: F401
    with zenoh.open(zconfig) as session:
        # One coordinator per fleet: a second would tick and command the same robots.
        # (A check at start, exact through a router, as the robots' id check.)
        token_key = keys.coordinator_alive(fleet)
        if any(r.ok is not None for r in session.liveliness().get(token_key, timeout=2.0)):
            print(f"formation coordinator: a coordinator is already running for fleet "
                  f"{fleet!r} (another process holds {token_key})", file=sys.stderr)
            return 2
        token = session.liveliness().declare_token(token_key)
        try:
            c = Coordinator(session, fleet, scenario, config, on_status=on_status, ros2=ros2)
        except FormationError as exc:  # a state file it cannot take back; ids ROS cannot tell apart
            print(f"formation coordinator: {exc}", file=sys.stderr)
            return 2
        try:
            ok = c.run(stop, steps)
        finally:
            c.close()
            token.undeclare()
    return 0 if ok else 1


#: Longest the coordinator waits for its last messages to be through (s).
FLUSH_WAIT = 10.0
