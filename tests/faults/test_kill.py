"""SIGKILL a leader process mid-run, in lockstep (its poses on its key, or relayed in the
ticks) and in real time."""

from __future__ import annotations

import functools
import math
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from formation_lib.metrics import edge_errors
from services.client import robot_stats
from services.replay import read_recording

from .cluster import cluster, seq_gaps

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = str(ROOT / "examples" / "compose.toml")
ROBOTS = ["r1", "r2", "r3", "r4"]


def _final_errors(rec, ids: list[str], clock: str) -> tuple[float, float]:
    """Largest range and angle errors of the final graph's edges at the end: at the last
    step every robot of ``ids`` published (lockstep), or at the last instant every one
    had been heard from (real time: each robot counts its own steps, so a row of poses
    is not one instant; by step the error read up to 0.11 m where it was 0.02)."""
    g = rec.graph
    if clock == "lockstep":
        cols = [rec.ids.index(r) for r in g.ids]
        P = rec.poses[:, cols]
        last = max(k for k in range(len(P))
                   if np.isfinite(P[k][[g.ids.index(r) for r in ids]]).all())
        frame = P[last]
    else:
        frame = rec.frame_at(among=ids)[[rec.ids.index(r) for r in g.ids]]
    errs = edge_errors(g, list(g.ids), frame)
    return (max(abs(e[0]) for e in errs.values()), max(abs(e[1]) for e in errs.values()))


def _stats_until(c: Any, rid: str, ok: Callable[[dict[str, Any]], bool], timeout: float
                 ) -> dict[str, Any]:
    """Robot ``rid``'s stats once ``ok`` holds for them (or the last ones, at the timeout)."""
    end = time.monotonic() + timeout
    st: dict[str, Any] = {}
    while time.monotonic() < end:
        st = robot_stats(c.session, c.fleet, rid, timeout=2.0) or {}
        if st and ok(st):
            break
    return st


@pytest.mark.parametrize("how", ["lockstep", "lockstep-relay", "realtime"])
def test_sigkill_leader(tmp_path: Path, how: str, report: dict) -> None:
    clock = how.split("-")[0]
    mcap = tmp_path / "run.mcap"
    with cluster(tmp_path) as c:
        c.spawn("logger", "logger", "--out", str(mcap))
        pace = ["--rtf", "4"] if clock == "lockstep" else []
        # Relayed, r3 takes r2's poses from the ticks; after the kill, r1's.
        relay = ["--relay"] if how.endswith("relay") else []
        c.spawn_robots(ROBOTS, SCENARIO, "--clock", clock)
        c.spawn("coordinator", "coordinator", "--scenario", SCENARIO, "--clock", clock,
                "--steps", "600", *pace, *relay)
        c.wait_for(lambda: c.seq.get("r3", 0) >= 120, 60, "r3 at step 120")
        # r2 leads r3 (the compose echelon is a chain r1 <- r2 <- r3 <- r4).
        killed = c.signal("r2", signal.SIGKILL)
        lost = c.wait_for(lambda: c.event("lost", after=killed, robot="r2"), 10, "lost r2")
        cmd = c.wait_for(lambda: c.cmd_for("r3", after=killed), 10, "a new command for r3")
        assert cmd[1]["leader"] == "r1", cmd
        assert cmd[0] - killed < 1.0, f"r3 re-attached {cmd[0] - killed:.3f} s after the kill"
        # r3 follows r1 now, and hears it where it should: in the ticks when relayed.
        via = "tick" if relay else "key"
        st = _stats_until(c, "r3", lambda st: st["leader"] == "r1"
                          and st["leader_via"] == via, 10)
        assert st["leader"] == "r1" and st["leader_via"] == via, st
        rc = c.wait_exit("coordinator", 120)
        assert rc == 0, c.log("coordinator")[-3000:]
        for r in ("r1", "r3", "r4"):
            assert c.wait_exit(r, 20) == 0, c.log(r)[-2000:]
        c.signal("logger", signal.SIGTERM)
        assert c.wait_exit("logger", 20) == 0
    rec = read_recording(mcap)
    assert rec.complete
    kinds = [(e["kind"], e["detail"].get("robot")) for e in rec.events]
    assert ("lost", "r2") in kinds
    assert rec.graph is not None
    assert "r2" not in rec.graph.ids and sorted(rec.graph.ids) == ["r1", "r3", "r4"]
    rng, ang = _final_errors(rec, ["r1", "r3", "r4"], clock)
    # In real time each robot's newest pose at the final instant is up to a period old:
    # at 0.5 m/s that alone is 2.5 cm of apparent range error.
    tol = 0.05 if clock == "lockstep" else 0.05 + 0.5 * 0.05
    assert rng < tol and ang < math.radians(3), (rng, ang)
    gaps = {r: seq_gaps([k for k in range(len(rec.t))
                         if np.isfinite(rec.poses[k, rec.ids.index(r), 0])])
            for r in ("r1", "r3", "r4")}
    if clock == "lockstep":
        assert not any(gaps.values()), gaps
    report[f"sigkill_leader_{how.replace('-', '_')}"] = {
        "lost_event_s": round(lost[0] - killed, 4), "new_command_s": round(cmd[0] - killed, 4),
        "final_range_error_m": rng, "final_angle_error_rad": ang, "seq_gaps": gaps}


def test_sigkill_a_host_of_two_robots(tmp_path: Path, report: dict) -> None:
    # The compose chain r1 <- r2 <- r3 <- r4 dealt over two hosts, so every link crosses
    # between them; killing host B takes r2 and r4 at once (both tokens vanish).
    mcap = tmp_path / "run.mcap"
    with cluster(tmp_path) as c:
        c.spawn("logger", "logger", "--out", str(mcap))
        c.spawn("hostA", "robot", "--id", "r1,r3", "--scenario", SCENARIO)
        c.spawn("hostB", "robot", "--id", "r2,r4", "--scenario", SCENARIO)
        c.spawn("coordinator", "coordinator", "--scenario", SCENARIO, "--steps", "600",
                "--rtf", "4")
        c.wait_for(lambda: c.seq.get("r3", 0) >= 120, 60, "r3 at step 120")
        killed = c.signal("hostB", signal.SIGKILL)
        for r in ("r2", "r4"):
            c.wait_for(functools.partial(c.event, "lost", after=killed, robot=r), 10,
                       f"lost {r}")
        cmd = c.wait_for(lambda: c.cmd_for("r3", after=killed), 10, "a new command for r3")
        assert cmd[1]["leader"] == "r1", cmd
        rc = c.wait_exit("coordinator", 120)
        assert rc == 0, c.log("coordinator")[-3000:]
        assert c.wait_exit("hostA", 20) == 0, c.log("hostA")[-2000:]
        c.signal("logger", signal.SIGTERM)
        assert c.wait_exit("logger", 20) == 0
    rec = read_recording(mcap)
    assert rec.graph is not None and sorted(rec.graph.ids) == ["r1", "r3"]
    rng, ang = _final_errors(rec, ["r1", "r3"], "lockstep")
    assert rng < 0.05 and ang < math.radians(3), (rng, ang)
    gaps = {r: seq_gaps([k for k in range(len(rec.t))
                         if np.isfinite(rec.poses[k, rec.ids.index(r), 0])])
            for r in ("r1", "r3")}
    assert not any(gaps.values()), gaps
    report["sigkill_host_lockstep"] = {"new_command_s": round(cmd[0] - killed, 4),
                                       "final_range_error_m": rng, "seq_gaps": gaps}
