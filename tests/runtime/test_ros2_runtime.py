"""ROS 2 on real Zenoh sessions: robots seen as ROS nodes and topics, nothing ROS on
the wire without the option, and an external member - a robot that speaks only ROS
(tests/runtime/ros_robot.py) - driven into formation and stopped by its watchdog."""

from __future__ import annotations

import json
import math
import threading
import time
from functools import partial
from pathlib import Path
from typing import Any

import pytest

from formation_lib.scenario import parse_scenario
from formation_lib.spec import RobotSpec
from services import keys
from services.client import robot_stats
from services.config import Clock, RobotConfig, Ros2Config
from services.messages import unpack
from services.ros2 import cdr, names

from .test_hosted import _column
from .zfix import RobotNode, fleet, hub, until

pytest.importorskip("rosbags")
from .ros_robot import TS, RosRobot  # noqa: E402 - only with rosbags


def _run(node: RobotNode, stop: threading.Event) -> threading.Thread:
    th = threading.Thread(target=node.run, args=(stop,), daemon=True)
    th.start()
    return th


def test_robots_are_ros_nodes_with_pose_and_odometry() -> None:
    with hub() as h:
        spec = RobotSpec(id="r1-a", pose=(1.0, -2.0, 0.5))
        node = RobotNode(h.open(), "ros", spec, ros2=Ros2Config(domain=7, namespace="/fl"))
        obs = h.open()
        got: dict[str, list[Any]] = {"pose": [], "odom": []}

        def on(kind: str, s: Any) -> None:
            got[kind].append((str(s.key_expr), s.payload.to_bytes(),
                              s.attachment.to_bytes() if s.attachment else None))
        subs = [obs.declare_subscriber(f"7/fl/r1_a/{k}/*/*", partial(on, k)) for k in got]
        stop = threading.Event()
        th = _run(node, stop)
        try:
            until(lambda: len(got["pose"]) >= 2 and len(got["odom"]) >= 2, "ROS poses", 10)
            tokens = sorted(str(r.ok.key_expr) for r in obs.liveliness().get("@ros2_lv/7/**")
                            if r.ok is not None)
        finally:
            stop.set()
            th.join(5)
            for s in subs:
                s.undeclare()
            node.close()
        zid = str(node.session.info.zid())
        kinds = [t.split("/")[5] for t in tokens]
        assert sorted(kinds) == ["MP", "MP", "NN"], tokens
        assert f"@ros2_lv/7/{zid}/" in tokens[0] and "/NN/%/%fl/r1_a" in " ".join(tokens)
        assert any(t.endswith(f"/MP/%/%fl/r1_a/%fl%r1_a%pose/geometry_msgs::msg::dds_::"
                              f"PoseStamped_/{names.POSE_STAMPED.rihs01}/::,10:,:,:,,")
                   for t in tokens)
        key, data, att = got["pose"][-1]
        assert key == f"7/fl/r1_a/pose/geometry_msgs::msg::dds_::PoseStamped_/" \
                      f"{names.POSE_STAMPED.rihs01}"
        msg: Any = TS.deserialize_cdr(data, "geometry_msgs/msg/PoseStamped")
        assert (msg.header.frame_id, msg.pose.position.x, msg.pose.position.y) == \
            ("world", 1.0, -2.0)
        odo: Any = TS.deserialize_cdr(got["odom"][-1][1], "nav_msgs/msg/Odometry")
        assert odo.child_frame_id == "r1_a/base_link" and odo.pose.pose.position.x == 1.0
        seqs = [names.read_attachment(a)[0] for _, _, a in got["pose"]]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
        gids = {names.read_attachment(a)[2] for _, _, a in got["pose"] + got["odom"]}
        assert len(gids) == 2  # one per publisher


