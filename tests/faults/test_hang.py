"""SIGSTOP a robot (alive, silent): followers and the coordinator see the hang; SIGCONT
brings it back as a new member. SIGSTOP every process at once (a stall of the machine):
nobody is removed."""

from __future__ import annotations

import signal
import time
from pathlib import Path

from .cluster import Cluster, cluster
from .test_kill import ROBOTS, SCENARIO


def _start(c: Cluster, steps: int) -> None:
    """The scenario's robots and a coordinator in real time (a 1 s pose deadline), run
    to step 60."""
    c.spawn_robots(ROBOTS, SCENARIO, "--clock", "realtime", "--timeout", "0.5")
    c.spawn("coordinator", "coordinator", "--scenario", SCENARIO, "--clock", "realtime",
            "--steps", str(steps), "--deadline", "1.0")
    c.wait_for(lambda: min(c.seq.get(r, 0) for r in ROBOTS) >= 60, 60, "step 60")


def test_sigstop_then_sigcont_realtime(tmp_path: Path, report: dict) -> None:
    with cluster(tmp_path) as c:
        _start(c, steps=500)
        # r3 leads r4 and follows r2 in the scenario (see Cluster.chain).
        (up, mid, down), removed_before = c.chain(("r2", "r3", "r4"))
        stopped = c.signal(mid, signal.SIGSTOP)
        try:
            # The follower brakes to "lost" once its leader's pose is older than its timeout.
            down_lost = c.wait_for(lambda: next((t for t, m in c.modes.get(down, [])
                                                 if t > stopped and m == "lost"), None),
                                   10, f"{down} marks its leader {mid} lost")
            lost = c.wait_for(lambda: c.event("lost", after=stopped, robot=mid), 10,
                              f"the coordinator's deadline on {mid}")
            assert lost[1]["detail"]["reason"] == "deadline"
            # After the stop, not after the event: the command and the event go out on
            # two keys, so the command can arrive first.
            cmd4 = c.wait_for(lambda: c.cmd_for(down, after=stopped), 5, f"{down} re-attached")
            assert cmd4[1]["leader"] == up and cmd4[1]["version"] > lost[1]["version"]
            g = c.ask("graph")
            assert mid not in g["ids"]
            robots = c.ask("robots")
            assert robots[mid]["alive"] and not robots[mid]["in_graph"]
        finally:
            resumed = c.signal(mid, signal.SIGCONT)
        back = c.wait_for(lambda: c.event("rejoined", after=resumed, robot=mid), 10,
                          f"{mid} rejoins")
        cmd3 = c.wait_for(lambda: c.cmd_for(mid, after=resumed), 5, f"{mid}'s new command")
        g = c.ask("graph")
        assert sorted(g["ids"]) == ROBOTS and g["version"] > lost[1]["version"]
        assert c.wait_exit("coordinator", 60) == 0, c.log("coordinator")[-3000:]
        for r in ROBOTS:
            assert c.wait_exit(r, 20) == 0, c.log(r)[-2000:]
        done = c.event("done")
        assert done is not None
        final = done[1]["detail"]["graph"]
        assert sorted(final["ids"]) == ROBOTS
    report["sigstop_realtime"] = {
        "stopped": mid, "deadline_removals_before": removed_before,
        "follower_lost_s": round(down_lost - stopped, 4),
        "coordinator_deadline_s": round(lost[0] - stopped, 4),
        "rejoined_s": round(back[0] - resumed, 4), "new_command_s": round(cmd3[0] - resumed, 4),
        "leader_after": cmd3[1]["leader"]}


def test_a_stall_of_every_process_removes_no_one(tmp_path: Path, report: dict) -> None:
    with cluster(tmp_path) as c:
        _start(c, steps=400)
        v0 = c.ask("graph")["version"]
        order = ["coordinator", *ROBOTS, "router"]
        stopped = time.monotonic()
        for name in order:
            c.signal(name, signal.SIGSTOP)
        try:
            # The fault itself: everything stands still for three deadlines, as a shared
            # machine does when it stalls (no event to wait for: nothing runs).
            time.sleep(3.0)
        finally:
            for name in reversed(order):
                resumed = c.signal(name, signal.SIGCONT)
        stall = c.wait_for(lambda: c.event("stalled", after=resumed), 10,
                           "the coordinator to notice its own stall")
        assert stall[1]["detail"]["seconds"] >= 3.0 - 0.05
        at = max(c.seq[r] for r in ROBOTS)
        c.wait_for(lambda: min(c.seq.get(r, 0) for r in ROBOTS) >= at + 20, 20,
                   "every robot 20 steps on")
        assert c.event("lost", after=stopped) is None, c.log("coordinator")[-3000:]
        assert c.ask("graph")["version"] == v0
        assert c.wait_exit("coordinator", 60) == 0, c.log("coordinator")[-3000:]
        for r in ROBOTS:
            assert c.wait_exit(r, 20) == 0, c.log(r)[-2000:]
    report["stall_of_every_process"] = {
        "stopped_s": round(resumed - stopped, 3),
        "coordinator_saw_s": stall[1]["detail"]["seconds"],
        "noticed_s": round(stall[0] - resumed, 4)}
