"""pymunk robot bodies and the world they move in (an edge module: the only
place in ``formation_lib`` that imports pymunk).

A robot is a dynamic circle body driven as a unicycle by the pymunk/Chipmunk
"tank" technique: a kinematic *control body* carries the commanded velocity and
is joined to the robot by a pivot joint (``max_bias = 0``: velocity only, with
``max_force`` limiting the linear acceleration and suppressing lateral slip) and
a gear joint (``max_force`` limiting the torque). The control body moves along
the robot's heading at ``v`` and turns at ``omega``.

``mode="kinematic"`` is the paper's ideal model: no constraints, the robot's
velocity is set exactly to the chord velocity of the exact arc over the step
(:func:`formation_lib.kinematics.chord_velocity`) so pymunk's position update
lands on the arc's end; its shape is a sensor, so it overlaps instead of
pushing, and every overlap is still counted as a contact. ``mode="dynamic"``
gives acceleration limits and real contacts.

Each ``step(dt)`` runs a fixed number of substeps of ``dt / substeps`` (pymunk's
advice: a fixed step), so the same inputs give bit-identical states. (A kinematic
body alone in its space has nothing to meet: it takes one update of ``dt``.)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pymunk
from numpy.typing import ArrayLike, NDArray

from .angles import wrap, wrap1
from .errors import ParameterError
from .kinematics import chord_velocity, chord_velocity1
from .spec import BodyMode

__all__ = ["BodyMode", "BodyParams", "World"]

_ROBOT = 1
_OBSTACLE = 2
#: Up to this many bodies, a step loops over Python floats (numpy's per-call cost is
#: more than the maths for a robot process's one body).
_FEW = 4

try:  # pymunk >= 7.4: every body's fields in one call, with layouts that say where
    from pymunk import batch as _batch

    _BF = _batch.BodyFields
    _READ = _BF.BODY_ID | _BF.ANGLE | _BF.POSITION
    _DRIVE = _BF.VELOCITY | _BF.ANGULAR_VELOCITY
    _DRIVE_ID = _DRIVE | _BF.BODY_ID  # (the ids go to the int buffer: same float layout)
    _POS, _ANG = (_batch.get_body_layout(_READ)[f][0] for f in (_BF.POSITION, _BF.ANGLE))
    _VEL, _OMEGA = (_batch.get_body_layout(_DRIVE)[f][0]
                    for f in (_BF.VELOCITY, _BF.ANGULAR_VELOCITY))
except (ImportError, AttributeError):  # older pymunk: body by body
    _batch = None  # type: ignore[assignment]
#: From this many bodies on, they are read and driven in one call each (measured: the
#: calls' fixed cost is more than the attribute accesses they save below ~20 bodies).
_MANY = 20
#: From this many robots on, the space finds contacts with a spatial hash instead of
#: Chipmunk's default bounding-box tree (measured: 4.9 -> 45.6 steps/s at 10 000
#: robots, 455 -> 604 at 1 000, no gain below ~200). Only the broad phase changes:
#: the same pairs are tested.
_HASH = 500


@dataclass(frozen=True, kw_only=True)
class BodyParams:
    """Physical parameters of a robot body.

    Attributes
    ----------
    radius : float
        Body radius, m.
    mass : float
        kg.
    a_max : float
        Linear acceleration limit of the drive in dynamic mode, m/s^2
        (pivot ``max_force = mass * a_max``).
    alpha_max : float
        Angular acceleration limit in dynamic mode, rad/s^2.
    """

    radius: float = 0.25
    mass: float = 10.0
    a_max: float = 4.0
    alpha_max: float = 20.0

    def __post_init__(self) -> None:
        for name in ("radius", "mass", "a_max", "alpha_max"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val > 0):
                raise ParameterError(f"BodyParams.{name} must be finite and > 0, got {val!r}")

    @property
    def moment(self) -> float:
        """Moment of inertia of a solid disc, kg m^2."""
        return float(pymunk.moment_for_circle(self.mass, 0.0, self.radius))


class World:
    """A pymunk space with N robot bodies and static obstacles.

    Parameters
    ----------
    poses : array_like, shape (N, 3)
        Initial robot poses.
    body : BodyParams or sequence of BodyParams
    mode : BodyMode
    substeps : int
        Fixed substeps per :meth:`step`.
    circles : array_like, shape (K, 3), optional
        Static circular obstacles ``(x, y, r)``.
    segments : array_like, shape (K, 5), optional
        Static segments ``(x1, y1, x2, y2, r)`` (r: half thickness).

    Examples
    --------
    >>> w = World([[0.0, 0.0, 0.0]], mode="kinematic")
    >>> w.step([1.0], [0.0], 0.5)
    >>> w.poses().round(12).tolist()
    [[0.5, 0.0, 0.0]]
    """

    def __init__(self, poses: ArrayLike, body: BodyParams | Sequence[BodyParams] | None = None,
                 *, mode: BodyMode | str = BodyMode.KINEMATIC, substeps: int = 4,
                 circles: ArrayLike | None = None, segments: ArrayLike | None = None) -> None:
        if mode not in tuple(BodyMode):
            raise ParameterError(f"mode must be 'kinematic' or 'dynamic', got {mode!r}")
        if not (isinstance(substeps, int) and substeps >= 1):
            raise ParameterError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.mode = BodyMode(mode)
        self.substeps = substeps
        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        self.bodies: list[pymunk.Body] = []
        self.controls: list[pymunk.Body] = []
        self.params: list[BodyParams] = []
        self.contacts = 0
        self.contact_pairs: dict[tuple[str, str], int] = {}
        self._poses: NDArray[np.float64] | None = None  # until the bodies move again
        self._raw: NDArray[np.float64] | None = None  # (N, 3), heading unwrapped, likewise
        self._pose1: tuple[float, float, float] | None = None  # pose1(), likewise
        self._order: tuple[NDArray[np.uintp], NDArray[np.intp]] | None = None
        self._bufs = (_batch.Buffer(), _batch.Buffer()) if _batch is not None else ()
        self._hashed_for = 0  # robots the spatial hash was sized for (0: the tree)
        self._names: dict[pymunk.Shape, str] = {}
        self.space.on_collision(_ROBOT, _ROBOT, begin=self._begin)
        self.space.on_collision(_ROBOT, _OBSTACLE, begin=self._begin)
        for k, c in enumerate(np.asarray(circles if circles is not None else [], float)
                              .reshape(-1, 3)):
            sh = pymunk.Circle(self.space.static_body, float(c[2]), (float(c[0]), float(c[1])))
            self._add_obstacle(sh, f"circle{k}")
        for k, s in enumerate(np.asarray(segments if segments is not None else [], float)
                              .reshape(-1, 5)):
            seg = pymunk.Segment(self.space.static_body, (float(s[0]), float(s[1])),
                                 (float(s[2]), float(s[3])), float(s[4]))
            self._add_obstacle(seg, f"segment{k}")
        P = np.asarray(poses, dtype=float).reshape(-1, 3)
        bl = list(body) if isinstance(body, Sequence) else [body or BodyParams()] * len(P)
        if len(bl) != len(P):
            raise ParameterError(f"{len(P)} poses but {len(bl)} BodyParams")
        for p, bp in zip(P, bl, strict=True):
            self.add_robot(p, bp)

    def _add_obstacle(self, shape: pymunk.Shape, name: str) -> None:
        shape.collision_type = _OBSTACLE
        shape.friction = 0.7
        self._names[shape] = name
        self.space.add(shape)

    def _begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        a, b = arbiter.shapes
        lo, hi = sorted((self._names.get(a, "?"), self._names.get(b, "?")))
        self.contacts += 1
        self.contact_pairs[lo, hi] = self.contact_pairs.get((lo, hi), 0) + 1

    def add_robot(self, pose: ArrayLike, params: BodyParams | None = None) -> int:
        """Add a robot body at ``pose``; returns its index."""
        bp = params or BodyParams()
        p = np.asarray(pose, dtype=float)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise ParameterError(f"robot pose must be finite (x, y, theta), got {pose!r}")
        b = pymunk.Body(bp.mass, bp.moment)
        b.position = (float(p[0]), float(p[1]))
        b.angle = float(p[2])
        sh = pymunk.Circle(b, bp.radius)
        sh.collision_type = _ROBOT
        sh.friction = 0.7
        sh.sensor = self.mode == "kinematic"
        k = len(self.bodies)
        self._names[sh] = f"robot{k}"
        self.space.add(b, sh)
        ctrl = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        ctrl.position = b.position
        ctrl.angle = b.angle
        self.space.add(ctrl)
        if self.mode == "dynamic":
            pivot = pymunk.PivotJoint(ctrl, b, (0.0, 0.0), (0.0, 0.0))
            pivot.max_bias = 0.0  # match velocity only: emulates wheel friction
            pivot.max_force = bp.mass * bp.a_max
            gear = pymunk.GearJoint(ctrl, b, 0.0, 1.0)
            gear.max_bias = 0.0
            gear.max_force = bp.moment * bp.alpha_max
            self.space.add(pivot, gear)
        self.bodies.append(b)
        self.controls.append(ctrl)
        self.params.append(bp)
        self._poses = self._raw = self._pose1 = None
        n = len(self.bodies)
        if n >= _HASH and n >= 2 * self._hashed_for:
            # Cells of a robot's diameter, ~10 cells a robot (Chipmunk's advice), sized
            # again each time the crowd doubles.
            self.space.use_spatial_hash(2.0 * max(p.radius for p in self.params), 10 * n)
            self._hashed_for = n
        return k

    def set_ghosts(self, ghosts: dict[str, tuple[float, float, float, float]]) -> None:
        """Kinematic stand-ins for robots simulated elsewhere: ``{name: (x, y, theta, r)}``.

        A robot process holds one body of its own; its neighbours' latest poses enter
        its space as ghosts so that robots that meet still make contact (and count it).
        Ghosts not named any more are taken out.
        """
        if not hasattr(self, "_ghosts"):
            self._ghosts: dict[str, pymunk.Body] = {}
        for name in [g for g in self._ghosts if g not in ghosts]:
            gone = self._ghosts.pop(name)
            for sh in gone.shapes:
                self._names.pop(sh, None)
            self.space.remove(*gone.shapes, gone)
        for name, (x, y, th, r) in ghosts.items():
            b = self._ghosts.get(name)
            if b is None:
                b = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                sh = pymunk.Circle(b, r)
                sh.collision_type = _ROBOT
                sh.friction = 0.7
                self._names[sh] = name
                self.space.add(b, sh)
                self._ghosts[name] = b
            b.position = (x, y)
            b.angle = th

    @property
    def lone(self) -> bool:
        """One robot alone in a kinematic space, with no obstacle or ghost (a robot
        process's world): :meth:`pose1` and :meth:`step1` drive it in Python floats."""
        return self.mode == "kinematic" and len(self.bodies) == 1 and len(self._names) == 1

    def pose1(self) -> tuple[float, float, float]:
        """The first robot's pose, heading wrapped, in Python floats: the same bits as
        ``poses()[0]`` without numpy (a robot process reads its one body every step,
        for its law and for its pose message: read from pymunk once until it steps).

        Examples
        --------
        >>> w = World([[1.0, 2.0, 4.0]])
        >>> w.pose1() == tuple(w.poses()[0].tolist())
        True
        """
        if self._pose1 is None:
            b = self.bodies[0]
            x, y = b.position
            self._pose1 = (x, y, wrap1(b.angle))
        return self._pose1

    def step1(self, v: float, omega: float, dt: float) -> None:
        """:meth:`step` of a :attr:`lone` world in Python floats: its one body on the
        exact arc of ``(v, omega)`` (m/s, rad/s) for ``dt`` s. Nothing to meet, so
        substeps would only repeat the same constant-velocity update: one update of
        ``dt`` lands on the same chord end (to rounding) for a quarter of the cost.

        Examples
        --------
        >>> w = World([[0.0, 0.0, 0.0]])
        >>> w.step1(1.0, 0.0, 0.5)
        >>> w.pose1()
        (0.5, 0.0, 0.0)
        """
        if not self.lone:
            raise ParameterError("step1 drives one robot alone in a kinematic world; "
                                 f"this one has {len(self.bodies)} robots and "
                                 f"{len(self._names) - len(self.bodies)} other shapes "
                                 f"({self.mode})")
        b = self.bodies[0]
        self._poses = self._raw = self._pose1 = None
        b.velocity = chord_velocity1(b.angle, v, omega, dt)
        b.angular_velocity = omega
        self.space.step(dt)

    def poses(self) -> NDArray[np.float64]:
        """``(N, 3)`` poses, heading wrapped (a copy: read once per step, however often
        it is asked for - a robot process asks before and after every step)."""
        if self._poses is None:
            out = self._read().copy()
            out[:, 2] = wrap(out[:, 2])  # wrap itself takes floats for a few angles
            self._poses = out
        return self._poses.copy()

    def _read(self) -> NDArray[np.float64]:
        """``(N, 3)`` positions and unwrapped headings as pymunk holds them."""
        if self._raw is None:
            if _batch is None or len(self.bodies) < _MANY:
                self._raw = np.array([(*b.position, b.angle) for b in self.bodies],
                                     dtype=float).reshape(-1, 3)
            else:
                self._raw = self._read_batch()
        return self._raw

    def _rows(self, ids: NDArray[np.uintp]) -> NDArray[np.intp]:
        """Each robot's record in pymunk's body order, worked out again only when bodies
        come or go (robots added, ghosts)."""
        if self._order is None or not np.array_equal(self._order[0], ids):
            at = {int(i): r for r, i in enumerate(ids.tolist())}
            rows = np.array([at[b.id] for b in self.bodies], dtype=np.intp)
            self._order = (ids.copy(), rows)
        return self._order[1]

    def _fetch(self, fields: _batch.BodyFields) -> tuple[NDArray[np.uintp], NDArray[np.float64]]:
        """Every body's id and ``fields`` in pymunk's order (views: copy what is kept,
        the buffer is reused)."""
        buf = self._bufs[0]
        buf.clear()
        _batch.get_space_bodies(self.space, fields, buf)
        ids = np.frombuffer(buf.int_buf(), dtype=np.uintp)
        return ids, np.frombuffer(buf.float_buf(), dtype=float).reshape(len(ids), -1)

    def _read_batch(self) -> NDArray[np.float64]:
        ids, rec = self._fetch(_READ)
        rows = self._rows(ids)
        out = np.empty((len(rows), 3))
        out[:, 0:2] = rec[rows, _POS:_POS + 2]
        out[:, 2] = rec[rows, _ANG]
        return out

    def _drive_batch(self, vel: NDArray[np.float64], omega: NDArray[np.float64]) -> None:
        """Set the velocities of every robot in one call (every other body's as it was)."""
        ids, rec = self._fetch(_DRIVE_ID)
        rec = rec.copy()
        rows = self._rows(ids)
        rec[rows, _VEL:_VEL + 2] = vel
        rec[rows, _OMEGA] = omega
        out = self._bufs[1]
        out.set_float_buf(rec.reshape(-1))
        _batch.set_space_bodies(self.space, _DRIVE, out)

    def velocities(self) -> NDArray[np.float64]:
        """``(N, 2)`` forward speed and turn rate of each body."""
        out = []
        for b in self.bodies:
            c, s = math.cos(b.angle), math.sin(b.angle)
            out.append((b.velocity.x * c + b.velocity.y * s, b.angular_velocity))
        return np.array(out, dtype=float).reshape(-1, 2)

    def step(self, v: ArrayLike, omega: ArrayLike, dt: float) -> None:
        """Drive every robot at ``(v, omega)`` for ``dt`` seconds."""
        va = np.asarray(v, dtype=float)
        wa = np.asarray(omega, dtype=float)
        if self.lone and va.size == wa.size == 1:
            self.step1(float(va.reshape(-1)[0]), float(wa.reshape(-1)[0]), dt)
            return
        h = dt / self.substeps
        # Many bodies: read and drive them all in one call each (a Python attribute
        # access per body was most of an engine's step); the headings are this step's
        # read, taken before the bodies move.
        many = self.mode == "kinematic" and _batch is not None and len(self.bodies) >= _MANY
        headings = self._read()[:, 2] if many else None
        self._poses = self._raw = self._pose1 = None
        if self.mode == "kinematic":
            if headings is not None:
                self._drive_batch(chord_velocity(headings, va, wa, dt), wa)
            else:
                bodies = self.bodies
                if len(bodies) <= _FEW:
                    # A robot process's one body: numpy's call overhead would be most of it.
                    vel = [chord_velocity1(b.angle, vb, wb, dt)
                           for b, vb, wb in zip(bodies, va.tolist(), wa.tolist(), strict=True)]
                else:
                    angles = np.fromiter((b.angle for b in bodies), dtype=float,
                                         count=len(bodies))
                    vel = chord_velocity(angles, va, wa, dt).tolist()  # one vectorised call
                for b, (vx, vy), w in zip(bodies, vel, wa.tolist(), strict=True):
                    b.velocity = (vx, vy)
                    b.angular_velocity = w
            for _ in range(self.substeps):
                self.space.step(h)
            return
        for _ in range(self.substeps):
            # The drive pushes along the body's heading of this substep: that is
            # what keeps the wheels from slipping sideways while it turns.
            for i, (b, ctrl) in enumerate(zip(self.bodies, self.controls, strict=True)):
                ctrl.position = b.position
                ctrl.angle = b.angle
                ctrl.velocity = (float(va[i] * math.cos(b.angle)),
                                 float(va[i] * math.sin(b.angle)))
                ctrl.angular_velocity = float(wa[i])
            self.space.step(h)
