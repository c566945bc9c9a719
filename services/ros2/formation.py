"""The formation's own state as ROS 2 topics, where a ROS user looks for it.

The coordinator started with ``--ros2`` is a ROS node ``<namespace>/formation``
with three topics:

- ``<namespace>/formation/graph`` (``std_msgs/msg/String``): the graph as JSON,
  the coordinator's ``graph`` reply (``docs/protocol.md``), on every change and
  again every :data:`GRAPH_EVERY` s for a subscriber that comes late. JSON in a
  String rather than a message of our own: ``ros2 topic echo`` shows it and any
  node can read it without building an interface package first.
- ``<namespace>/formation/events`` (``std_msgs/msg/String``): each event as JSON.
- ``<namespace>/formation/markers`` (``visualization_msgs/msg/MarkerArray``) for
  RViz: each robot a cylinder of its radius coloured by its mode, with its id;
  the edges leader -> follower as lines; each follower's slot as a flat disc.

:func:`formation_markers` is the drawing (pure); :class:`FormationTopics` the
publishers.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence

import numpy as np
import zenoh

from formation_lib.approach import slot_point
from services.config import Ros2Config
from services.scene import MODE_COLORS

from . import cdr
from .names import MARKER_ARRAY, STRING
from .topics import RosNode, RosPublisher

__all__ = ["FormationTopics", "formation_markers", "GRAPH_EVERY", "MODE_RGBA"]

#: The graph is published again after this long without a change, s.
GRAPH_EVERY = 2.0
#: A robot's colour by its mode: the Foxglove scene's, as RViz takes them (RGBA).
MODE_RGBA = {mode: (*rgb, 0.9) for mode, rgb in MODE_COLORS.items()}
_CYLINDER, _LINE_LIST, _TEXT, _DELETEALL = 3, 5, 9, 3

Pose = tuple[float, float, float, str]  # x, y, theta, mode


def formation_markers(poses: Mapping[str, Pose], edges: Sequence[tuple[str, str, float, float]],
                      radii: Mapping[str, float], *, radius: float = 0.25) -> list[cdr.Marker]:
    """RViz markers of a formation: a DELETEALL (robots that left vanish), then each
    robot's body and label, the edges and the slots.

    ``poses``: id -> ``(x, y, theta, mode)``; ``edges``: ``(leader, follower, range,
    angle)``; ``radii``: id -> m (``radius`` for the others). Marker ids are the robot's
    place in ``sorted(poses)`` (bodies ``2k``, labels ``2k + 1``).

    Examples
    --------
    >>> ms = formation_markers({"a": (0.0, 0.0, 0.0, "keep"), "b": (-2.1, 0.0, 0.0, "keep")},
    ...                        [("a", "b", 2.0, 0.0)], {})
    >>> [m.ns for m in ms]
    ['', 'robots', 'labels', 'robots', 'labels', 'edges', 'slots']
    >>> slot = ms[-1]; (slot.x, slot.y)
    (-2.0, 0.0)
    """
    out = [cdr.Marker(ns="", id=0, kind=0, action=_DELETEALL)]
    for k, rid in enumerate(sorted(poses)):
        x, y, th, mode = poses[rid]
        r = radii.get(rid, radius)
        out.append(cdr.Marker(ns="robots", id=2 * k, kind=_CYLINDER, x=x, y=y, theta=th,
                              scale=(2 * r, 2 * r, 0.1), color=MODE_RGBA.get(mode,
                                                                            MODE_RGBA["idle"])))
        out.append(cdr.Marker(ns="labels", id=2 * k + 1, kind=_TEXT, x=x, y=y, theta=0.0,
                              scale=(0.3, 0.3, 0.3), color=(1.0, 1.0, 1.0, 1.0), text=rid))
    drawn = [(u, v, d, g) for u, v, d, g in edges if u in poses and v in poses]
    points = [p for u, v, _, _ in drawn for p in (poses[u][:2], poses[v][:2])]
    if points:
        out.append(cdr.Marker(ns="edges", id=0, kind=_LINE_LIST, scale=(0.04, 0.0, 0.0),
                              color=(0.9, 0.9, 0.9, 0.8), points=points))
    if drawn:
        L = np.array([poses[u][:3] for u, _, _, _ in drawn])
        P, _ = slot_point(L, 0.0, 0.0, range_=[d for _, _, d, _ in drawn],
                          angle=[g for _, _, _, g in drawn])
        for k, ((_, f, _, _), (sx, sy)) in enumerate(zip(drawn, P.tolist(), strict=True)):
            r = radii.get(f, radius)
            out.append(cdr.Marker(ns="slots", id=k, kind=_CYLINDER, x=sx, y=sy,
                                  scale=(2 * r, 2 * r, 0.02), color=(1.0, 1.0, 1.0, 0.25)))
    return out


class FormationTopics:
    """The coordinator's ROS 2 node and its three publishers."""

    def __init__(self, session: zenoh.Session, cfg: Ros2Config) -> None:
        self.cfg = cfg
        self.node = RosNode(session, cfg, "formation", cfg.namespace)
        ns = f"{cfg.namespace}/formation"
        self.graph_pub = RosPublisher(self.node, f"{ns}/graph", STRING,
                                      congestion=zenoh.CongestionControl.BLOCK)
        self.events_pub = RosPublisher(self.node, f"{ns}/events", STRING,
                                       congestion=zenoh.CongestionControl.BLOCK)
        self.markers_pub = RosPublisher(self.node, f"{ns}/markers", MARKER_ARRAY)
        self._graph: tuple[int, float] | None = None  # (version, monotonic s) published

    def graph(self, version: int, as_json: bytes) -> None:
        """The graph of ``version`` (its JSON): published when new, or again after
        :data:`GRAPH_EVERY`."""
        now = time.monotonic()
        if self._graph is not None and self._graph[0] == version and \
                now - self._graph[1] < GRAPH_EVERY:
            return
        self._graph = (version, now)
        self.graph_pub.put(cdr.string(as_json.decode()))

    def event(self, as_json: bytes) -> None:
        self.events_pub.put(cdr.string(as_json.decode()))

    def markers(self, poses: Mapping[str, Pose], edges: Sequence[tuple[str, str, float, float]],
                radii: Mapping[str, float]) -> None:
        self.markers_pub.put(cdr.marker_array(formation_markers(poses, edges, radii),
                                              time.time_ns(), self.cfg.frame))

    def close(self) -> None:
        for pub in (self.graph_pub, self.events_pub, self.markers_pub):
            pub.close()
        self.node.close()
