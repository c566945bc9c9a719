"""CDR for the few ROS 2 messages a formation speaks, in and out.

ROS 2 puts messages on the wire as OMG CDR (XCDR1, little endian): a 4-byte
encapsulation header ``00 01 00 00``, then the fields in order, each primitive
aligned to its own size counted from the end of the header, strings as a
``uint32`` length (the closing NUL included) and their bytes, sequences as a
``uint32`` count and their elements. rmw_zenoh and zenoh-bridge-ros2dds carry
those bytes as the Zenoh payload unchanged.

The messages here are fixed (no generated code, nothing to install):
``geometry_msgs/msg/PoseStamped``, ``nav_msgs/msg/Odometry``,
``geometry_msgs/msg/Twist``, ``std_msgs/msg/String`` and
``visualization_msgs/msg/MarkerArray`` out; Odometry, PoseStamped and Twist in.
The tests hold every encoder and decoder to rosbags' CDR, byte for byte.

Decoders check what they read - the header, every length against what is left,
every number finite - and raise :class:`CdrError` (a
:class:`services.messages.MessageError`): a robot drops and counts such a message
like any other bad one.

>>> from services.ros2 import cdr
>>> data = cdr.twist(0.5, -0.25)
>>> len(data), cdr.read_twist(data)
(52, (0.5, -0.25))
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

from services.messages import MessageError

__all__ = ["CdrError", "Marker", "Odometry", "marker_array", "odometry", "pose_stamped",
           "read_odometry", "read_pose_stamped", "read_twist", "string", "twist",
           "yaw_of", "quaternion_z"]

#: XCDR1 little endian, no options.
HEADER = b"\x00\x01\x00\x00"
#: A frame id, namespace or text longer than this is refused on the way in (a length
#: field can claim up to 4 GiB).
MAX_STRING = 4096

_TIME = struct.Struct("<iI")
_F64 = struct.Struct("<d")
_U32 = struct.Struct("<I")
_I32 = struct.Struct("<i")
_POSE = struct.Struct("<7d")  # position x, y, z; orientation x, y, z, w
_VEC3X2 = struct.Struct("<6d")  # a Twist: linear, angular
_COV = struct.Struct("<36d")
_F32X4 = struct.Struct("<4f")
_F64X3 = struct.Struct("<3d")
_I32X3 = struct.Struct("<3i")

#: A covariance nobody measured: ROS's convention is zeros (REP 105 has no "unknown").
_ZERO_COV = bytes(_COV.size)


class CdrError(MessageError):
    """Bytes that are not the ROS 2 message they should be."""


def quaternion_z(theta: float) -> tuple[float, float]:
    """``(z, w)`` of the unit quaternion of a rotation by ``theta`` about z (rad)."""
    return math.sin(0.5 * theta), math.cos(0.5 * theta)


def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    """The heading (rad, in (-pi, pi]) of a rotation given as a quaternion: the angle
    of the body's x axis in the world's xy plane (any roll and pitch are ignored)."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


class _Writer:
    """A CDR body after the encapsulation header; offsets count from there."""

    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = bytearray(HEADER)

    def align(self, n: int) -> None:
        pad = -(len(self.buf) - 4) % n
        if pad:
            self.buf += b"\x00" * pad

    def pack(self, st: struct.Struct, *values: float | int, align: int = 8) -> None:
        self.align(align)
        self.buf += st.pack(*values)

    def u32(self, value: int) -> None:
        self.pack(_U32, value, align=4)

    def string(self, text: str) -> None:
        raw = text.encode()
        self.u32(len(raw) + 1)
        self.buf += raw + b"\x00"

    def stamp(self, stamp_ns: int, frame: str) -> None:
        """A ``std_msgs/Header``."""
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        self.pack(_TIME, sec, nsec, align=4)
        self.string(frame)

    def pose(self, x: float, y: float, theta: float) -> None:
        qz, qw = quaternion_z(theta)
        self.pack(_POSE, x, y, 0.0, 0.0, 0.0, qz, qw)


