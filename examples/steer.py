"""Steer a running formation from Python.

Reads the coordinator's graph, then makes three changes — reshape the whole formation,
split a robot off and stop it, rejoin it where it was once the others have driven on — and
after each one waits until the coordinator's telemetry, for the graph version the change
made, says every edge holds its range and angle. Each change is a query to the
coordinator (``services.client.ask``, the same call as ``formation shape``), and the
telemetry is one subscription; nothing else is needed to drive a fleet from a script.

Start a fleet (the README's router, robots and coordinator, or ``formation demo``) and::

    python examples/steer.py --mode client --connect tcp/127.0.0.1:7447 --fleet demo

It prints one line per change and exits 1 if one does not settle within ``--timeout``.
"""

from __future__ import annotations

import argparse
import math
import queue
import sys
from dataclasses import dataclass
from typing import Any

import zenoh

from services import keys
from services.client import ask
from services.messages import MessageError, unpack
from services.zconf import add_zenoh_args, from_args


@dataclass(frozen=True, kw_only=True)
class Settled:
    """What one change took.

    Attributes
    ----------
    change : str
        The change, as sent (``shape column``, ``split R3``, ...).
    version : int
        The graph version the change made.
    t_change, t_settled : float
        Simulated time of the first telemetry of that version, and of the first one in
        which every edge was within tolerance, s (None: it did not settle in time).
    range_error : float
        The largest range error over the edges in that last telemetry, m.
    angle_error : float
        The largest angle error over the edges in that last telemetry, rad.
    """

    change: str
    version: int
    t_change: float | None
    t_settled: float | None
    range_error: float
    angle_error: float


def wait_until_t(tel: queue.Queue[dict[str, Any]], t: float, timeout: float) -> bool:
    """Read telemetry until simulated time ``t`` (s); False after ``timeout`` (wall s)."""
    try:
        while tel.get(timeout=timeout)["t"] < t:
            pass
    except queue.Empty:
        return False
    return True


def wait_settled(tel: queue.Queue[dict[str, Any]], change: str, version: int, *,
                 tol_range: float, tol_angle: float, timeout: float) -> Settled:
    """Read telemetry until one message of graph ``version`` (or later) has every edge
    within ``tol_range`` (m) and ``tol_angle`` (rad), or ``timeout`` (wall s) passes."""
    t_change: float | None = None
    worst = (math.inf, math.inf)
    try:
        while True:
            msg = tel.get(timeout=timeout)
            if msg["version"] < version:
                continue
            if t_change is None:
                t_change = msg["t"]
            edges = msg["edges"]
            worst = (max((abs(e["range_error"]) for e in edges), default=0.0),
                     max((abs(e["angle_error"]) for e in edges), default=0.0))
            if worst[0] <= tol_range and worst[1] <= tol_angle:
                return Settled(change=change, version=version, t_change=t_change,
                               t_settled=msg["t"], range_error=worst[0],
                               angle_error=worst[1])
    except queue.Empty:
        return Settled(change=change, version=version, t_change=t_change, t_settled=None,
                       range_error=worst[0], angle_error=worst[1])


def main(config: zenoh.Config, fleet: str, *, shape: str = "column", spacing: float = 2.0,
         hold: float = 10.0, tol_range: float = 0.1, tol_angle: float = math.radians(5.0),
         timeout: float = 60.0, say: Any = print) -> list[Settled]:
    """Reshape the fleet to ``shape`` (``spacing`` m); split off the last robot with a
    leader, stopped, for ``hold`` simulated seconds; rejoin it where it was. Returns what
    each change took. Tolerances: m and rad; ``timeout``: wall seconds per change."""
    tel: queue.Queue[dict[str, Any]] = queue.Queue()

    def on_telemetry(sample: zenoh.Sample) -> None:
        # A callback: decode and hand over; the script's loop does the rest.
        try:
            tel.put(unpack(sample.payload.to_bytes()))
        except MessageError:
            pass

    out: list[Settled] = []

    def settled(change: str, version: int) -> Settled:
        return wait_settled(tel, change, version, tol_range=tol_range, tol_angle=tol_angle,
                            timeout=timeout)

    with zenoh.open(config) as session:
        sub = session.declare_subscriber(keys.telemetry(fleet), on_telemetry)
        try:
            g = ask(session, fleet, "graph", timeout=timeout)
            say(f"{fleet}: graph version {g['version']}, robots {', '.join(g['ids'])}")
            if not ask(session, fleet, "sim", timeout=timeout)["running"]:
                ask(session, fleet, "sim", {"action": "start"})

            g = ask(session, fleet, "shape", {"shape": shape, "spacing": spacing})
            out.append(settled(f"shape {shape}", g["version"]))

            # The last robot that has a leader, and where it sits: its column of A, D, Γ.
            ids, A = g["ids"], g["A"]
            j = max(k for k in range(len(ids)) if any(A[i][k] for i in range(len(ids))))
            i = next(i for i in range(len(ids)) if A[i][j])
            robot, leader = ids[j], ids[i]
            rng, ang = g["D"][i][j], g["Gamma"][i][j]
            # Split off with a motion of its own (without one it would go on like the
            # leader): it stops while the others drive on.
            g = ask(session, fleet, "split", {"at": robot, "motion": {"motion": "stationary"}})
            split = settled(f"split {robot}", g["version"])
            out.append(split)
            if split.t_change is not None:
                wait_until_t(tel, split.t_change + hold, timeout)
            g = ask(session, fleet, "rejoin", {"sub_leader": robot, "leader": leader,
                                               "range": rng, "angle": ang})
            out.append(settled(f"rejoin {robot} {leader}", g["version"]))
        finally:
            sub.undeclare()
    for s in out:
        took = ("did not settle" if s.t_settled is None or s.t_change is None
                else f"settled in {s.t_settled - s.t_change:.1f} s (simulated)")
        say(f"  {s.change:<16} version {s.version}: {took}, range error "
            f"{s.range_error:.3f} m, angle error {math.degrees(s.angle_error):.1f}°")
    return out


def cli(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_zenoh_args(p)
    p.add_argument("--shape", default="column", help="the shape to reshape to")
    p.add_argument("--spacing", type=float, default=2.0, help="m")
    p.add_argument("--hold", type=float, default=10.0,
                   help="simulated s the split robot stays stopped before the rejoin")
    p.add_argument("--tol-range", type=float, default=0.1, help="m")
    p.add_argument("--tol-angle", type=float, default=5.0, help="degrees")
    p.add_argument("--timeout", type=float, default=60.0, help="wall s per change")
    a = p.parse_args(argv)
    res = main(from_args(a), a.fleet, shape=a.shape, spacing=a.spacing, hold=a.hold,
               tol_range=a.tol_range,
               tol_angle=math.radians(a.tol_angle), timeout=a.timeout)
    return 0 if all(s.t_settled is not None for s in res) else 1


if __name__ == "__main__":
    sys.exit(cli())
