"""ROS 2 names, Zenoh keys and liveliness tokens, as rmw_zenoh spells them.

Every ROS 2 key of the project is built here (the formation's own keys are in
:mod:`services.keys`). Two key styles:

``rmw`` (rmw_zenoh, the ROS 2 Zenoh middleware, Jazzy and later)
    Data on ``<domain>/<topic>/<dds type>/<type hash>``: the fully qualified topic
    without its leading slash (``/r1/odom`` -> ``0/r1/odom/...``), the DDS type name
    (``nav_msgs::msg::dds_::Odometry_``), the type's RIHS01 hash. Every put carries
    an attachment: sequence number (int64), source timestamp (int64, ns) and a
    16-byte GID, serialised as ``zenoh.ext.z_serialize`` does (33 bytes). Graph
    discovery (``ros2 node list``, ``ros2 topic list``) reads liveliness tokens::

        @ros2_lv/<domain>/<zid>/<node id>/<node id>/NN/%/<ns>/<node>
        @ros2_lv/<domain>/<zid>/<node id>/<entity id>/MP/%/<ns>/<node>/<topic>/<type>/<hash>/<qos>

    with ``/`` in names written ``%`` and an empty namespace as ``%`` (``MS`` for a
    subscription). Humble's rmw_zenoh has no type hashes: ``TypeHashNotSupported``.

``bridge`` (zenoh-bridge-ros2dds)
    Data on the plain topic name (``r1/odom``), raw CDR, no attachment, no tokens
    (the bridge discovers the DDS side itself).

A robot id becomes a ROS name by :func:`ros_name`: ROS names allow ``[A-Za-z0-9_]``,
must not start with a digit and must not repeat underscores; ids also allow ``-``.

>>> ros_name("r1"), ros_name("tb3-0"), ros_name("7a")
('r1', 'tb3_0', 'r_7a')
>>> data_key(0, "/r1/odom", ODOMETRY)
'0/r1/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0'
"""

from __future__ import annotations

import enum
import hashlib
import re
from collections.abc import Iterable
from dataclasses import dataclass

from zenoh import ZBytes
from zenoh.ext import Int64, ZDeserializeError, z_deserialize, z_serialize

from formation_lib.errors import FormationError
from formation_lib.ids import validate_id

__all__ = ["DISTROS", "KeyStyle", "MARKER_ARRAY", "ODOMETRY", "POSE_STAMPED", "RosType",
           "STRING", "TWIST", "TYPES", "attachment", "data_key", "gid", "node_token",
           "endpoint_token", "qos_string", "read_attachment", "ros_name", "ros_names",
           "topic_name", "validate_namespace"]

ADMIN_SPACE = "@ros2_lv"
#: Humble's rmw_zenoh puts this where later distributions put the type hash.
NO_HASH = "TypeHashNotSupported"
#: The distributions whose key formats and type hashes this module speaks.
DISTROS = ("humble", "jazzy", "kilted", "rolling")


class KeyStyle(enum.StrEnum):
    """Where ROS 2 data lives on Zenoh."""

    RMW = "rmw"  # rmw_zenoh: typed keys, attachments, liveliness tokens
    BRIDGE = "bridge"  # zenoh-bridge-ros2dds: the plain topic name, raw CDR


@dataclass(frozen=True)
class RosType:
    """A ROS 2 message type: its name and its RIHS01 type hash (REP 2011)."""

    name: str  # "nav_msgs/msg/Odometry"
    rihs01: str  # "RIHS01_<64 hex>"

    @property
    def dds(self) -> str:
        """The DDS type name rmw_zenoh keys carry: ``nav_msgs::msg::dds_::Odometry_``."""
        pkg, kind, short = self.name.split("/")
        return f"{pkg}::{kind}::dds_::{short}_"

    def hash_for(self, distro: str) -> str:
        return NO_HASH if distro == "humble" else self.rihs01


# The same in Iron, Jazzy, Kilted and Rolling (tests/test_ros2.py holds them to rosbags'
# hashes of each distribution's definitions, and to hashes seen on real rmw_zenoh graphs).
POSE_STAMPED = RosType("geometry_msgs/msg/PoseStamped",
                       "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8")
ODOMETRY = RosType("nav_msgs/msg/Odometry",
                   "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0")
TWIST = RosType("geometry_msgs/msg/Twist",
                "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a")
STRING = RosType("std_msgs/msg/String",
                 "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")
MARKER_ARRAY = RosType("visualization_msgs/msg/MarkerArray",
                       "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf")
TYPES = (POSE_STAMPED, ODOMETRY, TWIST, STRING, MARKER_ARRAY)

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def ros_name(rid: str) -> str:
    """Robot id -> a ROS name token: each run of ``-`` and ``_`` becomes one ``_``
    (ROS names repeat no underscore), a trailing one is dropped, and an id that starts
    with a digit (or is all ``-``) gets an ``r_`` in front. Not one-to-one
    (``a-b`` and ``a_b`` are both ``a_b``): :func:`ros_names` refuses a fleet where
    two ids meet."""
    validate_id(rid)
    name = re.sub(r"[-_]+", "_", rid)
    if len(name) > 1:
        name = name.rstrip("_")
    if not name or name[0].isdigit() or name == "_":
        name = "r_" + name.lstrip("_")
    return name.rstrip("_") or "r"


