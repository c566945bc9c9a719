"""Services as real OS processes around a router process, and one observer session.

Every process is started with ``python -m services.cli`` (the commands the README
and the compose file use), logs to a file under the test's directory and is
ended (SIGTERM, then SIGKILL) when the cluster closes.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import zenoh

from formation_lib.graph import FormationGraph
from services import keys
from services.client import ask
from services.messages import decode_pose, unpack
from services.procs import free_port, stop
from services.zconf import zenoh_config

FLEET = "faults"


class Cluster:
    """A router process, the processes a test spawns, and what the observer saw."""

    def __init__(self, tmp: Path, fleet: str = FLEET) -> None:
        self.tmp = tmp
        self.fleet = fleet
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.dead: list[subprocess.Popen[bytes]] = []
        self.spawn("router", "router", "--listen", self.endpoint, zenoh=False)
        self.session = zenoh.open(zenoh_config("client", connect=[self.endpoint]))
        self.cond = threading.Condition()
        self.events: list[tuple[float, dict[str, Any]]] = []
        self.cmds: list[tuple[float, str, dict[str, Any]]] = []
        self.seq: dict[str, int] = {}  # newest pose seq seen per robot
        self.modes: dict[str, list[tuple[float, str]]] = {}  # mode changes per robot
        self.telemetry: dict[str, Any] | None = None
        self._subs = [
            self.session.declare_subscriber(keys.telemetry(fleet), self._on_telemetry),
            self.session.declare_subscriber(keys.all_poses(fleet), self._on_pose),
            self.session.declare_subscriber(keys.events(fleet), self._on_event),
            self.session.declare_subscriber(keys.all_cmds(fleet), self._on_cmd),
        ]

    # Callbacks only record (with the arrival time) and notify.
    def _on_event(self, s: zenoh.Sample) -> None:
        with self.cond:
            self.events.append((time.monotonic(), unpack(s.payload.to_bytes())))
            self.cond.notify_all()

    @staticmethod
    def _decode(s: zenoh.Sample) -> Any:
        try:
            return unpack(s.payload.to_bytes())
        except ValueError:
            return None  # the storm tests publish garbage on purpose

    def _on_pose(self, s: zenoh.Sample) -> None:
        try:
            msg = decode_pose(s.payload.to_bytes(), expect_id=keys.robot_of(str(s.key_expr)))
            rid, seq = msg["id"], msg["seq"]
        except ValueError:
            return  # the storm tests publish garbage here on purpose
        with self.cond:
            self.seq[rid] = max(seq, self.seq.get(rid, -1))
            modes = self.modes.setdefault(rid, [])
            if not modes or modes[-1][1] != msg.get("mode"):
                modes.append((time.monotonic(), str(msg.get("mode"))))
            self.cond.notify_all()

    def _on_telemetry(self, s: zenoh.Sample) -> None:
        msg = self._decode(s)
        with self.cond:
            self.telemetry = msg
            self.cond.notify_all()

    def _on_cmd(self, s: zenoh.Sample) -> None:
        msg = self._decode(s)
        if not isinstance(msg, dict):
            return
        with self.cond:
            self.cmds.append((time.monotonic(), keys.robot_of(str(s.key_expr)) or "", msg))
            self.cond.notify_all()

    def spawn(self, name: str, *args: str, zenoh: bool = True) -> subprocess.Popen[bytes]:
        cmd = [sys.executable, "-m", "services.cli", *args]
        if zenoh:
            cmd += ["--mode", "client", "--connect", self.endpoint, "--fleet", self.fleet]
        old = self.procs.get(name)
        if old is not None:
            self.dead.append(old)
        log = open(self.tmp / f"{name}.log", "ab")  # noqa: SIM115 - closed with the process
        self.procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        log.close()
        return self.procs[name]

    def spawn_robots(self, robots: list[str], scenario: str, *extra: str) -> None:
        """One robot process per id (named by its id), from ``scenario``."""
        for r in robots:
            self.spawn(r, "robot", "--id", r, "--scenario", scenario, *extra)

    def signal(self, name: str, sig: int) -> float:
        """Send ``sig``; returns the monotonic time it was sent."""
        self.procs[name].send_signal(sig)
        return time.monotonic()

    def wait_for(self, pred: Callable[[], Any], timeout: float, what: str) -> Any:
        """Wait until ``pred()`` is truthy (checked on every event/command and every 0.1 s)."""
        end = time.monotonic() + timeout
        with self.cond:
            while True:
                got = pred()
                if got:
                    return got
                left = end - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"timed out after {timeout} s waiting for {what}")
                self.cond.wait(min(left, 0.1))

    def event(self, kind: str, after: float = 0.0, **match: Any) -> tuple[float, dict] | None:
        for t, e in self.events:
            if t >= after and e.get("kind") == kind and all(
                    e.get("detail", {}).get(k) == v for k, v in match.items()):
                return t, e
        return None

    def cmd_for(self, rid: str, after: float) -> tuple[float, dict] | None:
        for t, r, c in self.cmds:
            if t >= after and r == rid:
                return t, c
        return None

    def chain(self, want: tuple[str, str, str]) -> tuple[tuple[str, str, str], list[str]]:
        """Three robots ``(up, mid, down)`` where ``up`` leads ``mid`` and ``mid`` leads
        ``down`` in the coordinator's graph now: ``want`` if it still holds, else the
        first such chain; and the coordinator's deadline removals so far. (On a shared
        machine a stall of a second can make the deadline remove a robot that did not
        hang, and it comes back in another slot: a test of what a fault does to a
        leader and its follower takes them from the graph as it is.)"""
        links = FormationGraph.from_dict(self.ask("graph")).links()
        lead = {r: up for r, up, *_ in links if up is not None}
        removed = [e["detail"].get("robot") for _, e in self.events
                   if e.get("kind") == "lost" and e.get("detail", {}).get("reason") == "deadline"]
        found = chain_in(lead, want)
        if found is None:
            raise AssertionError(f"no chain of three in {lead}; deadline removals {removed}")
        return found, removed

    def ask(self, name: str, payload: Any = None, timeout: float = 5.0) -> Any:
        return ask(self.session, self.fleet, name, payload, timeout=timeout)

    def wait_exit(self, name: str, timeout: float) -> int:
        try:
            return self.procs[name].wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{name} did not exit within {timeout} s; "
                                 f"log: {self.log(name)[-2000:]}") from None

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text(errors="replace")

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()
        router = self.procs.pop("router", None)
        stop([*self.procs.values(), *self.dead])
        if router is not None:
            stop([router])


@contextmanager
def cluster(tmp: Path, fleet: str = FLEET) -> Iterator[Cluster]:
    c = Cluster(tmp, fleet)
    try:
        yield c
    finally:
        c.close()


def chain_in(lead: dict[str, str], want: tuple[str, str, str]) -> tuple[str, str, str] | None:
    """``want`` if ``lead`` (follower -> leader) holds it as a chain ``up -> mid -> down``,
    else the first chain of three in it, else None.

    >>> chain_in({"b": "a", "c": "b"}, ("a", "b", "c"))
    ('a', 'b', 'c')
    >>> chain_in({"b": "a", "d": "c", "c": "b"}, ("x", "y", "z"))
    ('b', 'c', 'd')
    >>> chain_in({"b": "a", "c": "a"}, ("a", "b", "c")) is None
    True
    """
    up, mid, down = want
    if lead.get(down) == mid and lead.get(mid) == up:
        return want
    for d, m in lead.items():
        if m in lead:
            return lead[m], m, d
    return None


def seq_gaps(seqs: list[int]) -> int:
    """Messages missing between a robot's first and last logged ``seq``."""
    if not seqs:
        return 0
    s = sorted(set(seqs))
    return (s[-1] - s[0] + 1) - len(s)


__all__ = ["Cluster", "cluster", "seq_gaps", "FLEET", "signal"]
