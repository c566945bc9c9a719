"""In-process simulation engines: the same step semantics, two physics backends.

At step k every robot reads its leader's pose (and ``(v, omega)``) from step
k-1 - the information a pose message carries in the distributed runtime -
computes its law on the state of step k-1 and advances by ``dt``.

* ``"vector"``: pure numpy (the unicycle and the laws vectorised over all
  robots, the leader gathered by an index array), for large N.
* ``"pymunk"``: every robot its own pymunk body in one space (robot-robot
  contacts are physical in dynamic mode), from :mod:`formation_lib.body`.

Both are deterministic: the same scenario gives identical arrays. In kinematic
mode, on collision-free scenarios, the two agree to 1e-6 (the pymunk body is
given the chord velocity of the exact arc, so both land on the same point).
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .avoidance import AvoidanceParams
from .body import BodyParams, World
from .commands import LawConfig
from .controller import FleetController
from .director import Changes, Director
from .errors import FormationError, ParameterError, finite_number
from .graph import FormationGraph
from .kinematics import unicycle_step
from .plans import InitPlan
from .proximity import obstacle_overlaps, overlapping_pairs
from .spec import DT, EVENT_KINDS, SUBSTEPS, BodyMode, Event, RobotSpec
from .stepper import FleetStepper, IndexedLeaders

__all__ = ["RobotSpec", "Event", "Engine", "Setup", "Result", "Simulation", "EVENT_KINDS",
           "simulate"]

Array = NDArray[np.float64]


class Engine(enum.StrEnum):
    """Which physics an in-process run steps (see the module's notes)."""

    VECTOR = "vector"
    PYMUNK = "pymunk"

@dataclass(frozen=True, kw_only=True)
class Setup:
    """Everything a simulation needs (a parsed scenario).

    Attributes
    ----------
    robots : tuple of RobotSpec
    graph : FormationGraph
        The formation (node ids are robot ids).
    laws : LawConfig
    dt : float
        s.
    duration : float
        s.
    plan : InitPlan or None
        A static initialization plan to execute (sequential strategy).
    circles : ndarray (K, 3)
        Static circles ``(x, y, r)``.
    segments : ndarray (K, 5)
        Static segments ``(x1, y1, x2, y2, r)``.
    avoidance : AvoidanceParams or None
    events : tuple of Event
    mode : BodyMode
        pymunk body mode.
    substeps : int
        pymunk substeps per step.
    shape : mapping or None
        The named shape the formation was made from (``{"shape": name, "spacing": ...}``):
        a robot that joins later is attached to its next free slot.
    """

    robots: tuple[RobotSpec, ...]
    graph: FormationGraph
    laws: LawConfig
    dt: float = DT
    duration: float = 60.0
    plan: InitPlan | None = None
    circles: Array = field(default_factory=lambda: np.zeros((0, 3)))
    segments: Array = field(default_factory=lambda: np.zeros((0, 5)))
    avoidance: AvoidanceParams | None = None
    events: tuple[Event, ...] = ()
    mode: BodyMode = BodyMode.KINEMATIC
    substeps: int = SUBSTEPS
    name: str = "scenario"
    shape: Mapping[str, Any] | None = None  # {"shape": name, **options} it was made from

    def __post_init__(self) -> None:
        problems = []
        if not (finite_number(self.dt) and self.dt > 0):
            problems.append(f"dt must be a finite number > 0 (s), got {self.dt!r:.40}")
        if not (finite_number(self.duration) and self.duration >= 0):
            problems.append(f"duration must be a finite number >= 0 (s), got "
                            f"{self.duration!r:.40}")
        if self.mode in tuple(BodyMode):
            object.__setattr__(self, "mode", BodyMode(self.mode))
        else:
            problems.append(f"mode must be 'kinematic' or 'dynamic', got {self.mode!r:.40}")
        if isinstance(self.substeps, bool) or not (isinstance(self.substeps, int)
                                                   and self.substeps >= 1):
            problems.append(f"substeps must be an integer >= 1, got {self.substeps!r:.40}")
        if problems:
            raise ParameterError("bad setup: " + "; ".join(problems))

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))


