"""Who does what, when: the formation's graph, its changes and the commands they give.

A :class:`Director` holds the :class:`~formation_lib.graph.FormationGraph`, runs the
initialization plan and the timed events of a :class:`~formation_lib.engine.Setup`,
applies changes (reshape, split, rejoin, add, remove, set_leader) and turns each
graph into robot :class:`~formation_lib.commands.Command` objects. The in-process
engines and the Zenoh coordinator both drive one, so a change means the same
thing in both. It never touches physics: it reports robots to add or remove.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from .changes import (
    UNSET,
    Add,
    Attach,
    Change,
    Move,
    Rejoin,
    Remove,
    ReplaceGraph,
    Reshape,
    SetLeader,
    Split,
    decode_change,
)
from .commands import (
    MOTION_FIELDS,
    Command,
    LawConfig,
    commands_for,
    feasibility_problems,
    goto_targets,
    obstacle_problems,
    same_task,
)
from .errors import FormationError, ParameterError
from .graph import FormationGraph
from .plans import PlanRunner, assign_slots
from .shapes import make_shape
from .spec import RobotSpec, added_spec

__all__ = ["ASKABLE", "Changes", "Director", "CHANGE_KINDS", "apply_change", "due_step"]

#: Formation changes (timed events, or requests to the coordinator).
CHANGE_KINDS = ("reshape", "split", "rejoin", "add", "remove", "set_leader", "graph", "attach",
                "move")
#: The changes a coordinator may be asked for; a timed event of the same kind makes them
#: the same way, so a recorded run's asked changes replay as timed events. (``attach`` is
#: a robot that joined and ``move`` a shape's own motion: not requests.)
ASKABLE = ("reshape", "split", "rejoin", "add", "remove", "set_leader", "graph")
#: A timed event is due at the first step whose time is past it less this (s): step times
#: are k * dt, which need not round to an event's t.
EVENT_SLACK = 1e-9


def due_step(t: float, dt: float) -> int:
    """The step at whose start a timed event at ``t`` s is applied (steps of ``dt`` s).

    >>> due_step(1.0, 0.05), due_step(1.01, 0.05), due_step(0.0, 0.05)
    (20, 21, 0)
    """
    k = max(0, math.ceil((t - EVENT_SLACK) / dt))
    while k > 0 and t <= (k - 1) * dt + EVENT_SLACK:  # (the division's rounding)
        k -= 1
    while t > k * dt + EVENT_SLACK:
        k += 1
    return k

PoseOf = Callable[[str], tuple[float, float, float]]


@dataclass
class Changes:
    """What a director step asks for.

    Attributes
    ----------
    commands : dict
        New or changed commands, by robot id; each robot removed gets ``idle``.
    added : list of dict
        Robots to create: ``{"id", "pose", ...}`` (the ``add`` arguments).
    removed : list of str
        Robots to take out.
    """

    commands: dict[str, Command] = field(default_factory=dict)
    added: list[dict[str, Any]] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)

    def merge(self, other: Changes) -> None:
        self.commands.update(other.commands)
        self.added += other.added
        self.removed += other.removed


class Director:
    """Graph, plan and events of one formation.

    Parameters
    ----------
    setup : Setup
        (``graph``, ``laws``, ``plan``, ``events`` are used.)
    """

    def __init__(self, setup: Any) -> None:
        self.setup = setup
        self.graph: FormationGraph = setup.graph
        self.laws = setup.laws
        self.runner = PlanRunner(setup.plan) if setup.plan is not None else None
        self.pending = sorted(setup.events, key=lambda e: e.t)
        self.commands: dict[str, Command] = {}
        self.motions: dict[str, Mapping[str, Any]] = {}
        self.log: list[dict[str, Any]] = []
        self.shape: dict[str, Any] | None = (dict(setup.shape) if getattr(setup, "shape", None)
                                             else None)
        #: The robots whose size and limits are known (the setup's, and those added with
        #: a pose): a formation they could not hold is refused
        #: (:func:`~formation_lib.commands.feasibility_problems`).
        self.specs: dict[str, RobotSpec] = {r.id: r for r in setup.robots}
        # robot -> its spec before it said its body (None: not known), for unlearn
        self._unsaid: dict[str, RobotSpec | None] = {}
        if problems := feasibility_problems(self.graph, self.laws, self.specs, self.motions):
            raise FormationError("invalid formation", problems)

    def learn(self, rid: str, *, radius: float, v_max: float) -> None:
        """Robot ``rid`` says its size (m) and top speed (m/s): a robot simulated
        elsewhere, its own process. The formations it is given from now on are checked
        with them (:attr:`specs`); a robot the setup names keeps its start pose and its
        other limits.
        """
        old = self.specs.get(rid)
        self._unsaid.setdefault(rid, old)
        if old is None:
            # (The checks read no pose: a robot that joins is wherever it is.)
            old = RobotSpec(id=rid, pose=(0.0, 0.0, 0.0))
        self.specs[rid] = replace(old, radius=float(radius),
                                  tracker=replace(old.tracker, v_max=float(v_max)))

    def unlearn(self, rid: str) -> None:
        """Robot ``rid``'s process is gone: what it said (:meth:`learn`) goes with it, and
        the robot is known again as the setup (or its ``add``) made it, or not at all. A
        process started again under that id says its own body."""
        if rid not in self._unsaid:
            return
        before = self._unsaid.pop(rid)
        if before is None:
            self.specs.pop(rid, None)
        else:
            self.specs[rid] = before

    def problems(self) -> list[str]:
        """Why the robots :attr:`specs` names could not all hold the formation as it is
        now (:func:`~formation_lib.commands.feasibility_problems`); [] when they can."""
        return feasibility_problems(self.graph, self.laws, self.specs, self.motions)

    def snapshot(self, t: float) -> dict[str, Any]:
        """The state a restarted coordinator needs (plain types, JSON safe), at time ``t``.

        The graph and its version, the laws in force, each root's motion, the
        shape robots join, every robot's current command and the plan's progress;
        events not yet due are those of the setup after ``t``.
        """
        return {"t": float(t), "graph": self.graph.to_dict(), "laws": asdict(self.laws),
                "motions": {k: dict(v) for k, v in self.motions.items()}, "shape": self.shape,
                "commands": {r: c.to_dict() for r, c in self.commands.items()},
                "plan": None if self.runner is None else {
                    "started": list(self.runner.started),
                    "finished": list(self.runner.finished)}}

    def restore(self, snap: Mapping[str, Any]) -> float:
        """Take the state of :meth:`snapshot` (same setup); returns its time.

        Raises :class:`FormationError` when the snapshot does not fit the setup.
        """
        try:
            graph = FormationGraph.from_dict(snap["graph"])
            laws = dict(snap["laws"])
            if laws.get("anchor") is not None:
                laws["anchor"] = tuple(laws["anchor"])
            law_cfg = LawConfig(**laws)
            commands = {r: Command.from_dict(c) for r, c in snap["commands"].items()}
            t = float(snap["t"])
            if not math.isfinite(t):
                raise FormationError("invalid snapshot", [f"t must be finite, got {t}"])
            plan = snap.get("plan")
            if plan is None or self.runner is None:
                fits = plan is None and self.runner is None
            else:
                fits = (len(plan["started"]) == len(self.runner.steps)
                        == len(plan["finished"]))
            if not fits:
                raise FormationError("snapshot does not fit", [
                    "its initialization plan differs from the scenario's"])
            # Everything read before anything is kept: a bad snapshot changes nothing.
            motions: dict[str, Mapping[str, Any]] = {
                str(k): dict(v) for k, v in snap.get("motions", {}).items()}
            shape = snap.get("shape")
            if shape is not None:
                shape = dict(shape)
            progress = (None if plan is None else
                        ([bool(x) for x in plan["started"]], [bool(x) for x in plan["finished"]]))
        except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
            if isinstance(exc, FormationError):
                raise
            raise FormationError("invalid snapshot", [f"{type(exc).__name__}: {exc}"]) from None
        self.graph, self.laws, self.commands = graph, law_cfg, commands
        self.motions, self.shape = motions, shape
        if self.runner is not None and progress is not None:
            self.runner.restore(*progress)
        # Events up to t were applied before the snapshot was taken.
        self.pending = [e for e in self.pending if e.t > t + EVENT_SLACK]
        self._note(t, "restored", version=graph.version)
        return t

    def _note(self, t: float, kind: str, **detail: Any) -> None:
        self.log.append({"t": t, "kind": kind, "version": self.graph.version, "detail": detail})

    @property
    def needs_arrivals(self) -> bool:
        """Whether :meth:`step` wants to know who arrived (a plan is running)."""
        return self.runner is not None and not self.runner.done

    def start(self, t: float, pose_of: PoseOf) -> Changes:
        """The first commands: the plan's first steps, or the graph's commands."""
        if self.runner is not None:
            return self._plan_steps(t, self.runner.start())
        return self._commands(t, self.graph, "start", pose_of)

    def step(self, t: float, pose_of: PoseOf, arrived: set[str] | None = None) -> Changes:
        """Apply the events due at ``t`` and advance the plan."""
        out = Changes()
        while self.pending and self.pending[0].t <= t + EVENT_SLACK:
            ev = self.pending.pop(0)
            try:
                out.merge(self.apply(ev.change, t, pose_of))
            except (FormationError, ParameterError) as exc:
                self._note(t, "error", event=ev.kind, message=str(exc))
        if self.runner is not None and not self.runner.done and arrived is not None:
            out.merge(self._plan_steps(t, self.runner.update(arrived)))
        return out

    def change(self, kind: str, args: Mapping[str, Any], t: float, pose_of: PoseOf,
               expect_version: int | None = None) -> Changes:
        """:meth:`apply` the change of ``kind`` with ``args`` (decoded by
        :func:`~formation_lib.changes.decode_change`; ``attach`` also takes ``id``)."""
        if kind == "attach" and "id" in args and "ids" not in args:
            args = {"ids": [args["id"]], **{k: v for k, v in args.items() if k != "id"}}
        return self.apply(decode_change(kind, args), t, pose_of, expect_version)

    def apply(self, change: Change, t: float, pose_of: PoseOf,
              expect_version: int | None = None) -> Changes:
        """Apply one change; raises :class:`FormationError` (nothing changes then)."""
        if expect_version is not None and expect_version != self.graph.version:
            raise FormationError("version conflict", [
                f"expected version {expect_version}, the graph is at {self.graph.version}"])
        g = self.graph
        kind = change.kind
        out = Changes()
        shape = self.shape
        if isinstance(change, Attach):
            if not isinstance(change.ids, (list, tuple)):
                raise FormationError("cannot attach", [
                    f"ids must be a list of robot ids, got {type(change.ids).__name__}"])
            new, shape = self._attach(g, list(change.ids), change.slot == "nearest", pose_of)
            laws, motions = self.laws, self.motions
        else:
            new, laws, motions = apply_change(g, self.laws, self.motions, change,
                                              heading_of=lambda r: pose_of(r)[2])
        if isinstance(change, Reshape):
            # Kept for robots that join later, without the order: that was who went where
            # this once; a newcomer takes the shape's next slot.
            args = change.args()
            shape = ({k: v for k, v in args.items() if k != "order"} if "shape" in args
                     else None)
            if shape is not None and "architecture" not in shape:
                # The architecture it had: the graph's, or before anyone joined, the
                # one newcomers were to take.
                shape["architecture"] = (new.architecture if len(new) else
                                         (self.shape or {}).get("architecture", "local"))
        elif isinstance(change, Add) and "pose" in (added := change.args()):
            out.added.append(added)
        elif isinstance(change, Remove):
            out.removed.append(change.id)
            if self.runner is not None:
                self.runner.forget(change.id)
        specs = self.specs
        if isinstance(change, Add) and (spec := added_spec(change.args(),
                                                           self.setup.robots)) is not None:
            specs = {**specs, spec.id: spec}
        # Check the commands before anything is kept: a rejected change changes nothing.
        if problems := feasibility_problems(new, laws, specs, motions):
            raise FormationError(f"cannot {kind}", problems)
        saved = self.motions, self.laws, self.specs
        self.motions, self.laws, self.specs = dict(motions), laws, specs
        try:
            cmds = self._commands(t, new, kind, pose_of)
        except (FormationError, ParameterError):
            self.motions, self.laws, self.specs = saved
            raise
        for rid in out.removed:
            self.commands.pop(rid, None)
        if kind in ("reshape", "attach"):
            self.shape = shape
        out.merge(cmds)
        for rid in out.removed:
            # Out of the formation, it stops: a robot simulated elsewhere (its own
            # process) would otherwise run its last command on, chasing a slot that
            # someone else may now hold. In process the engine stops it there too.
            out.commands[rid] = Command(version=new.version, law="idle")
        return out

    def _attach(self, g: FormationGraph, rids: list[str], nearest: bool,
                pose_of: PoseOf) -> tuple[FormationGraph, dict[str, Any] | None]:
        """Robots in the next free slots (one change, one version, one assignment, so
        that robots joining together cost one attach, not one each): the current shape
        grown by ``len(rids)``, or, with no named shape, a chain at the tail of the
        first root's tree. In an empty formation the first of ``rids`` leads.

        The robots already there keep the slots nearest to the ones they hold (an
        assignment on the slot offsets, least squared distance: a hole left by a
        removed robot closes up by one slot each, not by re-dealing the shape in id
        order, which in a global architecture moved every robot whose id came after
        a re-attached one). With ``nearest`` (``slot = "nearest"``: a robot coming
        back after a hang) the new robots enter that assignment at where they are:
        back about where they were, instead of crossing the whole formation to the
        tail. A robot without a pose (or with no pose of the leader) goes to the tail."""
        problems = [f"{r!r} is already in the formation" for r in rids if r in g]
        problems += [f"{r!r} is named twice" for r in sorted(set(rids))
                     if rids.count(r) > 1]
        if not rids:
            problems.append("no robot to attach")
        if problems:
            raise FormationError("cannot attach", problems)
        ids = [*g.ids, *rids]
        links = g.links()
        if links:
            first, joining = g.roots[0], list(rids)
        else:  # the first robot of an empty formation leads it
            first, joining = rids[0], list(rids[1:])
        if self.shape is None:
            edges = g.edges
            tail = [r for r, root in g.roots_of().items() if root == first]
            last = tail[-1] if tail else first
            for rid in joining:
                edges[(last, rid)] = (1.0, 0.0)
                last = rid
            return FormationGraph(ids, edges, g.version + 1), None
        opts = {k: v for k, v in self.shape.items() if k != "shape"}
        # A shape named without an architecture keeps the formation's (grown by robots
        # not yet linked, the graph has several roots and would read as "local").
        opts.setdefault("architecture", g.architecture if len(g) > 1 else "global")
        root = g.roots_of()
        tree = [r for r, *_ in links if root[r] == first and r != first]
        rest = [r for r, *_ in links if root[r] != first]  # other trees: after it
        held = g.offsets()
        at = [held[r] for r in tree]
        near: list[str] = []
        lead = None
        if nearest:
            try:
                lead = pose_of(first)
            except FormationError:
                lead = None
        if lead is not None and all(math.isfinite(c) for c in lead):
            x0, y0, th0 = lead
            c, s_ = math.cos(th0), math.sin(th0)
            for rid in joining:
                try:
                    p = pose_of(rid)
                except FormationError:
                    continue
                if all(math.isfinite(v) for v in p):
                    dx, dy = p[0] - x0, p[1] - y0
                    at.append((c * dx + s_ * dy, -s_ * dx + c * dy))  # in the root's frame
                    near.append(rid)
        tail_ids = [r for r in joining if r not in near]
        layout = [first, *tree, *near, *rest, *tail_ids]
        movers = [*tree, *near]
        spec = make_shape(self.shape["shape"], len(layout), **opts)
        block = spec.offsets[1:len(movers) + 1]
        if movers and not np.allclose(at, block, rtol=0.0, atol=1e-9):
            # Slot i of the shape goes to layout[i], whoever that is: the movers take
            # the first tree's block of slots by least total distance. (Skipped when
            # each already holds its slot of the block, in order: a cost of 0 is the
            # least there is - a robot joining a formation with no hole.)
            k = assign_slots(at, block, squared=True)
            for m, j in zip(movers, k, strict=True):
                layout[1 + j] = m
        return FormationGraph(ids, spec.edges(layout), g.version + 1), self.shape

    def _commands(self, t: float, graph: FormationGraph, why: str, pose_of: PoseOf) -> Changes:
        roots = {r: pose_of(r) for r in graph.roots} if self.laws.static else None
        cmds = commands_for(graph, self.laws, root_poses=roots, motions=self.motions)
        if self.laws.static and (problems := obstacle_problems(
                goto_targets(cmds), {r: sp.radius for r, sp in self.specs.items()},
                self.setup.circles, self.setup.segments)):
            raise FormationError("a slot on an obstacle", problems)
        changed = {rid: c for rid, c in cmds.items() if not same_task(self.commands.get(rid), c)}
        self.graph = graph
        self.commands.update(cmds)
        self._note(t, "graph", why=why, version=graph.version)
        return Changes(commands=changed)

    def _plan_steps(self, t: float, steps: list[Any]) -> Changes:
        out = Changes()
        for st in steps:
            cmd = Command(version=self.graph.version, law="goto", target=st.target)
            self.commands[st.robot] = cmd
            out.commands[st.robot] = cmd
            self._note(t, "plan_step", robot=st.robot, target=list(st.target), phase=st.phase)
        return out


def apply_change(graph: FormationGraph, laws: LawConfig,
                 motions: Mapping[str, Mapping[str, Any]], change: Change,
                 heading_of: Callable[[str], float] | None = None,
                 ) -> tuple[FormationGraph, LawConfig, dict[str, Mapping[str, Any]]]:
    """The graph, the laws and the roots' own motions after one change (any of
    :data:`CHANGE_KINDS` but ``attach``, which takes a director's shape and poses).

    What a :class:`Director` makes of a timed event or a request, and what the scenario
    loader replays to check a scenario's events before it runs; nothing is checked here
    beyond what the graph's own operations check (see :func:`feasibility_problems`).

    Parameters
    ----------
    graph : FormationGraph
    laws : LawConfig
    motions : mapping of str -> mapping
        Roots that run a motion of their own (after a split), by id; not changed.
    change : Change
        The change (:mod:`formation_lib.changes`).
    heading_of : callable, optional
        Robot id -> its heading now (rad): a new root split off without a motion of its
        own goes on as the formation did, on that heading. Without it, on the formation's
        motion as it stands (what a check of speeds needs).

    Raises
    ------
    FormationError
        The change cannot be made on ``graph`` (nothing changes then).

    Examples
    --------
    >>> from formation_lib.changes import Split
    >>> from formation_lib.commands import LawConfig
    >>> g = FormationGraph(["a", "b", "c"], {("a", "b"): (2.0, 0.0), ("b", "c"): (2.0, 0.0)})
    >>> new, _, motions = apply_change(g, LawConfig(), {}, Split(at="b"))
    >>> new.roots, sorted(motions)
    (('a', 'b'), ['b'])
    """
    out = dict(motions)
    c = change
    if isinstance(c, Reshape):
        a = c.args()
        new = (graph.reshape_to(a.pop("shape"), **a) if "shape" in a
               else graph.reshape(D=a.get("D"), Gamma=a.get("Gamma")))
    elif isinstance(c, Move):
        # A static formation moves off: roots run the motion, followers follow.
        new = graph
        laws = replace(laws, static=False, anchor=None, motion=_motion_arg("move", c.motion),
                       init=c.init, keep=laws.keep if c.keep is UNSET else c.keep)
    elif isinstance(c, Split):
        new = graph.split(c.at)
        out[c.at] = (_motion_arg("split", c.motion) if c.motion not in (UNSET, None)
                     else _going_on(laws.motion, None if heading_of is None
                                    else float(heading_of(c.at))))
    elif isinstance(c, Rejoin):
        new = graph.rejoin(c.sub_leader, c.leader, c.range, c.angle)
        out.pop(c.sub_leader, None)
    elif isinstance(c, SetLeader):
        new = graph.set_leader(c.follower, c.leader, c.range, c.angle)
    elif isinstance(c, Add):
        new = graph.add_robot(c.id, None if c.leader is UNSET else c.leader,
                              0.0 if c.range is UNSET else c.range,
                              0.0 if c.angle is UNSET else c.angle)
    elif isinstance(c, Remove):
        new = graph.remove_robot(c.id)
    elif isinstance(c, ReplaceGraph):
        new = FormationGraph.from_dict({**c.args(), "version": graph.version + 1})
    else:
        raise FormationError("unknown change", [f"kind {c.kind!r}; known: {CHANGE_KINDS}"])
    return new, laws, out


def _going_on(motion: Mapping[str, Any], heading: float | None) -> dict[str, Any]:
    """The motion of a root split off without one of its own: it goes on as the formation
    did, on ``heading`` (rad; None: as the formation's motion stands, for a check of
    speeds). On waypoints, that is straight on at the path's speed: the path is the
    formation's, and driven from the new root's place its first points lie behind it (it
    drove back to the first, its sub-formation in tow)."""
    if motion.get("motion") == "waypoints":
        return {"motion": "straight", "speed": motion.get("speed", 0.0),
                "heading": 0.0 if heading is None else heading}
    return dict(motion) if heading is None else {**dict(motion), "heading": heading}


def _motion_arg(kind: str, value: object) -> dict[str, Any]:
    """A change's ``motion`` argument as a dict; its fields are checked with the
    commands it makes (:meth:`Command.problems`)."""
    if not isinstance(value, Mapping):
        raise FormationError(f"cannot {kind}", [
            f"motion must be a map such as {{'motion': 'straight', 'speed': 0.5}}, "
            f"got {value!r:.100}"])
    extra = sorted(str(k)[:32] for k in value if k not in MOTION_FIELDS)
    if extra:
        raise FormationError(f"cannot {kind}", [
            f"motion has unknown fields {extra[:10]}; a motion takes {list(MOTION_FIELDS)}"])
    return dict(value)
