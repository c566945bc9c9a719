"""Real Zenoh peers for service tests: multicast off, loopback, a free port per test."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import zenoh

from formation_lib.scenario import Scenario
from services.coordinator import Coordinator
from services.procs import free_port
from services.robot import RobotNode
from services.zconf import zenoh_config


class Hub:
    """A router session every other session connects to (the star the runtime uses)."""

    def __init__(self) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.session = zenoh.open(zenoh_config("router", listen=[self.endpoint]))
        self.sessions: list[zenoh.Session] = [self.session]

    def open(self) -> zenoh.Session:
        s = zenoh.open(zenoh_config("peer", connect=[self.endpoint]))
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


@contextmanager
def fleet(h: Hub, scenario: Scenario, fleet_name: str, **coord_kw: Any) -> Iterator[
        tuple[Coordinator, list[RobotNode], threading.Event]]:
    """A coordinator (caller runs it) and one thread per robot, each with its own session."""
    stop = threading.Event()
    nodes = []
    threads = []
    for spec in scenario.setup.robots:
        node = RobotNode(h.open(), fleet_name, spec, dt=scenario.setup.dt,
                         mode=scenario.setup.mode, avoidance=scenario.setup.avoidance,
                         circles=scenario.setup.circles, segments=scenario.setup.segments)
        nodes.append(node)
        th = threading.Thread(target=node.run, args=(stop,), daemon=True)
        threads.append(th)
    coord = Coordinator(h.open(), fleet_name, scenario, **coord_kw)
    for th in threads:
        th.start()
    try:
        yield coord, nodes, stop
    finally:
        stop.set()
        for th in threads:
            th.join(timeout=5)
        for n in nodes:
            n.close()
        coord.close()
