"""SIGSTOP a robot (alive, silent): followers and the coordinator see the hang; SIGCONT
brings it back as a new member."""

from __future__ import annotations

import signal
from pathlib import Path

from .cluster import cluster
from .test_kill import ROBOTS, SCENARIO


def test_sigstop_then_sigcont_realtime(tmp_path: Path, report: dict) -> None:
    with cluster(tmp_path) as c:
        c.spawn_robots(ROBOTS, SCENARIO, "--clock", "realtime", "--timeout", "0.5")
        c.spawn("coordinator", "coordinator", "--scenario", SCENARIO, "--clock", "realtime",
                "--steps", "500", "--deadline", "1.0")
        c.wait_for(lambda: c.seq.get("r3", 0) >= 60, 60, "r3 at step 60")
        stopped = c.signal("r3", signal.SIGSTOP)
        try:
            # r4 follows r3: it brakes to "lost" once r3's pose is older than its timeout.
            r4_lost = c.wait_for(lambda: next((t for t, m in c.modes.get("r4", [])
                                               if t > stopped and m == "lost"), None),
                                 10, "r4 marks its leader lost")
            lost = c.wait_for(lambda: c.event("lost", after=stopped, robot="r3"), 10,
                              "the coordinator's deadline on r3")
            assert lost[1]["detail"]["reason"] == "deadline"
            # After the stop, not after the event: the coordinator sends the command
            # express and the event batched, so the command can arrive first.
            cmd4 = c.wait_for(lambda: c.cmd_for("r4", after=stopped), 5, "r4 re-attached")
            assert cmd4[1]["leader"] == "r2" and cmd4[1]["version"] > lost[1]["version"]
            g = c.ask("graph")
            assert "r3" not in g["ids"]
            robots = c.ask("robots")
            assert robots["r3"]["alive"] and not robots["r3"]["in_graph"]
        finally:
            resumed = c.signal("r3", signal.SIGCONT)
        back = c.wait_for(lambda: c.event("rejoined", after=resumed, robot="r3"), 10,
                          "r3 rejoins")
        cmd3 = c.wait_for(lambda: c.cmd_for("r3", after=resumed), 5, "r3's new command")
        g = c.ask("graph")
        assert sorted(g["ids"]) == ROBOTS and g["version"] > lost[1]["version"]
        assert c.wait_exit("coordinator", 60) == 0, c.log("coordinator")[-3000:]
        for r in ROBOTS:
            assert c.wait_exit(r, 20) == 0, c.log(r)[-2000:]
        final = c.event("done")[1]["detail"]["graph"]
        assert sorted(final["ids"]) == ROBOTS
    report["sigstop_realtime"] = {
        "follower_lost_s": round(r4_lost - stopped, 4),
        "coordinator_deadline_s": round(lost[0] - stopped, 4),
        "rejoined_s": round(back[0] - resumed, 4), "new_command_s": round(cmd3[0] - resumed, 4),
        "leader_of_r3_after": cmd3[1]["leader"]}
