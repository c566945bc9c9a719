"""Real Zenoh sessions for service tests (a router and its clients): multicast off, loopback, a
free port per test."""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
import zenoh

from formation_lib.commands import Command
from formation_lib.scenario import Scenario
from formation_lib.spec import RobotSpec
from services import keys
from services.config import CoordinatorConfig, RobotConfig
from services.coordinator import Coordinator
from services.messages import encode_pose, pack
from services.procs import free_port
from services.robot import Counters, Host
from services.zconf import zenoh_config


def robot_config(kw: dict[str, Any]) -> tuple[RobotConfig, dict[str, Any]]:
    """``kw`` split into a :class:`RobotConfig` of its fields and the rest."""
    fields = {f.name for f in dataclasses.fields(RobotConfig)}
    return (RobotConfig(**{k: v for k, v in kw.items() if k in fields}),
            {k: v for k, v in kw.items() if k not in fields})


class RobotNode(Host):
    """A host of one robot (the process is the component): the one-robot view the
    runtime tests read (a product process hosts any number: :class:`Host`)."""

    def __init__(self, session: zenoh.Session, fleet: str, spec: RobotSpec,
                 config: RobotConfig | None = None, **kwargs: Any) -> None:
        # (A test's RobotConfig fields may come among the Host options.)
        if config is None:
            config, kwargs = robot_config(kwargs)
        super().__init__(session, fleet, [spec], config, **kwargs)
        self.spec = spec
        self.id = spec.id

    @property
    def cmd(self) -> Command | None:
        return self.members[0].cmd

    @property
    def counters(self) -> Counters:
        """Everything this robot dropped, by reason."""
        return self.counters_of(self.members[0])

    def pose(self) -> np.ndarray:
        return self.world.poses()[0]


def joins(coord: Coordinator, rid: str, pose: tuple[float, float, float] | None = (0.0, 0.0, 0.0),
          **stats: Any) -> None:
    """Robot ``rid``'s token comes to ``coord`` (its inbox), then its first pose (none with
    ``pose=None``: the coordinator attaches no robot it has not heard from), then its
    stats' answer: one with ``stats`` (``radius=0.6, v_max=1.0``, say), none without (no
    robot answered)."""
    coord.inbox.put(("alive", (keys.alive(coord.fleet, rid), True)))
    if pose is not None:
        coord.inbox.put(("pose", (keys.pose(coord.fleet, rid),
                                  encode_pose(rid, 0, 0.0, pose, 0.0, 0.0, "hold"),
                                  time.monotonic())))
    coord.inbox.put(("clock_of", (rid, [pack({"id": rid, **stats})] if stats else [])))


def until(what: Callable[[], Any], why: str, timeout: float = 30.0) -> None:
    """Wait until ``what()`` is true, failing with ``why`` after ``timeout`` s: for state a
    thread of the test moves on its own (a robot's seq, the graph), with no event to wait on."""
    deadline = time.monotonic() + timeout
    while not what():
        assert time.monotonic() < deadline, f"timed out ({timeout} s): {why}"
        time.sleep(0.01)


def finish_logging(logger: Any, lstop: threading.Event, thread: threading.Thread,
                   fleet_name: str, published: dict[str, int], deadline: float) -> None:
    """Stop a test's logger thread once it has every pose the robots published (robot
    -> its last seq), and close its file."""
    while not all(logger.log.counts.get(keys.pose(fleet_name, r), 0) >= s + 1
                  for r, s in published.items()):
        assert time.monotonic() < deadline, "the logger missed poses"
        lstop.wait(0.01)
    lstop.set()
    thread.join(timeout=10)
    logger.close()


class Hub:
    """A router session every other session connects to as a client: the star the
    runtime uses (the demo, compose and the bench run every service as a client of a
    router). A peer's open may wait out scouting/delay (0.5 s) for peers it heard of
    through the router and cannot reach; a client's does not. The tests that run a
    service in peer mode say so."""

    def __init__(self) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.session = zenoh.open(zenoh_config("router", listen=[self.endpoint]))
        self.sessions: list[zenoh.Session] = [self.session]

    def open(self) -> zenoh.Session:
        s = zenoh.open(zenoh_config("client", connect=[self.endpoint]))
        self.sessions.append(s)
        return s

    def close(self) -> None:
        for s in reversed(self.sessions):
            s.close()


