"""``formation robot``: robots as Zenoh components, each with its own pymunk body.

Every robot holds a liveliness token, follows its ``cmd`` key, listens to its
leader's pose key and publishes its pose every step. In lockstep it steps on each
clock tick k once it holds its leader's pose of step k-1 (so a lockstep run equals
the in-process engine); in real time it steps on a timer and uses its leader's
latest pose extrapolated to now, braking to ``hold``/``lost`` when that pose is
older than a timeout.

A process hosts one robot (the usual case: the process is the component) or
several (``--id r1,r2,...``): a :class:`Host` steps all of its robots at once with
one vectorised controller and one pymunk space - each robot still its own component
on the wire (own keys, own token, own stats) - because for hundreds of robots on
one machine the per-process and per-call costs dominate the robots' own. Robots of
one host that lead each other use each other's state directly (the same values the
wire would carry). Zenoh callbacks only queue what arrives; all work happens in the
host's own loop.
"""

from __future__ import annotations

import enum
import logging
import math
import os
import queue
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np
import zenoh

from formation_lib.avoidance import (
    AvoidanceParams,
    NeighbourTable,
    heading_velocities,
    obstacle_discs,
)
from formation_lib.body import BodyParams, World
from formation_lib.commands import Command, same_task
from formation_lib.controller import FleetController
from formation_lib.errors import FormationError, ParameterError
from formation_lib.kinematics import unicycle_step1
from formation_lib.spec import RobotSpec

from . import keys
from .intake import new_life
from .messages import (
    MessageError,
    decode_clock,
    decode_cmd,
    decode_pose,
    encode_pose,
    pack,
    recent_poses,
    recent_poses_by_key,
    to_json,
    unpack,
)

__all__ = ["Host", "RobotIdInUse", "main", "running_elsewhere"]

log = logging.getLogger("formation.robot")

#: Poses a robot keeps for a follower that starts following it late.
HISTORY = 16
#: Real time: a pose whose seq goes back starts a new life of its robot (a process
#: started again under the id counts its steps from 0) when the robot's newest pose
#: came more than this long before it, s. Within one life a publisher's poses come in
#: order; a process takes longer than this to start (0.3 s spawn -> first pose, bare).
#: A robot does not watch the fleet's tokens, which would tell it (that costs every
#: sample its wildcard subscription takes: docs/performance.md).
NEW_LIFE_GAP = 0.25
#: Lockstep, before the first tick: a robot says where it is again after the first of
#: these (s), then twice as long each time, up to the second.
REPUBLISH = (0.2, 5.0)

#: Traces an event of the first hosted robot: ``(event, seq or version, monotonic ns)``.
Tracer = Callable[[str, int, int], None]

#: A remote leader's state as a step takes it: ``(x, y, theta, v, omega)``, m, rad, m/s
#: and rad/s.
LeaderState = tuple[float, float, float, float, float]

#: Each hosted robot's leader pose ``(N, 3)``, velocity ``(N, 2)`` and presence ``(N,)``,
#: as a step takes them (:meth:`Host._inputs`).
LeaderInputs = tuple[np.ndarray, np.ndarray, np.ndarray]


class _Unasked(enum.Enum):
    """What :meth:`Host._inputs` gets when the first robot's leader state is not at
    hand yet (None is an answer: no leader state to use)."""

    UNASKED = enum.auto()


@dataclass
class Counters:
    """What a robot dropped, by reason (malformed, stale, wrong id)."""

    dropped: dict[str, int] = field(default_factory=dict)

    def drop(self, why: str) -> bool:
        """Count one; True when it is worth a log line (the 1st, 2nd, 4th, 8th... of a
        reason), so a storm of bad messages does not become a storm of log lines."""
        n = self.dropped.get(why, 0) + 1
        self.dropped[why] = n
        return n & (n - 1) == 0


class Member:
    """One hosted robot: its wire presence and its command bookkeeping."""

    def __init__(self, k: int, spec: RobotSpec, pub: Any) -> None:
        self.k = k  # index in the host's controller and world
        self.spec = spec
        self.id = spec.id
        self.pub = pub
        self.history: deque[bytes] = deque(maxlen=HISTORY)
        self.counters = Counters()
        self.cmds: dict[int, Command] = {}  # received, by version, not yet applied
        self.cmd: Command | None = None
        self.applied = 0  # commands taken (a re-sent copy of the current one is not)
        self.leader: str | None = None


class Leader:
    """A leader outside the host: its poses as they arrive, shared by every hosted
    robot that follows it (decoded once)."""

    def __init__(self, rid: str, sub: Any) -> None:
        self.id = rid
        self.sub = sub  # None while lockstep ticks relay its poses
        self.followers: set[int] = set()
        self.poses: dict[int, dict[str, Any]] = {}
        self.latest: tuple[dict[str, Any], float] | None = None  # (pose, monotonic seen)

    def unlisten(self) -> None:
        """Stop listening to its key (its poses come relayed, or it is no one's leader)."""
        if self.sub is not None:
            self.sub.undeclare()
            self.sub = None


class RobotIdInUse(FormationError):
    """A robot of this process is already running in the fleet, in another process."""


def _what(cmd: Command) -> str:
    """A command in a few words, for the log."""
    if cmd.law == "follow":
        return (f"follow {cmd.leader} at {cmd.range:g} m, "
                f"{math.degrees(cmd.angle):.1f} deg")
    return cmd.law + ("" if not cmd.params.get("motion") else f" ({cmd.params['motion']})")


