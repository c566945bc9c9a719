"""ROS 2 on Zenoh without ROS: our CDR against rosbags' (another implementation, by
other people), our type hashes against rosbags' RIHS01 of each distribution's
definitions and against hashes seen on real rmw_zenoh graphs, our keys, tokens and
attachments against bytes rmw_zenoh itself put on the wire."""

from __future__ import annotations

import math
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_lib.errors import FormationError
from services.config import Ros2Config
from services.ros2 import cdr, names
from services.ros2.external import OdometryWatch

rosbags = pytest.importorskip("rosbags.typesys")
STORES = {"iron": rosbags.Stores.ROS2_IRON, "jazzy": rosbags.Stores.ROS2_JAZZY,
          "kilted": rosbags.Stores.ROS2_KILTED, "lyrical": rosbags.Stores.ROS2_LYRICAL}
TS = rosbags.get_typestore(rosbags.Stores.ROS2_JAZZY)
T = TS.types

# Seen on the wire, not computed here:
# - rmw_zenoh_cpp 0.2.13 (Jazzy): the demo talker's /chatter publisher token, in domain 87,
#   and the attachment of its third sample;
# - a Jazzy TurtleBot3 + Nav2 simulation on rmw_zenoh: the /odom and /cmd_vel hashes.
TALKER_TOKEN = ("@ros2_lv/87/78cf7f7f723020cd89f943acf3eb2710/0/11/MP/%/%/talker/%chatter/"
                "std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288"
                "021743503259e948f6b1a18/::,7:,:,:,,")
TALKER_ATTACHMENT = "0300000000000000dca5f02d39ace8181031b1bb10e2fda68e3b7018e216540748"
SEEN_HASHES = {
    "std_msgs/msg/String":
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "nav_msgs/msg/Odometry":
        "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "geometry_msgs/msg/Twist":
        "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
}

finite = st.floats(-1e6, 1e6, allow_nan=False)
angle = st.floats(-math.pi, math.pi)
text = st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=40)
stamp = st.integers(0, 2**31 * 10**9 - 1)


def ours_is_rosbags(data: bytes, typename: str) -> Any:
    """rosbags reads our bytes and writes them back the same."""
    msg = TS.deserialize_cdr(data, typename)
    assert bytes(TS.serialize_cdr(msg, typename)) == data
    return msg


# ----------------------------------------------------------------- type hashes
@pytest.mark.parametrize("distro", sorted(STORES))
@pytest.mark.parametrize("rtype", names.TYPES, ids=lambda t: t.name)
def test_type_hashes_are_rosbags_rihs01(rtype: names.RosType, distro: str) -> None:
    assert rosbags.get_typestore(STORES[distro]).hash_rihs01(rtype.name) == rtype.rihs01


@pytest.mark.parametrize("name", sorted(SEEN_HASHES))
def test_type_hashes_are_those_seen_on_rmw_zenoh(name: str) -> None:
    assert next(t for t in names.TYPES if t.name == name).rihs01 == SEEN_HASHES[name]


def test_humble_has_no_type_hash() -> None:
    assert names.data_key(0, "/r1/odom", names.ODOMETRY, distro="humble") == \
        "0/r1/odom/nav_msgs::msg::dds_::Odometry_/TypeHashNotSupported"


# ----------------------------------------------------------------- keys and tokens
def test_publisher_token_is_rmw_zenohs() -> None:
    assert names.endpoint_token("MP", 87, "78cf7f7f723020cd89f943acf3eb2710", 0, 11, "",
                                "talker", "/chatter", names.STRING, depth=7) == TALKER_TOKEN


def test_node_and_subscription_tokens() -> None:
    zid = "9af1aafc781a8c4dadfc184b7a33bf2c"
    assert names.node_token(0, zid, 61, "", "amcl") == f"@ros2_lv/0/{zid}/61/61/NN/%/%/amcl"
    assert names.node_token(3, zid, 2, "/fleet/a", "r1") == \
        f"@ros2_lv/3/{zid}/2/2/NN/%/%fleet%a/r1"
    assert names.endpoint_token("MS", 0, zid, 7, 364, "", "controller_server", "/odom",
                                names.ODOMETRY) == (
        f"@ros2_lv/0/{zid}/7/364/MS/%/%/controller_server/%odom/nav_msgs::msg::dds_::"
        f"Odometry_/{SEEN_HASHES['nav_msgs/msg/Odometry']}/::,10:,:,:,,")