@contextmanager
def hub() -> Iterator[Hub]:
    h = Hub()
    try:
        yield h
    finally:
        h.close()


class Hosted:
    """One robot of a :class:`~services.robot.Host`, seen like a :class:`RobotNode`."""

    def __init__(self, host: Host, k: int) -> None:
        self.host, self.k, self.id = host, k, host.members[k].id

    @property
    def seq(self) -> int:
        return self.host.seq

    @property
    def cmd(self) -> Any:
        return self.host.members[self.k].cmd

    @property
    def counters(self) -> Any:
        return self.host.counters_of(self.host.members[self.k])

    def pose(self) -> Any:
        return self.host.poses()[self.k]


@contextmanager
def fleet(h: Hub, scenario: Scenario, fleet_name: str, hosts: int = 0,
          robot_kw: dict[str, Any] | None = None, robots: Sequence[RobotSpec] | None = None,
          **coord_kw: Any) -> Iterator[tuple[Coordinator, list[Any], threading.Event]]:
    """A coordinator (caller runs it) and one thread per robot, each with its own session;
    with ``hosts``: the robots dealt out round-robin over that many hosts (a thread and a
    session each), so that leaders and followers sit in different hosts. ``robots``: the
    robots' processes started with these specs instead of the scenario's. ``robot_kw``
    and ``coord_kw``: :class:`RobotConfig` and :class:`CoordinatorConfig` fields (and,
    for the robots, :class:`Host` options; for the coordinator, ``ros2``)."""
    stop = threading.Event()
    su = scenario.setup
    specs = su.robots if robots is None else tuple(robots)
    config, rest = robot_config({"dt": su.dt, "mode": su.mode, "substeps": su.substeps,
                                 **(robot_kw or {})})
    kw: dict[str, Any] = {"config": config, "avoidance": su.avoidance,
                          "circles": su.circles, "segments": su.segments, **rest}
    runners: list[Any] = []
    nodes: list[Any] = []
    if hosts:
        groups = [specs[g::hosts] for g in range(hosts)]
        for g in groups:
            host = Host(h.open(), fleet_name, g, **kw)
            runners.append(host)
            nodes += [Hosted(host, k) for k in range(len(g))]
        order = {r.id: i for i, r in enumerate(specs)}
        nodes.sort(key=lambda n: order[n.id])
    else:
        for spec in specs:
            node = RobotNode(h.open(), fleet_name, spec, **kw)
            runners.append(node)
            nodes.append(node)
    threads = [threading.Thread(target=r.run, args=(stop,), daemon=True) for r in runners]
    ros2 = coord_kw.pop("ros2", None)  # (a Coordinator option, not a config field)
    coord = Coordinator(h.open(), fleet_name, scenario, CoordinatorConfig(**coord_kw),
                        ros2=ros2)
    for th in threads:
        th.start()
    try:
        yield coord, nodes, stop
    finally:
        stop.set()
        for th in threads:
            th.join(timeout=5)
        for r in runners:
            r.close()
        coord.close()


@contextmanager
def open_run(h: Hub, coord: Coordinator, steps: int = 100000
             ) -> Iterator[tuple[Callable[..., RobotNode], threading.Event, threading.Thread]]:
    """``coord`` run for ``steps`` in a thread, and ``start(spec, **robot_kw)``: a robot
    that joins it, on its own session and thread. On leaving, everything is stopped and
    closed, the coordinator too."""
    stop = threading.Event()
    ct = threading.Thread(target=coord.run, args=(stop, steps), daemon=True)
    ct.start()
    runners: list[tuple[RobotNode, threading.Thread]] = []

    def start(spec: RobotSpec, **robot_kw: Any) -> RobotNode:
        node = RobotNode(h.open(), coord.fleet, spec, **robot_kw)
        th = threading.Thread(target=node.run, args=(stop,), daemon=True)
        runners.append((node, th))
        th.start()
        return node
    try:
        yield start, stop, ct
    finally:
        stop.set()
        ct.join(timeout=10)
        for _, th in runners:
            th.join(timeout=5)
        for node, _ in runners:
            node.close()
        coord.close()
