"""What every command group shares: argument types, the parser class, stop signals."""

from __future__ import annotations

import argparse
import math
import re
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from formation_lib.ids import id_problem
from formation_lib.limits import MAX_COORD, MAX_SPEED, MAX_TURN_RATE


def _floats(text: str, n: int) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(
            f"expected {n} finite comma-separated numbers, got {text!r}")
    if any(abs(v) > MAX_COORD for v in vals):
        raise argparse.ArgumentTypeError(
            f"expected coordinates within {MAX_COORD:g} m of the origin, got {text!r}")
    return vals


_UNITS = {"deg": math.pi / 180, "rad": 1.0}


def _angle_in(text: str, unit: str) -> float:
    """An angle in radians from ``text``: a number in ``unit`` (``deg`` or ``rad``), or one
    that names its own unit (``90deg``, ``1.57rad``)."""
    t = text.strip()
    for suffix in _UNITS:
        if t.endswith(suffix):
            t, unit = t[:-len(suffix)].strip(), suffix
            break
    try:
        v = float(t)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected an angle ({unit} unless it ends in deg or rad), got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite angle, got {text!r}")
    return v * _UNITS[unit]


def _turn_rate(text: str) -> float:
    """An argparse type: a turn rate > 0 in degrees per second (or ending in ``rad``:
    rad/s), as rad/s."""
    try:
        v = _angle_in(text, "deg")
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"expected a number > 0 (deg/s, or rad/s ending in rad: 2rad), got {text!r}"
        ) from None
    if not 0 < v <= MAX_TURN_RATE:
        raise argparse.ArgumentTypeError(
            f"expected a number > 0 and at most {MAX_TURN_RATE:g} rad/s (a turn rate), got "
            f"{text!r}")
    return v


def add_log_args(p: argparse.ArgumentParser) -> None:
    """``-q/--quiet`` and ``-v/--verbose`` for a service: what it says on stderr."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_const", dest="log_level", const="WARNING",
                   help="say only what goes wrong")
    g.add_argument("-v", "--verbose", action="store_const", dest="log_level", const="DEBUG",
                   help="say everything, down to each message dropped")


def _degrees(text: str) -> float:
    """An argparse type: an angle in degrees (or ending in ``rad``), as radians."""
    return _angle_in(text, "deg")


def _pose(text: str) -> list[float]:
    """An argparse type: ``X,Y,THETA`` (m, m, and THETA in radians unless it ends in
    ``deg``), THETA as radians."""
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(
            f"expected X,Y,THETA (m, m, rad; or THETA ending in deg), got {text!r}")
    xy = _floats(",".join(parts[:2]), 2)
    return [*xy, _angle_in(parts[2], "rad")]


def _number(text: str, *, zero: bool) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and (v >= 0 if zero else v > 0)):
        raise argparse.ArgumentTypeError(
            f"expected a finite number {'>=' if zero else '>'} 0, got {text!r}")
    return v


def _positive(text: str) -> float:
    """An argparse type: a finite number > 0 (a rate, a period, a size)."""
    return _number(text, zero=False)


def _speed(text: str, *, zero: bool = False) -> float:
    """An argparse type: a speed, m/s, > 0 (``zero``: >= 0) and at most ``MAX_SPEED``."""
    v = _number(text, zero=zero)
    if v > MAX_SPEED:
        raise argparse.ArgumentTypeError(f"expected a speed of at most {MAX_SPEED:g} m/s, got "
                                         f"{text!r}")
    return v


def _non_negative(text: str) -> float:
    """An argparse type: a finite number >= 0 (a time into a run)."""
    return _number(text, zero=True)


def _count(text: str) -> int:
    """An argparse type: a whole number >= 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return v


def _robot_id(text: str) -> str:
    """An argparse type: a valid robot id."""
    problem = id_problem(text)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return text


def _progress() -> Any:
    """A ``progress(k, total)`` callback for a run: a line with the steps, the rate and
    the time left, on stderr (rewritten in place on a terminal)."""
    from services.progress import ProgressLine

    line: list[ProgressLine] = []

    def progress(k: int, total: int) -> None:
        if not line:
            line.append(ProgressLine(sys.stderr, total, "steps"))
        line[0].update(k, force=k == total)
        if k == total:
            line[0].close()
    return progress


def _say_outliers(cmd: str, n: int) -> None:
    if n:
        print(f"formation {cmd}: left out {n} poses of steps far from the run's others "
              f"(stray seqs)", file=sys.stderr)


def _given(args: argparse.Namespace, *names: str) -> dict[str, Any]:
    """The flags among ``names`` that were given: the rest keep the service's defaults."""
    return {n: getattr(args, n) for n in names if getattr(args, n) is not None}


STOP_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM})