def test_data_keys() -> None:
    assert names.data_key(0, "/r1/cmd_vel", names.TWIST) == \
        f"0/r1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{SEEN_HASHES['geometry_msgs/msg/Twist']}"
    assert names.data_key(5, "/a/b/pose", names.POSE_STAMPED, style=names.KeyStyle.BRIDGE) \
        == "a/b/pose"
    with pytest.raises(FormationError, match="0..232"):
        names.data_key(233, "/x", names.TWIST)


def test_attachment_is_rmw_zenohs_bytes() -> None:
    raw = bytes.fromhex(TALKER_ATTACHMENT)
    seq, stamp_ns, gid = names.read_attachment(raw)
    assert seq == 3 and len(gid) == 16
    assert names.attachment(seq, stamp_ns, gid) == raw
    for bad in (raw[:20], raw + b"\x00", b""):
        with pytest.raises(ValueError, match="not an rmw_zenoh attachment"):
            names.read_attachment(bad)


@given(st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True))
def test_ros_names_are_ros_names(rid: str) -> None:
    name = names.ros_name(rid)
    assert names._NAME.fullmatch(name), name
    assert "__" not in name and not name.endswith("_") and not name[0].isdigit()


def test_ros_name_mapping() -> None:
    assert [names.ros_name(r) for r in ("r1", "tb3-0", "7a", "a--b", "a_", "-", "_")] == \
        ["r1", "tb3_0", "r_7a", "a_b", "a", "r", "r"]
    with pytest.raises(FormationError, match="'a-b' and 'a_b' are both 'a_b'"):
        names.ros_names(["a-b", "c", "a_b"])
    assert names.ros_names(["a", "b-1"]) == {"a": "a", "b-1": "b_1"}


def test_config_is_checked() -> None:
    with pytest.raises(ValueError) as err:
        Ros2Config(domain=300, namespace="/9x", distro="foxy", keys="dds", frame="a b",
                   odom="odom topic", origin=(0.0, math.nan, 0.0))
    for what in ("domain", "namespace", "distro", "keys", "frame", "odom", "origin"):
        assert what in str(err.value)
    assert Ros2Config(namespace="/fleet/").namespace == "/fleet"


# ----------------------------------------------------------------- CDR, both ways
@settings(max_examples=60, deadline=None)
@given(stamp, text, text, finite, finite, angle, finite, finite)
def test_odometry_is_rosbags_odometry(ns: int, frame: str, child: str, x: float, y: float,
                                      th: float, v: float, w: float) -> None:
    data = cdr.odometry(ns, frame, child, x, y, th, v, w)
    msg = ours_is_rosbags(data, "nav_msgs/msg/Odometry")
    assert (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, msg.header.frame_id,
            msg.child_frame_id) == (ns, frame, child)
    assert (msg.pose.pose.position.x, msg.pose.pose.position.y) == (x, y)
    assert (msg.twist.twist.linear.x, msg.twist.twist.angular.z) == (v, w)
    back = cdr.read_odometry(data)
    assert math.isclose(math.cos(back.theta - th), 1.0, abs_tol=1e-12)
    assert (back.x, back.y, back.v, back.omega, back.child) == (x, y, v, w, child)


@settings(max_examples=40, deadline=None)
@given(stamp, text, finite, finite, angle)
def test_pose_stamped_is_rosbags(ns: int, frame: str, x: float, y: float, th: float) -> None:
    data = cdr.pose_stamped(ns, frame, x, y, th)
    msg = ours_is_rosbags(data, "geometry_msgs/msg/PoseStamped")
    q = msg.pose.orientation
    assert math.isclose(math.cos(cdr.yaw_of(q.x, q.y, q.z, q.w) - th), 1.0, abs_tol=1e-12)
    got = cdr.read_pose_stamped(data)
    assert (got.x, got.y, got.frame, got.stamp_ns) == (x, y, frame, ns)


