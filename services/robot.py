"""``formation robot``: one robot, its own OS process, its own pymunk body.

It holds a liveliness token, follows its ``cmd`` key, listens to its leader's
pose key and publishes its pose every step. In lockstep it steps on each clock
tick k once it holds its leader's pose of step k-1 (so a lockstep run equals
the in-process engine); in real time it steps on its own timer and uses its
leader's latest pose extrapolated to now, braking to ``hold``/``lost`` when that
pose is older than a timeout. Zenoh callbacks only queue what arrives; all work
happens in this process's own loop.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from formation_lib.avoidance import AvoidanceParams, make_neighbours, obstacle_discs
from formation_lib.body import BodyParams, World
from formation_lib.commands import Command, same_task
from formation_lib.controller import FleetController
from formation_lib.kinematics import unicycle_step
from formation_lib.spec import RobotSpec

from . import keys
from .messages import (
    MessageError,
    decode_clock,
    decode_cmd,
    decode_pose,
    encode_pose,
    pack,
    recent_poses,
)

__all__ = ["RobotNode", "main"]

log = logging.getLogger("formation.robot")

#: Poses a robot keeps for a follower that starts following it late.
HISTORY = 16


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


class RobotNode:
    """The robot's state and loop (the process's ``main`` wraps it in a session).

    Parameters
    ----------
    session : zenoh.Session
    fleet : str
    spec : RobotSpec
    dt : float
        Step, s (lockstep ticks carry their own and must agree).
    clock : {"lockstep", "realtime"}
    rate : float
        Real-time step rate, Hz.
    timeout : float
        Real time: a leader pose older than this is lost, s.
    mode : {"kinematic", "dynamic"}
        pymunk body mode.
    """

    def __init__(self, session: zenoh.Session, fleet: str, spec: RobotSpec, *, dt: float = 0.05,
                 clock: str = "lockstep", rate: float = 20.0, timeout: float = 0.5,
                 mode: str = "kinematic", substeps: int = 4,
                 avoidance: AvoidanceParams | None = None, circles: Any = None,
                 segments: Any = None) -> None:
        self.session = session
        self.fleet = fleet
        self.spec = spec
        self.id = spec.id
        self.dt = dt
        self.clock = clock
        self.rate = rate
        self.timeout = timeout
        self.world = World([spec.pose], BodyParams(radius=spec.radius, mass=spec.mass),
                           mode=mode, substeps=substeps, circles=circles, segments=segments)
        self.ctrl = FleetController(1, spec.tracker, dt, radius=spec.radius, avoidance=avoidance)
        self.avoidance = avoidance
        self.discs = obstacle_discs(np.zeros((0, 3)) if circles is None else circles,
                                    np.zeros((0, 5)) if segments is None else segments)
        self.others: dict[str, dict[str, Any]] = {}  # neighbours' latest poses
        self.vel = np.zeros((1, 2))
        self.seq = 0
        self.t = 0.0
        self.counters = Counters()
        self.inbox: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self.cmd: Command | None = None
        self.applied = 0  # commands taken (a re-sent copy of the current one is not)
        self.late = 0  # real time: steps taken more than one period after they were due
        # (event, seq, monotonic ns) of publishes and leader-pose uses, for the benchmarks.
        self.trace: list[tuple[str, int, int]] | None = None
        self.cmds: dict[int, Command] = {}  # received, by version, not yet applied
        self.leader_poses: dict[int, dict[str, Any]] = {}
        self.leader_latest: tuple[dict[str, Any], float] | None = None
        self._leader_sub: Any = None
        self._leader_id: str | None = None
        self.stopped = threading.Event()
        self.started_lockstep = False
        # express: a pose is small and wanted now; do not wait to batch it. In lockstep
        # a lost pose stalls everyone, so block rather than drop under congestion; in
        # real time a late pose is worth less than the next one, so drop.
        cc = (zenoh.CongestionControl.BLOCK if clock == "lockstep"
              else zenoh.CongestionControl.DROP)
        self.pub = session.declare_publisher(keys.pose(fleet, self.id), express=True,
                                             congestion_control=cc)
        self.history: deque[bytes] = deque(maxlen=HISTORY)
        self._history_q = session.declare_queryable(keys.pose(fleet, self.id),
                                                    self._answer_history)
        self._stats_q = session.declare_queryable(keys.stats(fleet, self.id), self._answer_stats)
        self._subs = [
            session.declare_subscriber(keys.cmd(fleet, self.id),
                                       lambda s: self.inbox.put(("cmd", s.payload.to_bytes()))),
            session.declare_subscriber(keys.clock(fleet),
                                       lambda s: self.inbox.put(("clock", s.payload.to_bytes()))),
        ]
        if avoidance is not None:
            # The collision cone needs the neighbours: every robot's pose, ours excepted.
            self._subs.append(session.declare_subscriber(
                keys.all_poses(fleet), lambda s: self.inbox.put(
                    ("other", (str(s.key_expr), s.payload.to_bytes())))))
        # Last: declarations travel in order, so once the coordinator sees this token our
        # cmd and clock subscriptions are known too and no tick is sent past us.
        self.token = session.liveliness().declare_token(keys.alive(fleet, self.id))

    # ----------------------------------------------------------------- wiring
    def _follow_key(self, leader: str | None) -> None:
        if leader == self._leader_id:
            return
        if self._leader_sub is not None:
            self._leader_sub.undeclare()
            self._leader_sub = None
        self._leader_id = leader
        self.leader_poses.clear()
        self.leader_latest = None
        if leader is not None:
            key = keys.pose(self.fleet, leader)
            self._leader_sub = self.session.declare_subscriber(
                key, lambda s: self.inbox.put(("lpose", s.payload.to_bytes())))
            self._fetch_history()

    def pose(self) -> np.ndarray:
        return self.world.poses()[0]

    def mode_name(self) -> str:
        return self.ctrl.modes[0]

    def publish(self) -> None:
        data = encode_pose(self.id, self.seq, self.t, self.pose(), self.vel[0, 0],
                           self.vel[0, 1], self.mode_name())
        self.history.append(data)
        if self.trace is not None:
            self.trace.append(("pub", self.seq, time.monotonic_ns()))
        self.pub.put(data)

    def _answer_history(self, query: zenoh.Query) -> None:
        # A follower that starts following us mid-run asks for the poses it missed.
        with query:
            query.reply(query.key_expr, pack(list(self.history)))

    def stats(self) -> dict[str, Any]:
        """What this robot dropped, by reason, its step and its command's version."""
        return {"id": self.id, "seq": self.seq, "t": self.t, "mode": self.mode_name(),
                "version": None if self.cmd is None else self.cmd.version,
                "applied": self.applied, "late": self.late,
                "leader": self._leader_id, "dropped": dict(self.counters.dropped)}

    def _answer_stats(self, query: zenoh.Query) -> None:
        with query:
            query.reply(query.key_expr, pack(self.stats()))

    def _fetch_history(self) -> None:
        if self._leader_id is None:
            return
        log.info("robot %s asks %s for its recent poses (at seq %d)", self.id, self._leader_id,
                 self.seq)
        try:
            for data in recent_poses(self.session, keys.pose(self.fleet, self._leader_id), 2.0):
                self._handle("lpose", data)
        except (MessageError, zenoh.ZError) as exc:
            self.counters.drop("history")
            log.warning("robot %s could not fetch %s's poses: %s", self.id, self._leader_id, exc)

    # ----------------------------------------------------------------- inbox
    def _handle(self, kind: str, data: bytes) -> dict[str, Any] | None:
        """Decode one queued message; returns a clock tick, files the rest."""
        try:
            if kind == "cmd":
                cmd = decode_cmd(data)
                self.cmds[cmd.version] = cmd
            elif kind == "lpose":
                msg = decode_pose(data, expect_id=self._leader_id)
                if msg["seq"] in self.leader_poses:
                    return None  # a duplicate (history we also got live): nothing new
                if self.leader_latest is not None and msg["seq"] < self.leader_latest[0]["seq"]:
                    # Older than the newest: history that fills a gap is kept, a pose that
                    # is too old to be needed (seq going back) is dropped and counted.
                    if msg["seq"] >= self.seq - 1:
                        self.leader_poses[msg["seq"]] = msg
                    else:
                        self.counters.drop("out_of_order")
                    return None
                self.leader_poses[msg["seq"]] = msg
                self.leader_latest = (msg, time.monotonic())
                for s in [s for s in self.leader_poses if s < msg["seq"] - 50]:
                    del self.leader_poses[s]
            elif kind == "clock":
                return decode_clock(data)
            elif kind == "other":
                key, raw = data  # type: ignore[misc]
                rid = keys.robot_of(key)
                if rid is None or rid == self.id:
                    return None
                msg = decode_pose(raw, expect_id=rid)
                old = self.others.get(rid)
                if old is None or msg["seq"] >= old["seq"]:
                    self.others[rid] = msg
        except MessageError as exc:
            if self.counters.drop(kind):
                log.warning("robot %s dropped a %s message (%d so far): %s", self.id, kind,
                            self.counters.dropped[kind], exc)
        return None

    def _take_cmd(self, version: int | None) -> None:
        """Apply the newest received command (at least ``version`` if given)."""
        if not self.cmds:
            return
        v = max(self.cmds)
        if version is not None and v < version:
            return
        cmd = self.cmds.pop(v)
        self.cmds = {k: c for k, c in self.cmds.items() if k > v}
        if same_task(self.cmd, cmd):
            # Sent again (a restarted coordinator) or re-versioned: keep running it, do
            # not restart it (a restarted path would start over at its first waypoint).
            self.cmd = cmd
            return
        try:
            self.ctrl.set_command(0, cmd, self.pose(), self.t)
        except ValueError as exc:
            self.counters.drop("cmd")
            log.warning("robot %s refused a command: %s", self.id, exc)
            return
        self.cmd = cmd
        self.applied += 1
        self._follow_key(cmd.leader if cmd.law == "follow" else None)

    def _advance(self, t: float, leader: dict[str, Any] | None, leader_pose: np.ndarray | None
                 ) -> None:
        P = self.pose()[None]
        ok = np.array([leader_pose is not None])
        LP = leader_pose[None] if leader_pose is not None else P
        LV = (np.array([[leader["v"], leader["omega"]]]) if leader is not None
              else np.zeros((1, 2)))
        nb = None
        if self.avoidance is not None:
            others = [m for m in self.others.values() if m["mode"] != "lost"]
            self.world.set_ghosts({f"ghost-{m['id']}": (m["x"], m["y"], m["theta"],
                                                        self.spec.radius) for m in others})
            Q = np.array([[m["x"], m["y"], m["theta"]] for m in others]).reshape(-1, 3)
            reach = float(self.ctrl.v_max[0]) * 2 * self.avoidance.horizon + 2
            near = np.hypot(*(Q[:, :2] - P[0, :2]).T) <= reach
            dnear = np.hypot(*(self.discs[:, :2] - P[0, :2]).T) <= reach
            nb = [make_neighbours(Q[near], np.array([m["v"] for m in others])[near]
                                  if others else np.zeros(0),
                                  np.full(int(near.sum()), self.spec.radius),
                                  self.discs[dnear])]
        v, w = self.ctrl.step(t, P, self.vel, LP, LV, ok, nb)
        self.world.step(v, w, self.dt)
        self.vel = np.column_stack([v, w])

    # ----------------------------------------------------------------- loops
    def run(self, stop: threading.Event | None = None) -> None:
        stop = stop or self.stopped
        try:
            self.publish()
            if self.clock == "lockstep":
                self._run_lockstep(stop)
            else:
                self._run_realtime(stop)
        except zenoh.ZError as exc:
            # The session went away (closed, or cut off): nothing left to drive.
            log.warning("robot %s stops: %s", self.id, exc)
            self.stopped.set()

    def _wait(self, pred: Any, stop: threading.Event, limit: float) -> dict[str, Any] | None:
        """Drain the inbox until ``pred()``; a clock tick that arrives is returned."""
        end = time.monotonic() + limit
        while not stop.is_set():
            if pred():
                return None
            left = end - time.monotonic()
            if left <= 0:
                return None
            try:
                kind, data = self.inbox.get(timeout=min(left, 0.2))
            except queue.Empty:
                continue
            tick = self._handle(kind, data)
            if tick is not None:
                return tick
        return None

    def _run_lockstep(self, stop: threading.Event) -> None:
        backlog: list[dict[str, Any]] = []
        last_pub = time.monotonic()
        while not stop.is_set():
            if backlog:
                tick = backlog.pop(0)
            else:
                try:
                    kind, data = self.inbox.get(timeout=0.2)
                except queue.Empty:
                    # Before the first tick, say where we are until the coordinator hears.
                    if self.seq == 0 and time.monotonic() - last_pub > 0.2:
                        self.publish()
                        last_pub = time.monotonic()
                    continue
                tick = self._handle(kind, data)
                if tick is None:
                    continue
            if tick.get("stop"):
                break
            k = tick["step"]
            if self.seq == 0 and k > 1 and not self.started_lockstep:
                # Joined a run in progress: our pose now is our pose of step k-1.
                self.seq = k - 1
            self.started_lockstep = True
            if k != self.seq + 1:
                log.warning("robot %s at seq %d got tick %d", self.id, self.seq, k)
                self.counters.drop("clock_out_of_step")
                if k <= self.seq:
                    continue
            if abs(tick["dt"] - self.dt) > 1e-12:
                log.error("robot %s: clock dt %s differs from its own %s", self.id, tick["dt"],
                          self.dt)
                self.dt = tick["dt"]
                self.ctrl.dt = tick["dt"]
            self.t = tick["t"]
            if self.id in tick.get("changed", {}):
                ver = tick["changed"][self.id]
                nxt = self._wait(lambda v=ver: bool(self.cmds) and max(self.cmds) >= v,
                                 stop, 10.0)
                if nxt is not None:
                    backlog.append(nxt)
                self._take_cmd(ver)
            leader = None
            if self._leader_id is not None:
                want = k - 1
                for _ in range(20):  # ask again now and then: a pose may predate our subscription
                    nxt = self._wait(lambda w=want: w in self.leader_poses, stop, 0.5)
                    if nxt is not None:
                        backlog.append(nxt)
                    if want in self.leader_poses or stop.is_set():
                        break
                    self._fetch_history()
                leader = self.leader_poses.get(want)
            lp = (np.array([leader["x"], leader["y"], leader["theta"]])
                  if leader is not None else None)
            self._advance(self.t, leader, lp)
            self.seq = k
            self.t = k * self.dt
            self.publish()

    def _run_realtime(self, stop: threading.Event) -> None:
        """Step at ``rate``. A follower steps as soon as a fresh leader pose arrives (so
        a pose is used within a hand-off of its arrival and a chain settles in one
        period), its own timer stepping it only when none comes (0.5 period late at
        most); a root steps on its timer. A step later than one period is counted."""
        period = 1.0 / self.rate
        self.dt = period
        self.ctrl.dt = period
        t0 = time.monotonic()
        nxt = t0
        last_step = -math.inf
        used = -1  # seq of the leader pose the last step used
        while not stop.is_set():
            fresh = False
            timeout = max(0.0, nxt - time.monotonic())
            while True:
                try:
                    kind, data = (self.inbox.get(timeout=timeout) if timeout > 0
                                  else self.inbox.get_nowait())
                except queue.Empty:
                    break
                timeout = 0.0
                tick = self._handle(kind, data)
                if tick is not None and tick.get("stop"):
                    return
                if kind == "lpose" and self.leader_latest is not None and \
                        self.leader_latest[0]["seq"] != used:
                    fresh = True
            now = time.monotonic()
            if not (now >= nxt or (fresh and now - last_step >= 0.5 * period)):
                continue
            if now - nxt > period:
                self.late += 1
            self._take_cmd(None)
            self.t = now - t0
            leader, lp = None, None
            if self.leader_latest is not None:
                msg, seen = self.leader_latest
                age = now - seen
                if age <= self.timeout:
                    leader = msg
                    used = msg["seq"]
                    if self.trace is not None:
                        self.trace.append(("use", msg["seq"], time.monotonic_ns()))
                    lp = unicycle_step([msg["x"], msg["y"], msg["theta"]], msg["v"],
                                       msg["omega"], age)
            self._advance(self.t, leader, lp)
            self.seq += 1
            self.publish()
            last_step = now
            if self._leader_id is not None:
                # Led: the leader's next pose should trigger the next step; the timer
                # only covers a pose that does not come.
                nxt = now + 1.5 * period
            else:
                nxt += period  # a root keeps its own drift-free schedule
                if nxt < now - period:
                    nxt = now  # fell far behind (a stop, a stall): start again from now

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        if self._leader_sub is not None:
            self._leader_sub.undeclare()
        self._history_q.undeclare()
        self._stats_q.undeclare()
        self.token.undeclare()
        self.pub.undeclare()