def test_without_the_option_nothing_ros_goes_on_the_wire() -> None:
    with hub() as h:
        obs = h.open()
        heard: list[str] = []
        sub = obs.declare_subscriber("**", lambda s: heard.append(str(s.key_expr)))
        node = RobotNode(h.open(), "plain", RobotSpec(id="r1", pose=(0.0, 0.0, 0.0)))
        stop = threading.Event()
        th = _run(node, stop)
        try:
            until(lambda: len(heard) >= 2, "the robot's poses", 10)
            tokens = [r.ok for r in obs.liveliness().get("@ros2_lv/**") if r.ok is not None]
        finally:
            stop.set()
            th.join(5)
            sub.undeclare()
            node.close()
        assert tokens == []
        assert all(k.startswith("formation/") for k in heard), heard


def _text(data: bytes) -> str:
    msg: Any = TS.deserialize_cdr(data, "std_msgs/msg/String")
    return str(msg.data)


def test_the_formation_on_ros_graph_events_and_markers() -> None:
    sc = _column(3)
    with hub() as h:
        obs = h.open()
        got: dict[str, list[bytes]] = {"graph": [], "events": [], "markers": []}
        def on(kind: str, sample: Any) -> None:
            got[kind].append(sample.payload.to_bytes())
        subs = [obs.declare_subscriber(f"3/formation/{k}/*/*", partial(on, k)) for k in got]
        try:
            with fleet(h, sc, "rosf", ros2=Ros2Config(domain=3)) as (coord, _n, fstop):
                coord.run(fstop, 60)
                tokens = [str(r.ok.key_expr) for r in obs.liveliness().get("@ros2_lv/3/**")
                          if r.ok is not None]
        finally:
            for sub in subs:
                sub.undeclare()
    assert len(tokens) == 4 and any(t.endswith("/NN/%/%/formation") for t in tokens), tokens
    assert any("/MP/%/%/formation/%formation%markers/visualization_msgs::msg::dds_::"
               "MarkerArray_/" in t for t in tokens)
    graph = json.loads(_text(got["graph"][-1]))
    assert sorted(graph["ids"]) == ["r0", "r1", "r2"]
    kinds = [json.loads(_text(e))["kind"] for e in got["events"]]
    assert "joined" in kinds and "done" in kinds, kinds
    msg: Any = TS.deserialize_cdr(got["markers"][-1], "visualization_msgs/msg/MarkerArray")
    by_ns: dict[str, list[Any]] = {}
    for m in msg.markers:
        by_ns.setdefault(m.ns, []).append(m)
    assert len(by_ns["robots"]) == 3 and len(by_ns["slots"]) == 2
    assert sorted(m.text for m in by_ns["labels"]) == ["r0", "r1", "r2"]
    assert len(by_ns["edges"][0].points) == 4
    # Each slot lies where its follower is, within the formation's error.
    robots = sorted((m.pose.position.x, m.pose.position.y) for m in by_ns["robots"])
    for slot in by_ns["slots"]:
        sx, sy = slot.pose.position.x, slot.pose.position.y
        assert min(math.hypot(sx - x, sy - y) for x, y in robots) < 0.1


SCENARIO = (Path(__file__).parent / "external.toml").read_text()