@dataclass
class Result:
    """A run's record. A robot not yet added is NaN; a removed one stands where it stopped
    (mode ``idle``), as its process does in a distributed run.

    Attributes
    ----------
    ids : list of str
        Robot of each column.
    t : ndarray (K + 1,)
    poses : ndarray (K + 1, N, 3)
    v, omega : ndarray (K + 1, N)
        Inputs applied over the step that ended at each row.
    modes : ndarray (K + 1, N) of int
        Index into :data:`formation_lib.controller.MODES` (-1: not yet added).
    graph : FormationGraph
        The formation at the end.
    events : list of dict
        What happened: graph changes, plan steps, errors.
    contacts : int
        Contacts begun (robot-robot and robot-obstacle).
    contact_pairs : dict
        Contacts begun by pair, ``(a, b) -> count``: robots by id, obstacles as
        ``circleK`` and ``segmentK`` (K their index in the setup's ``circles`` and
        ``segments``).
    radii : ndarray (N,)
        m.
    circles, segments : ndarray
        The setup's obstacles.
    """

    ids: list[str]
    t: Array
    poses: Array
    v: Array
    omega: Array
    modes: NDArray[np.int64]
    graph: FormationGraph
    events: list[dict[str, Any]]
    contacts: int
    contact_pairs: dict[tuple[str, str], int]
    radii: Array
    circles: Array
    segments: Array


class _VectorPhysics:
    """Plain unicycles (exact arcs), with contacts counted by overlap if asked."""

    lone = False  # (the float lane is pymunk's: World.step1)

    def __init__(self, poses: Array, radii: Array, circles: Array, segments: Array,
                 track_contacts: bool) -> None:
        self.P = poses.copy()
        self.r = radii.copy()
        self.circles = circles
        self.segments = segments
        self.track = track_contacts
        self.touching: set[tuple[str, str]] = set()
        self.contacts = 0
        self.contact_pairs: dict[tuple[str, str], int] = {}

    def add_robot(self, pose: ArrayLike, params: BodyParams | None = None) -> int:
        radius = BodyParams().radius if params is None else params.radius
        self.P = np.vstack([self.P, np.asarray(pose, dtype=float)[None]])
        self.r = np.append(self.r, radius)
        return len(self.P) - 1

    def poses(self) -> Array:
        return self.P

    def pose1(self) -> tuple[float, float, float]:
        x, y, th = self.P[0].tolist()
        return x, y, th

    def step(self, v: ArrayLike, omega: ArrayLike, dt: float) -> None:
        self.P = unicycle_step(self.P, np.asarray(v, dtype=float),
                               np.asarray(omega, dtype=float), dt)
        if self.track:
            self._contacts()

    def step1(self, v: float, omega: float, dt: float) -> None:
        self.step(np.array([v]), np.array([omega]), dt)

    def _contacts(self) -> None:
        P, r = self.P[:, :2], self.r
        now: set[tuple[str, str]] = set()
        ii, jj = overlapping_pairs(P, r)
        now |= {(f"robot{a}", f"robot{b}") for a, b in zip(ii, jj, strict=True)}
        now |= {(f"robot{a}", name)
                for a, name in obstacle_overlaps(P, r, self.circles, self.segments)}
        for pair in now - self.touching:
            lo, hi = sorted(pair)
            self.contacts += 1
            self.contact_pairs[lo, hi] = self.contact_pairs.get((lo, hi), 0) + 1
        self.touching = now


