"""Kill the coordinator and start it again on its snapshot file: the run goes on."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from formation_lib.graph import FormationGraph
from formation_lib.scenario import load_scenario
from services.client import robot_stats
from services.replay import read_recording

from .cluster import cluster, seq_gaps
from .test_kill import ROBOTS, SCENARIO, _final_errors


def _stats(c, rid: str) -> dict:
    st = robot_stats(c.session, c.fleet, rid)
    assert st is not None, f"{rid} did not answer its stats"
    return st


def _settled(c, version: int) -> dict[str, dict]:
    """Every robot's stats once each runs the newest command it was sent."""
    end = time.monotonic() + 10
    while True:
        newest = {r: max((cmd["version"] for _, rr, cmd in list(c.cmds) if rr == r), default=0)
                  for r in ROBOTS}
        stats = {r: _stats(c, r) for r in ROBOTS}
        if all(stats[r]["version"] == newest[r] for r in ROBOTS):
            return stats
        assert time.monotonic() < end, (stats, newest, version)
        with c.cond:  # until the observer takes in something more
            c.cond.wait(0.1)


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_coordinator_restart_from_snapshot(tmp_path: Path, clock: str, report: dict) -> None:
    state = tmp_path / "coordinator.json"
    mcap = tmp_path / "run.mcap"
    args = ["coordinator", "--scenario", SCENARIO, "--clock", clock, "--state", str(state),
            "--steps", "600" if clock == "lockstep" else "400"]
    if clock == "lockstep":
        args += ["--rtf", "4"]
    with cluster(tmp_path) as c:
        c.spawn("logger", "logger", "--out", str(mcap))
        c.spawn_robots(ROBOTS, SCENARIO, "--clock", clock)
        c.spawn("coordinator", *args)
        c.wait_for(lambda: c.seq.get("r4", 0) >= 100, 60, "r4 at step 100")
        # A change, so the snapshot holds something the scenario does not.
        g0 = c.ask("shape", {"shape": "echelon", "spacing": 2.5, "angle": 0.7853981634})
        c.wait_for(lambda: json.loads(state.read_text())["director"]["graph"]["version"]
                   == g0["version"], 5, "the snapshot of the change")
        before = _settled(c, g0["version"])
        t_before = c.ask("sim")["t"]
        c.signal("coordinator", signal.SIGKILL)
        c.wait_exit("coordinator", 10)
        seq_at_kill = dict(c.seq)
        if clock == "realtime":
            # Robots keep running their last command without a coordinator.
            c.wait_for(lambda: all(c.seq[r] >= seq_at_kill[r] + 20 for r in ROBOTS), 10,
                       "robots stepping on their own")
        else:
            # Waiting for a tick that does not come: none steps ahead of the others.
            assert {_stats(c, r)["seq"] for r in ROBOTS} <= {min(seq_at_kill.values()),
                                                              max(seq_at_kill.values())}
        started = time.monotonic()
        c.spawn("coordinator", *args)
        restored = c.wait_for(lambda: c.event("restored", after=started), 20, "restored")
        g1 = c.ask("graph")
        # The run's clock carries on from the snapshot; it does not start again at 0.
        # (Lockstep: it goes on from the slowest robot, which may not have had the last
        # tick the killed coordinator sent: one step before the clock it was read at.)
        slack = load_scenario(SCENARIO).setup.dt if clock == "lockstep" else 0.0
        assert c.ask("sim")["t"] >= t_before - slack - 1e-9
        assert g1 == g0, "graph and version restored from the snapshot"
        c.wait_for(lambda: all(c.seq[r] > seq_at_kill[r] + 5 for r in ROBOTS), 20,
                   "robots stepping again")
        after = {r: _stats(c, r) for r in ROBOTS}
        # Nobody restarted its command: the re-sent copies were not applied again.
        assert {r: s["applied"] for r, s in after.items()} == {
            r: s["applied"] for r, s in before.items()}
        assert c.wait_exit("coordinator", 120) == 0, c.log("coordinator")[-3000:]
        for r in ROBOTS:
            assert c.wait_exit(r, 20) == 0, c.log(r)[-2000:]
        c.signal("logger", signal.SIGTERM)
        c.wait_exit("logger", 20)
    rec = read_recording(mcap)
    assert rec.graph is not None and rec.graph.version == g0["version"]
    assert FormationGraph.from_dict(json.loads(state.read_text())["director"]["graph"])
    rng, ang = _final_errors(rec, ROBOTS, clock)
    # Real time: each robot's newest pose at the final instant is up to a period old
    # (2.5 cm at 0.5 m/s).
    assert rng < (0.05 if clock == "lockstep" else 0.075), rng
    gaps = {r: seq_gaps([k for k in range(len(rec.t))
                         if np.isfinite(rec.poses[k, rec.ids.index(r), 0])]) for r in ROBOTS}
    if clock == "lockstep":
        assert not any(gaps.values()), gaps
    report[f"coordinator_restart_{clock}"] = {
        "restored_s_after_start": round(restored[0] - started, 4),
        "restored_step": restored[1]["detail"]["step"], "version": g1["version"],
        "final_range_error_m": rng, "final_angle_error_rad": ang, "seq_gaps": gaps}
