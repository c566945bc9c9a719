"""Initialization plans (paper §4): slot assignment and the sequential strategy.

A plan is data: an ordered list of steps ``(robot, target pose, start
condition)`` that the engines and the coordinator execute, plus the final
formation graph with the robots placed in the slots they were assigned.

* Assignment minimises the total travel (sum of straight-line distances) with
  :func:`scipy.optimize.linear_sum_assignment`.
* The sequential strategy builds a line first, moving robots "one after one",
  then the circle, arc or polygon from the line (paper §4.0.1-4.0.3, Fig. 4).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import FormationError
from .graph import FormationGraph
from .ids import id_problem
from .shapes import make_shape

__all__ = ["PlanStep", "InitPlan", "PlanRunner", "assign_slots", "bisect_assign",
           "plan_initialization", "VIA_LINE"]

Array = NDArray[np.float64]

#: Shapes the paper builds from a line (Fig. 4 and §4.0.2-4.0.3).
VIA_LINE = frozenset({"circle", "arc", "half_circle", "polygon", "diamond"})


@dataclass(frozen=True, kw_only=True)
class PlanStep:
    """Drive ``robot`` to ``target`` once ``after`` has arrived (``None``: at once).

    Attributes
    ----------
    robot : str
    target : tuple of float
        ``(x, y, theta)``, m, m, rad.
    after : str or None
        The robot whose previous step must be finished first.
    phase : str
        ``"line"`` or ``"shape"``.
    """

    robot: str
    target: tuple[float, float, float]
    after: str | None
    phase: str

    def to_dict(self) -> dict[str, Any]:
        return {"robot": self.robot, "target": list(self.target), "after": self.after,
                "phase": self.phase}


@dataclass(frozen=True, kw_only=True)
class InitPlan:
    """Steps in execution order, and the formation they end in."""

    steps: tuple[PlanStep, ...]
    graph: FormationGraph

    def to_dict(self) -> dict[str, Any]:
        return {"steps": [s.to_dict() for s in self.steps], "graph": self.graph.to_dict()}

    def final_targets(self) -> dict[str, tuple[float, float, float]]:
        """Each robot's last target."""
        out: dict[str, tuple[float, float, float]] = {}
        for s in self.steps:
            out[s.robot] = s.target
        return out


#: Up to this many robots slots are assigned exactly (the Hungarian method: its cost
#: grows with the cube of the count, a second at 1 000); above it by bisection.
EXACT_ASSIGNMENT = 1000
#: Blocks of the bisection at most this large are assigned exactly.
ASSIGNMENT_BLOCK = 64


def assign_slots(positions: ArrayLike, slots: ArrayLike, *, squared: bool = False
                 ) -> NDArray[np.intp]:
    """Robot k goes to slot ``result[k]``, minimising the total distance travelled
    (``squared``: the total of the squared distances - several short moves rather
    than one long one, where the plain total ties, as when a column closes up).

    Up to :data:`EXACT_ASSIGNMENT` robots the minimum is exact; a larger fleet is
    assigned by :func:`bisect_assign` (within a few parts in ten thousand of the
    minimum on scatters and grids, seconds for 100 000 robots where the exact method
    would need the square of the count in memory and hours).

    Examples
    --------
    >>> assign_slots([[0.0, 0.0], [10.0, 0.0]], [[9.0, 0.0], [1.0, 0.0]]).tolist()
    [1, 0]
    """
    p = np.asarray(positions, dtype=float).reshape(-1, 2)
    q = np.asarray(slots, dtype=float).reshape(-1, 2)
    if len(p) != len(q):
        raise FormationError("assignment needs as many slots as robots",
                             [f"{len(p)} robots, {len(q)} slots"])
    if not (np.isfinite(p).all() and np.isfinite(q).all()):
        raise FormationError("assignment needs finite positions", ["non-finite input"])
    if len(p) > EXACT_ASSIGNMENT:
        return bisect_assign(p, q, squared=squared)
    return _exact(p, q, squared)


def _exact(p: Array, q: Array, squared: bool) -> NDArray[np.intp]:
    """Slot of each robot, the total minimised exactly (``len(p) == len(q)``)."""
    dx = p[:, 0, None] - q[None, :, 0]  # (columns apart: a reduction over a last axis of
    dy = p[:, 1, None] - q[None, :, 1]  # two was most of an attach's cost at 1 000 robots)
    cost = dx * dx + dy * dy if squared else np.hypot(dx, dy)
    from scipy.optimize import linear_sum_assignment  # scipy only where slots are assigned

    rows, cols = linear_sum_assignment(cost)
    out = np.empty(len(p), dtype=np.intp)
    out[rows] = cols
    return out