def ros_names(ids: Iterable[str]) -> dict[str, str]:
    """Each id's :func:`ros_name`; :class:`FormationError` if two ids get one name."""
    out: dict[str, str] = {}
    seen: dict[str, str] = {}
    problems = []
    for rid in ids:
        name = ros_name(rid)
        if name in seen and seen[name] != rid:
            problems.append(f"robots {seen[name]!r} and {rid!r} are both {name!r} in ROS "
                            "(ROS names have no '-' and no repeated '_'): rename one")
        seen.setdefault(name, rid)
        out[rid] = name
    if problems:
        raise FormationError("robot ids that ROS cannot tell apart", problems)
    return out


def validate_namespace(ns: str) -> str:
    """A ROS namespace: ``""`` or ``/a/b`` (tokens as ROS names); returned without a
    trailing slash."""
    ns = ns.rstrip("/")
    if ns and not (ns.startswith("/") and all(
            _NAME.fullmatch(t) and "__" not in t for t in ns[1:].split("/"))):
        raise FormationError("invalid ROS namespace", [
            f"{ns!r:.60}: a namespace is '' or '/' followed by names of [A-Za-z0-9_] "
            "(not starting with a digit) separated by '/'"])
    return ns


def topic_name(namespace: str, robot: str, topic: str) -> str:
    """The fully qualified topic of a robot: ``<namespace>/<robot>/<topic>``."""
    return f"{validate_namespace(namespace)}/{robot}/{topic}"


def _mangle(name: str) -> str:
    return name.replace("/", "%") if name else "%"


def data_key(domain: int, topic: str, rtype: RosType, *, distro: str = "jazzy",
             style: KeyStyle = KeyStyle.RMW) -> str:
    """The Zenoh key of a topic's data (``topic``: fully qualified, ``/a/b``)."""
    bare = topic.strip("/")
    if style is KeyStyle.BRIDGE:
        return bare
    return f"{_domain(domain)}/{bare}/{rtype.dds}/{rtype.hash_for(distro)}"


def _domain(domain: int) -> int:
    if isinstance(domain, bool) or not isinstance(domain, int) or not 0 <= domain <= 232:
        raise FormationError("invalid ROS domain", [f"a ROS domain id is 0..232, got {domain!r}"])
    return domain


def qos_string(depth: int = 10) -> str:
    """rmw_zenoh's QoS chunk for the default profile (reliable, volatile, keep last
    ``depth``): fields left empty are the defaults."""
    return f"::,{depth}:,:,:,,"


def node_token(domain: int, zid: str, node_id: int, namespace: str, node: str) -> str:
    """The liveliness token of a node (``NN``)."""
    return (f"{ADMIN_SPACE}/{_domain(domain)}/{zid}/{node_id}/{node_id}/NN/%/"
            f"{_mangle(namespace)}/{node}")


def endpoint_token(kind: str, domain: int, zid: str, node_id: int, entity_id: int,
                   namespace: str, node: str, topic: str, rtype: RosType, *,
                   distro: str = "jazzy", depth: int = 10) -> str:
    """The liveliness token of a publisher (``kind="MP"``) or subscription (``"MS"``)."""
    if kind not in ("MP", "MS"):
        raise ValueError(f"kind is MP or MS, got {kind!r}")
    return (f"{ADMIN_SPACE}/{_domain(domain)}/{zid}/{node_id}/{entity_id}/{kind}/%/"
            f"{_mangle(namespace)}/{node}/{_mangle(topic)}/{rtype.dds}/"
            f"{rtype.hash_for(distro)}/{qos_string(depth)}")


def gid(token: str) -> bytes:
    """A 16-byte GID for an entity, from its liveliness token (rmw_zenoh hashes the
    token too; any stable, unique 16 bytes will do)."""
    return hashlib.blake2b(token.encode(), digest_size=16).digest()


def attachment(seq: int, stamp_ns: int, source_gid: bytes) -> bytes:
    """rmw_zenoh's attachment: sequence number and source timestamp (int64, ns) and
    the 16-byte GID, as Zenoh's own serialiser writes them (33 bytes: two
    little-endian int64, then the GID's length, one byte, and its bytes)."""
    if len(source_gid) != 16:
        raise ValueError(f"a GID is 16 bytes, got {len(source_gid)}")
    return z_serialize((Int64(seq), Int64(stamp_ns), bytes(source_gid))).to_bytes()


def read_attachment(data: bytes) -> tuple[int, int, bytes]:
    """``(seq, stamp_ns, gid)`` of an rmw_zenoh attachment; ValueError if it is not one."""
    if len(data) != 33:  # (Zenoh's deserialiser leaves what follows unread)
        raise ValueError(f"not an rmw_zenoh attachment: {len(data)} bytes, not 33")
    try:
        seq, stamp, g = z_deserialize(tuple[Int64, Int64, bytes], ZBytes(bytes(data)))
    except ZDeserializeError as exc:
        raise ValueError(f"not an rmw_zenoh attachment: {exc}") from None
    if len(g) != 16:
        raise ValueError(f"not an rmw_zenoh attachment: a GID of {len(g)} bytes")
    return int(seq), int(stamp), bytes(g)