@settings(max_examples=40, deadline=None)
@given(finite, finite, finite, finite, st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_rosbags_twist_and_odometry_read_by_ours(v: float, w: float, x: float, y: float,
                                                 qz: float, qx: float) -> None:
    V3 = T["geometry_msgs/msg/Vector3"]
    tw = T["geometry_msgs/msg/Twist"](linear=V3(v, 1.0, 2.0), angular=V3(3.0, 4.0, w))
    assert cdr.read_twist(bytes(TS.serialize_cdr(tw, "geometry_msgs/msg/Twist"))) == (v, w)
    assert cdr.twist(v, w) == bytes(TS.serialize_cdr(
        T["geometry_msgs/msg/Twist"](linear=V3(v, 0.0, 0.0), angular=V3(0.0, 0.0, w)),
        "geometry_msgs/msg/Twist"))
    norm = math.sqrt(qx * qx + qz * qz + 1.0)
    odo = rosbags_odometry(x, y, (qx / norm, 0.0, qz / norm, 1.0 / norm), v, w)
    got = cdr.read_odometry(odo)
    assert (got.x, got.y, got.v, got.omega) == (x, y, v, w)


def rosbags_odometry(x: float, y: float, q: tuple[float, float, float, float], v: float,
                     w: float, frame: str = "odom") -> bytes:
    import numpy as np

    P, Q, V3 = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"], \
        T["geometry_msgs/msg/Vector3"]
    msg = T["nav_msgs/msg/Odometry"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](1, 2),
                                        frame_id=frame),
        child_frame_id="base_footprint",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](position=P(x, y, 0.0), orientation=Q(*q)),
            covariance=np.arange(36, dtype=np.float64)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=V3(v, 0.0, 0.0), angular=V3(0, 0, w)),
            covariance=np.zeros(36)))
    return bytes(TS.serialize_cdr(msg, "nav_msgs/msg/Odometry"))


def test_string_and_markers_are_rosbags() -> None:
    msg = ours_is_rosbags(cdr.string('{"robots": ["r1", "é"]}'), "std_msgs/msg/String")
    assert msg.data == '{"robots": ["r1", "é"]}'
    markers = [cdr.Marker(ns="robots", id=0, kind=3, x=1.0, y=2.0, theta=0.5,
                          scale=(0.5, 0.5, 0.2), color=(0.1, 0.2, 0.3, 1.0)),
               cdr.Marker(ns="edges", id=1, kind=5, points=[(0.0, 0.0), (1.0, -1.0)],
                          lifetime=1.5),
               cdr.Marker(ns="labels", id=2, kind=9, text="r1")]
    msg = ours_is_rosbags(cdr.marker_array(markers, 3 * 10**9 + 7, "world"),
                          "visualization_msgs/msg/MarkerArray")
    m0, m1, m2 = msg.markers
    assert (m0.ns, m0.id, m0.type, m0.pose.position.x, m0.header.frame_id) == \
        ("robots", 0, 3, 1.0, "world")
    assert [(p.x, p.y) for p in m1.points] == [(0.0, 0.0), (1.0, -1.0)]
    assert (m1.lifetime.sec, m1.lifetime.nanosec, m2.text) == (1, 500_000_000, "r1")


# ----------------------------------------------------------------- bad CDR
GOOD = cdr.odometry(1, "odom", "base", 1.0, 2.0, 0.3, 0.1, 0.0)


@pytest.mark.parametrize("bad, why", [
    (GOOD[:-300], "truncated"),
    (GOOD[:3], "not little-endian"),
    (b"\x01\x00\x00\x00" + GOOD[4:], "not little-endian"),
    (cdr.twist(1.0, 0.0), "stamp|string|truncated"),
    (cdr.pose_stamped(1, "odom", 1.0, 2.0, 0.0), "string|truncated"),
    (cdr.odometry(1, "odom", "base", math.nan, 2.0, 0.0, 0.0, 0.0), "not finite"),
    (cdr.odometry(1, "odom", "base", 1.0, 2.0, 0.0, math.inf, 0.0), "not finite"),
    (GOOD[:12] + b"\xff\xff\xff\x7f" + GOOD[16:], "bad string length"),
    (GOOD + bytes(64), "left over"),
], ids=["truncated", "short", "big-endian", "twist", "pose", "nan", "inf", "length", "long"])
def test_bad_odometry_is_refused(bad: bytes, why: str) -> None:
    with pytest.raises(cdr.CdrError, match=why):
        cdr.read_odometry(bad)


def test_a_quaternion_that_is_no_rotation_is_refused() -> None:
    with pytest.raises(cdr.CdrError, match="unit quaternion"):
        cdr.read_odometry(rosbags_odometry(0.0, 0.0, (0.0, 0.0, 0.0, 0.0), 0.0, 0.0))


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=800))
def test_garbage_never_gets_through_as_anything_but_cdr_error(data: bytes) -> None:
    for read in (cdr.read_odometry, cdr.read_pose_stamped, cdr.read_twist):
        try:
            read(data)
        except cdr.CdrError:
            pass


# ----------------------------------------------------------------- the watchdog
@given(finite, finite, st.floats(0.01, 5.0), st.floats(0.01, 5.0), st.floats(0.0, 2.0),
       st.sampled_from([0.0, 0.5]))