def bisect_assign(positions: ArrayLike, slots: ArrayLike, *, squared: bool = False,
                  block: int = ASSIGNMENT_BLOCK) -> NDArray[np.intp]:
    """:func:`assign_slots` for large fleets: the robots and the slots each centred and
    scaled to unit spread, both split at their median along the wider axis, each half
    of the robots given the matching half of the slots, and so on down to blocks of
    ``block``, assigned exactly. A map that keeps order along each split, as a
    transport map does: no crossing between blocks; O(n log n).

    Examples
    --------
    >>> bisect_assign([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]],
    ...               [[21.0, 5.0], [1.0, 5.0], [11.0, 5.0]], block=1).tolist()
    [1, 2, 0]
    """
    p = np.asarray(positions, dtype=float).reshape(-1, 2)
    q = np.asarray(slots, dtype=float).reshape(-1, 2)
    out = np.empty(len(p), dtype=np.intp)
    todo = [(np.arange(len(p)), np.arange(len(q)))]
    while todo:
        pi, qi = todo.pop()
        if len(pi) <= max(block, 1):
            out[pi] = qi[_exact(p[pi], q[qi], squared)]
            continue
        a, b = _unit(p[pi]), _unit(q[qi])
        axis = int(np.argmax(np.maximum(np.ptp(a, axis=0), np.ptp(b, axis=0))))
        po = pi[np.argsort(a[:, axis], kind="stable")]
        qo = qi[np.argsort(b[:, axis], kind="stable")]
        h = len(pi) // 2
        todo += [(po[h:], qo[h:]), (po[:h], qo[:h])]
    return out


def _unit(a: Array) -> Array:
    """``a`` centred, scaled to a root-mean-square distance of 1 from its centre."""
    c = a - a.mean(axis=0)
    rms = math.sqrt(float((c * c).sum(axis=1).mean()))
    return c / rms if rms > 0 else c


def _world(anchor: Sequence[float], offsets: Array) -> Array:
    x, y, th = anchor
    c, s = math.cos(th), math.sin(th)
    return np.column_stack([x + c * offsets[:, 0] - s * offsets[:, 1],
                            y + s * offsets[:, 0] + c * offsets[:, 1]])


def _sequence(ids: Sequence[str], start: Array, goal: Array, heading: float, phase: str,
              sequential: bool, after: str | None) -> list[PlanStep]:
    # One after one, nearest first: short moves clear the way early.
    dist = np.hypot(*(goal - start).T)
    steps = []
    prev = after
    for k in np.argsort(dist, kind="stable"):
        steps.append(PlanStep(robot=ids[k], target=(float(goal[k, 0]), float(goal[k, 1]),
                                                     float(heading)),
                              after=prev if sequential else after, phase=phase))
        prev = ids[k]
    return steps


def plan_initialization(robot_poses: Mapping[str, ArrayLike], shape: str, *,
                        anchor: Sequence[float], spacing: float = 1.0,
                        architecture: str = "global", sequential: bool = True,
                        via_line: bool | None = None, version: int = 0,
                        order: Sequence[str] | None = None, **options: Any) -> InitPlan:
    """Plan a static initialization into a named shape.

    Parameters
    ----------
    robot_poses : mapping id -> (x, y, theta)
        Where the robots are now.
    shape : str
        A name from :data:`formation_lib.shapes.SHAPES`.
    anchor : (x, y, theta)
        The leader's slot and the formation heading (every robot's final heading).
    spacing : float
        Neighbour spacing, m.
    architecture : {"global", "local"}
    sequential : bool
        Move robots one after one (the paper's strategy) or all at once.
    via_line : bool, optional
        Build a line abreast first (default: for circle, arc, half circle,
        polygon and diamond, as the paper does; a scenario's ``[init]`` drives
        straight to the slots unless it asks for the line).
    order : sequence of str, optional
        The robot of each slot, leader first (default: slots assigned to minimise the
        distance driven). The line abreast, if built, is assigned freely.

    Examples
    --------
    >>> plan = plan_initialization({"a": (0, 0, 0), "b": (0, 5, 0), "c": (0, -5, 0)}, "column",
    ...                            anchor=(10.0, 0.0, 0.0), spacing=2.0)
    >>> [(s.robot, s.target[:2], s.after) for s in plan.steps]
    [('a', (6.0, 0.0), None), ('b', (8.0, 0.0), 'a'), ('c', (10.0, 0.0), 'b')]
    """
    problems = [p for rid in robot_poses if (p := id_problem(rid)) is not None]
    if problems:
        raise FormationError("invalid robot ids", problems)
    ids = list(robot_poses)
    if not ids:
        raise FormationError("nothing to plan", ["no robots"])
    pos = np.array([np.asarray(robot_poses[r], dtype=float)[:2] for r in ids])
    anc = [float(v) for v in anchor]
    if len(anc) != 3 or not all(math.isfinite(v) for v in anc):
        raise FormationError("bad anchor", [f"anchor must be finite (x, y, theta), got {anchor}"])
    spec = make_shape(shape, len(ids), spacing=spacing, architecture=architecture, **options)
    goal = _world(anc, spec.offsets)
    use_line = (shape in VIA_LINE) if via_line is None else via_line
    fixed = None
    if order is not None:
        if sorted(order) != sorted(ids):
            raise FormationError("bad order", [f"order must name each robot once: {ids}, "
                                               f"got {list(order)}"])
        slot_of = {rid: k for k, rid in enumerate(order)}
        fixed = np.array([slot_of[r] for r in ids], dtype=np.intp)
    steps: list[PlanStep] = []
    start = pos
    if use_line and shape != "line":
        line = _world(anc, make_shape("line", len(ids), spacing=spacing).offsets)
        # Each robot to the line slot nearest its own slot when the order fixes those
        # (the second leg short and uncrossed); else nearest where it stands.
        to_line = assign_slots(pos if fixed is None else goal[fixed], line)
        steps += _sequence(ids, pos, line[to_line], anc[2], "line", sequential, None)
        start = line[to_line]
    to_goal = assign_slots(start, goal) if fixed is None else fixed
    steps += _sequence(ids, start, goal[to_goal], anc[2], "shape", sequential,
                       steps[-1].robot if steps and sequential else None)
    # Robot in slot k plays shape role k: slot 0's robot leads.
    by_slot = [""] * len(ids)
    for k, slot in enumerate(to_goal):
        by_slot[int(slot)] = ids[k]
    graph = FormationGraph(by_slot, spec.edges(by_slot), version)
    return InitPlan(steps=tuple(steps), graph=graph)