@pytest.mark.parametrize("style", ["rmw", pytest.param("bridge", marks=pytest.mark.slow)])
def test_external_robot_keeps_its_slot_and_stops_when_its_odometry_does(style: str) -> None:
    """The follower's body is a ROS robot of its own (odometry from its boot pose, at
    the scenario's start pose in the world): the external member drives it into the
    slot; when its odometry stops, the member is lost within the watchdog's timeout
    and the robot gets zero twists."""
    sc = parse_scenario(SCENARIO)
    ros = Ros2Config(keys=style, origin=(-1.8, 0.2, 0.0))
    stop = threading.Event()
    with hub() as h:
        bot = RosRobot(h.open(), "tb3_0", keys=style)
        bt = threading.Thread(target=bot.run, args=(stop,), daemon=True)
        bt.start()
        obs = h.open()
        tel: list[dict[str, Any]] = []
        modes: list[tuple[float, str]] = []
        subs = [obs.declare_subscriber(keys.telemetry("ext"),
                                       lambda s: tel.append(unpack(s.payload.to_bytes()))),
                obs.declare_subscriber(keys.pose("ext", "tb3-0"), lambda s: modes.append(
                    (time.monotonic(), unpack(s.payload.to_bytes())["mode"])))]
        leader = [r for r in sc.setup.robots if r.id == "L"]
        rt = RobotConfig(clock=Clock.REALTIME, rate=20.0, timeout=0.3)
        try:
            ext = RobotNode(h.open(), "ext", next(r for r in sc.setup.robots if r.id != "L"),
                            config=rt, ros2=ros, external=True)
            et = _run(ext, stop)
            with fleet(h, sc, "ext", robots=leader, robot_kw={"clock": Clock.REALTIME},
                       clock=Clock.REALTIME) as (coord, _nodes, fstop):
                ct = threading.Thread(target=coord.run, args=(fstop,), daemon=True)
                ct.start()

                def held() -> bool:
                    # 2 s of telemetry (every edge within 5 cm and 3 deg).
                    recent = [m for m in tel[-20:] if m["edges"]]
                    return len(recent) == 20 and all(
                        abs(e["range_error"]) < 0.05 and abs(e["angle_error"]) < 0.052
                        for m in recent for e in m["edges"])
                t0 = time.monotonic()
                until(held, "the external robot in its slot", 90)
                print(f"held after {time.monotonic() - t0:.1f} s")
                assert bot.bad == 0 and len(bot.twists) > 50
                # Bad CDR on its odometry key is dropped and counted; the slot holds.
                odom_key = names.data_key(0, "/tb3_0/odom", names.ODOMETRY,
                                          style=names.KeyStyle(style))
                good = bot.odometry()
                bad = [good[:-40], good[:40], cdr.twist(1.0, 0.0), b"",
                       cdr.odometry(0, "odom", "b", math.nan, 0.0, 0.0, 0.0, 0.0)]
                for data in bad:
                    obs.put(odom_key, data)
                until(lambda: (robot_stats(obs, "ext", "tb3-0") or {}).get("dropped", {})
                      .get("odom", 0) >= len(bad), "the bad odometry counted", 10)
                assert held()
                assert all(abs(v) <= 0.5 and abs(w) <= 2.0 for _, v, w in bot.twists)
                t_silent = time.monotonic()
                bot.silent.set()
                until(lambda: modes and modes[-1][1] == "lost", "lost", 5)
                t_lost = next(t for t, m in modes if t >= t_silent and m == "lost")
                assert t_lost - t_silent < 0.3 + 0.5  # the timeout, a step, a delivery
                n = len(bot.twists)
                until(lambda: len(bot.twists) >= n + 5, "twists after the loss", 5)
                assert all((v, w) == (0.0, 0.0) for _, v, w in bot.twists[n:])
                fstop.set()
                ct.join(10)
        finally:
            stop.set()
            for s in subs:
                s.undeclare()
            bt.join(5)
            bot.close()
            if "et" in locals():
                et.join(5)
                ext.close()


