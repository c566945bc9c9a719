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
from typing import TYPE_CHECKING, Any

import numpy as np
import zenoh

from formation_lib.avoidance import AvoidanceParams
from formation_lib.body import BodyParams, World
from formation_lib.commands import Command, same_task
from formation_lib.controller import FleetController
from formation_lib.errors import FormationError, ParameterError
from formation_lib.ids import some_ids
from formation_lib.spec import RobotSpec
from formation_lib.stepper import FleetStepper, LeaderInputs, LeaderState, Outside
from formation_lib.warmup import needs_warming, warm_kernels

from . import keys
from .config import Clock, RobotConfig, Ros2Config
from .feed import Heard, LeaderFeed, NeighbourFeed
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

if TYPE_CHECKING:
    from .ros2.external import ExternalBody
    from .ros2.topics import RobotTopics

__all__ = ["Host", "RobotIdInUse", "main", "running_elsewhere"]

log = logging.getLogger("formation.robot")

#: Poses a robot keeps for a follower that starts following it late.
HISTORY = 16
#: Lockstep, before the first tick: a robot says where it is again after the first of
#: these (s), then twice as long each time, up to the second.
REPUBLISH = (0.2, 5.0)

#: Why an external robot refuses a lockstep clock.
EXTERNAL_REALTIME = (
    "an external robot cannot run on a lockstep clock: its body moves on its own time, "
    "so it cannot be stepped to the coordinator's ticks (run the fleet with --clock realtime)")

#: Traces an event of the first hosted robot: ``(event, seq or version, monotonic ns)``.
Tracer = Callable[[str, int, int], None]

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
    """A leader outside the host: its subscription and its :class:`LeaderFeed`, shared
    by every hosted robot that follows it (its poses decoded once)."""

    def __init__(self, rid: str, sub: Any, *, realtime: bool) -> None:
        self.id = rid
        self.sub = sub  # None while lockstep ticks relay its poses
        self.feed = LeaderFeed(rid, realtime=realtime)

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


class _HostLeaders:
    """A host's leaders for one step (a :class:`formation_lib.stepper.Leaders`): a
    hosted leader's state of step k-1 (what it publishes), a remote one's from its
    feed (:meth:`Host._leader_state`)."""

    def __init__(self, host: Host, want: int | None, now: float | None,
                 blank: LeaderInputs | None) -> None:
        self.host, self.want, self.now, self.blank = host, want, now, blank
        # The first robot's state once the float lane asked for it: a step the lane
        # hands over takes it again, not extrapolated (and traced) a second time.
        self.first: tuple[LeaderState | None] | None = None

    def one(self) -> LeaderState | None:
        h = self.host
        self.first = (h._leader_state(h.members[0], self.want, self.now),)
        return self.first[0]

    def arrays(self, P: np.ndarray, vel: np.ndarray) -> LeaderInputs:
        h = self.host
        LP, LV, ok = h._blank_inputs(P) if self.blank is None else self.blank
        for m in h.members:
            if m.leader is None:
                continue
            j = h.index.get(m.leader)
            if j is not None:
                LP[m.k], LV[m.k], ok[m.k] = P[j], vel[j], True
                continue
            lead = (self.first[0] if m.k == 0 and self.first is not None
                    else h._leader_state(m, self.want, self.now))
            if lead is not None:
                LP[m.k], LV[m.k], ok[m.k] = lead[:3], lead[3:], True
        return LP, LV, ok


