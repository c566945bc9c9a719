"""An external member with real processes: a ROS 2 robot that is not ours
(tests/runtime/ros_robot.py: CDR on rmw_zenoh keys, a unicycle inside) driven into
formation by ``formation robot --external``; frozen (SIGSTOP), its odometry stops and
the watchdog's twists are zero; thawed, it is kept again; the member's process ended,
its last twist is zero. And a lockstep external member is refused at start."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from .cluster import cluster

pytest.importorskip("rosbags")
from rosbags.typesys import Stores, get_typestore  # noqa: E402

TS = get_typestore(Stores.ROS2_JAZZY)
ROS_ROBOT = Path(__file__).resolve().parents[1] / "runtime" / "ros_robot.py"
SCENARIO = (ROS_ROBOT.parent / "external.toml").read_text()


def test_external_member_of_real_processes(tmp_path: Path, report: dict) -> None:
    scenario = tmp_path / "external.toml"
    scenario.write_text(SCENARIO)
    twists: list[tuple[float, float, float]] = []
    lock = threading.Lock()

    def on_twist(s: Any) -> None:
        msg: Any = TS.deserialize_cdr(s.payload.to_bytes(), "geometry_msgs/msg/Twist")
        with lock:
            twists.append((time.monotonic(), float(msg.linear.x), float(msg.angular.z)))

    with cluster(tmp_path, "rosx") as c:
        sub = c.session.declare_subscriber("0/tb3_0/cmd_vel/*/*", on_twist)
        log = open(tmp_path / "ros_robot.log", "wb")  # noqa: SIM115 - closed with the process
        c.procs["ros_robot"] = subprocess.Popen(
            [sys.executable, str(ROS_ROBOT), "--connect", c.endpoint, "--name", "tb3_0"],
            stdout=log, stderr=subprocess.STDOUT)
        log.close()
        c.spawn("coordinator", "coordinator", "--scenario", str(scenario), "--clock",
                "realtime")
        c.spawn("L", "robot", "--id", "L", "--scenario", str(scenario), "--clock", "realtime")
        c.spawn("tb3-0", "robot", "--id", "tb3-0", "--scenario", str(scenario), "--clock",
                "realtime", "--external", "--origin", "-1.8,0.2,0", "--timeout", "0.5")

        def held() -> bool:
            tel = c.telemetry
            return bool(tel and tel["edges"] and all(
                abs(e["range_error"]) < 0.05 and abs(e["angle_error"]) < 0.052
                for e in tel["edges"]))
        t0 = time.monotonic()
        c.wait_for(held, 90, "the external robot in its slot")
        settle = time.monotonic() - t0
        # Frozen: no odometry. The member is lost within the watchdog and sends zeros.
        t_stop = c.signal("ros_robot", signal.SIGSTOP)
        c.wait_for(lambda: c.modes.get("tb3-0", [(0, "")])[-1][1] == "lost", 5, "lost")
        t_lost = c.modes["tb3-0"][-1][0]
        with lock:
            n = len(twists)
        c.wait_for(lambda: len(twists) >= n + 5, 5, "twists while frozen")
        with lock:
            assert all((v, w) == (0.0, 0.0) for _, v, w in twists[n:])
        # Thawed: odometry again, kept again.
        c.signal("ros_robot", signal.SIGCONT)
        c.wait_for(lambda: c.modes["tb3-0"][-1][1] == "keep", 5, "kept again")
        # Ended: its last word to the robot is a zero twist.
        c.signal("tb3-0", signal.SIGTERM)
        assert c.wait_exit("tb3-0", 10) == 0
        with lock:
            last = twists[-1]
        assert last[1:] == (0.0, 0.0)
        sub.undeclare()
    report["external_member"] = {"settle_s": round(settle, 1),
                                 "lost_after_s": round(t_lost - t_stop, 3)}
    assert t_lost - t_stop < 0.5 + 0.5


def test_an_external_member_refuses_lockstep(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "services.cli", "robot", "--id", "x",
                          "--pose", "0,0,0", "--external"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2
    assert "cannot run on a lockstep clock" in out.stderr and "--clock realtime" in out.stderr