def running_elsewhere(session: zenoh.Session, fleet: str, ids: Sequence[str], *,
                      timeout: float = 2.0) -> list[str]:
    """Which of ``ids`` already hold a liveliness token in ``fleet``.

    A check at start, not a lock: two processes started within the same millisecond
    can both pass it. Through a router as a client (the demo, compose) it is exact and
    takes about 1 ms: the router answers for every token it knows. A peer that has just
    opened may not have met the peer that holds a token yet, and then misses it.

    It asks for each of ``ids``' tokens (the queries in flight together), not for the
    fleet's: a session that has had every token as a reply matches each sample it later
    takes through a wildcard subscription (a robot with collision avoidance listens to
    every pose) against all of them, O(N) a sample (bare sessions, 100 tokens: 35 against
    7 us of Zenoh's receive threads a sample; see services/routes.py).
    """
    pending = [(r, session.liveliness().get(keys.alive(fleet, r), timeout=timeout))
               for r in ids]
    return [r for r, replies in pending if any(rep.ok is not None for rep in replies)]


class Host:
    """The robots of one process, their state and their loop (``main`` wraps it in a
    session).

    Parameters
    ----------
    session : zenoh.Session
    fleet : str
    specs : sequence of RobotSpec
        The hosted robots (distinct ids).
    dt : float
        Step, s (lockstep ticks carry their own and must agree).
    clock : {"lockstep", "realtime"}
    rate : float
        Real-time step rate, Hz.
    timeout : float
        Real time: a leader pose older than this is lost, s.
    mode : {"kinematic", "dynamic"}
        pymunk body mode (in dynamic mode the robots of one host also collide with
        each other, as in the in-process engine).
    substeps : int
        pymunk substeps per step.
    tracer : callable, optional
        Called with ``(event, seq or command version, monotonic ns)`` for the first
        robot's publishes (``pub``), leader-pose arrivals and uses (``recv``, ``use``),
        commands received and taken (``cmd``, ``take``): what the benchmarks time. None
        (the default): nothing is traced.
    """

    def __init__(self, session: zenoh.Session, fleet: str, specs: Sequence[RobotSpec], *,
                 dt: float = 0.05, clock: str = "lockstep", rate: float = 20.0,
                 timeout: float = 0.5, mode: str = "kinematic", substeps: int = 4,
                 avoidance: AvoidanceParams | None = None, circles: Any = None,
                 segments: Any = None, tracer: Tracer | None = None) -> None:
        ids = [s.id for s in specs]
        if not ids or len(set(ids)) != len(ids):
            raise ParameterError(f"a host needs distinct robot ids, got {ids}")
        taken = running_elsewhere(session, fleet, ids)
        if taken:
            # Two processes with one id would publish on one key: followers and the
            # coordinator would take the two bodies' poses, interleaved, for one robot.
            raise RobotIdInUse("robot id in use", [
                f"robot {r!r} is already running in fleet {fleet!r} (another process holds "
                "its liveliness token)" for r in taken])
        self.session = session
        self.fleet = fleet
        self.dt = dt
        self.clock = clock
        self.rate = rate
        self.timeout = timeout
        self.world = World([s.pose for s in specs],
                           [BodyParams(radius=s.radius, mass=s.mass) for s in specs],
                           mode=mode, substeps=substeps, circles=circles, segments=segments)
        self.ctrl = FleetController(len(specs), [s.tracker for s in specs], dt,
                                    radius=[s.radius for s in specs], avoidance=avoidance)
        self.avoidance = avoidance
        self.discs = obstacle_discs(np.zeros((0, 3)) if circles is None else circles,
                                    np.zeros((0, 5)) if segments is None else segments)
        self.index = {rid: k for k, rid in enumerate(ids)}
        # Robots outside the host: their latest poses (real time), or each as of the step
        # before (lockstep, from others_steps)
        self.others: dict[str, dict[str, Any]] = {}
        self.others_seen: dict[str, float] = {}  # when each came (monotonic s)
        # Lockstep: each outside robot's last poses by seq. Its pose of step k-1, not its
        # newest, is its place in step k (as in the engine): a neighbour's pose of k-1
        # can come after tick k, and one of step k before we take it (both seen).
        self.others_steps: dict[str, dict[int, dict[str, Any]]] = {}
        self.wake_on_others = False
        self.others_fetched = False
        self.leaders: dict[str, Leader] = {}
        self.vel = np.zeros((len(specs), 2))
        # One robot, no collision cone, its body alone in a kinematic space: a robot
        # process's usual case, stepped in Python floats (_advance1).
        self.lone = len(specs) == 1 and avoidance is None and self.world.lone
        self.seq = 0
        self.t = 0.0
        self.shared = Counters()  # drops of what every hosted robot receives (the clock)
        # Two queues: the inbox wakes the loop (ticks, commands); the mail (poses of other
        # robots) is read when the loop gets to it and wakes it only when it waits for a
        # pose (``wake_on_mail``). In lockstep a leader's pose of step k-1 almost always
        # comes before tick k: waking for it too cost every robot a second wake-up (and
        # a GIL hand-off) a step.
        self.inbox: queue.SimpleQueue[tuple[str, Any, Any]] = queue.SimpleQueue()
        self.mail: deque[tuple[str, Any, Any, float | None]] = deque()
        self.wake_on_mail = False
        self.late = 0  # real time: steps taken more than one period after they were due
        self.failed = False  # the last control step raised: the robots held still
        self.trace = tracer  # (None: the hot paths test it and skip the call)
        self.stopped = threading.Event()
        self.started_lockstep = False
        # Poses are never express. An express message is sent as a batch of its own,
        # and a router's queue towards a subscriber holds two batches: when 100 real-time
        # robots publish within a millisecond of their leader's pose (they step on it)
        # and the router is short of CPU, the coordinator's queue overflowed and the
        # last robots of the burst lost ~40 poses in a row, again and again (seq gaps of
        # 40-73): 5-50 false deadline removals in 40 s and range errors of metres from
        # the re-attachments. Batched, a burst fits one write: none removed, 0.025 m. A
        # batch leaves at once when the link is free, so latency and lockstep rates were
        # unchanged (A/B: 762 -> 710 us p50, lockstep 0.40/0.31/0.37x -> 0.39/0.31/0.39x
        # at N = 2/10/30). A host's poses leave batched too. In lockstep a lost pose stalls
        # everyone, so block rather than drop under congestion; in real time a late pose
        # is worth less than the next one, so drop.
        cc = (zenoh.CongestionControl.BLOCK if clock == "lockstep"
              else zenoh.CongestionControl.DROP)
        self.members = [Member(k, s, session.declare_publisher(
            keys.pose(fleet, s.id), express=False, congestion_control=cc))
            for k, s in enumerate(specs)]
        self._decls: list[Any] = []
        put = self.inbox.put
        for m in self.members:
            self._decls += [
                session.declare_queryable(keys.pose(fleet, m.id), partial(self._answer_history, m)),
                session.declare_queryable(keys.stats(fleet, m.id), partial(self._answer_stats, m)),
                session.declare_subscriber(keys.cmd(fleet, m.id), partial(self._post_cmd, m.k)),
            ]
        self._decls.append(session.declare_subscriber(
            keys.clock(fleet), lambda s: put(("clock", None, s.payload.to_bytes()))))
        if avoidance is not None:
            # The collision cone needs the neighbours: every robot's pose, ours excepted.
            # (Read at each step; a reason to wake the loop only while a lockstep step
            # waits for one.)
            self._decls.append(session.declare_subscriber(keys.all_poses(fleet),
                                                          self._post_other))
        # Last: declarations travel in order, so once the coordinator sees a token our
        # cmd and clock subscriptions are known too and no tick is sent past us.
        self.tokens = [session.liveliness().declare_token(keys.alive(fleet, m.id))
                       for m in self.members]

    # ----------------------------------------------------------------- wiring
    def _follow(self, m: Member, leader: str | None) -> None:
        if leader == m.leader:
            return
        old = self.leaders.get(m.leader) if m.leader is not None else None
        if old is not None:
            old.followers.discard(m.k)
            if not old.followers:
                old.unlisten()
                del self.leaders[old.id]
        m.leader = leader
        if leader is None or leader in self.index:
            return  # none, or hosted here: its state is at hand
        tr = self.leaders.get(leader)
        new = tr is None
        if tr is None:
            tr = self.leaders[leader] = Leader(leader, self._subscribe(leader))
        tr.followers.add(m.k)  # before the history: what it drops counts against m
        if new:
            self._fetch_history(tr)

    def _subscribe(self, leader: str) -> Any:
        return self.session.declare_subscriber(keys.pose(self.fleet, leader),
                                               partial(self._post, leader))

    def _take_relayed(self, poses: dict[str, Any]) -> None:
        """Lockstep: file the leaders' poses a tick carries (``poses``: robot -> encoded
        pose of the step before). A leader relayed needs no subscription of its own: the
        robot then takes one message a step, the tick, instead of two. A leader the tick
        does not carry (a coordinator that does not relay) is subscribed to again."""
        for tr in list(self.leaders.values()):
            data = poses.get(tr.id)
            if data is not None:
                self._handle("lpose", tr.id, data)
                tr.unlisten()
            elif tr.sub is None:
                tr.sub = self._subscribe(tr.id)
                self._fetch_history(tr)  # the pose we need went out before we listened

    def poses(self) -> np.ndarray:
        return self.world.poses()

    def modes(self) -> list[str]:
        """Each hosted robot's mode as it tells it: ``hold`` after a failed step."""
        return ["hold"] * len(self.members) if self.failed else self.ctrl.modes

    def publish(self) -> None:
        # floats once, not numpy scalars field by field
        P = [self.world.pose1()] if self.lone else self.world.poses().tolist()
        V = self.vel.tolist()
        modes = self.modes()
        if self.trace is not None:
            self.trace("pub", self.seq, time.monotonic_ns())
        for m in self.members:
            k = m.k
            data = encode_pose(m.id, self.seq, self.t, P[k], V[k][0], V[k][1], modes[k])
            m.history.append(data)
            m.pub.put(data)

    @staticmethod
    def _answer(query: zenoh.Query, key: str, body: Any,
                as_json: Callable[[], Any] | None = None) -> None:
        """Reply ``body`` in msgpack, or in JSON when the query asks ``format=json``
        (``as_json()``: what JSON says of it, when not ``body`` itself)."""
        # On our own key, not the query's: a get on a wildcard (the fleet's pose keys)
        # must say whose answer each is.
        with query:
            if "format=json" in str(query.parameters):  # (as the coordinator's replies)
                query.reply(key, to_json(body if as_json is None else as_json()),
                            encoding="application/json")
            else:
                query.reply(key, pack(body))

    def _answer_history(self, m: Member, query: zenoh.Query) -> None:
        history = list(m.history)  # (in JSON, the poses themselves)
        self._answer(query, keys.pose(self.fleet, m.id), history,
                     lambda: [unpack(p) for p in history])

    def _answer_stats(self, m: Member, query: zenoh.Query) -> None:
        self._answer(query, keys.stats(self.fleet, m.id), self.stats(m))

    def counters_of(self, m: Member) -> Counters:
        """Everything robot ``m`` dropped: its own and what every hosted robot received."""
        dropped = dict(self.shared.dropped)
        for why, n in m.counters.dropped.items():
            dropped[why] = dropped.get(why, 0) + n
        return Counters(dropped=dropped)

    def stats(self, m: Member) -> dict[str, Any]:
        """What robot ``m`` dropped, by reason, its step, its command's version and where
        its leader's poses come from (``leader_via``: its key, the ticks when relayed, or
        the host's own state), and its size and speed limit (``radius``, m; ``v_max``,
        m/s: the coordinator holds it to slots its body fits and can keep)."""
        tr = self.leaders.get(m.leader) if m.leader is not None else None
        via = (None if m.leader is None else "host" if tr is None
               else "key" if tr.sub is not None else "tick")
        return {"id": m.id, "clock": self.clock, "seq": self.seq, "t": self.t,
                "mode": self.modes()[m.k],
                "version": None if m.cmd is None else m.cmd.version,
                "applied": m.applied, "late": self.late, "leader": m.leader,
                "leader_via": via, "dropped": self.counters_of(m).dropped,
                "radius": m.spec.radius, "v_max": m.spec.tracker.v_max}

    def _drop(self, who: Sequence[Member] | None, why: str, detail: object) -> None:
        """Count a dropped message against ``who`` (None: every hosted robot got it)."""
        counters = [self.shared] if who is None else [m.counters for m in who]
        loud = [c.drop(why) for c in counters]
        if any(loud):
            names = "all" if who is None else ",".join(m.id for m in who)
            log.warning("robot %s dropped a %s message (%d so far): %s", names, why,
                        counters[0].dropped[why], detail)

    def _fetch_history(self, tr: Leader) -> None:
        log.info("host %s asks %s for its recent poses (at seq %d)", self.members[0].id, tr.id,
                 self.seq)
        try:
            for data in recent_poses(self.session, keys.pose(self.fleet, tr.id), 2.0):
                self._handle("lpose", tr.id, data)
        except (MessageError, zenoh.ZError) as exc:
            self._drop(self._followers(tr), "history", exc)

    def _coordinator_at(self, k: int) -> bool:
        """The fleet's coordinator says its clock is at step ``k`` or past it (asked on
        its ``sim`` queryable, which under access control only the coordinator serves)."""
        try:
            for r in self.session.get(keys.coordinator(self.fleet, "sim"), timeout=2.0):
                if r.ok is not None:
                    st = unpack(r.ok.payload.to_bytes())
                    step = st.get("step") if isinstance(st, dict) else None
                    return type(step) is int and step >= k
        except (MessageError, zenoh.ZError) as exc:
            log.warning("host %s could not ask the coordinator's clock: %s",
                        self.members[0].id, exc)
        return False

    def _followers(self, tr: Leader) -> list[Member]:
        return [self.members[k] for k in sorted(tr.followers)]

    # ----------------------------------------------------------------- inbox
    def _post_cmd(self, k: int, sample: zenoh.Sample) -> None:
        self.inbox.put(("cmd", k, sample.payload.to_bytes()))

    def _post(self, leader: str, sample: zenoh.Sample) -> None:
        # A callback: file the pose; wake the loop only if it waits for one. (Under the
        # GIL the flag and the deque are seen in order: a loop that set the flag and
        # then found the mail empty gets the wake-up of any pose appended after.)
        self.mail.append(("lpose", leader, sample.payload.to_bytes(), time.monotonic()))
        if self.wake_on_mail:
            self.inbox.put(("mail", None, None))

    def _post_other(self, sample: zenoh.Sample) -> None:
        # A callback, as _post; it wakes the loop only while a lockstep step waits for
        # its neighbours' poses.
        self.mail.append(("other", str(sample.key_expr), sample.payload.to_bytes(),
                          time.monotonic()))
        if self.wake_on_others:
            self.inbox.put(("mail", None, None))

    def _read_mail(self) -> None:
        # What is there now, not what keeps coming while we read: a storm of poses must
        # not keep the loop from its step.
        mail = self.mail
        for _ in range(len(mail)):
            self._handle(*mail.popleft())

    def _handle(self, kind: str, ref: Any, data: bytes, seen: float | None = None
                ) -> dict[str, Any] | None:
        """Decode one queued message (``seen``: when it arrived, monotonic s); returns a
        clock tick, files the rest."""
        if kind == "mail":
            self._read_mail()  # woken for a pose
            return None
        if kind == "lpose":
            tr = self.leaders.get(ref)
            if tr is None:
                return None  # queued before its robots stopped following it
            try:
                msg = decode_pose(data, expect_id=tr.id)
            except MessageError as exc:
                self._drop(self._followers(tr), "lpose", exc)
                return None
            latest = tr.latest
            back = latest is not None and msg["seq"] < latest[0]["seq"]
            if latest is not None and new_life(self._gone(latest[1], seen),
                                               latest[0]["seq"], msg["seq"]):
                tr.poses.clear()  # the steps of the life before are not this one's
            elif msg["seq"] in tr.poses:
                return None  # a duplicate (history we also got live): nothing new
            elif back:
                # Older than the newest: history that fills a gap is kept, a pose that
                # is too old to be needed (seq going back) is dropped and counted.
                if msg["seq"] >= self.seq - 1:
                    tr.poses[msg["seq"]] = msg
                else:
                    self._drop(self._followers(tr), "out_of_order", f"seq {msg['seq']}")
                return None
            seq = msg["seq"]
            tr.poses[seq] = msg
            tr.latest = (msg, time.monotonic() if seen is None else seen)
            if self.trace is not None and seen is not None:
                self.trace("recv", seq, int(seen * 1e9))
            if len(tr.poses) > 64:  # the last 50 steps are kept (once in a while: a scan)
                for s in [s for s in tr.poses if s < seq - 50]:
                    del tr.poses[s]
            return None
        try:
            if kind == "cmd":
                cmd = decode_cmd(data)
                self.members[ref].cmds[cmd.version] = cmd
                if self.trace is not None and ref == 0:
                    self.trace("cmd", cmd.version, time.monotonic_ns())
            elif kind == "clock":
                return decode_clock(data)
            elif kind == "other":
                rid = keys.robot_of(ref)
                if rid is None or rid in self.index:
                    return None
                msg = decode_pose(data, expect_id=rid)
                if self.clock == "lockstep":
                    steps = self.others_steps.setdefault(rid, {})
                    steps[msg["seq"]] = msg
                    if len(steps) > 8:
                        top = max(steps)
                        for q in [q for q in steps if q < top - 4]:
                            del steps[q]
                    return None
                old = self.others.get(rid)
                if (old is None or msg["seq"] >= old["seq"]
                        or new_life(self._gone(self.others_seen[rid], seen), old["seq"],
                                    msg["seq"])):
                    self.others[rid] = msg
                    self.others_seen[rid] = time.monotonic() if seen is None else seen
        except MessageError as exc:
            self._drop([self.members[ref]] if kind == "cmd" else None, kind, exc)
        return None

    def _gone(self, newest: float, seen: float | None) -> bool:
        """Whether a robot we listen to was gone before a pose of it that arrived at
        ``seen`` (``newest``: when its newest pose came), as this process can tell
        without watching tokens: silent for longer than :data:`NEW_LIFE_GAP`
        (:func:`services.intake.new_life` is the rule). Only in real time: in lockstep a
        robot started again takes the fleet's step, and history we asked for (``seen``
        None) is never one."""
        return (self.clock == "realtime" and seen is not None
                and seen - newest > NEW_LIFE_GAP)

    def _take_cmd(self, m: Member, version: int | None) -> None:
        """Apply robot ``m``'s newest received command (at least ``version`` if given),
        from its pose now (read only then: the world caches its poses until it steps)."""
        if not m.cmds:
            return
        v = max(m.cmds)
        if version is not None and v < version:
            return
        cmd = m.cmds.pop(v)
        m.cmds = {k: c for k, c in m.cmds.items() if k > v}
        if same_task(m.cmd, cmd):
            # Sent again (a restarted coordinator) or re-versioned: keep running it, do
            # not restart it (a restarted path would start over at its first waypoint).
            m.cmd = cmd
        else:
            try:
                self.ctrl.set_command(m.k, cmd, self.world.poses()[m.k], self.t)
            except ValueError as exc:
                self._drop([m], "cmd", f"refused: {exc}")
                return
            m.cmd = cmd
            m.applied += 1
            self._follow(m, cmd.leader if cmd.law == "follow" else None)
            log.info("robot %s: command v%d: %s", m.id, cmd.version, _what(cmd))
        if self.trace is not None and m.k == 0:
            self.trace("take", v, time.monotonic_ns())

    @staticmethod
    def _blank_inputs(P: np.ndarray) -> LeaderInputs:
        """:meth:`_inputs` before any leader is filled in: no leader anywhere."""
        return P.copy(), np.zeros((len(P), 2)), np.zeros(len(P), dtype=bool)

    def _leader_state(self, m: Member, want: int | None, now: float | None
                      ) -> LeaderState | None:
        """Robot ``m``'s remote leader as ``(x, y, theta, v, omega)``: its pose of step
        ``want`` (lockstep) or its latest, extrapolated to ``now`` and fresh within the
        timeout (real time); None if it has none, or none we can use."""
        tr = self.leaders.get(m.leader) if m.leader is not None else None
        if tr is None:
            return None
        if now is None:
            msg = tr.poses.get(want) if want is not None else None
            if msg is None:
                return None
            return msg["x"], msg["y"], msg["theta"], msg["v"], msg["omega"]
        if tr.latest is None:
            return None
        msg, seen = tr.latest
        age = now - seen
        if age > self.timeout:
            return None
        if self.trace is not None and m.k == 0:
            self.trace("use", msg["seq"], time.monotonic_ns())
        return (*unicycle_step1(msg["x"], msg["y"], msg["theta"], msg["v"], msg["omega"],
                                age), msg["v"], msg["omega"])

    def _inputs(self, P: np.ndarray, want: int | None, now: float | None,
                blank: LeaderInputs | None = None,
                first: LeaderState | None | _Unasked = _Unasked.UNASKED
                ) -> LeaderInputs:
        """Each robot's leader pose, velocity and presence: a hosted leader's state of
        step k-1 (what it publishes), a remote one's from :meth:`_leader_state`.
        ``blank``: :meth:`_blank_inputs` of ``P``, made beforehand (filled in here);
        ``first``: the first robot's leader state, if asked for already."""
        LP, LV, ok = self._blank_inputs(P) if blank is None else blank
        for m in self.members:
            if m.leader is None:
                continue
            j = self.index.get(m.leader)
            if j is not None:
                LP[m.k], LV[m.k], ok[m.k] = P[j], self.vel[j], True
                continue
            lead = (first if m.k == 0 and first is not _Unasked.UNASKED
                    else self._leader_state(m, want, now))
            if lead is not None:
                LP[m.k], LV[m.k], ok[m.k] = lead[:3], lead[3:], True
        return LP, LV, ok

    def _neighbours(self, P: np.ndarray) -> NeighbourTable:
        """What each hosted robot's collision cone considers: the robots outside (their
        latest poses, also ghosts in our space so that contacts count; taken to be of
        the robot's own radius) and the other hosted robots, within reach, and the
        static discs; as rows of one table (:class:`NeighbourTable`). In real time a
        robot not heard from within the timeout is not known to be anywhere (its process
        ended, or hung), as a leader is not: it is forgotten until it speaks again."""
        if self.clock == "realtime":
            now = time.monotonic()
            for rid in [r for r, t in self.others_seen.items() if now - t > self.timeout]:
                del self.others[rid], self.others_seen[rid]
        others = [m for m in self.others.values() if m["mode"] != "lost"]
        self.world.set_ghosts({f"ghost-{m['id']}": (m["x"], m["y"], m["theta"],
                                                    self.members[0].spec.radius)
                               for m in others})
        assert self.avoidance is not None
        horizon, discs = self.avoidance.horizon, self.discs
        modes = self.ctrl.modes
        radius, v_max, v = self.ctrl.radius, self.ctrl.v_max, self.vel[:, 0]
        Q = np.array([[m["x"], m["y"], m["theta"]] for m in others]).reshape(-1, 3)
        qv = np.array([m["v"] for m in others], dtype=float)
        n, nq = len(P), len(Q)
        # The outside robots once for each radius among ours (usually one).
        sizes = sorted(set(radius.tolist()))
        block = {r: b * nq for b, r in enumerate(sizes)}
        at_p, at_d = len(sizes) * nq, len(sizes) * nq + n
        dq = np.hypot(Q[None, :, 0] - P[:, None, 0], Q[None, :, 1] - P[:, None, 1])
        dp = np.hypot(P[None, :, 0] - P[:, None, 0], P[None, :, 1] - P[:, None, 1])
        dd = np.hypot(discs[None, :, 0] - P[:, None, 0], discs[None, :, 1] - P[:, None, 1])

        def table() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            vq, vp = heading_velocities(Q, qv), heading_velocities(P, v)
            return (np.concatenate([Q[:, :2]] * len(sizes) + [P[:, :2], discs[:, :2]]),
                    np.concatenate([vq] * len(sizes) + [vp, np.zeros((len(discs), 2))]),
                    np.concatenate([np.full(nq, r) for r in sizes] + [radius, discs[:, 2]]))

        def rows(k: int) -> list[int]:
            reach = float(v_max[k]) * 2 * horizon + 2
            b = block[float(radius[k])]
            return ([b + int(q) for q in np.flatnonzero(dq[k] <= reach)]
                    + [at_p + j for j in range(n)
                       if j != k and modes[j] != "lost" and dp[k, j] <= reach]
                    + [at_d + int(d) for d in np.flatnonzero(dd[k] <= reach)])

        return NeighbourTable(n, table, rows)

    def _advance(self, t: float, P: np.ndarray, LP: np.ndarray, LV: np.ndarray,
                 ok: np.ndarray) -> None:
        nb = self._neighbours(P) if self.avoidance is not None else None
        try:
            v, w = self.ctrl.step(t, P, self.vel, LP, LV, ok, nb)
            self.failed = False
        except Exception as exc:  # noqa: BLE001 - a law that fails must not end the process
            self._step_failed(exc)
            v = w = np.zeros(len(self.members))
        self.world.step(v, w, self.dt)
        vel = np.empty((len(v), 2))
        vel[:, 0], vel[:, 1] = v, w  # (np.column_stack: a dispatcher and copies, per step)
        self.vel = vel

    def _step_failed(self, exc: Exception) -> None:
        # Commands are checked before they are taken, so this is a bug, not bad input:
        # hold still (the pose says "hold"), say so loudly and count it in the stats,
        # and try again next step - the coordinator and the followers still hear us.
        self.failed = True
        if self.shared.drop("step_failed"):
            log.error("host %s: its control step failed (%d so far); holding still",
                      self.members[0].id, self.shared.dropped["step_failed"], exc_info=exc)

    def _advance1(self, lead: LeaderState | None) -> bool:
        """:meth:`_advance` of a :attr:`lone` host in Python floats (the law's and the
        body's one-robot paths, ``FleetController.step1`` and ``World.step1``): the same
        numbers without numpy, whose calls a robot process pays for with cold caches
        every step (30 processes on 2 cores), more than for the maths. ``lead``: the
        robot's :meth:`_leader_state`. False, with nothing changed, where the general
        path is needed (``step1`` says when)."""
        try:
            out = self.ctrl.step1(self.t, self.world.pose1(), self.vel.item(0),
                                  None if lead is None else lead[:4])
            if out is None:
                return False
            self.failed = False
        except Exception as exc:  # noqa: BLE001 - as in _advance
            self._step_failed(exc)
            out = (0.0, 0.0)
        self.world.step1(out[0], out[1], self.dt)
        self.vel[0] = out
        return True

    def _step(self, P: np.ndarray | None, want: int | None, now: float | None,
              blank: LeaderInputs | None = None) -> bool:
        """One control and body step of every hosted robot, at :attr:`t`, on the leader
        poses of step ``want`` (lockstep) or of ``now`` (real time). ``P``: the poses
        now, if made already (with ``blank``, its :meth:`_blank_inputs`). True if the
        first robot's leader state was there to use."""
        lead: LeaderState | None | _Unasked = _Unasked.UNASKED
        if self.lone:
            lead = self._leader_state(self.members[0], want, now)
            if self._advance1(lead):
                return lead is not None
        if P is None:
            P, blank = self.world.poses(), None
        LP, LV, ok = self._inputs(P, want, now, blank, lead)
        self._advance(self.t, P, LP, LV, ok)
        return bool(ok[0])

    # ----------------------------------------------------------------- loops
    def run(self, stop: threading.Event | None = None) -> None:
        stop = stop or self.stopped
        log.info("robot %s of fleet %r: %s clock, %s", ",".join(m.id for m in self.members),
                 self.fleet, self.clock, "stepping on the coordinator's ticks"
                 if self.clock == "lockstep" else f"stepping at {self.rate:g} Hz")
        try:
            self.publish()
            if self.clock == "lockstep":
                self._run_lockstep(stop)
            else:
                self._run_realtime(stop)
        except zenoh.ZError as exc:
            # The session went away (closed, or cut off): nothing left to drive.
            log.warning("host %s stops: %s", self.members[0].id, exc)
        finally:
            self.stopped.set()

    def _wait(self, pred: Any, stop: threading.Event, limit: float) -> dict[str, Any] | None:
        """Drain the inbox and the mail until ``pred()``; a clock tick that arrives is
        returned."""
        end = time.monotonic() + limit
        self.wake_on_mail = True
        try:
            while not stop.is_set():
                self._read_mail()
                if pred():
                    return None
                left = end - time.monotonic()
                if left <= 0:
                    return None
                try:
                    item = self.inbox.get(timeout=min(left, 0.2))
                except queue.Empty:
                    continue
                tick = self._handle(*item)
                if tick is not None:
                    return tick
            return None
        finally:
            self.wake_on_mail = False

    def _run_lockstep(self, stop: threading.Event) -> None:
        backlog: list[dict[str, Any]] = []
        last_pub, gap = time.monotonic(), REPUBLISH[0]
        while not stop.is_set():
            tick: dict[str, Any] | None
            if backlog:
                tick = backlog.pop(0)
            else:
                try:
                    item = self.inbox.get(timeout=0.2)
                except queue.Empty:
                    self._read_mail()  # (no ticks for a while: keep the mail short)
                    # Before the first tick, say where we are until the coordinator hears,
                    # less and less often (a run paused at step 0 would fill its log with
                    # them; a coordinator that comes late asks for our pose).
                    if self.seq == 0 and time.monotonic() - last_pub > gap:
                        self.publish()
                        last_pub, gap = time.monotonic(), min(2.0 * gap, REPUBLISH[1])
                    continue
                tick = self._handle(*item)
                if tick is None:
                    continue
            if tick.get("stop"):
                break
            k = tick["step"]
            if k > self.seq + 1 and not self._coordinator_at(k):
                # A jump ahead (a robot joining a run under way, or back from a hang)
                # only when the coordinator says it is there: one forged tick must not
                # carry the fleet off its clock for good.
                self._drop(None, "clock_unverified", f"at seq {self.seq} got tick {k}, "
                           "and the coordinator does not say it is at that step")
                continue
            if self.seq == 0 and k > 1 and not self.started_lockstep:
                # Joined a run in progress: our pose now is our pose of step k-1.
                self.seq = k - 1
            self.started_lockstep = True
            if k != self.seq + 1:
                self._drop(None, "clock_out_of_step", f"at seq {self.seq} got tick {k}")
                if k <= self.seq:
                    continue
            if abs(tick["dt"] - self.dt) > 1e-12:
                log.error("host %s: clock dt %s differs from its own %s", self.members[0].id,
                          tick["dt"], self.dt)
                self.dt = tick["dt"]
                self.ctrl.dt = tick["dt"]
            self.t = tick["t"]
            changed = tick.get("changed", {})
            P = None if self.lone else self.world.poses()
            for m in self.members:
                if m.id in changed:
                    ver = changed[m.id]
                    nxt = self._wait(lambda m=m, v=ver: bool(m.cmds) and max(m.cmds) >= v,
                                     stop, 10.0)
                    if nxt is not None:
                        backlog.append(nxt)
                    self._take_cmd(m, ver)
            self._take_relayed(tick.get("poses", {}))  # (after the commands: new leaders)
            want = k - 1
            for tr in list(self.leaders.values()):
                for _ in range(20):  # ask again now and then: a pose may predate our subscription
                    nxt = self._wait(lambda tr=tr, w=want: w in tr.poses, stop, 0.5)
                    if nxt is not None:
                        backlog.append(nxt)
                    if want in tr.poses or stop.is_set():
                        break
                    self._fetch_history(tr)
            self._read_mail()
            if self.avoidance is not None:
                nxt = self._neighbours_of(want, stop)
                if nxt is not None:
                    backlog.append(nxt)
            self._step(P, want, None)
            self.seq = k
            self.t = k * self.dt
            self.publish()

    def _neighbours_of(self, want: int, stop: threading.Event) -> dict[str, Any] | None:
        """Lockstep: the outside robots as of step ``want`` (the step before this one)
        in :attr:`others`, as the engine sees them; a clock tick that arrives meanwhile
        is returned.

        Each robot heard from at step ``want - 1`` has published ``want`` too (the tick
        came after the coordinator had it): it is waited for, 1 s at most. One that has
        not come by then has left (its process ended; the coordinator does not wait for
        it): it is forgotten until it speaks again. (A robot removed from the formation
        has not left: it still steps, and stands where it stopped, as in the engine.)
        At the first tick every robot's recent poses are asked for (the fleet's
        history get): one said before our subscription was known would be missing.
        """
        if not self.others_fetched:
            self.others_fetched = True
            self._fetch_others()
        self._read_mail()
        due = [r for r, st in self.others_steps.items() if want - 1 in st and want not in st]
        nxt = None
        if due:
            self.wake_on_others = True
            try:
                nxt = self._wait(lambda: all(want in self.others_steps[r] for r in due),
                                 stop, 1.0)
            finally:
                self.wake_on_others = False
            if nxt is None and not stop.is_set():  # (a tick ends the wait early: not gone)
                for rid in [r for r in due if want not in self.others_steps[r]]:
                    del self.others_steps[rid]
        frame = {}
        for rid, st in self.others_steps.items():
            at = [q for q in st if q <= want]
            if at:
                frame[rid] = st[max(at)]
        self.others = frame
        return nxt

    def _fetch_others(self) -> None:
        """File every outside robot's recent poses (a history get on the fleet's pose
        keys)."""
        try:
            got, bad = recent_poses_by_key(self.session, keys.all_poses(self.fleet), 2.0)
        except zenoh.ZError as exc:
            self._drop(None, "history", exc)
            return
        for why in bad:
            self._drop(None, "history", why)
        for key, data in got:
            self._handle("other", key, data)

    def _run_realtime(self, stop: threading.Event) -> None:
        """Step at ``rate``. A lone follower (one robot in the process, led from outside)
        steps as soon as a fresh leader pose arrives (so a pose is used within a
        hand-off of its arrival and a chain settles in one period), its own timer
        stepping it only when none comes (0.5 period late at most). A root, and a host
        of several robots, keep a drift-free schedule of their own: hosts that lead
        each other must not pull each other's rate up. A step later than one period
        is counted."""
        period = 1.0 / self.rate
        self.dt = period
        self.ctrl.dt = period
        t0 = time.monotonic()
        nxt = t0
        last_step = -math.inf
        used = -1  # seq of the leader pose the last step used (a lone follower)
        lone = self.members[0] if len(self.members) == 1 else None

        def lone_leader() -> Leader | None:
            # A lone follower's remote leader (its trigger), None for anyone else.
            return None if lone is None or lone.leader is None else self.leaders.get(lone.leader)

        def fresh(tr: Leader | None) -> bool:
            return tr is not None and tr.latest is not None and tr.latest[0]["seq"] != used
        get, get_nowait = self.inbox.get, self.inbox.get_nowait
        warned_ticks = False

        def prepare() -> tuple[np.ndarray | None, LeaderInputs | None]:
            # What a step needs that no message changes (our bodies move only when we
            # step them), made while we wait and not after the pose we wait for. (A
            # lone robot's float path needs neither.)
            if self.lone:
                return None, None
            P = self.world.poses()
            return P, self._blank_inputs(P)
        P, blank = prepare()
        while not stop.is_set():
            # Only a lone follower's step waits for a pose; anyone else reads the mail
            # when its timer is due. (Leaders change only when a step takes a command.)
            tr = lone_leader()
            self.wake_on_mail = tr is not None
            if self.mail:
                self._read_mail()  # (what came while we stepped: no wake-up was asked for it)
            before = None if tr is None else tr.latest
            ready = fresh(tr) and time.monotonic() - last_step >= 0.5 * period
            timeout = 0.0 if ready else max(0.0, nxt - time.monotonic())
            while True:
                try:
                    item = get(timeout=timeout) if timeout > 0 else get_nowait()
                except queue.Empty:
                    break
                timeout = 0.0
                tick = self._handle(*item)
                if tick is not None and tick.get("stop"):
                    return
                if tick is not None and not warned_ticks:
                    # Ticks come from a lockstep coordinator, which waits for us to step
                    # on them: say so (it leaves us out of its formation too).
                    warned_ticks = True
                    log.error("robot %s runs on its own real-time clock but the "
                              "coordinator ticks (lockstep): start it with --clock lockstep",
                              self.members[0].id)
                if time.monotonic() >= nxt:
                    break  # a step is due: what keeps coming (a storm) waits for after it
                if item[0] == "mail" and tr is not None and tr.latest is not before:
                    break  # the pose we waited for: step on it now, the rest waits
            if self.mail:
                self._read_mail()
            now = time.monotonic()
            # A pose that came too soon after the last step does not trigger one (its
            # leader's next, or the timer, does): under load poses bunch, and stepping
            # on each would step followers faster than their leader.
            trigger = tr is not None and fresh(tr) and (ready or tr.latest is not before)
            if not (now >= nxt or (trigger and now - last_step >= 0.5 * period)):
                continue
            if now - nxt > period:
                self.late += 1
            for m in self.members:
                self._take_cmd(m, None)
            self.t = now - t0
            tr = lone_leader()
            if self._step(P, None, now, blank) and tr is not None and tr.latest is not None:
                used = tr.latest[0]["seq"]
            self.seq += 1
            self.publish()
            P, blank = prepare()
            last_step = now
            if lone_leader() is not None:
                # Led: the leader's next pose should trigger the next step; the timer
                # only covers a pose that does not come.
                nxt = now + 1.5 * period
            else:
                nxt += period
                if nxt < now - period:
                    nxt = now  # fell far behind (a stop, a stall): start again from now

    def close(self) -> None:
        for d in self._decls:
            d.undeclare()
        for tr in self.leaders.values():
            tr.unlisten()
        self.leaders.clear()
        for tok in self.tokens:
            tok.undeclare()
        for m in self.members:
            m.pub.undeclare()