def main(config: zenoh.Config, *, fleet: str, specs: Sequence[RobotSpec], dt: float = 0.05,
         clock: str = "lockstep", rate: float = 20.0, timeout: float = 0.5,
         mode: str = "kinematic", avoidance: AvoidanceParams | None = None,
         circles: Any = None, segments: Any = None,
         stop: threading.Event | None = None) -> int:
    """Run robots until the coordinator says stop (or ``stop`` is set).

    One spec: one robot, the process is the component. Several: they share this
    process and one session (a thread each), each still its own component on the wire
    (own keys, own liveliness token) - for hundreds of robots on one machine, where a
    process per robot costs more in wake-ups and memory than the robots do.
    """
    stop = stop or threading.Event()
    trace = os.environ.get("FORMATION_TRACE")  # benchmarks: publish/use times to a file
    with zenoh.open(config) as session:
        nodes = [RobotNode(session, fleet, spec, dt=dt, clock=clock, rate=rate,
                           timeout=timeout, mode=mode, avoidance=avoidance, circles=circles,
                           segments=segments) for spec in specs]
        if trace and len(nodes) == 1:
            nodes[0].trace = []
        threads = [threading.Thread(target=n.run, args=(stop,), name=f"robot-{n.id}")
                   for n in nodes[1:]]
        try:
            for th in threads:
                th.start()
            nodes[0].run(stop)
            if len(nodes) > 1:
                # The coordinator's stop tick ends every node; a signal sets ``stop``.
                for th in threads:
                    while th.is_alive() and not stop.is_set():
                        th.join(0.2)
        finally:
            stop.set()
            for th in threads:
                th.join(10)
            for n in nodes:
                n.close()
            if trace and nodes[0].trace is not None:
                with open(trace, "w") as fh:
                    fh.writelines(f"{k} {q} {ns}\n" for k, q, ns in nodes[0].trace)
    return 0