def _by_id(pairs: Mapping[tuple[str, str], int], ids: Sequence[str]
           ) -> dict[tuple[str, str], int]:
    """Contact pairs with robots named by id: both physics name a body by its index
    (``robotK``), which a reader of a run's summary cannot tell from its ids.

    >>> _by_id({("robot0", "robot2"): 1, ("robot1", "segment0"): 2}, ["c", "b", "a"])
    {('a', 'c'): 1, ('b', 'segment0'): 2}
    """
    def name(body: str) -> str:
        return ids[int(body[5:])] if body.startswith("robot") else body

    out: dict[tuple[str, str], int] = {}
    for pair, count in pairs.items():
        lo, hi = sorted(map(name, pair))
        out[lo, hi] = out.get((lo, hi), 0) + count
    return out


class Simulation:
    """One run of a :class:`Setup` on an engine.

    Parameters
    ----------
    setup : Setup
    engine : Engine
    record : bool
        Keep the steps (else only the final state).
    record_every : int
        Keep every this many steps, and the last (a long run of a large fleet: the record
        costs memory, the steps the same). Metrics read what was kept.
    track_contacts : bool
        Count contacts in the vector engine (pymunk always does).
    """

    def __init__(self, setup: Setup, engine: Engine | str = Engine.VECTOR, *, record: bool = True,
                 record_every: int = 1, track_contacts: bool = True) -> None:
        if engine not in tuple(Engine):
            raise ParameterError(f"engine must be 'vector' or 'pymunk', got {engine!r}")
        if not (isinstance(record_every, int) and not isinstance(record_every, bool)
                and record_every >= 1):
            raise ParameterError(f"record_every must be a whole number >= 1 (steps), got "
                                 f"{record_every!r}")
        self.record_every = record_every
        self.setup = setup
        self.engine = Engine(engine)
        self.record = record
        self.dt = setup.dt
        robots = list(setup.robots)
        self.ids = [r.id for r in robots]
        self.index = {rid: k for k, rid in enumerate(self.ids)}
        missing = [g for g in setup.graph.ids if g not in self.index]
        if missing:
            raise FormationError("the formation names robots that do not exist",
                                 [f"no robot {m!r}" for m in missing])
        P = np.array([r.pose for r in robots], dtype=float).reshape(-1, 3)
        radii = np.array([r.radius for r in robots], dtype=float)
        self.radii = radii
        if self.engine is Engine.VECTOR:
            self.physics: _VectorPhysics | World = _VectorPhysics(
                P, radii, setup.circles, setup.segments, track_contacts)
        else:
            self.physics = World(P, [BodyParams(radius=r.radius, mass=r.mass) for r in robots],
                                 mode=setup.mode, substeps=setup.substeps,
                                 circles=setup.circles, segments=setup.segments)
        self.ctrl = FleetController(len(robots), [r.tracker for r in robots], setup.dt,
                                    radius=[r.radius for r in robots],
                                    avoidance=setup.avoidance)
        self.stepper = FleetStepper(self.ctrl, self.physics, avoidance=setup.avoidance,
                                    circles=setup.circles, segments=setup.segments)
        self.k = 0
        self._lead_rev = -1
        self._lead = IndexedLeaders(np.zeros(0, dtype=np.int64))
        self._t_rec: list[float] = []
        self._rec: list[tuple[Array, Array, Array, NDArray[np.int64]]] = []
        self.director = Director(setup)
        self._apply(self.director.start(self.t, self._pose_of))
        self._record()

    # ----------------------------------------------------------------- helpers
    @property
    def t(self) -> float:
        return self.k * self.dt

    def poses(self) -> Array:
        return self.physics.poses()

    def _pose_of(self, rid: str) -> tuple[float, float, float]:
        p = self.poses()[self.index[rid]]
        return (float(p[0]), float(p[1]), float(p[2]))

    def _apply(self, ch: Changes) -> None:
        for a in ch.added:
            if a["id"] in self.index:
                self.director._note(self.t, "error", event="add",
                                    message=f"robot {a['id']!r} already exists")
                continue
            self._add_robot(self.director.specs[a["id"]])
        P = self.poses()
        # A removed robot is not taken out: its command, idle, is among these, and it
        # stands where it stopped - still a body that others meet and steer around, as
        # its process is in a distributed run - until an ``add`` gives it a slot again.
        self.ctrl.set_commands([(self.index[rid], cmd) for rid, cmd in ch.commands.items()],
                               P, self.t)

    @property
    def graph(self) -> FormationGraph:
        return self.director.graph

    @property
    def events(self) -> list[dict[str, Any]]:
        return self.director.log

    def _add_robot(self, spec: RobotSpec) -> None:
        self.ids.append(spec.id)
        self.index[spec.id] = len(self.ids) - 1
        self.physics.add_robot(spec.pose, BodyParams(radius=spec.radius, mass=spec.mass))
        self.ctrl.add(spec.tracker, spec.radius)
        self.stepper.grew()
        self.radii = np.append(self.radii, spec.radius)

    @property
    def vel(self) -> Array:
        """``(N, 2)``: the ``(v, omega)`` applied over the last step, m/s and rad/s."""
        return self.stepper.vel

    def _leaders(self) -> IndexedLeaders:
        # Leader index of every robot (-1: none), rebuilt only when commands change.
        if self._lead_rev != self.ctrl.revision:
            lead = np.full(len(self.ids), -1)
            for i, cmd in enumerate(self.ctrl.commands):
                if cmd is not None and cmd.leader is not None and cmd.leader in self.index:
                    lead[i] = self.index[cmd.leader]
            self._lead, self._lead_rev = IndexedLeaders(lead), self.ctrl.revision
        return self._lead

    def _record(self, final: bool = False) -> None:
        if not final and (not self.record or self.k % self.record_every):
            return
        if not self.record:
            self._rec.clear()
            self._t_rec.clear()
        self._t_rec.append(self.t)
        self._rec.append((self.poses().copy(), self.vel[:, 0].copy(), self.vel[:, 1].copy(),
                          self.ctrl.mode.copy()))

    # ----------------------------------------------------------------- stepping
    def step(self) -> None:
        """Advance one step."""
        arrived = None
        if self.director.needs_arrivals:
            hit = self.ctrl.arrived(self.poses())
            arrived = {self.ids[i] for i in np.flatnonzero(hit)}
        self._apply(self.director.step(self.t, self._pose_of, arrived))
        self.stepper.step(self.t, self._leaders())
        self.k += 1
        self._record()

    def run(self, progress: Callable[[int, int], None] | None = None) -> Result:
        """Run to the setup's duration; ``progress(k, total)`` is called each step."""
        total = self.setup.steps
        while self.k < total:
            self.step()
            if progress is not None:
                progress(self.k, total)
        return self.result()

    def result(self) -> Result:
        if not self.record or (self._t_rec and self._t_rec[-1] != self.t):
            self._record(final=True)  # (the last step, where decimation skipped it)
        n = len(self.ids)
        K = len(self._rec)

        def col(j: int, width: int | None, fill: float) -> Array:
            shape = (K, n) if width is None else (K, n, width)
            out = np.full(shape, fill)
            for k, rec in enumerate(self._rec):
                a = rec[j]
                out[k, : a.shape[0]] = a
            return out

        return Result(ids=list(self.ids), t=np.array(self._t_rec), poses=col(0, 3, np.nan),
                      v=col(1, None, 0.0), omega=col(2, None, 0.0),
                      modes=col(3, None, -1).astype(np.int64), graph=self.graph,
                      events=list(self.events), contacts=int(self.physics.contacts),
                      contact_pairs=_by_id(self.physics.contact_pairs, self.ids),
                      radii=self.radii.copy(),
                      circles=self.setup.circles, segments=self.setup.segments)


def simulate(setup: Setup, engine: Engine | str = Engine.VECTOR, **kw: Any) -> Result:
    """Run ``setup`` to the end on ``engine`` and return the record."""
    return Simulation(setup, engine, **kw).run()