@contextmanager
def _stop_signals() -> Iterator[threading.Event]:
    """An event set by SIGINT/SIGTERM while the block runs: services close their sessions
    and exit cleanly.

    The signals are taken by a thread of their own (``sigwait``) and blocked in the main
    thread, instead of by a handler that runs wherever the main thread is: a
    ``queue.SimpleQueue.get(timeout)`` such a handler interrupts can block for good
    (CPython 3.11 recomputes the time left after the handler and, when that has gone
    negative, waits with no timeout: a robot whose inbox stayed empty never exited,
    about one SIGTERM in 500), and ``Event.set()`` in a handler deadlocks if the main
    thread holds that event's lock. Threads started in the block inherit the mask;
    one started before it (numpy's) that takes a signal has the handler forward it to
    the signal thread. Enter it before the session opens. On the way out the mask and
    the handlers are put back.
    """
    stop = threading.Event()
    done = threading.Event()

    def take() -> None:
        while not done.is_set():
            signal.sigwait(STOP_SIGNALS)
            if not done.is_set():
                stop.set()
    th = threading.Thread(target=take, name="stop-signals", daemon=True)
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    th.start()
    ident = th.ident
    assert ident is not None

    def forward(sig: int, _frame: Any) -> None:
        signal.pthread_kill(ident, sig)  # (no lock taken here, unlike stop.set())
    handlers = {sig: signal.signal(sig, forward) for sig in STOP_SIGNALS}
    try:
        yield stop
    finally:
        done.set()
        signal.pthread_kill(ident, signal.SIGTERM)  # its sigwait takes it and it ends
        th.join(timeout=5)
        for sig, h in handlers.items():
            signal.signal(sig, h)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Help that shows each option's default (unless its help already says what it is)
    and keeps the examples of a command's epilog as they are written."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if ("default" not in text and action.default not in (None, False, argparse.SUPPRESS)
                and action.option_strings and action.nargs != 0):
            shown = (",".join(map(str, action.default)) if isinstance(action.default, list)
                     else action.default)
            if shown != "":
                text += f" (default: {shown})".replace("%", "%%")
        return text


def examples(*lines: str) -> str:
    """A command's help epilog: its examples, one command a line."""
    return "examples:\n" + "".join(f"  {line}\n" for line in lines)


class _Parser(argparse.ArgumentParser):
    """argparse that takes a value starting with a minus sign and a digit as a value,
    not an option: ``--pose -3,1,0``, ``--heading -45deg``, ``--target -1,1``. argparse
    alone takes only plain negative numbers (``-45``) as values, and refused the rest
    with "expected one argument". No option of ours looks like that. Its help shows
    defaults (:class:`HelpFormatter`)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)
        # (what argparse matches such values with; subparsers are made of this class)
        self._negative_number_matcher = re.compile(r"^-\.?\d")



def add_ros2_args(p: argparse.ArgumentParser, *, external: bool) -> None:
    """The ROS 2 flags (docs/ros2.md) of a robot process or the coordinator; those not
    given come from the scenario's ``[ros2]`` table, else the defaults."""
    import os

    from services.config import Ros2Config

    env_domain = os.environ.get("ROS_DOMAIN_ID")
    g = p.add_argument_group("ROS 2 (rmw_zenoh or zenoh-bridge-ros2dds on the same Zenoh)")
    g.add_argument("--ros2", action="store_true",
                   help="also publish ROS 2 topics: each robot's pose and odometry "
                   "(robots), the graph, the events and RViz markers (coordinator); also "
                   "on when the scenario's [ros2] says enabled = true")
    g.add_argument("--ros2-domain", type=int, default=None if env_domain is None
                   else int(env_domain),
                   help=f"ROS domain id (default: ROS_DOMAIN_ID, else {Ros2Config.domain})")
    g.add_argument("--ros2-namespace",
                   help="namespace of the robots' topics: /NS/<robot>/pose (default: none)")
    g.add_argument("--ros2-distro", choices=["humble", "jazzy", "kilted", "rolling"],
                   help="the ROS side's distribution: humble keys carry no type hash "
                   f"(default {Ros2Config.distro})")
    g.add_argument("--ros2-keys", choices=["rmw", "bridge"],
                   help="rmw: rmw_zenoh's keys, attachments and graph tokens; bridge: "
                   f"zenoh-bridge-ros2dds's plain topic keys (default {Ros2Config.keys})")
    if not external:
        return
    g.add_argument("--external", action="store_true",
                   help="the robot's body is elsewhere (a real robot, Gazebo): read its "
                   "pose from ROS 2 odometry, send the law's commands as cmd_vel twists; "
                   "real time only, one robot, its --timeout is the odometry watchdog")
    g.add_argument("--odom-topic", help="its odometry topic (default /NS/<robot>/odom)")
    g.add_argument("--odom-type", choices=["odometry", "pose"], default="odometry",
                   help="nav_msgs/Odometry or geometry_msgs/PoseStamped (default %(default)s)")
    g.add_argument("--cmd-vel-topic", help="its velocity topic (default /NS/<robot>/cmd_vel)")
    g.add_argument("--origin", type=_pose, default=[0.0, 0.0, 0.0],
                   help="where its odometry frame lies in the world, X,Y,THETA (m, m, rad "
                   "or deg; default 0,0,0)")


def ros2_config(args: argparse.Namespace, table: Any = None) -> Any:
    """The :class:`services.config.Ros2Config` of the ROS 2 flags over the scenario's
    ``[ros2]`` table (``table``), or None when the process speaks no ROS (no
    ``--ros2``, no ``--external``, no ``enabled = true``)."""
    table = dict(table or {})
    external = getattr(args, "external", False)
    if not (args.ros2 or external or table.pop("enabled", False)):
        return None
    table.pop("enabled", None)
    from services.config import Ros2Config

    given = {k: v for k, v in (("domain", args.ros2_domain), ("namespace", args.ros2_namespace),
                               ("distro", args.ros2_distro), ("keys", args.ros2_keys))
             if v is not None}
    if external:
        given.update(odom=args.odom_topic, cmd_vel=args.cmd_vel_topic,
                     pose_input=args.odom_type == "pose", origin=tuple(args.origin))
    return Ros2Config(**{**table, **given})