def main(config: zenoh.Config, *, fleet: str, specs: Sequence[RobotSpec], dt: float = 0.05,
         clock: str = "lockstep", rate: float = 20.0, timeout: float = 0.5,
         mode: str = "kinematic", substeps: int = 4, avoidance: AvoidanceParams | None = None,
         circles: Any = None, segments: Any = None,
         stop: threading.Event | None = None) -> int:
    """Run robots until the coordinator says stop (or ``stop`` is set).

    One spec: one robot, the process is the component. Several: one :class:`Host`
    steps them together on one session, each still its own component on the wire.
    """
    stop = stop or threading.Event()
    trace = os.environ.get("FORMATION_TRACE")  # benchmarks: publish/use times to a file
    events: list[tuple[str, int, int]] = []
    with zenoh.open(config) as session:
        try:
            host = Host(session, fleet, specs, dt=dt, clock=clock, rate=rate, timeout=timeout,
                        mode=mode, substeps=substeps, avoidance=avoidance, circles=circles,
                        segments=segments,
                        tracer=(lambda *e: events.append(e)) if trace else None)
        except RobotIdInUse as exc:
            print(f"formation robot: {exc}", file=sys.stderr)
            return 2
        try:
            host.run(stop)
        finally:
            stop.set()
            host.close()
            if trace:
                with open(trace, "w") as fh:
                    fh.writelines(f"{k} {q} {ns}\n" for k, q, ns in events)
    return 0