def test_external_body_reads_pose_stamped_and_drives_within_its_limits() -> None:
    """The body alone: PoseStamped input placed by its origin, bad samples counted, the
    law's twist clipped, zero when stale."""
    from formation_lib.tracking import TrackerParams
    from services.ros2.external import ExternalBody

    P, Q = TS.types["geometry_msgs/msg/Point"], TS.types["geometry_msgs/msg/Quaternion"]
    pose_msg = TS.types["geometry_msgs/msg/PoseStamped"](
        header=TS.types["std_msgs/msg/Header"](stamp=TS.types["builtin_interfaces/msg/Time"](
            0, 0), frame_id="odom"),
        pose=TS.types["geometry_msgs/msg/Pose"](position=P(1.0, 0.0, 0.0),
                                                orientation=Q(0.0, 0.0, 0.0, 1.0)))
    data = bytes(TS.serialize_cdr(pose_msg, "geometry_msgs/msg/PoseStamped"))
    drops: list[str] = []
    twists: list[tuple[float, float]] = []
    spec = RobotSpec(id="e1", pose=(0.0, 0.0, 0.0),
                     tracker=TrackerParams(v_max=0.3, omega_max=1.0))
    cfg = Ros2Config(pose_input=True, origin=(5.0, 5.0, math.pi / 2), odom="/e1/pose_in")
    with hub() as h:
        obs = h.open()

        def on_twist(s: Any) -> None:
            msg: Any = TS.deserialize_cdr(s.payload.to_bytes(), "geometry_msgs/msg/Twist")
            twists.append((msg.linear.x, msg.angular.z))
        sub = obs.declare_subscriber("0/e1/cmd_vel/*/*", on_twist)
        key = f"0/e1/pose_in/geometry_msgs::msg::dds_::PoseStamped_/{names.POSE_STAMPED.rihs01}"
        first = threading.Event()

        def robot() -> None:  # its odometry, until the body has heard it
            while not first.wait(0.05):
                obs.put(key, data)
        pub_thread = threading.Thread(target=robot, daemon=True)
        pub_thread.start()  # (the body waits for its first sample)
        body = ExternalBody(h.open(), spec, cfg, timeout=0.3, first_wait=10.0,
                            drop=lambda why, detail: drops.append(why))
        try:
            first.set()
            pub_thread.join(5)
            x, y, th = body.pose1()
            assert (round(x, 9), round(y, 9), round(th, 9)) == (5.0, 6.0, round(math.pi / 2, 9))
            obs.put(key, data[:-8])
            obs.put(key, cdr.twist(0.1, 0.1))
            until(lambda: body.pose1() and len(drops) >= 2, "the bad samples counted", 5)
            assert drops == ["odom", "odom"]
            obs.put(key, data)
            until(lambda: body.pose1() and not body.lost, "fresh again", 5)
            body.step1(2.0, -5.0, 0.05)
            until(lambda: twists, "a twist", 5)
            assert twists[-1] == (0.3, -1.0)
            until(lambda: body.lost, "stale", 5)
            body.step1(2.0, -5.0, 0.05)
            until(lambda: len(twists) >= 2, "a second twist", 5)
            assert twists[-1] == (0.0, 0.0)
        finally:
            sub.undeclare()
            body.close()


def test_a_fleet_whose_ids_meet_in_ros_is_refused() -> None:
    from formation_lib.errors import FormationError
    from services.coordinator import Coordinator

    sc = parse_scenario(SCENARIO.replace('"L"', '"tb3_0"'))
    with hub() as h, pytest.raises(FormationError, match="'tb3_0' and 'tb3-0' are both"):
        Coordinator(h.open(), "meet", sc, ros2=Ros2Config())


def test_a_lockstep_run_with_an_external_member_is_refused_saying_why(
        caplog: pytest.LogCaptureFixture) -> None:
    sc = parse_scenario(SCENARIO)
    stop = threading.Event()
    with hub() as h:
        bot = RosRobot(h.open(), "tb3_0")
        bt = threading.Thread(target=bot.run, args=(stop,), daemon=True)
        bt.start()
        ext = RobotNode(h.open(), "extl", next(r for r in sc.setup.robots if r.id != "L"),
                        config=RobotConfig(clock=Clock.REALTIME), ros2=Ros2Config(
                            origin=(-1.8, 0.2, 0.0)), external=True)
        et = _run(ext, stop)
        try:
            with fleet(h, sc, "extl", robots=[r for r in sc.setup.robots if r.id == "L"],
                       join_timeout=30) as (coord, _nodes, fstop):
                assert coord.run(fstop, steps=50) is False
        finally:
            stop.set()
            et.join(5)
            ext.close()
            bt.join(5)
            bot.close()
    errors = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"
              and r.name == "formation.coordinator"]
    assert errors and "robot 'tb3-0' is external" in errors[-1], errors
    assert "run the fleet with --clock realtime" in errors[-1]
