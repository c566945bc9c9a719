"""Soak at scale: 100 real-time robot processes on this machine (2 cores, overloaded on
purpose: the robots take most of it). No robot that keeps running may be removed by the
coordinator's deadline, and the formation must hold together (how close it stays to its
slots depends on how far the machine keeps up with 20 Hz; the report records it).

Before robot poses were sent batched, the burst of poses that 100 followers publish on
their leader's pose overflowed the router's queue towards the coordinator: robots lost
~40 poses in a row, were removed and re-attached (5-50 times in 40 s) and the column was
metres off its slots."""

from __future__ import annotations

import os
import signal
import statistics
import threading
import time
from pathlib import Path
from typing import Any

from bench.runtime import scenario, worst_range_error
from services import keys
from services.messages import unpack

from .cluster import cluster

N = int(os.environ.get("FORMATION_SCALE_ROBOTS", "100"))
WINDOW = 30.0  # s, measured after the formation has settled
TELEMETRY = 0.5  # s between telemetry messages (every 10 steps at 20 Hz)


def test_hundred_realtime_processes_none_removed(tmp_path: Path, report: dict) -> None:
    # The benchmark's scenario: a column 1 m apart behind a leader driving straight.
    sc = str(scenario(N, 1e6, tmp_path / "scale.toml"))
    robots = [f"r{k}" for k in range(N)]
    with cluster(tmp_path, fleet="scale") as c:
        tel: list[tuple[float, dict[str, Any]]] = []
        lock = threading.Lock()

        def on_tel(s: Any) -> None:
            msg = unpack(s.payload.to_bytes())
            with lock:
                tel.append((time.monotonic(), msg))
        sub = c.session.declare_subscriber(keys.telemetry(c.fleet), on_tel)
        try:
            c.spawn_robots(robots, sc, "--clock", "realtime")
            c.spawn("coordinator", "coordinator", "--scenario", sc, "--clock", "realtime",
                    "--steps", "10000000", "--join-timeout", str(60 + N))
            c.wait_for(lambda: len(c.seq) == N and min(c.seq.values()) >= 100, 120 + N,
                       f"all {N} robots stepping")
            # Settle: 10 s of telemetry (every 10 steps) once every robot steps.
            n0 = len(tel)
            c.wait_for(lambda: len(tel) >= n0 + 10 / TELEMETRY, 60, "10 s of telemetry")
            t0 = time.monotonic()
            seq0 = dict(c.seq)
            c.wait_for(lambda: time.monotonic() - t0 >= WINDOW, WINDOW + 10, "the window")
            seq1 = dict(c.seq)
            t1 = time.monotonic()
        finally:
            sub.undeclare()
        removed = [e["detail"] for t, e in c.events if t0 <= t <= t1 and e.get("kind") == "lost"]
        with lock:
            window = [m for t, m in tel if t0 <= t <= t1]
        worst = max(worst_range_error(m) for m in window)
        typical = statistics.median(worst_range_error(m) for m in window)
        rate = sum(seq1[r] - seq0.get(r, seq1[r]) for r in seq1) / (t1 - t0) / N
        c.signal("coordinator", signal.SIGTERM)  # it tells the robots to stop
        assert c.wait_exit("coordinator", 60) == 0, c.log("coordinator")[-3000:]
        report["scale_realtime"] = {"robots": N, "window_s": WINDOW, "removed": len(removed),
                                    "worst_range_error_m": round(worst, 4),
                                    "median_worst_range_error_m": round(typical, 4),
                                    "rate_per_robot_hz": round(rate, 2)}
        track = [round(worst_range_error(m), 3) for m in window[::4]]
        assert not removed, f"{len(removed)} running robots removed: {removed[:5]}; {track}"
        assert len(window) >= WINDOW / TELEMETRY / 2, "telemetry went missing"
        # The formation's error depends on how far the machine keeps up: at 19.9 Hz a
        # slot is 0.025-0.21 m behind (one step of the leader's motion when the telemetry
        # is taken, and late steps); in a slow hour, at 16.5 Hz, 0.3-0.56 m. Removals and
        # re-attachments (the lost bursts of express poses) put robots metres off (2.6 m).
        assert worst < 1.5, f"worst range error {worst:.3f} m in the window: {track}"
        assert rate > 10.0, f"robots stepped at {rate:.1f} Hz, not 20"