class Host:
    """The robots of one process, their state and their loop (``main`` wraps it in a
    session).

    Parameters
    ----------
    session : zenoh.Session
    fleet : str
    specs : sequence of RobotSpec
        The hosted robots (distinct ids).
    config : RobotConfig
        Clock, step, rate, timeout and body mode (:class:`services.config.RobotConfig`).
    avoidance : AvoidanceParams, optional
        Collision-cone avoidance (None: off).
    circles, segments : array_like, optional
        The scenario's static obstacles.
    ros2 : Ros2Config, optional
        Also publish every hosted robot's pose and odometry as ROS 2 topics
        (:mod:`services.ros2.topics`; None: nothing ROS on the wire).
    external : bool
        The one hosted robot's body is elsewhere (:mod:`services.ros2.external`): its
        pose is its ROS 2 odometry and its steps go out as ``cmd_vel`` twists, on the
        ``ros2`` settings (the defaults if None). Real time only.
    tracer : callable, optional
        Called with ``(event, seq or command version, monotonic ns)`` for the first
        robot's publishes (``pub``), leader-pose arrivals and uses (``recv``, ``use``),
        commands received and taken (``cmd``, ``take``): what the benchmarks time. None
        (the default): nothing is traced.
    """

    def __init__(self, session: zenoh.Session, fleet: str, specs: Sequence[RobotSpec],
                 config: RobotConfig | None = None, *,
                 avoidance: AvoidanceParams | None = None, circles: Any = None,
                 segments: Any = None, ros2: Ros2Config | None = None,
                 external: bool = False, tracer: Tracer | None = None) -> None:
        config = RobotConfig() if config is None else config
        ids = [s.id for s in specs]
        if not ids or len(set(ids)) != len(ids):
            raise ParameterError(f"a host needs distinct robot ids, got {ids}")
        if external and (len(specs) != 1 or config.clock is not Clock.REALTIME):
            raise ParameterError(EXTERNAL_REALTIME if config.clock is not Clock.REALTIME
                                 else "an external robot runs alone in its process")
        taken = running_elsewhere(session, fleet, ids)
        if taken:
            # Two processes with one id would publish on one key: followers and the
            # coordinator would take the two bodies' poses, interleaved, for one robot.
            raise RobotIdInUse("robot id in use", [
                f"robot {r!r} is already running in fleet {fleet!r} (another process holds "
                "its liveliness token)" for r in taken])
        self.session = session
        self.fleet = fleet
        self.config = config
        self.dt = config.dt  # (a lockstep tick or the real-time rate may change it)
        self.clock = clock = config.clock
        self.rate = config.rate
        self.timeout = config.timeout
        dt = config.dt
        self.external: ExternalBody | None = None
        self.world: World | ExternalBody
        if external:
            from .ros2.external import ExternalBody  # (only then: no ROS code otherwise)

            self.world = self.external = ExternalBody(
                session, specs[0], ros2 or Ros2Config(), timeout=config.timeout,
                drop=lambda why, detail: self._drop(self.members[:1], why, detail))
        else:
            self.world = World([s.pose for s in specs],
                               [BodyParams(radius=s.radius, mass=s.mass) for s in specs],
                               mode=config.mode, substeps=config.substeps, circles=circles,
                               segments=segments)
        self.ctrl = FleetController(len(specs), [s.tracker for s in specs], dt,
                                    radius=[s.radius for s in specs], avoidance=avoidance)
        self.stepper = FleetStepper(self.ctrl, self.world, avoidance=avoidance,
                                    circles=circles, segments=segments,
                                    on_failure=self._step_failed)
        self.avoidance = avoidance
        self.index = {rid: k for k, rid in enumerate(ids)}
        self.near = NeighbourFeed(realtime=clock is Clock.REALTIME)  # robots outside the host
        self.wake_on_others = False
        self.others_fetched = False
        self.leaders: dict[str, Leader] = {}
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
        cc = (zenoh.CongestionControl.BLOCK if clock is Clock.LOCKSTEP
              else zenoh.CongestionControl.DROP)
        self.members = [Member(k, s, session.declare_publisher(
            keys.pose(fleet, s.id), express=False, congestion_control=cc))
            for k, s in enumerate(specs)]
        self.ros: RobotTopics | None = None
        if ros2 is not None and not external:  # (an external robot is on ROS already)
            from .ros2.topics import RobotTopics

            self.ros = RobotTopics(session, ids, ros2)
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
        cones, big = needs_warming(len(specs), avoidance=avoidance is not None)
        if cones or big:
            # Before the tokens: a kernel compiled at the first step (~20 s the first time
            # on a machine) would miss the coordinator's barrier and count as a hang.
            took = warm_kernels(cones=cones, step=big)
            log.info("host %s: kernels ready in %.1f s", some_ids(ids), took)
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
            old.feed.followers.discard(m.k)
            if not old.feed.followers:
                old.unlisten()
                del self.leaders[old.id]
        m.leader = leader
        if leader is None or leader in self.index:
            return  # none, or hosted here: its state is at hand
        tr = self.leaders.get(leader)
        new = tr is None
        if tr is None:
            tr = self.leaders[leader] = Leader(leader, self._subscribe(leader),
                                               realtime=self.clock is Clock.REALTIME)
        tr.feed.followers.add(m.k)  # before the history: what it drops counts against m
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

    @property
    def vel(self) -> np.ndarray:
        """``(N, 2)``: each hosted robot's ``(v, omega)`` over its last step."""
        return self.stepper.vel

    @property
    def lone(self) -> bool:
        """One robot, no collision cone, its body alone in a kinematic space: a robot
        process's usual case, which the stepper runs in Python floats."""
        return self.stepper.lone

    @property
    def failed(self) -> bool:
        """The last control step raised: the robots held still."""
        return self.stepper.failed

    @property
    def others(self) -> dict[str, dict[str, Any]]:
        """Robots outside the host as a step sees them: their latest poses (real time),
        or each as of the step before (lockstep)."""
        return self.near.latest

    @property
    def others_steps(self) -> dict[str, dict[int, dict[str, Any]]]:
        """Lockstep: each outside robot's last poses by seq."""
        return self.near.steps

    def modes(self) -> list[str]:
        """Each hosted robot's mode as it tells it: ``hold`` after a failed step,
        ``lost`` for an external robot without fresh odometry."""
        if self.external is not None and self.external.lost:
            return ["lost"]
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
        if self.ros is not None:
            self.ros.publish(P, V)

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
        return {"id": m.id, "clock": self.clock.value, "seq": self.seq, "t": self.t,
                "mode": self.modes()[m.k],
                "version": None if m.cmd is None else m.cmd.version,
                "applied": m.applied, "late": self.late, "leader": m.leader,
                "leader_via": via, "dropped": self.counters_of(m).dropped,
                "radius": m.spec.radius, "v_max": m.spec.tracker.v_max,
                "external": self.external is not None}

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
        return [self.members[k] for k in sorted(tr.feed.followers)]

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
            # (The clock is read only for history, which has no arrival time.)
            heard = tr.feed.take(msg, seen, time.monotonic() if seen is None else seen,
                                 self.seq)
            if heard is Heard.OUT_OF_ORDER:
                self._drop(self._followers(tr), "out_of_order", f"seq {msg['seq']}")
            elif heard is Heard.NEWEST and self.trace is not None and seen is not None:
                self.trace("recv", msg["seq"], int(seen * 1e9))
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
                self.near.take(rid, decode_pose(data, expect_id=rid), seen,
                               time.monotonic() if seen is None else seen)
        except MessageError as exc:
            self._drop([self.members[ref]] if kind == "cmd" else None, kind, exc)
        return None

    def _take_cmds(self, wants: Sequence[tuple[Member, int | None]]) -> None:
        """Apply each robot ``m``'s newest received command (at least ``version`` if
        given) for ``(m, version)`` of ``wants``, from their poses now (read only then:
        the world caches its poses until it steps). The commands go into the controller
        together: a host's approaches are planned in one call, not one each."""
        todo: list[tuple[Member, Command, int]] = []
        for m, version in wants:
            if not m.cmds:
                continue
            v = max(m.cmds)
            if version is not None and v < version:
                continue
            cmd = m.cmds.pop(v)
            m.cmds = {k: c for k, c in m.cmds.items() if k > v}
            if same_task(m.cmd, cmd):
                # Sent again (a restarted coordinator) or re-versioned: keep running it,
                # do not restart it (a restarted path would start over at its first
                # waypoint).
                m.cmd = cmd
                self._traced_take(m, v)
            else:
                todo.append((m, cmd, v))
        if not todo:
            return
        P = self.world.poses()
        taken = todo
        try:
            self.ctrl.set_commands([(m.k, cmd) for m, cmd, _ in todo], P, self.t)
        except ValueError:
            # One bad command refuses them all: take them one by one, refusing that one.
            taken = []
            for m, cmd, v in todo:
                try:
                    self.ctrl.set_command(m.k, cmd, P[m.k], self.t)
                except ValueError as exc:
                    self._drop([m], "cmd", f"refused: {exc}")
                    continue
                taken.append((m, cmd, v))
        for m, cmd, v in taken:
            m.cmd = cmd
            m.applied += 1
            self._follow(m, cmd.leader if cmd.law == "follow" else None)
            log.info("robot %s: command v%d: %s", m.id, cmd.version, _what(cmd))
            self._traced_take(m, v)

    def _traced_take(self, m: Member, v: int) -> None:
        if self.trace is not None and m.k == 0:
            self.trace("take", v, time.monotonic_ns())

    @staticmethod
    def _blank_inputs(P: np.ndarray) -> LeaderInputs:
        """A step's leader inputs before any leader is filled in: no leader anywhere."""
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
            return None if want is None else tr.feed.at(want)
        got = tr.feed.now(now, self.timeout)
        if got is None:
            return None
        if self.trace is not None and m.k == 0:
            self.trace("use", got[1], time.monotonic_ns())
        return got[0]

    def _outside(self) -> Outside:
        """The robots outside the host a step's collision cones see, also put in our
        space as ghosts (of the first robot's radius) so that contacts count."""
        if self.clock is Clock.REALTIME:
            self.near.forget_stale(time.monotonic(), self.timeout)
        seen = self.near.visible()
        self.world.set_ghosts({f"ghost-{m['id']}": (m["x"], m["y"], m["theta"],
                                                    self.members[0].spec.radius)
                               for m in seen})
        return self.near.outside(seen)

    def _step_failed(self, exc: Exception) -> None:
        # Commands are checked before they are taken, so this is a bug, not bad input:
        # the stepper holds the robots still (the pose says "hold"); say so loudly and
        # count it in the stats - the coordinator and the followers still hear us.
        if self.shared.drop("step_failed"):
            log.error("host %s: its control step failed (%d so far); holding still",
                      self.members[0].id, self.shared.dropped["step_failed"], exc_info=exc)

    def _step(self, P: np.ndarray | None, want: int | None, now: float | None,
              blank: LeaderInputs | None = None) -> bool:
        """One control and body step of every hosted robot, at :attr:`t`, on the leader
        poses of step ``want`` (lockstep) or of ``now`` (real time). ``P``: the poses
        now, if made already (with ``blank``, its :meth:`_blank_inputs`). True if the
        first robot's leader state was there to use."""
        outside = self._outside() if self.avoidance is not None else None
        return self.stepper.step(self.t, _HostLeaders(self, want, now, blank), P=P,
                                 outside=outside)

    # ----------------------------------------------------------------- loops
    def run(self, stop: threading.Event | None = None) -> None:
        stop = stop or self.stopped
        log.info("robot %s of fleet %r: %s clock, %s", some_ids([m.id for m in self.members]),
                 self.fleet, self.clock, "stepping on the coordinator's ticks"
                 if self.clock is Clock.LOCKSTEP else f"stepping at {self.rate:g} Hz")
        try:
            self.publish()
            if self.clock is Clock.LOCKSTEP:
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
            wants: list[tuple[Member, int | None]] = []
            for m in self.members:
                if m.id in changed:
                    ver = changed[m.id]
                    nxt = self._wait(lambda m=m, v=ver: bool(m.cmds) and max(m.cmds) >= v,
                                     stop, 10.0)
                    if nxt is not None:
                        backlog.append(nxt)
                    wants.append((m, ver))
            self._take_cmds(wants)
            self._take_relayed(tick.get("poses", {}))  # (after the commands: new leaders)
            want = k - 1
            for tr in list(self.leaders.values()):
                for _ in range(20):  # ask again now and then: a pose may predate our subscription
                    nxt = self._wait(lambda tr=tr, w=want: w in tr.feed.poses, stop, 0.5)
                    if nxt is not None:
                        backlog.append(nxt)
                    if want in tr.feed.poses or stop.is_set():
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
        near = self.near
        due = near.due(want)
        nxt = None
        if due:
            self.wake_on_others = True
            try:
                nxt = self._wait(lambda: all(near.has(r, want) for r in due), stop, 1.0)
            finally:
                self.wake_on_others = False
            if nxt is None and not stop.is_set():  # (a tick ends the wait early: not gone)
                for rid in [r for r in due if not near.has(r, want)]:
                    near.leave(rid)
        near.frame(want)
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
            latest = None if tr is None else tr.feed.latest
            return latest is not None and latest[0]["seq"] != used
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
            before = None if tr is None else tr.feed.latest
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
                if item[0] == "mail" and tr is not None and tr.feed.latest is not before:
                    break  # the pose we waited for: step on it now, the rest waits
            if self.mail:
                self._read_mail()
            now = time.monotonic()
            # A pose that came too soon after the last step does not trigger one (its
            # leader's next, or the timer, does): under load poses bunch, and stepping
            # on each would step followers faster than their leader.
            trigger = tr is not None and fresh(tr) and (ready or tr.feed.latest is not before)
            if not (now >= nxt or (trigger and now - last_step >= 0.5 * period)):
                continue
            if now - nxt > period:
                self.late += 1
            self._take_cmds([(m, None) for m in self.members])
            self.t = now - t0
            tr = lone_leader()
            if self._step(P, None, now, blank) and tr is not None and tr.feed.latest is not None:
                used = tr.feed.latest[0]["seq"]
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
        if self.external is not None:
            self.external.stop()
            self.external.close()
        if self.ros is not None:
            self.ros.close()


def main(config: zenoh.Config, *, fleet: str, specs: Sequence[RobotSpec],
         robot: RobotConfig | None = None, avoidance: AvoidanceParams | None = None,
         circles: Any = None, segments: Any = None, ros2: Ros2Config | None = None,
         external: bool = False, trace: str | os.PathLike[str] | None = None,
         stop: threading.Event | None = None) -> int:
    """Run robots until the coordinator says stop (or ``stop`` is set).

    One spec: one robot, the process is the component. Several: one :class:`Host`
    steps them together on one session, each still its own component on the wire.
    ``ros2``, ``external``: ROS 2 topics, and a body elsewhere (:class:`Host`).
    ``trace``: a file to write the first robot's timeline to when it ends (one
    ``event seq monotonic_ns`` line each, see :class:`Host`'s ``tracer``).
    """
    stop = stop or threading.Event()
    events: list[tuple[str, int, int]] = []
    with zenoh.open(config) as session:
        try:
            host = Host(session, fleet, specs, robot, avoidance=avoidance, circles=circles,
                        segments=segments, ros2=ros2, external=external,
                        tracer=(lambda *e: events.append(e)) if trace else None)
        except (FormationError, ParameterError) as exc:  # (RobotIdInUse among them)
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
