"""A ROS 2 robot that is not ours: a unicycle that speaks only CDR on ROS 2 keys.

It publishes ``nav_msgs/msg/Odometry`` on ``<name>/odom`` (in its odometry frame,
starting at the origin, as a real robot's does) and drives on the
``geometry_msgs/msg/Twist`` it hears on ``<name>/cmd_vel``. Everything ROS here
comes from rosbags (CDR, RIHS01 hashes) and from key and token strings written out
by hand as rmw_zenoh spells them - none of the project's ROS code - so that an
external member driven by it is checked against another implementation.

In process: :class:`RosRobot`. As a process (the fault test)::

    python tests/runtime/ros_robot.py --connect tcp/127.0.0.1:7447 --name tb3
"""

from __future__ import annotations

import argparse
import math
import signal
import threading
import time
from typing import Any

import zenoh
from rosbags.typesys import Stores, get_typestore
from zenoh.ext import Int64, z_serialize

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
ODOM, TWIST = "nav_msgs/msg/Odometry", "geometry_msgs/msg/Twist"


class RosRobot:
    """The robot; :meth:`run` it in a thread, set :attr:`silent` to stop its odometry
    (it keeps driving on the last twist, as a robot whose odometry link broke)."""

    def __init__(self, session: zenoh.Session, name: str, *, domain: int = 0,
                 keys: str = "rmw", rate: float = 20.0) -> None:
        self.session, self.name, self.rate = session, name, rate
        self.pose = [0.0, 0.0, 0.0]
        self.twist = (0.0, 0.0)
        self.twists: list[tuple[float, float, float]] = []  # (monotonic s, v, omega)
        self.bad = 0
        self.silent = threading.Event()
        self.lock = threading.Lock()
        self.rmw = keys == "rmw"
        odom_hash, twist_hash = TS.hash_rihs01(ODOM), TS.hash_rihs01(TWIST)
        if self.rmw:
            odom_key = f"{domain}/{name}/odom/nav_msgs::msg::dds_::Odometry_/{odom_hash}"
            cmd_key = f"{domain}/{name}/cmd_vel/geometry_msgs::msg::dds_::Twist_/{twist_hash}"
            zid = str(session.info.zid())
            lv = f"@ros2_lv/{domain}/{zid}/1"
            self.tokens = [session.liveliness().declare_token(t) for t in (
                f"{lv}/1/NN/%/%/{name}_base",
                f"{lv}/2/MP/%/%/{name}_base/%{name}%odom/nav_msgs::msg::dds_::Odometry_/"
                f"{odom_hash}/::,10:,:,:,,",
                f"{lv}/3/MS/%/%/{name}_base/%{name}%cmd_vel/geometry_msgs::msg::dds_::Twist_/"
                f"{twist_hash}/::,10:,:,:,,")]
        else:
            odom_key, cmd_key = f"{name}/odom", f"{name}/cmd_vel"
            self.tokens = []
        self.pub = session.declare_publisher(odom_key)
        self.sub = session.declare_subscriber(cmd_key, self._on_twist)
        self.seq = 0
        self.gid = bytes(range(16))

    def _on_twist(self, sample: zenoh.Sample) -> None:
        try:
            msg: Any = TS.deserialize_cdr(sample.payload.to_bytes(), TWIST)
            v, w = float(msg.linear.x), float(msg.angular.z)
        except Exception:
            self.bad += 1
            return
        with self.lock:
            self.twist = (v, w)
            self.twists.append((time.monotonic(), v, w))

    def odometry(self) -> bytes:
        x, y, th = self.pose
        v, w = self.twist
        V3, P, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Point"], \
            T["geometry_msgs/msg/Quaternion"]
        import numpy as np

        ns = time.time_ns()
        msg = T[ODOM](
            header=T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](ns // 10**9, ns % 10**9),
                frame_id=f"{self.name}/odom"),
            child_frame_id=f"{self.name}/base_footprint",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=T["geometry_msgs/msg/Pose"](
                    position=P(x, y, 0.0),
                    orientation=Q(0.0, 0.0, math.sin(th / 2), math.cos(th / 2))),
                covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T[TWIST](linear=V3(v, 0.0, 0.0), angular=V3(0.0, 0.0, w)),
                covariance=np.zeros(36)))
        return bytes(TS.serialize_cdr(msg, ODOM))

    def step(self, dt: float) -> None:
        with self.lock:
            v, w = self.twist
        x, y, th = self.pose
        if abs(w) < 1e-9:
            x, y = x + v * dt * math.cos(th), y + v * dt * math.sin(th)
        else:  # the exact arc
            x += v / w * (math.sin(th + w * dt) - math.sin(th))
            y -= v / w * (math.cos(th + w * dt) - math.cos(th))
        th = math.atan2(math.sin(th + w * dt), math.cos(th + w * dt))
        self.pose = [x, y, th]

    def run(self, stop: threading.Event) -> None:
        period = 1.0 / self.rate
        nxt = time.monotonic()
        while not stop.is_set():
            self.step(period)
            if not self.silent.is_set():
                self.seq += 1
                att: Any = z_serialize((Int64(self.seq), Int64(time.time_ns()), self.gid))
                if self.rmw:
                    self.pub.put(self.odometry(), attachment=att)
                else:
                    self.pub.put(self.odometry())
            nxt += period
            stop.wait(max(0.0, nxt - time.monotonic()))

    def close(self) -> None:
        self.sub.undeclare()
        self.pub.undeclare()
        for t in self.tokens:
            t.undeclare()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", required=True)
    ap.add_argument("--name", required=True)
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--keys", choices=["rmw", "bridge"], default="rmw")
    ap.add_argument("--silent-after", type=float, help="stop the odometry after this many s")
    args = ap.parse_args()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{args.connect}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as session:
        robot = RosRobot(session, args.name, domain=args.domain, keys=args.keys)
        if args.silent_after is not None:
            timer = threading.Timer(args.silent_after, robot.silent.set)
            timer.daemon = True
            timer.start()
        print("ready", flush=True)
        try:
            robot.run(stop)
        finally:
            robot.close()
            print(f"pose {robot.pose} twists {len(robot.twists)} bad {robot.bad}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