class PlanRunner:
    """Executes an :class:`InitPlan`: which steps may start, and when a step is done.

    A step starts once its robot has finished its previous step and, if it names
    ``after``, once the step of that robot listed before it is finished. A step
    is finished when the caller reports its robot arrived while running it.

    Examples
    --------
    >>> plan = plan_initialization({"a": (0, 0, 0), "b": (0, 5, 0)}, "column",
    ...                            anchor=(10.0, 0.0, 0.0), spacing=2.0)
    >>> run = PlanRunner(plan)
    >>> [s.robot for s in run.start()]
    ['a']
    >>> [s.robot for s in run.update({"a"})]
    ['b']
    >>> run.update({"b"}), run.done
    ([], True)
    """

    def __init__(self, plan: InitPlan) -> None:
        self.steps = plan.steps
        n = len(self.steps)
        # Each step waits on the last step before it of its robot and of its ``after``
        # (the ones before those finish first): an index of the steps each step holds
        # up, so a fleet of 100 000 starts in linear time, not in the square of it.
        self._deps: list[tuple[int, ...]] = []
        self._waiters: list[list[int]] = [[] for _ in range(n)]
        self._of: dict[str, list[int]] = {}  # robot -> its steps, in order
        for k, s in enumerate(self.steps):
            deps = {mine[-1] for mine in (self._of.get(s.robot), self._of.get(s.after or ""))
                    if mine}
            self._deps.append(tuple(sorted(deps)))
            for j in deps:
                self._waiters[j].append(k)
            self._of.setdefault(s.robot, []).append(k)
        self.restore([False] * n, [False] * n)

    def restore(self, started: Sequence[bool], finished: Sequence[bool]) -> None:
        """Take the progress of :attr:`started` and :attr:`finished` (a snapshot's)."""
        self.started, self.finished = list(started), list(finished)
        self._unmet = [sum(not self.finished[j] for j in d) for d in self._deps]
        self._running = {self.steps[k].robot: k for k in range(len(self.steps))
                         if self.started[k] and not self.finished[k]}
        self._ready = {k for k in range(len(self.steps))
                       if not self.started[k] and self._unmet[k] == 0}
        self._left = self.finished.count(False)

    def _finish(self, k: int) -> None:
        if self.finished[k]:
            return
        self.started[k] = self.finished[k] = True
        self._left -= 1
        self._ready.discard(k)
        for w in self._waiters[k]:
            self._unmet[w] -= 1
            if self._unmet[w] == 0 and not self.started[w]:
                self._ready.add(w)

    def active(self) -> dict[str, PlanStep]:
        """The running step of each robot."""
        return {self.steps[k].robot: self.steps[k] for k in sorted(self._running.values())}

    def start(self) -> list[PlanStep]:
        """Start every step that may start now; returns them."""
        out = sorted(self._ready)
        self._ready.clear()
        for k in out:
            self.started[k] = True
            self._running[self.steps[k].robot] = k
        return [self.steps[k] for k in out]

    def update(self, arrived: set[str] | frozenset[str]) -> list[PlanStep]:
        """Mark running steps of arrived robots finished; start what may start."""
        for r in arrived & self._running.keys():
            self._finish(self._running.pop(r))
        return self.start()

    def forget(self, robot: str) -> None:
        """A robot left: its steps count as finished so the others go on."""
        self._running.pop(robot, None)
        for k in self._of.get(robot, ()):
            self._finish(k)

    @property
    def done(self) -> bool:
        return self._left == 0
