"""Real-time mode: a robot follows its leader's extrapolated pose and brakes when it is lost."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from functools import partial
from typing import Any

import pytest

from formation_lib.commands import Command
from formation_lib.engine import RobotSpec
from formation_lib.tracking import TrackerParams
from services import keys
from services.client import ask, robot_stats
from services.config import Clock, RobotConfig
from services.messages import encode_cmd, encode_pose, unpack

from .test_hosted import _column
from .zfix import RobotNode, fleet, hub


@contextmanager
def _running(node: RobotNode) -> Iterator[tuple[threading.Event, threading.Thread]]:
    """``node`` run in a thread for the block; then stopped and closed."""
    stop = threading.Event()
    th = threading.Thread(target=node.run, args=(stop,), daemon=True)
    th.start()
    try:
        yield stop, th
    finally:
        stop.set()
        th.join(timeout=5)
        node.close()


def test_realtime_follower_keeps_then_marks_leader_lost() -> None:
    fleet_name = "rt"
    with hub() as h:
        spec = RobotSpec(id="F", pose=(-2.0, 0.3, 0.0), tracker=TrackerParams(v_max=1.5))
        node = RobotNode(h.open(), fleet_name, spec,
                         config=RobotConfig(clock=Clock.REALTIME, rate=20.0, timeout=0.3))
        with _running(node):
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
            sub.undeclare()


def test_a_traced_robot_takes_each_command_at_its_next_step() -> None:
    """A robot's trace (``--trace``: the benchmarks' change -> command figure): a
    command's arrival in the loop and its taking are traced, in that order, with no step
    between them; a command sent again with the same task is taken (and traced) without
    a restart."""
    fleet_name = "rtrace"
    with hub() as h:
        spec = RobotSpec(id="R", pose=(0.0, 0.0, 0.0))
        trace: list[tuple[str, int, int]] = []
        node = RobotNode(h.open(), fleet_name, spec,
                         config=RobotConfig(clock=Clock.REALTIME, rate=20.0),
                         tracer=lambda *e: trace.append(e))
        with _running(node):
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
                sub.undeclare()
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
        node = RobotNode(h.open(), fleet_name, spec,
                         config=RobotConfig(clock=Clock.REALTIME, rate=50.0))
        real, armed, failures = node.ctrl.step, threading.Event(), [0]

        def flaky(*a: Any, **kw: Any) -> Any:
            if armed.is_set() and failures[0] < 3:
                failures[0] += 1
                raise ZeroDivisionError("injected")
            return real(*a, **kw)
        node.ctrl.step = flaky  # type: ignore[method-assign]
        with _running(node) as (_, th):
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
                sub.undeclare()


def _until(pred: Any, timeout: float, pace: threading.Event, what: str,
           each: Any = None) -> None:
    """Wait (paced by ``pace``, 0.05 s, doing ``each`` every round) until ``pred``."""
    end = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        if each is not None:
            each()
        pace.wait(0.05)


def test_a_leader_started_again_counting_from_0_is_followed_at_once() -> None:
    """Real time, no coordinator to re-link it: the leader's process is started again
    under its id and counts its steps from 0. Its poses are of a new life, not stale
    ones to drop until their seq passes the last life's (the follower lost meanwhile)."""
    fleet_name = "reborn"
    with hub() as h:
        spec = RobotSpec(id="F", pose=(-2.0, 0.0, 0.0), tracker=TrackerParams(v_max=1.5))
        node = RobotNode(h.open(), fleet_name, spec,
                         config=RobotConfig(clock=Clock.REALTIME, rate=20.0, timeout=0.3))
        with _running(node):
            test = h.open()
            modes: list[str] = []
            sub = test.declare_subscriber(
                keys.pose(fleet_name, "F"),
                lambda s: modes.append(unpack(s.payload.to_bytes())["mode"]))
            cmd = Command(version=1, law="follow", leader="L", range=2.0, angle=0.0,
                          params={"init": "none", "keep": "pursuit", "k_s": 0.5})
            lead = test.declare_publisher(keys.pose(fleet_name, "L"))
            pace = threading.Event()
            life: dict[str, Any] = {"k": 0, "t0": time.monotonic(), "y": 0.0}

            def publish() -> None:
                t = time.monotonic() - life["t0"]
                if life["k"] % 10 == 0:  # the command may race the subscription: resend it
                    test.put(keys.cmd(fleet_name, "F"), encode_cmd(cmd))
                lead.put(encode_pose("L", life["k"], t, (0.5 * t, life["y"], 0.0), 0.5, 0.0,
                                     "keep"))
                life["k"] += 1

            try:
                _until(lambda: life["k"] >= 50 and modes[-1:] == ["keep"], 10, pace,
                       "F keeping behind L's first life", publish)
                held = set(node.leaders["L"].feed.poses)  # (F keeps the last ones by seq)
                s0 = min(held) + 1
                assert s0 in held
                pace.wait(0.5)  # the leader's process is down and started again
                _until(lambda: modes[-1:] == ["lost"], 3, pace, "F to call L lost")
                # The new life's first poses lost on the way (its session just opened): F
                # hears it from s0 on, a seq F holds a pose of from the first life.
                life.update(k=s0, t0=time.monotonic(), y=1.0)
                # Within 40 steps of the new life (fewer than the first's, whose poses F keeps
                # by seq), F keeps behind it again.
                _until(lambda: modes[-1:] == ["keep"], 2, pace, "F keeping behind L's new life",
                       publish)
                latest = node.leaders["L"].feed.latest
                assert latest is not None and latest[0]["seq"] < s0 + 40
                assert latest[0]["y"] == 1.0
                assert node.counters.dropped.get("out_of_order", 0) == 0, node.counters.dropped
            finally:
                sub.undeclare()