def test_watch_twist_within_limits_and_zero_when_stale(v: float, w: float, vmax: float,
                                                       wmax: float, age: float,
                                                       vrev: float) -> None:
    watch = OdometryWatch((0.0, 0.0, 0.0), timeout=0.5, v_max=vmax, omega_max=wmax,
                          v_reverse=vrev)
    watch.take(0.0, 0.0, 0.0, now=10.0)
    sv, sw = watch.twist(v, w, 10.0 + age)
    if age > 0.5:
        assert (sv, sw) == (0.0, 0.0)
    else:
        assert -vrev <= sv <= vmax and abs(sw) <= wmax
        assert sv == min(max(v, -vrev), vmax) and sw == min(max(w, -wmax), wmax)
    assert watch.twist(math.nan, w, 10.0) == (0.0, 0.0)


@given(finite, finite, angle, st.tuples(finite, finite, angle))
def test_watch_puts_odometry_in_the_world(x: float, y: float, th: float,
                                          origin: tuple[float, float, float]) -> None:
    watch = OdometryWatch((0.0, 0.0, 0.0), timeout=1.0, v_max=1.0, omega_max=1.0,
                          origin=origin)
    watch.take(x, y, th, now=0.0)
    ox, oy, oth = origin
    wx, wy, wth = watch.pose
    # Back into the odometry frame by the inverse transform.
    bx = math.cos(oth) * (wx - ox) + math.sin(oth) * (wy - oy)
    by = -math.sin(oth) * (wx - ox) + math.cos(oth) * (wy - oy)
    assert math.isclose(bx, x, abs_tol=1e-6 * (1 + abs(x) + abs(ox)))
    assert math.isclose(by, y, abs_tol=1e-6 * (1 + abs(y) + abs(oy)))
    assert math.isclose(math.cos(wth - oth - th), 1.0, abs_tol=1e-9)


# ----------------------------------------------------------------- fleet-wide settings
ROS2_SCENARIO = """
name = "r"
duration = 1.0
[[robots]]
id = "a"
pose = [0.0, 0.0, 0.0]
[[robots]]
id = "b"
pose = [-2.0, 0.0, 0.0]
[formation]
shape = "column"
spacing = 2.0
[leader]
motion = "straight"
speed = 0.2
[init]
law = "none"
{ros2}
"""


def _flags(*argv: str) -> Any:
    import argparse

    from services.cli.common import add_ros2_args

    p = argparse.ArgumentParser()
    add_ros2_args(p, external=True)
    return p.parse_args(list(argv))


def test_a_scenario_turns_ros_on_for_the_fleet_and_flags_win(tmp_path: Any) -> None:
    from formation_lib.scenario import load_robot, parse_scenario
    from services.cli.common import ros2_config

    text = ROS2_SCENARIO.format(ros2='[ros2]\nenabled = true\ndomain = 4\nnamespace = "/f"')
    assert parse_scenario(text).ros2 == {"enabled": True, "domain": 4, "namespace": "/f"}
    path = tmp_path / "r.toml"
    path.write_text(text)
    table = load_robot(path).ros2
    cfg = ros2_config(_flags(), table)
    assert (cfg.domain, cfg.namespace, cfg.distro) == (4, "/f", "jazzy")
    assert ros2_config(_flags("--ros2-domain", "9", "--ros2-distro", "humble"), table).domain == 9
    assert ros2_config(_flags(), {}) is None  # nothing asked: nothing ROS
    assert ros2_config(_flags(), {"enabled": False, "domain": 3}) is None
    assert ros2_config(_flags("--ros2"), {}).domain == 0
    ext = ros2_config(_flags("--external", "--odom-topic", "/odom", "--origin", "1,2,90deg"))
    assert ext.odom == "/odom" and ext.origin[:2] == (1.0, 2.0)
    assert math.isclose(ext.origin[2], math.pi / 2)


def test_a_bad_ros2_table_is_refused_with_every_problem() -> None:
    from formation_lib.errors import ScenarioError
    from formation_lib.scenario import parse_scenario

    bad = '[ros2]\nenabled = "yes"\ndomain = 1.5\nnamespace = 3\nbridge = true'
    with pytest.raises(ScenarioError) as err:
        parse_scenario(ROS2_SCENARIO.format(ros2=bad))
    text = str(err.value)
    for what in ("ros2.enabled", "ros2.domain", "ros2.namespace", "ros2.bridge"):
        assert what in text, text
