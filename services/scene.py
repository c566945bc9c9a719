"""The fleet as Foxglove's 3D panel draws it, made from the fleet's own messages.

Foxglove draws only its own schemas; our channels (``formation.Pose`` and friends) it
plots but does not draw. :class:`Scene` turns the poses, commands and events a fleet
sends into Foxglove's well-known messages, protobuf-encoded by ``foxglove-sdk`` (which
Foxglove, Lichtblick and Rerun all read):

- ``/tf`` (``foxglove.FrameTransforms``): ``world`` -> each robot id, every pose;
- ``/scene`` (``foxglove.SceneUpdate``): each robot as a disc of its radius with a
  heading arrow and its id, coloured by mode; the formation's edges (leader ->
  follower) as lines and each follower's slot as a ghost disc; the obstacles;
- ``/trails/<id>`` (``foxglove.PosesInFrame``): each robot's recent path;
- ``/log`` (``foxglove.Log``): the coordinator's events, for the Log panel.

It is pure (no Zenoh, no file): the logger writes what it returns to its MCAP file, and
``formation view`` serves it live over Foxglove's WebSocket protocol.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from foxglove import messages as fm

__all__ = ["Scene", "MODE_COLORS"]

#: The scene's topics (``TRAILS`` a prefix: one topic a robot).
TF, SCENE, LOG, TRAILS = "/tf", "/scene", "/log", "/trails/"
#: A robot's colour by the mode its pose says (RGB).
MODE_COLORS = {"idle": (0.55, 0.55, 0.55), "init": (0.95, 0.62, 0.1),
               "keep": (0.16, 0.66, 0.32), "hold": (0.2, 0.45, 0.9), "lost": (0.86, 0.18, 0.18)}
_EDGE = fm.Color(r=0.9, g=0.9, b=0.9, a=0.8)
_SLOT = fm.Color(r=1.0, g=1.0, b=1.0, a=0.25)
_OBSTACLE = fm.Color(r=0.45, g=0.3, b=0.2, a=0.9)
_UP = fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)

Message = Any  # a foxglove.messages value (each has encode() and get_schema())


def _stamp(t_ns: int) -> fm.Timestamp:
    return fm.Timestamp(t_ns // 1_000_000_000, t_ns % 1_000_000_000)


def _yaw(theta: float) -> fm.Quaternion:
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2))


def _at(x: float, y: float, z: float = 0.0, theta: float = 0.0) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=x, y=y, z=z), orientation=_yaw(theta))


def _finite(*v: Any) -> bool:
    return all(isinstance(x, int | float) and math.isfinite(x) for x in v)


class Scene:
    """Foxglove messages for a fleet, from its poses, commands (or a graph) and events.

    Parameters
    ----------
    radius : float
        Body radius of a robot ``radii`` does not name, m.
    radii : mapping of id -> float, optional
        m.
    circles : sequence of (x, y, r), optional
        Circular obstacles, m.
    segments : sequence of (x1, y1, x2, y2, r), optional
        Wall obstacles, m.
    every : float
        The formation's edges and slots are drawn again after this much simulated
        time, s (they move with the robots).
    body_every : float
        A robot's body is drawn in its own frame (the transforms move it) when its mode
        changes, and again after this much simulated time, s (for a view opened late).
    trail_every, trail_len, trail_step : float, int, float
        The trails are published after this much simulated time, s, each with at most
        ``trail_len`` of its robot's poses, one every ``trail_step`` s.

    Examples
    --------
    >>> sc = Scene()
    >>> out = sc.pose({"id": "r1", "seq": 1, "t": 0.05, "x": 1.0, "y": 2.0, "theta": 0.0,
    ...                "v": 0.0, "omega": 0.0, "mode": "keep"}, 10**9)
    >>> [(topic, type(m).__name__) for topic, m in out][:2]
    [('/tf', 'FrameTransforms'), ('/scene', 'SceneUpdate')]
    """

    def __init__(self, *, radius: float = 0.25, radii: Mapping[str, float] | None = None,
                 circles: Sequence[Sequence[float]] = (),
                 segments: Sequence[Sequence[float]] = (), every: float = 0.2,
                 body_every: float = 2.0, trail_every: float = 1.0, trail_len: int = 60,
                 trail_step: float = 0.5) -> None:
        self.radius, self.radii = radius, dict(radii or {})
        self.circles, self.segments = [list(c) for c in circles], [list(s) for s in segments]
        self.every, self.body_every = every, body_every
        self.trail_every, self.trail_len, self.trail_step = trail_every, trail_len, trail_step
        #: Newest pose of each robot: (x, y, theta, mode).
        self.poses: dict[str, tuple[float, float, float, str]] = {}
        #: Follower -> (leader, range m, angle rad in the leader's frame).
        self.leaders: dict[str, tuple[str, float, float]] = {}
        self._trails: dict[str, deque[tuple[float, float, float]]] = {}
        self._trail_t: dict[str, float] = {}
        self._body: dict[str, tuple[str, float]] = {}  # robot -> (mode, t) drawn
        self._drawn = -math.inf
        self._trailed = -math.inf
        self._changed = False

    # ------------------------------------------------------------------ inputs
    def take(self, kind: str, rid: str | None, msg: Mapping[str, Any], t_ns: int
             ) -> list[tuple[str, Message]]:
        """One of the fleet's messages, by the kind of its key (``pose``, ``cmd`` of
        robot ``rid``, ``events``; others draw nothing): what to publish for it."""
        if kind == "pose":
            return self.pose(msg, t_ns)
        if kind == "events":
            return self.event(msg, t_ns)
        if kind == "cmd" and rid is not None:
            self.command(rid, msg)
        return []

    def pose(self, msg: Mapping[str, Any], t_ns: int) -> list[tuple[str, Message]]:
        """A pose message: its robot's transform and body; now and then the formation
        and the trails. A pose with a coordinate that is not a finite number draws
        nothing."""
        rid = msg.get("id")
        if not isinstance(rid, str) or not _finite(*(msg.get(k) for k in ("x", "y", "theta",
                                                                          "t"))):
            return []
        x, y, th, t = (float(msg[k]) for k in ("x", "y", "theta", "t"))
        mode = msg["mode"] if isinstance(msg.get("mode"), str) else "idle"
        self.poses[rid] = (x, y, th, mode)
        if t >= self._trail_t.get(rid, -math.inf) + self.trail_step:
            self._trail_t[rid] = t
            self._trails.setdefault(rid, deque(maxlen=self.trail_len)).append((x, y, th))
        stamp = _stamp(t_ns)
        out: list[tuple[str, Message]] = [
            (TF, fm.FrameTransforms(transforms=[fm.FrameTransform(
                timestamp=stamp, parent_frame_id="world", child_frame_id=rid,
                translation=fm.Vector3(x=x, y=y, z=0.0), rotation=_yaw(th))]))]
        drawn = self._body.get(rid)
        if drawn is None or drawn[0] != mode or t >= drawn[1] + self.body_every:
            self._body[rid] = (mode, t)
            out.append((SCENE, fm.SceneUpdate(entities=[self._robot(rid, stamp)])))
        if self._changed or t >= self._drawn + self.every:
            self._drawn, self._changed = t, False
            out.append((SCENE, self.formation(t_ns)))
        if t >= self._trailed + self.trail_every:
            self._trailed = t
            out += self.trails(t_ns)
        return out

    def command(self, rid: str, cmd: Mapping[str, Any]) -> None:
        """A robot's command: a ``follow`` names its leader, range and angle (an edge of
        the graph); any other law means it follows no one."""
        leader = cmd.get("leader")
        if (cmd.get("law") == "follow" and isinstance(leader, str)
                and _finite(cmd.get("range"), cmd.get("angle"))):
            self.leaders[rid] = (leader, float(cmd["range"]), float(cmd["angle"]))
        else:
            self.leaders.pop(rid, None)
        self._changed = True

    def graph(self, edges: Iterable[tuple[tuple[str, str], tuple[float, float]]]) -> None:
        """The whole graph at once (``FormationGraph.edges.items()``), in place of the
        commands: what a run in-process knows."""
        self.leaders = {f: (lead, float(d), float(g)) for (lead, f), (d, g) in edges}
        self._changed = True

    def event(self, msg: Mapping[str, Any], t_ns: int) -> list[tuple[str, Message]]:
        """A coordinator event as a line of Foxglove's Log panel."""
        kind = str(msg.get("kind", "?"))
        detail = msg.get("detail")
        shown = ({k: v for k, v in detail.items() if k != "graph"}
                 if isinstance(detail, dict) else detail)
        level = fm.LogLevel.Error if kind == "error" else (
            fm.LogLevel.Warning if kind in ("lost", "stalled") else fm.LogLevel.Info)
        text = f"{kind} (graph v{msg.get('version')}): {shown}"[:2000]
        return [(LOG, fm.Log(timestamp=_stamp(t_ns), level=level, message=text,
                             name="coordinator"))]

    # ------------------------------------------------------------------ drawing
    def _robot(self, rid: str, stamp: fm.Timestamp) -> fm.SceneEntity:
        # In the robot's own frame, locked to it: its transforms (/tf) move it, and the
        # body is sent again only when its colour changes.
        mode = self.poses[rid][3]
        r = self.radii.get(rid, self.radius)
        cr, cg, cb = MODE_COLORS.get(mode, MODE_COLORS["idle"])
        body, arrow = fm.Color(r=cr, g=cg, b=cb, a=0.9), fm.Color(r=1.0, g=1.0, b=1.0, a=1.0)
        return fm.SceneEntity(
            timestamp=stamp, frame_id=rid, id=f"robot/{rid}", frame_locked=True,
            metadata=[fm.KeyValuePair(key="mode", value=mode)],
            cylinders=[fm.CylinderPrimitive(pose=_at(0.0, 0.0, 0.05), size=fm.Vector3(
                x=2 * r, y=2 * r, z=0.1), bottom_scale=1.0, top_scale=1.0, color=body)],
            arrows=[fm.ArrowPrimitive(pose=_at(0.0, 0.0, 0.12), shaft_length=1.1 * r,
                                      shaft_diameter=0.15 * r, head_length=0.5 * r,
                                      head_diameter=0.4 * r, color=arrow)],
            texts=[fm.TextPrimitive(pose=_at(0.0, 0.0, 0.4), billboard=True, font_size=14.0,
                                    scale_invariant=True, color=arrow, text=rid)])

    def slot_of(self, follower: str) -> tuple[float, float] | None:
        """Where ``follower``'s slot is now, from its leader's pose: ``x_L - D e(theta_L +
        Gamma)`` (docs/conventions.md); None when the leader's pose is not known."""
        leader, rng, ang = self.leaders[follower]
        if leader not in self.poses:
            return None
        x, y, th, _ = self.poses[leader]
        return x - rng * math.cos(th + ang), y - rng * math.sin(th + ang)

    def edges(self) -> list[tuple[str, str]]:
        """The edges drawn: (leader, follower), both with a pose."""
        return sorted((lead, f) for f, (lead, _, _) in self.leaders.items()
                      if lead in self.poses and f in self.poses)

    def formation(self, t_ns: int) -> fm.SceneUpdate:
        """The formation's edges, its followers' slots and the obstacles, now."""
        stamp = _stamp(t_ns)
        points = []
        for lead, f in self.edges():
            for end in (lead, f):
                x, y, _, _ = self.poses[end]
                points.append(fm.Point3(x=x, y=y, z=0.02))
        slots = []
        for f in sorted(self.leaders):
            at = self.slot_of(f)
            if at is not None:
                r = self.radii.get(f, self.radius)
                slots.append(fm.CylinderPrimitive(pose=_at(*at, 0.01), size=fm.Vector3(
                    x=2 * r, y=2 * r, z=0.02), bottom_scale=1.0, top_scale=1.0, color=_SLOT))
        entities = [
            fm.SceneEntity(timestamp=stamp, frame_id="world", id="formation/edges",
                           lines=[fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineList,
                                                   pose=_at(0.0, 0.0), thickness=0.04,
                                                   points=points, color=_EDGE)]
                           if points else []),
            fm.SceneEntity(timestamp=stamp, frame_id="world", id="formation/slots",
                           cylinders=slots)]
        if self.circles or self.segments:
            entities.append(self._obstacles(stamp))
        return fm.SceneUpdate(entities=entities)

    def _obstacles(self, stamp: fm.Timestamp) -> fm.SceneEntity:
        discs = [fm.CylinderPrimitive(pose=_at(cx, cy, 0.25), size=fm.Vector3(
            x=2 * r, y=2 * r, z=0.5), bottom_scale=1.0, top_scale=1.0, color=_OBSTACLE)
            for cx, cy, r in (c[:3] for c in self.circles)]
        walls = []
        for x1, y1, x2, y2, r in (s[:5] for s in self.segments):
            length = math.hypot(x2 - x1, y2 - y1)
            walls.append(fm.CubePrimitive(
                pose=_at((x1 + x2) / 2, (y1 + y2) / 2, 0.25, math.atan2(y2 - y1, x2 - x1)),
                size=fm.Vector3(x=length + 2 * r, y=2 * r, z=0.5), color=_OBSTACLE))
        return fm.SceneEntity(timestamp=stamp, frame_id="world", id="obstacles",
                              cylinders=discs, cubes=walls)

    def trails(self, t_ns: int) -> list[tuple[str, Message]]:
        """Each robot's recent path, one topic a robot."""
        stamp = _stamp(t_ns)
        return [(TRAILS + rid, fm.PosesInFrame(timestamp=stamp, frame_id="world", poses=[
            _at(x, y, 0.0, th) for x, y, th in trail]))
            for rid, trail in sorted(self._trails.items())]