class _Reader:
    __slots__ = ("data", "at")

    def __init__(self, data: bytes, what: str) -> None:
        if len(data) < 4 or data[:2] != b"\x00\x01":
            raise CdrError(f"{what}: not little-endian CDR (header {bytes(data[:4]).hex()!r})")
        self.data = data
        self.at = 4

    def take(self, st: struct.Struct, align: int = 8) -> tuple[float | int, ...]:
        self.at += -(self.at - 4) % align
        end = self.at + st.size
        if end > len(self.data):
            raise CdrError(f"truncated: {len(self.data)} bytes, needs {end}")
        out = st.unpack_from(self.data, self.at)
        self.at = end
        return out

    def skip(self, st: struct.Struct, align: int = 8) -> None:
        self.at += -(self.at - 4) % align + st.size
        if self.at > len(self.data):
            raise CdrError(f"truncated: {len(self.data)} bytes, needs {self.at}")

    def floats(self, st: struct.Struct, what: str) -> tuple[float, ...]:
        out = self.take(st)
        if not all(math.isfinite(v) for v in out):
            raise CdrError(f"{what} is not finite: {out[:7]}")
        return out  # type: ignore[return-value]

    def string(self) -> str:
        (n,) = self.take(_U32, 4)
        assert isinstance(n, int)
        if n < 1 or n > MAX_STRING or self.at + n > len(self.data):
            raise CdrError(f"bad string length {n} ({len(self.data) - self.at} bytes left)")
        raw = self.data[self.at:self.at + n]
        self.at += n
        if raw[-1] != 0:
            raise CdrError("string without its closing NUL")
        try:
            return bytes(raw[:-1]).decode()
        except UnicodeDecodeError:
            raise CdrError("string is not UTF-8") from None

    def stamp(self) -> tuple[int, str]:
        sec, nsec = self.take(_TIME, 4)
        assert isinstance(sec, int) and isinstance(nsec, int)
        if nsec >= 1_000_000_000:
            raise CdrError(f"stamp nanoseconds out of range: {nsec}")
        return sec * 1_000_000_000 + nsec, self.string()

    def end(self, what: str) -> None:
        # CDR may pad the end to 4 or 8 bytes; anything longer is some other message.
        if len(self.data) - self.at >= 8:
            raise CdrError(f"{what}: {len(self.data) - self.at} bytes left over (another type?)")


def _pose_of(values: Sequence[float]) -> tuple[float, float, float]:
    x, y, _z, qx, qy, qz, qw = values
    if abs(qx * qx + qy * qy + qz * qz + qw * qw - 1.0) > 1e-3:
        raise CdrError(f"orientation is not a unit quaternion: {(qx, qy, qz, qw)}")
    return x, y, yaw_of(qx, qy, qz, qw)


def pose_stamped(stamp_ns: int, frame: str, x: float, y: float, theta: float) -> bytes:
    """``geometry_msgs/msg/PoseStamped``: a pose in the plane, at ``stamp_ns`` (ns)."""
    w = _Writer()
    w.stamp(stamp_ns, frame)
    w.pose(x, y, theta)
    return bytes(w.buf)


def odometry(stamp_ns: int, frame: str, child: str, x: float, y: float, theta: float,
             v: float, omega: float) -> bytes:
    """``nav_msgs/msg/Odometry``: the pose in ``frame``, the twist in the body's
    ``child`` frame (a unicycle's: forward speed ``v``, m/s, and turn rate ``omega``,
    rad/s), covariances zero."""
    w = _Writer()
    w.stamp(stamp_ns, frame)
    w.string(child)
    w.pose(x, y, theta)  # (aligned to 8 from here on: no padding inside)
    w.buf += _ZERO_COV + _VEC3X2.pack(v, 0.0, 0.0, 0.0, 0.0, omega) + _ZERO_COV
    return bytes(w.buf)


def twist(v: float, omega: float) -> bytes:
    """``geometry_msgs/msg/Twist`` of a unicycle: ``linear.x = v`` (m/s),
    ``angular.z = omega`` (rad/s)."""
    w = _Writer()
    w.pack(_VEC3X2, v, 0.0, 0.0, 0.0, 0.0, omega)
    return bytes(w.buf)


