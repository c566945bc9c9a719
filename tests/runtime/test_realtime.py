"""Real-time mode: a robot follows its leader's extrapolated pose and brakes when it is lost."""

from __future__ import annotations

import threading
import time
from functools import partial
from typing import Any

import pytest

from formation_lib.commands import Command
from formation_lib.engine import RobotSpec
from formation_lib.tracking import TrackerParams
from services import keys
from services.client import robot_stats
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


def test_a_control_step_that_raises_holds_still_and_the_process_goes_on(
        caplog: pytest.LogCaptureFixture) -> None:
    """Commands are checked before a robot takes them, so a law that raises is a bug; it
    must still not end the process (the robot would vanish from the fleet): the robot
    holds still and says so, counts it, and steps again."""
    fleet_name = "fail"
    with hub() as h:
        spec = RobotSpec(id="G", pose=(0.0, 0.0, 0.0), tracker=TrackerParams(v_max=1.0))
        node = RobotNode(h.open(), fleet_name, spec, clock="realtime", rate=50.0)
        real, armed, failures = node.ctrl.step, threading.Event(), [0]

        def flaky(*a: Any, **kw: Any) -> Any:
            if armed.is_set() and failures[0] < 3:
                failures[0] += 1
                raise ZeroDivisionError("injected")
            return real(*a, **kw)
        node.ctrl.step = flaky  # type: ignore[method-assign]
        stop = threading.Event()
        th = threading.Thread(target=node.run, args=(stop,), daemon=True)
        th.start()
        test = h.open()
        seen: list[dict[str, Any]] = []
        cv = threading.Condition()

        def on_pose(s: Any) -> None:
            with cv:
                seen.append(unpack(s.payload.to_bytes()))
                cv.notify_all()
        sub = test.declare_subscriber(keys.pose(fleet_name, "G"), on_pose)
        cmd = Command(version=1, law="goto", target=(20.0, 0.0, 0.0))
        try:
            with cv:
                for _ in range(100):  # the command may race the subscription: resend it
                    test.put(keys.cmd(fleet_name, "G"), encode_cmd(cmd))
                    if cv.wait_for(lambda: seen and seen[-1]["v"] > 0.1, 0.1):
                        break
                assert seen and seen[-1]["v"] > 0.1, seen[-3:]
                armed.set()
                at = len(seen)
                assert cv.wait_for(lambda: failures[0] == 3 and len(seen) > at + 10
                                   and seen[-1]["v"] > 0.1, 10), seen[-5:]
                after = list(seen[at:])
            assert th.is_alive()
            held = [m for m in after if m["mode"] == "hold"]
            assert len(held) == 3 and all(m["v"] == 0.0 and m["omega"] == 0.0 for m in held)
            seqs = [m["seq"] for m in after]
            assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # no step skipped
            st = robot_stats(test, fleet_name, "G")
            assert st is not None and st["dropped"] == {"step_failed": 3}, st
            assert st["mode"] != "hold"  # stepping again
            errs = [r for r in caplog.records if "control step failed" in r.getMessage()]
            assert errs and errs[0].exc_info is not None
            assert errs[0].exc_info[0] is ZeroDivisionError
        finally:
            stop.set()
            th.join(timeout=5)
            sub.undeclare()
            node.close()
