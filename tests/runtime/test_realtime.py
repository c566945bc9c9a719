"""Real-time mode: a robot follows its leader's extrapolated pose and brakes when it is lost."""

from __future__ import annotations

import threading
import time
from functools import partial
from typing import Any

from formation_lib.commands import Command
from formation_lib.engine import RobotSpec
from formation_lib.tracking import TrackerParams
from services import keys
from services.messages import encode_cmd, encode_pose, unpack
from services.robot import RobotNode

from .zfix import hub


def test_realtime_follower_keeps_then_marks_leader_lost() -> None:
    fleet_name = "rt"
    with hub() as h:
        spec = RobotSpec(id="F", pose=(-2.0, 0.3, 0.0), tracker=TrackerParams(v_max=1.5))
        node = RobotNode(h.open(), fleet_name, spec, clock="realtime", rate=20.0, timeout=0.3)
        stop = threading.Event()
        th = threading.Thread(target=node.run, args=(stop,), daemon=True)
        th.start()
        test = h.open()
        seen: list[dict[str, Any]] = []
        lost = threading.Event()
        keeping = threading.Event()

        def on_pose(s: Any) -> None:
            m = unpack(s.payload.to_bytes())
            seen.append(m)
            if m["mode"] == "keep" and m["v"] > 0.3:
                keeping.set()
            if m["mode"] == "lost":
                lost.set()

        sub = test.declare_subscriber(keys.pose(fleet_name, "F"), on_pose)
        cmd = Command(version=1, law="follow", leader="L", range=2.0, angle=0.0,
                      params={"init": "none", "keep": "pursuit", "k_s": 0.5})
        lead = test.declare_publisher(keys.pose(fleet_name, "L"))
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < 8.0 and not keeping.is_set():
            if k % 10 == 0:  # the command may race the subscription: resend it
                test.put(keys.cmd(fleet_name, "F"), encode_cmd(cmd))
            t = time.monotonic() - t0
            lead.put(encode_pose("L", k, t, (0.5 * t, 0.0, 0.0), 0.5, 0.0, "keep"))
            k += 1
            keeping.wait(0.05)
        assert keeping.is_set(), seen[-3:]
        t_stop = time.monotonic()  # the leader goes silent
        assert lost.wait(3.0)
        # Timeout 0.3 s, plus a step and the delivery.
        assert time.monotonic() - t_stop < 1.0
        assert all(m["v"] == 0.0 for m in seen if m["mode"] == "lost")  # braked to hold
        stop.set()
        th.join(timeout=5)
        sub.undeclare()
        node.close()


def test_a_traced_robot_takes_each_command_at_its_next_step() -> None:
    """FORMATION_TRACE (the benchmarks' change -> command figure): a command's arrival in
    the loop and its taking are traced, in that order, with no step between them; a
    command sent again with the same task is taken (and traced) without a restart."""
    fleet_name = "rtrace"
    with hub() as h:
        spec = RobotSpec(id="R", pose=(0.0, 0.0, 0.0))
        node = RobotNode(h.open(), fleet_name, spec, clock="realtime", rate=20.0)
        node.trace = []
        stop = threading.Event()
        th = threading.Thread(target=node.run, args=(stop,), daemon=True)
        th.start()
        test = h.open()
        stepped = threading.Condition()

        def on_pose(_: Any) -> None:
            with stepped:
                stepped.notify_all()
        sub = test.declare_subscriber(keys.pose(fleet_name, "R"), on_pose)
        cmds = [Command(version=1, law="goto", target=(1.0, 0.0, 0.0)),
                Command(version=2, law="goto", target=(0.0, 1.0, 0.0)),
                Command(version=3, law="goto", target=(0.0, 1.0, 0.0))]  # same task as 2

        def running(cmd: Command) -> bool:
            if node.cmd is not None and node.cmd.version == cmd.version:
                return True
            # Sent again after every step until taken: the first may race the subscription.
            test.put(keys.cmd(fleet_name, "R"), encode_cmd(cmd))
            return False
        try:
            for cmd in cmds:
                with stepped:
                    assert stepped.wait_for(partial(running, cmd), timeout=5.0), cmd
            assert node.members[0].applied == 2  # version 3 kept version 2's task running
        finally:
            stop.set()
            th.join(timeout=5)
            sub.undeclare()
            node.close()
    trace = node.trace
    for cmd in cmds:
        got = next(i for i, (k, v, _) in enumerate(trace) if (k, v) == ("cmd", cmd.version))
        took = next(i for i, (k, v, _) in enumerate(trace) if (k, v) == ("take", cmd.version))
        assert got < took and trace[got][2] <= trace[took][2]
        assert not any(k == "pub" for k, _, _ in trace[got:took]), trace[got:took + 1]
