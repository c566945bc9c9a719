"""How the processes run: their settings and defaults, once.

The command line builds these from its flags (its help quotes these defaults) and
hands them to :func:`services.robot.main` and :func:`services.coordinator.main`;
tests and embedders build them directly.

>>> RobotConfig(clock=Clock.REALTIME, rate=50.0).rate
50.0
>>> RobotConfig(rate=-1.0)  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
formation_lib.errors.ParameterError: bad robot config: rate must be a finite number > 0 ...
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from formation_lib.errors import ParameterError, finite_number
from formation_lib.spec import DT, SUBSTEPS, BodyMode

if TYPE_CHECKING:
    from services.ros2.names import KeyStyle

__all__ = ["Clock", "CoordinatorConfig", "Ros2Config", "RobotConfig"]


class Clock(enum.StrEnum):
    """What paces a run."""

    LOCKSTEP = "lockstep"  # the coordinator's ticks: a run equals the in-process engine
    REALTIME = "realtime"  # each process's own timer


def _clock(value: object, problems: list[str]) -> Clock:
    try:
        return Clock(value)  # type: ignore[arg-type]
    except ValueError:
        problems.append(f"clock must be one of {[c.value for c in Clock]}, got {value!r:.40}")
        return Clock.LOCKSTEP


def _positive(problems: list[str], what: str, unit: str, value: object) -> None:
    if not (finite_number(value) and value > 0):  # type: ignore[operator]
        problems.append(f"{what} must be a finite number > 0 ({unit}), got {value!r:.40}")


@dataclass(frozen=True, kw_only=True)
class RobotConfig:
    """How a robot process runs its robots.

    Attributes
    ----------
    clock : Clock
        Lockstep: step on the coordinator's ticks, on the leader's pose of the step
        before; real time: on a timer, on the leader's latest pose.
    dt : float
        Step, s (lockstep ticks carry their own, which must agree).
    rate : float
        Real time: step rate, Hz.
    timeout : float
        Real time: a leader pose older than this is lost, s.
    mode : BodyMode
        pymunk body mode (in dynamic mode the robots of one host collide with each
        other, as in the in-process engine).
    substeps : int
        pymunk substeps per step.
    """

    clock: Clock = Clock.LOCKSTEP
    dt: float = DT
    rate: float = 20.0
    timeout: float = 0.5
    mode: BodyMode = BodyMode.KINEMATIC
    substeps: int = SUBSTEPS

    def __post_init__(self) -> None:
        problems: list[str] = []
        object.__setattr__(self, "clock", _clock(self.clock, problems))
        try:
            object.__setattr__(self, "mode", BodyMode(self.mode))
        except ValueError:
            problems.append(f"mode must be one of {[m.value for m in BodyMode]}, got "
                            f"{self.mode!r:.40}")
        _positive(problems, "dt", "s", self.dt)
        _positive(problems, "rate", "Hz", self.rate)
        _positive(problems, "timeout", "s", self.timeout)
        if isinstance(self.substeps, bool) or not (isinstance(self.substeps, int)
                                                   and self.substeps >= 1):
            problems.append(f"substeps must be an integer >= 1, got {self.substeps!r:.40}")
        if problems:
            raise ParameterError("bad robot config: " + "; ".join(problems))


@dataclass(frozen=True, kw_only=True)
class CoordinatorConfig:
    """How the coordinator runs a fleet.

    Attributes
    ----------
    clock : Clock
        Lockstep: it ticks each step once every robot's pose of the step before is in;
        real time: the robots step on their own and it watches.
    rate : float
        Real time: the fleet's step rate, Hz (what it expects of the robots).
    telemetry_every : int
        Steps between telemetry messages.
    join_timeout : float
        How long a run waits at its start for the scenario's robots to join, s.
    barrier_timeout : float
        Lockstep: how long a step waits for a robot's pose before it counts the robot
        as hung and goes on without it, s.
    deadline : float
        Real time: a robot silent for longer than this has hung, s.
    rtf : float or None
        Lockstep: pace the run to this real-time factor (None: as fast as the robots
        answer).
    relay : bool
        Lockstep: each tick carries the poses of the step before of the robots others
        follow, and robots drop their subscriptions to their leaders' keys.
    paused : bool
        Lockstep: wait at step 0, every robot joined, for a ``sim`` ``start`` or ``step``.
    state : Path or None
        Snapshot the graph to this file on every change, and carry on from it when
        started again (None: no snapshot).
    """

    clock: Clock = Clock.LOCKSTEP
    rate: float = 20.0
    telemetry_every: int = 10
    join_timeout: float = 30.0
    barrier_timeout: float = 10.0
    deadline: float = 2.0
    rtf: float | None = None
    relay: bool = False
    paused: bool = False
    state: Path | None = None

    def __post_init__(self) -> None:
        problems: list[str] = []
        object.__setattr__(self, "clock", _clock(self.clock, problems))
        for name, unit in (("rate", "Hz"), ("join_timeout", "s"), ("barrier_timeout", "s"),
                           ("deadline", "s")):
            _positive(problems, name, unit, getattr(self, name))
        if self.rtf is not None:
            _positive(problems, "rtf", "a factor", self.rtf)
        if isinstance(self.telemetry_every, bool) or not (
                isinstance(self.telemetry_every, int) and self.telemetry_every >= 1):
            problems.append(f"telemetry_every must be an integer >= 1, got "
                            f"{self.telemetry_every!r:.40}")
        if self.state is not None:
            object.__setattr__(self, "state", Path(self.state))
        if problems:
            raise ParameterError("bad coordinator config: " + "; ".join(problems))


@dataclass(frozen=True, kw_only=True)
class Ros2Config:
    """How robots and the coordinator speak ROS 2 on Zenoh (``docs/ros2.md``).

    Attributes
    ----------
    domain : int
        ROS domain id, 0..232 (the first chunk of every rmw_zenoh key).
    namespace : str
        ROS namespace the robots' topics go under (``""`` or ``/a/b``): robot ``r1``
        publishes ``<namespace>/r1/pose`` and ``<namespace>/r1/odom``.
    distro : str
        ROS distribution of the other side: ``humble`` has no type hashes in its
        keys; ``jazzy``, ``kilted`` and ``rolling`` do (the same ones).
    keys : str
        ``rmw`` (rmw_zenoh: typed keys, attachments, liveliness tokens) or
        ``bridge`` (zenoh-bridge-ros2dds: the plain topic name, raw CDR).
    frame : str
        ``frame_id`` of the poses and odometry published (the world's frame).
    odom : str or None
        An external robot's odometry topic (fully qualified; None:
        ``<namespace>/<robot>/odom``).
    cmd_vel : str or None
        An external robot's velocity command topic (None: ``<namespace>/<robot>/cmd_vel``).
    pose_input : bool
        An external robot reports ``geometry_msgs/msg/PoseStamped`` on ``odom``
        instead of ``nav_msgs/msg/Odometry``.
    origin : tuple of float
        Where the external robot's odometry frame lies in the world, ``(x, y, theta)``
        (m, m, rad): odometry starts where the robot booted, not where the scenario is.
    """

    domain: int = 0
    namespace: str = ""
    distro: str = "jazzy"
    keys: KeyStyle | str = "rmw"
    frame: str = "world"
    odom: str | None = None
    cmd_vel: str | None = None
    pose_input: bool = False
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        from services.ros2.names import DISTROS, KeyStyle, validate_namespace

        problems: list[str] = []
        if (isinstance(self.domain, bool) or not isinstance(self.domain, int)
                or not 0 <= self.domain <= 232):
            problems.append(f"domain must be an integer 0..232, got {self.domain!r:.40}")
        try:
            object.__setattr__(self, "namespace", validate_namespace(self.namespace))
        except ValueError as exc:
            problems.append(str(exc))
        if self.distro not in DISTROS:
            problems.append(f"distro must be one of {list(DISTROS)}, got {self.distro!r:.40}")
        try:
            object.__setattr__(self, "keys", KeyStyle(self.keys))
        except ValueError:
            problems.append(f"keys must be one of {[k.value for k in KeyStyle]}, got "
                            f"{self.keys!r:.40}")
        for name in ("odom", "cmd_vel"):
            topic = getattr(self, name)
            if topic is not None:
                try:
                    validate_namespace(topic)
                except ValueError:
                    problems.append(f"{name} must be a topic such as /r1/{name}, got "
                                    f"{topic!r:.60}")
        if (not isinstance(self.frame, str) or not self.frame
                or any(c.isspace() for c in self.frame)):
            problems.append(f"frame must be a frame id, got {self.frame!r:.40}")
        if len(self.origin) != 3 or not all(finite_number(v) for v in self.origin):
            problems.append(f"origin must be three finite numbers (m, m, rad), got "
                            f"{self.origin!r:.60}")
        if problems:
            raise ParameterError("bad ROS 2 config: " + "; ".join(problems))
