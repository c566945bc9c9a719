"""ROS 2 publishers on Zenoh: a robot's pose and odometry, seen by ROS 2 tools.

:class:`RosNode` is one ROS node on a Zenoh session (its ``NN`` token) and
:class:`RosPublisher` one of its publishers (its ``MP`` token, its key, its
attachment). :class:`RobotTopics` gives every robot of a host its node with
``<namespace>/<robot>/pose`` (``geometry_msgs/msg/PoseStamped``) and
``<namespace>/<robot>/odom`` (``nav_msgs/msg/Odometry``), both in the frame of
the :class:`services.config.Ros2Config`.

Header stamps are the wall clock (what ``ros2 topic echo`` and RViz expect
without ``use_sim_time``); the simulated time of a pose stays in the
formation's own pose message.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from typing import Any

import zenoh

from services.config import Ros2Config

from . import cdr
from .names import (
    ODOMETRY,
    POSE_STAMPED,
    KeyStyle,
    RosType,
    attachment,
    data_key,
    endpoint_token,
    gid,
    node_token,
    ros_names,
    topic_name,
)

__all__ = ["RobotTopics", "RosNode", "RosPublisher", "RosSubscription"]


class RosNode:
    """A ROS 2 node on ``session``: its token (rmw style) and its entities' ids."""

    _ids = itertools.count(1)  # entity ids, unique in the process (rmw_zenoh: per session)

    def __init__(self, session: zenoh.Session, cfg: Ros2Config, name: str,
                 namespace: str = "") -> None:
        self.session, self.cfg, self.name = session, cfg, name
        self.namespace = namespace
        self.zid = str(session.info.zid())
        self.id = next(self._ids)
        self.tokens: list[Any] = []
        if cfg.keys is KeyStyle.RMW:
            self.tokens.append(session.liveliness().declare_token(
                node_token(cfg.domain, self.zid, self.id, namespace, name)))

    def token(self, kind: str, topic: str, rtype: RosType) -> str:
        """Declare a publisher's (``MP``) or subscription's (``MS``) token on ``topic``
        (rmw style; nothing for the bridge, which discovers for itself); returns its key
        expression (a publisher's GID is made from it)."""
        ke = endpoint_token(kind, self.cfg.domain, self.zid, self.id, next(self._ids),
                            self.namespace, self.name, topic, rtype, distro=self.cfg.distro)
        if self.cfg.keys is KeyStyle.RMW:
            self.tokens.append(self.session.liveliness().declare_token(ke))
        return ke

    def close(self) -> None:
        for tok in self.tokens:
            tok.undeclare()
        self.tokens.clear()


class RosPublisher:
    """One ROS 2 publisher: puts CDR on its topic's key, with rmw_zenoh's attachment
    (sequence number from 1, wall-clock stamp, its GID) in the rmw style."""

    def __init__(self, node: RosNode, topic: str, rtype: RosType, *,
                 congestion: zenoh.CongestionControl = zenoh.CongestionControl.DROP) -> None:
        cfg = node.cfg
        self.key = data_key(cfg.domain, topic, rtype, distro=cfg.distro, style=KeyStyle(cfg.keys))
        self.rmw = cfg.keys is KeyStyle.RMW
        self.gid = gid(node.token("MP", topic, rtype))
        self.seq = 0
        self.pub = node.session.declare_publisher(self.key, express=False,
                                                  congestion_control=congestion)

    def put(self, data: bytes, stamp_ns: int | None = None) -> None:
        self.seq += 1
        if self.rmw:
            now = time.time_ns() if stamp_ns is None else stamp_ns
            self.pub.put(data, attachment=attachment(self.seq, now, self.gid))
        else:
            self.pub.put(data)

    def close(self) -> None:
        self.pub.undeclare()


class RosSubscription:
    """One ROS 2 subscription's presence (its ``MS`` token) and its Zenoh subscriber on
    the topic's key, any type hash (a Humble publisher has none)."""

    def __init__(self, node: RosNode, topic: str, rtype: RosType, callback: Any) -> None:
        cfg = node.cfg
        key = data_key(cfg.domain, topic, rtype, distro=cfg.distro, style=KeyStyle(cfg.keys))
        self.key = key if cfg.keys is not KeyStyle.RMW else key.rsplit("/", 1)[0] + "/*"
        node.token("MS", topic, rtype)
        self.sub = node.session.declare_subscriber(self.key, callback)

    def close(self) -> None:
        self.sub.undeclare()


class RobotTopics:
    """Every hosted robot as a ROS 2 node with its pose and odometry topics."""

    def __init__(self, session: zenoh.Session, ids: Sequence[str], cfg: Ros2Config) -> None:
        self.cfg = cfg
        names = ros_names(ids)
        self.nodes: list[RosNode] = []
        self.pose: list[RosPublisher] = []
        self.odom: list[RosPublisher] = []
        self.child: list[str] = []
        for rid in ids:
            node = RosNode(session, cfg, names[rid], cfg.namespace)
            self.nodes.append(node)
            self.pose.append(RosPublisher(node, topic_name(cfg.namespace, names[rid], "pose"),
                                          POSE_STAMPED))
            self.odom.append(RosPublisher(node, topic_name(cfg.namespace, names[rid], "odom"),
                                          ODOMETRY))
            self.child.append(f"{names[rid]}/base_link")

    def publish(self, P: Sequence[Sequence[float]], V: Sequence[Sequence[float]]) -> None:
        """Each robot's pose ``P[k] = (x, y, theta)`` and velocity ``V[k] = (v, omega)``."""
        now = time.time_ns()
        frame = self.cfg.frame
        for k, pub in enumerate(self.pose):
            x, y, th = P[k]
            pub.put(cdr.pose_stamped(now, frame, x, y, th), now)
            self.odom[k].put(cdr.odometry(now, frame, self.child[k], x, y, th, V[k][0],
                                          V[k][1]), now)

    def close(self) -> None:
        for pub in self.pose + self.odom:
            pub.close()
        for node in self.nodes:
            node.close()