def string(text: str) -> bytes:
    """``std_msgs/msg/String``."""
    w = _Writer()
    w.string(text)
    return bytes(w.buf)


@dataclass(frozen=True)
class Odometry:
    """What a robot's odometry says, in the plane."""

    stamp_ns: int
    frame: str
    child: str
    x: float
    y: float
    theta: float
    v: float
    omega: float


def read_odometry(data: bytes) -> Odometry:
    """Decode ``nav_msgs/msg/Odometry`` (the twist is in the body frame: ``v`` is its
    ``linear.x``, ``omega`` its ``angular.z``)."""
    r = _Reader(data, "Odometry")
    stamp, frame = r.stamp()
    child = r.string()
    x, y, theta = _pose_of(r.floats(_POSE, "pose"))
    r.skip(_COV)
    tw = r.floats(_VEC3X2, "twist")
    r.skip(_COV)
    r.end("Odometry")
    return Odometry(stamp, frame, child, x, y, theta, tw[0], tw[5])


def read_pose_stamped(data: bytes) -> Odometry:
    """Decode ``geometry_msgs/msg/PoseStamped`` (no twist: ``v`` and ``omega`` are
    NaN, and ``child`` is empty)."""
    r = _Reader(data, "PoseStamped")
    stamp, frame = r.stamp()
    x, y, theta = _pose_of(r.floats(_POSE, "pose"))
    r.end("PoseStamped")
    return Odometry(stamp, frame, "", x, y, theta, math.nan, math.nan)


def read_twist(data: bytes) -> tuple[float, float]:
    """Decode ``geometry_msgs/msg/Twist`` as a unicycle's ``(v, omega)``."""
    r = _Reader(data, "Twist")
    tw = r.floats(_VEC3X2, "twist")
    r.end("Twist")
    return tw[0], tw[5]


@dataclass(frozen=True, kw_only=True)
class Marker:
    """One ``visualization_msgs/msg/Marker`` (the fields RViz draws a formation with).

    ``kind``: the Marker ``type`` (2 sphere, 3 cylinder, 4 line strip, 5 line list,
    9 text); ``points``: ``(x, y)`` pairs for lines; ``color``: RGBA in [0, 1];
    ``scale``: the Marker's (m); ``lifetime``: s (0: until replaced).
    """

    ns: str
    id: int
    kind: int
    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    color: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    points: Sequence[tuple[float, float]] = field(default_factory=tuple)
    text: str = ""
    action: int = 0  # ADD (3: DELETEALL)
    lifetime: float = 0.0


def _marker(w: _Writer, m: Marker, stamp_ns: int, frame: str) -> None:
    w.stamp(stamp_ns, frame)
    w.string(m.ns)
    w.pack(_I32X3, m.id, m.kind, m.action, align=4)
    w.pose(m.x, m.y, m.theta)
    w.pack(_F64X3, *m.scale)
    w.pack(_F32X4, *m.color, align=4)
    sec, nsec = divmod(int(round(m.lifetime * 1e9)), 1_000_000_000)
    w.pack(_TIME, sec, nsec, align=4)
    w.buf += b"\x00"  # frame_locked
    w.u32(len(m.points))
    for px, py in m.points:
        w.pack(_F64X3, px, py, 0.0)
    w.u32(0)  # colors
    w.string("")  # texture_resource
    w.stamp(0, "")  # texture: sensor_msgs/CompressedImage: header,
    w.string("")  # format,
    w.u32(0)  # data
    w.u32(0)  # uv_coordinates
    w.string(m.text)
    w.string("")  # mesh_resource
    w.string("")  # mesh_file: filename,
    w.u32(0)  # data
    w.buf += b"\x00"  # mesh_use_embedded_materials


def marker_array(markers: Sequence[Marker], stamp_ns: int, frame: str) -> bytes:
    """``visualization_msgs/msg/MarkerArray`` (the Marker of Humble and later, with
    its texture and mesh-file fields left empty)."""
    w = _Writer()
    w.u32(len(markers))
    for m in markers:
        _marker(w, m, stamp_ns, frame)
    return bytes(w.buf)
