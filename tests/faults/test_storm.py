"""Message storms: a rogue publisher at 10x the pose rate on a leader's key and malformed
bytes on every key the services listen to. Services drop and count what they cannot use
and keep stepping; a lockstep run stays equal to the in-process engine."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np
import zenoh
from runtime.zfix import fleet, hub

from formation_lib.engine import simulate
from formation_lib.scenario import load_scenario
from services import keys
from services.client import robot_stats
from services.messages import decode_clock, encode_pose, pack

from .cluster import cluster
from .test_kill import ROBOTS, SCENARIO

EX = Path(__file__).resolve().parents[2] / "examples"
GARBAGE = [b"", b"\xc1", b"\xff" * 64, b"{not json", pack([1, 2, 3]), pack({"id": "*"}),
           pack({"seq": -1}), b"\x00" * 4096]


def _rogue_poses(rid: str) -> list[bytes]:
    """Poses no robot may use: non-finite, a wrong id, seq going back, a bad mode."""
    nan = [math.nan, 0.0, 0.0]
    return [encode_pose(rid, 10**6, 0.0, nan, 0.0, 0.0, "keep"),
            encode_pose(rid, 10**6, 0.0, [math.inf, 1.0, 0.0], 0.0, 0.0, "keep"),
            encode_pose("intruder", 10**6, 0.0, [5.0, 5.0, 0.0], 1.0, 0.0, "keep"),
            encode_pose(rid, 0, 0.0, [50.0, 50.0, 1.0], 1.0, 0.0, "keep"),
            pack({"id": rid, "seq": 10**6, "t": 0.0, "x": 1.0, "y": 1.0, "theta": 0.0,
                  "v": 0.0, "omega": 0.0, "mode": "flying"})]


class Rogue(threading.Thread):
    """Publishes bad messages on a fleet's keys at ``rate`` Hz until stopped."""

    def __init__(self, session: zenoh.Session, fleet: str, leader: str, follower: str,
                 rate: float = 0.0, per_tick: int = 0) -> None:
        super().__init__(daemon=True)
        self.session, self.rate, self.sent = session, rate, 0
        self.stop = threading.Event()
        # Lockstep: ``per_tick`` bad messages for every clock tick (10 = 10x the pose rate
        # on the leader's key, whatever the step rate is).
        self.per_tick, self.ticks = per_tick, threading.Semaphore(0)
        self.seen_ticks = 0
        if per_tick:
            self._clock = session.declare_subscriber(keys.clock(fleet), self._on_tick)
        self.bad = [(keys.pose(fleet, leader), m) for m in _rogue_poses(leader) + GARBAGE]
        self.bad += [(keys.cmd(fleet, follower), m) for m in GARBAGE]
        self.bad += [(keys.clock(fleet), m) for m in GARBAGE]
        self.queries = [keys.coordinator(fleet, q) for q in keys.QUERYABLES]

    def _on_tick(self, s: zenoh.Sample) -> None:
        try:
            decode_clock(s.payload.to_bytes())
        except ValueError:
            return  # our own garbage on the clock key
        self.seen_ticks += 1
        self.ticks.release()

    def run(self) -> None:
        period = 1.0 / self.rate if self.rate else 0.0
        nxt = time.monotonic()
        i = 0
        while not self.stop.is_set():
            if self.per_tick and i % self.per_tick == 0:
                if not self.ticks.acquire(timeout=0.1):
                    continue
            key, data = self.bad[i % len(self.bad)]
            self.session.put(key, data)
            if i % 10 == 0:  # queries too (answered with errors, not waited for)
                self.session.get(self.queries[i // 10 % len(self.queries)],
                                 lambda _r: None, payload=GARBAGE[i // 10 % len(GARBAGE)]
                                 or b"\xc1", timeout=1.0)
            self.sent += 1
            i += 1
            if period:
                nxt += period
                self.stop.wait(max(0.0, nxt - time.monotonic()))


def test_lockstep_run_under_a_storm_equals_the_engine(report: dict) -> None:
    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    steps = 300
    ref = simulate(sc.setup, "pymunk")
    with hub() as h, fleet(h, sc, "storm-lock") as (coord, nodes, stop):
        rogue = Rogue(h.open(), "storm-lock", "R1", "R2", per_tick=10)
        rogue.start()
        try:
            assert coord.run(stop, steps=steps)
        finally:
            rogue.stop.set()
            rogue.join(5)
        got = {n.id: n.pose().copy() for n in nodes}
        dropped = {n.id: dict(n.counters.dropped) for n in nodes}
        coord_dropped = dict(coord.dropped)
    for k, rid in enumerate(ref.ids):
        d = np.abs(got[rid] - ref.poses[steps, k])
        d[2] = abs(np.angle(np.exp(1j * (got[rid][2] - ref.poses[steps, k, 2]))))
        assert d.max() <= 1e-9, (rid, d)
    assert dropped["R2"].get("lpose", 0) > 0 and dropped["R2"].get("cmd", 0) > 0
    assert dropped["R2"].get("out_of_order", 0) > 0  # the old-seq poses
    assert all(dropped[r].get("clock", 0) > 0 for r in dropped)
    assert coord_dropped.get("pose", 0) > 0
    # 10 bad messages per tick; the last ticks' bursts may still be on their way.
    assert rogue.sent >= 10 * (rogue.seen_ticks - 5), (rogue.sent, rogue.seen_ticks)
    report["storm_lockstep"] = {"rogue_messages": rogue.sent, "ticks": rogue.seen_ticks,
                                "robot_dropped": dropped,
                                "coordinator_dropped": coord_dropped, "max_pose_diff": 0.0}


def _rate(c, rid: str, fleet: str) -> tuple[float, dict]:
    """Steps per second of a robot over one second, from its stats queryable."""
    def stats() -> dict:
        st = robot_stats(c.session, fleet, rid)
        assert st is not None, f"{rid} did not answer its stats"
        return st
    a, t0 = stats(), time.monotonic()
    target = a["seq"] + 20
    c.wait_for(lambda: c.seq.get(rid, 0) >= target, 10, f"{rid} 20 steps on")
    b, t1 = stats(), time.monotonic()
    return (b["seq"] - a["seq"]) / (t1 - t0), b


def test_realtime_robots_keep_their_rate_under_a_storm(tmp_path: Path, report: dict) -> None:
    with cluster(tmp_path) as c:
        c.spawn_robots(ROBOTS, SCENARIO, "--clock", "realtime", "--rate", "20")
        c.spawn("coordinator", "coordinator", "--scenario", SCENARIO, "--clock", "realtime",
                "--steps", "400")
        c.wait_for(lambda: min(c.seq.get(r, 0) for r in ROBOTS) >= 40, 60, "step 40")
        # r3 follows r2 in the scenario (see Cluster.chain).
        (_, lead, fol), removed_before = c.chain(("r1", "r2", "r3"))
        calm = {r: _rate(c, r, c.fleet)[0] for r in (lead, fol)}
        # 10x the pose rate (20 Hz) on the leader's key.
        rogue = Rogue(c.session, c.fleet, lead, fol, rate=200.0)
        rogue.start()
        try:
            stormy = {}
            for r in (lead, fol):
                stormy[r], last = _rate(c, r, c.fleet)
            st_fol = last  # the follower's stats, after the storm
        finally:
            rogue.stop.set()
            rogue.join(5)
        status = c.ask("sim")
        assert c.wait_exit("coordinator", 60) == 0
        for r in ROBOTS:
            assert c.wait_exit(r, 20) == 0, c.log(r)[-2000:]
        done = c.event("done")
        assert done is not None
        final = done[1]["detail"]["graph"]
    assert sorted(final["ids"]) == ROBOTS  # the storm removed nobody
    assert st_fol["dropped"].get("lpose", 0) > 0 and st_fol["dropped"].get("cmd", 0) > 0
    assert status["dropped"].get("pose", 0) > 0
    for r in calm:
        assert stormy[r] >= 0.8 * calm[r], (calm, stormy)
    report["storm_realtime"] = {"rate_calm_hz": calm, "rate_storm_hz": stormy,
                                "rogue_messages": rogue.sent, "follower": fol,
                                "follower_dropped": st_fol["dropped"],
                                "deadline_removals_before": removed_before,
                                "coordinator_dropped": status["dropped"]}
