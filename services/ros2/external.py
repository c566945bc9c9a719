"""External robots: formation members whose bodies are elsewhere.

A real robot (a TurtleBot's ``odom`` and ``cmd_vel``) or one simulated by
another tool (Gazebo) joins a formation through a robot process started with
``formation robot --external``: the process reads the robot's odometry from ROS
2 topics on Zenoh, publishes it as the member's ``robots/<id>/pose``, runs the
member's law on it and sends the law's ``(v, omega)`` as a
``geometry_msgs/msg/Twist`` on the robot's ``cmd_vel``, within its limits.

:class:`OdometryWatch` is the part that decides (no I/O: odometry samples and
timestamps in, a pose and a twist out), with the watchdog: no odometry for the
timeout and the twist is zero and the member ``lost``. :class:`ExternalBody` is
the :class:`formation_lib.stepper.Physics` a robot process steps in place of a
pymunk body: its pose is the last odometry, its step sends the twist.

An external robot cannot be stepped on a lockstep clock (it moves on its own
time): real time only.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh

from formation_lib.angles import wrap1
from formation_lib.limits import MAX_COORD
from formation_lib.spec import RobotSpec
from services.config import Ros2Config

from . import cdr
from .names import ODOMETRY, POSE_STAMPED, TWIST, ros_name, topic_name
from .topics import RosNode, RosPublisher, RosSubscription

__all__ = ["ExternalBody", "OdometryWatch", "FIRST_WAIT", "INBOX"]

log = logging.getLogger("formation.external")

#: How long an external robot's process waits at its start for the robot's first
#: odometry, s, before it joins at its scenario pose as ``lost``.
FIRST_WAIT = 30.0
#: Odometry samples kept between two steps (the newest; older ones are counted).
INBOX = 64


class OdometryWatch:
    """The external robot's state as its odometry tells it, and the twist it gets.

    Parameters
    ----------
    pose : (x, y, theta)
        Where it is until its first odometry (m, m, rad; in the world).
    timeout : float
        Odometry older than this (s) is no odometry: the twist is zero, the robot lost.
    v_max, omega_max : float
        Its limits (m/s, rad/s): every twist sent is clipped to them.
    v_reverse : float
        The fastest it backs up, m/s (0: a twist never backs it up).
    origin : (x, y, theta)
        Where the odometry frame lies in the world.

    Examples
    --------
    >>> w = OdometryWatch((0.0, 0.0, 0.0), timeout=0.5, v_max=0.2, omega_max=1.0)
    >>> w.lost(0.0), w.twist(1.0, -3.0, 0.0)
    (True, (0.0, 0.0))
    >>> w.take(1.0, 2.0, 0.5, now=10.0)
    >>> w.lost(10.2), w.twist(1.0, -3.0, 10.2), w.pose
    (False, (0.2, -1.0), (1.0, 2.0, 0.5))
    >>> w.lost(10.6), w.twist(1.0, -3.0, 10.6)
    (True, (0.0, 0.0))
    """

    def __init__(self, pose: tuple[float, float, float], *, timeout: float, v_max: float,
                 omega_max: float, origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 v_reverse: float = 0.0) -> None:
        self.pose = (float(pose[0]), float(pose[1]), float(pose[2]))
        self.timeout, self.v_max, self.omega_max = timeout, v_max, omega_max
        self.v_min = 0.0 - v_reverse
        ox, oy, oth = origin
        self._c, self._s, self._o = math.cos(oth), math.sin(oth), (ox, oy, oth)
        self.heard: float | None = None  # when the last odometry came (monotonic s)
        self.samples = 0

    @staticmethod
    def refuses(x: float, y: float) -> str | None:
        """Why an odometry position cannot be a robot's (past ``limits.MAX_COORD``, where
        every distance from it overflows), or None.

        >>> OdometryWatch.refuses(1.0, -2.0), OdometryWatch.refuses(0.0, 1e300)
        (None, 'odometry (0, 1e+300) is more than 1e+07 m out')
        """
        if abs(x) > MAX_COORD or abs(y) > MAX_COORD:
            return f"odometry ({x:g}, {y:g}) is more than {MAX_COORD:g} m out"
        return None

    def take(self, x: float, y: float, theta: float, *, now: float) -> None:
        """One odometry pose (in the odometry frame), heard at ``now`` (s)."""
        ox, oy, oth = self._o
        self.pose = (ox + self._c * x - self._s * y, oy + self._s * x + self._c * y,
                     wrap1(oth + theta))
        self.heard = now
        self.samples += 1

    def lost(self, now: float) -> bool:
        """No odometry yet, or none for longer than the timeout."""
        return self.heard is None or now - self.heard > self.timeout

    def twist(self, v: float, omega: float, now: float) -> tuple[float, float]:
        """What to send for the law's ``(v, omega)``: it clipped to the limits, or zero
        when the robot is lost (or the law's numbers are not finite)."""
        if self.lost(now) or not (math.isfinite(v) and math.isfinite(omega)):
            return 0.0, 0.0
        return (min(max(v, self.v_min), self.v_max),
                min(max(omega, -self.omega_max), self.omega_max))


class ExternalBody:
    """A :class:`formation_lib.stepper.Physics` of one robot whose body is elsewhere.

    Odometry arrives in Zenoh callbacks and waits in a queue; it is decoded when the
    robot's loop reads the pose (a bad message is dropped and counted through
    ``drop(reason, detail)``). A step sends the watch's twist on ``cmd_vel``.
    """

    lone = True

    def __init__(self, session: zenoh.Session, spec: RobotSpec, cfg: Ros2Config, *,
                 timeout: float, drop: Callable[[str, object], None],
                 first_wait: float = FIRST_WAIT) -> None:
        name = ros_name(spec.id)
        self.cfg = cfg
        self.drop = drop
        self.watch = OdometryWatch(spec.pose, timeout=timeout, v_max=spec.tracker.v_max,
                                   omega_max=spec.tracker.omega_max, origin=cfg.origin,
                                   v_reverse=spec.tracker.v_reverse)
        self.odom_topic = cfg.odom or topic_name(cfg.namespace, name, "odom")
        self.cmd_topic = cfg.cmd_vel or topic_name(cfg.namespace, name, "cmd_vel")
        self.inbox: deque[tuple[bytes, float]] = deque(maxlen=INBOX)
        self.overflow = 0  # samples the inbox pushed out before the loop read them
        self.arrived = threading.Event()
        self.node = RosNode(session, cfg, name, cfg.namespace)
        self.cmd = RosPublisher(self.node, self.cmd_topic, TWIST,
                                congestion=zenoh.CongestionControl.BLOCK)
        self.read = cdr.read_pose_stamped if cfg.pose_input else cdr.read_odometry
        self.sub = RosSubscription(self.node, self.odom_topic,
                                   POSE_STAMPED if cfg.pose_input else ODOMETRY, self._post)
        self.sent: tuple[float, float] = (0.0, 0.0)
        if not self.arrived.wait(first_wait):
            log.warning("robot %s: no odometry on %s (key %s) in %g s: it joins at its "
                        "scenario pose, lost", spec.id, self.odom_topic, self.sub.key,
                        first_wait)

    def _post(self, sample: zenoh.Sample) -> None:
        # A callback: queue the bytes (a burst keeps the newest INBOX, counting the rest).
        if len(self.inbox) == INBOX:
            self.overflow += 1
        self.inbox.append((sample.payload.to_bytes(), time.monotonic()))
        self.arrived.set()

    def _drain(self) -> None:
        if self.overflow:
            n, self.overflow = self.overflow, 0
            for _ in range(n):
                self.drop("odom_overflow", "odometry came faster than the robot stepped")
        for _ in range(len(self.inbox)):
            data, seen = self.inbox.popleft()
            try:
                odo = self.read(data)
            except cdr.CdrError as exc:
                self.drop("odom", exc)
                continue
            if (why := self.watch.refuses(odo.x, odo.y)) is not None:
                self.drop("odom", why)
                continue
            self.watch.take(odo.x, odo.y, odo.theta, now=seen)

    @property
    def lost(self) -> bool:
        return self.watch.lost(time.monotonic())

    def pose1(self) -> tuple[float, float, float]:
        self._drain()
        return self.watch.pose

    def poses(self) -> np.ndarray:
        return np.array([self.pose1()])

    def step1(self, v: float, omega: float, dt: float) -> None:
        self.sent = self.watch.twist(v, omega, time.monotonic())
        self.cmd.put(cdr.twist(*self.sent))

    def step(self, v: Any, omega: Any, dt: float) -> None:
        self.step1(float(np.asarray(v).reshape(-1)[0]), float(np.asarray(omega).reshape(-1)[0]),
                   dt)

    def set_ghosts(self, ghosts: dict[str, tuple[float, float, float, float]]) -> None:
        """(Nothing to collide with here: the robot's own world has its obstacles.)"""

    def stop(self) -> None:
        """Send a zero twist (the process is ending: the robot must not run on)."""
        self.sent = (0.0, 0.0)
        self.cmd.put(cdr.twist(0.0, 0.0))

    def close(self) -> None:
        self.sub.close()
        self.cmd.close()
        self.node.close()