def test_a_neighbour_started_again_is_seen_where_its_new_life_is() -> None:
    """Collision avoidance listens to every robot's pose: a neighbour started again under
    its id (real time, seq from 0) must be seen where it is now, not kept as a ghost where
    its last life ended until its seq passes that life's."""
    from formation_lib.avoidance import AvoidanceParams

    fleet_name = "ghost"
    with hub() as h:
        spec = RobotSpec(id="A", pose=(0.0, 0.0, 0.0))
        node = RobotNode(h.open(), fleet_name, spec,
                         config=RobotConfig(clock=Clock.REALTIME, rate=20.0),
                         avoidance=AvoidanceParams())
        with _running(node):
            test = h.open()
            pub = test.declare_publisher(keys.pose(fleet_name, "B"))
            pace = threading.Event()
            life: dict[str, Any] = {"k": 0, "x": 5.0}

            def publish() -> None:
                pub.put(encode_pose("B", life["k"], 0.05 * life["k"], (life["x"], 0.0, 0.0), 0.0,
                                    0.0, "idle"))
                life["k"] += 1

            def seen() -> dict[str, Any]:
                return node.others.get("B") or {}

            _until(lambda: seen().get("seq", -1) >= 30, 10, pace, "B's first life", publish)
            pace.wait(0.5)  # B's process is down and started again
            life.update(k=0, x=-5.0)
            _until(lambda: seen().get("x") == -5.0 and seen()["seq"] >= 3, 2, pace,
                   "B where its new life is", publish)
            assert seen()["seq"] < 30
            # And within that life, a pose that goes back is still not taken: a pose of
            # C's, sent after it, says when it has been read.
            k = life["k"] - 1
            pub.put(encode_pose("B", 0, 0.0, (9.0, 9.0, 0.0), 0.0, 0.0, "idle"))
            test.put(keys.pose(fleet_name, "C"),
                     encode_pose("C", 0, 0.0, (0.0, 9.0, 0.0), 0.0, 0.0, "idle"))
            _until(lambda: "C" in node.others, 2, pace, "C's pose")
            assert seen()["seq"] == k and seen()["x"] == -5.0


def test_a_robot_removed_from_the_formation_stops_where_it_is() -> None:
    """Out of the formation (``remove``), a robot in real time stops at once and stays
    put, its follower re-attached to its leader; before, it ran its last command on and
    chased its old slot behind a leader still moving."""
    rt: dict[str, Any] = {"clock": "realtime", "rate": 20.0}
    with hub() as h, fleet(h, _column(3), "rtrm", robot_kw=rt, **rt) as (coord, nodes, stop):
        runner = threading.Thread(target=coord.run, args=(stop,), daemon=True)
        runner.start()
        obs = h.open()
        r1, pace = nodes[1], threading.Event()
        _until(lambda: r1.seq >= 20, 20, pace, "r1 at step 20")
        graph = ask(obs, "rtrm", "remove", {"id": "r1"})
        assert "r1" not in graph["ids"]
        _until(lambda: r1.cmd is not None and r1.cmd.law == "idle", 10, pace, "r1 idle")
        seq, pose, r0 = r1.seq, r1.pose().copy(), nodes[0].pose().copy()
        _until(lambda: r1.seq >= seq + 10, 10, pace, "r1 ten steps on")
        assert (r1.pose() == pose).all(), (pose, r1.pose())
        assert nodes[0].pose()[0] > r0[0] + 0.2  # while its old leader drove on
        assert coord.director.graph.leader_of("r2") == "r0"


def test_a_neighbour_not_heard_from_within_the_timeout_is_forgotten() -> None:
    """Collision avoidance keeps every robot's latest pose: one whose process ended stood
    for good where it ended (and moving on its last velocity, for the cone). Not heard
    from within the timeout, like a leader, it is not known to be anywhere: forgotten,
    its ghost out of our space, until it speaks again."""
    from formation_lib.avoidance import AvoidanceParams

    fleet_name = "gone"
    with hub() as h:
        spec = RobotSpec(id="A", pose=(0.0, 0.0, 0.0))
        node = RobotNode(h.open(), fleet_name, spec,
                         config=RobotConfig(clock=Clock.REALTIME, rate=20.0, timeout=0.3),
                         avoidance=AvoidanceParams())
        with _running(node):
            test = h.open()
            pub = test.declare_publisher(keys.pose(fleet_name, "B"))
            pace = threading.Event()
            k = {"seq": 0}

            def publish() -> None:
                pub.put(encode_pose("B", k["seq"], 0.05 * k["seq"], (2.0, 1.0, 0.0), 0.5,
                                    0.0, "keep"))
                k["seq"] += 1

            def ghosts() -> set[str]:
                return set(getattr(node.world, "_ghosts", {}))

            _until(lambda: "ghost-B" in ghosts(), 10, pace, "B in A's space", publish)
            assert "B" in node.others
            t0 = time.monotonic()
            _until(lambda: "B" not in node.others and "ghost-B" not in ghosts(), 3, pace,
                   "B forgotten")
            assert time.monotonic() - t0 >= 0.2  # (not before its timeout, 0.3 s)
            _until(lambda: "ghost-B" in ghosts(), 3, pace, "B back", publish)
