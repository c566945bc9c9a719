"""Named shapes and initialization plans."""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from formation_lib import FormationError
from formation_lib.graph import FormationGraph
from formation_lib.plans import (
    EXACT_ASSIGNMENT,
    InitPlan,
    PlanRunner,
    PlanStep,
    assign_slots,
    bisect_assign,
    plan_initialization,
)
from formation_lib.shapes import SHAPES, _tree, make_shape, shape_offsets


def _nearest(o: np.ndarray) -> np.ndarray:
    d = np.hypot(*(o[:, None] - o[None]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    return d.min(axis=1)


@pytest.mark.parametrize("name", sorted(SHAPES))
@pytest.mark.parametrize("architecture", ["global", "local"])
def test_every_shape_builds_a_valid_tree(name: str, architecture: str) -> None:
    n = 9  # a square, so the diamond is defined too
    ids = [f"r{k}" for k in range(n)]
    g = FormationGraph.from_shape(ids, name, spacing=1.5, architecture=architecture)
    assert g.roots == ("r0",)
    assert g.architecture == architecture or (architecture == "local" and n == 2)
    offs = g.offsets()
    assert_allclose(offs["r0"], (0.0, 0.0), atol=1e-12)
    # The slots re-computed from the graph are the shape's own offsets.
    spec = make_shape(name, n, spacing=1.5, architecture=architecture)
    assert_allclose([offs[r] for r in ids], spec.offsets, atol=1e-9)
    # Neighbours never closer than the spacing (polygon/arc along the chord: >=).
    assert np.all(_nearest(spec.offsets) >= 1.5 - 1e-9)


@pytest.mark.parametrize("name", ["line", "column", "circle", "polygon", "wedge", "grid",
                                  "half_circle", "diamond"])
def test_nearest_neighbour_is_the_spacing(name: str) -> None:
    o = shape_offsets(name, 9, spacing=2.0)
    assert_allclose(_nearest(o), 2.0, atol=1e-9)


def test_circle_geometry() -> None:
    n, s = 7, 1.0
    o = shape_offsets("circle", n, spacing=s)
    R = s / (2 * math.sin(math.pi / n))
    centre = np.array([-R, 0.0])
    assert_allclose(np.hypot(*(o - centre).T), R, atol=1e-12)
    ang = np.sort(np.arctan2(o[:, 1], o[:, 0] + R))
    assert_allclose(np.diff(ang), 2 * math.pi / n, atol=1e-12)


def test_local_column_is_a_chain_and_line_two_chains() -> None:
    assert make_shape("column", 5, architecture="local").parents == (None, 0, 1, 2, 3)
    line = make_shape("line", 5, architecture="local")
    assert line.parents == (None, 0, 0, 1, 2)
    g = FormationGraph.from_shape(list("abcde"), "column", spacing=1.0, architecture="local")
    assert all(g.edge(u, v) == (1.0, 0.0) for u, v in g.edges)


def test_orientation_rotates_the_layout() -> None:
    a = shape_offsets("column", 3, spacing=1.0)
    b = shape_offsets("column", 3, spacing=1.0, orientation=math.pi / 2)
    assert_allclose(b, np.column_stack([-a[:, 1], a[:, 0]]), atol=1e-12)


def test_shape_errors() -> None:
    five = shape_offsets("diamond", 5, spacing=1.0)  # filled front to back
    assert_allclose(five[:4], shape_offsets("diamond", 4, spacing=1.0), atol=1e-12)
    with pytest.raises(FormationError, match="unknown shape"):
        make_shape("blob", 3)
    with pytest.raises(FormationError, match="spacing"):
        make_shape("line", 3, spacing=-1.0)
    with pytest.raises(FormationError, match="architecture"):
        make_shape("line", 3, architecture="mesh")
    with pytest.raises(FormationError, match="bad shape option"):
        make_shape("line", 3, sides=4)


@pytest.mark.parametrize(("shape", "opts", "why"), [
    ("line", {"orientation": None}, "orientation must be a finite number"),
    ("line", {"orientation": "x"}, "orientation must be a finite number"),
    ("line", {"orientation": math.inf}, "orientation must be a finite number"),
    ("line", {"spacing": True}, "spacing must be a number > 0"),
    ("wedge", {"angle": "wide"}, "wedge angle must be a finite number"),
    ("wedge", {"angle": [0.5]}, "wedge angle must be a finite number"),
    ("arc", {"span": math.nan}, "arc span must be a finite number"),
    ("polygon", {"sides": 4.5}, "polygon sides must be a whole number"),
    ("polygon", {"sides": 10**12}, "polygon sides must be a whole number"),  # no 1e12 vertices
    ("polygon", {"sides": True}, "polygon sides must be a whole number"),
    ("grid", {"cols": 0}, "grid cols must be a whole number"),
    ("grid", {"cols": {}}, "grid cols must be a whole number"),
    ("column", {"angle": 0.3}, "column takes no option 'angle'; it has none"),
    ("wedge", {"span": 1.0}, "wedge takes no option 'span'; its options are ['angle']"),
    ("line", {"name": "circle"}, "line takes no option 'name'"),  # not the shape's name
    ("line", {"n": 7}, "line takes no option 'n'"),
])
def test_a_bad_shape_option_is_named_in_the_error(shape: str, opts: dict[str, Any],
                                                  why: str) -> None:
    with pytest.raises(FormationError, match="bad shape option") as exc:
        make_shape(shape, 4, **opts)
    assert str(exc.value).count(why) == 1, str(exc.value)
    # A graph refuses it alike, and names no reshape argument as taken twice.
    g = FormationGraph.from_shape(["a", "b", "c", "d"], "line")
    with pytest.raises(FormationError, match="bad shape option"):
        g.reshape_to(shape, **opts)


def test_shape_options_are_what_each_shape_takes() -> None:
    import inspect

    from formation_lib.shapes import SHAPE_OPTIONS

    for name, fn in SHAPES.items():
        params = list(inspect.signature(fn).parameters)[2:]  # after (n, spacing)
        assert sorted(params) == sorted(SHAPE_OPTIONS.get(name, {})), name
    # None is the shape's default; a whole float counts as a whole number.
    assert_allclose(shape_offsets("wedge", 5, angle=None), shape_offsets("wedge", 5))
    assert_allclose(shape_offsets("polygon", 6, sides=3.0), shape_offsets("polygon", 6, sides=3))


# No deadline: the first example imports scipy.optimize (0.7 s on a loaded machine).
@settings(max_examples=50, deadline=None)
@given(n=st.integers(1, 6), seed=st.integers(0, 10_000))
def test_assignment_minimises_total_travel(n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    p = rng.uniform(-10, 10, (n, 2))
    q = rng.uniform(-10, 10, (n, 2))
    perm = assign_slots(p, q)
    cost = np.hypot(*(p - q[perm]).T).sum()
    best = min(np.hypot(*(p - q[list(s)]).T).sum() for s in itertools.permutations(range(n)))
    assert_allclose(cost, best, rtol=1e-12)
    assert sorted(perm.tolist()) == list(range(n))


def _travel(p: np.ndarray, q: np.ndarray, perm: np.ndarray, squared: bool) -> float:
    d = p - q[perm]
    return float((d * d).sum() if squared else np.hypot(*d.T).sum())


@settings(max_examples=25, deadline=None, derandomize=True)
@given(n=st.integers(65, 500), seed=st.integers(0, 10_000), layout=st.sampled_from(
    ["scatter", "grid", "line"]), squared=st.booleans())
def test_bisection_assigns_each_slot_once_near_the_minimum(n: int, seed: int, layout: str,
                                                           squared: bool) -> None:
    # Robots scattered; the slots a scatter, a grid or a line, near or far from them.
    rng = np.random.default_rng(seed)
    p = rng.uniform(-50, 50, (n, 2))
    side = math.ceil(math.sqrt(n))
    q = {"scatter": rng.uniform(-50, 50, (n, 2)),
         "grid": np.array([(2.0 * i, 2.0 * j) for i in range(side) for j in range(side)])[:n],
         "line": np.column_stack([2.0 * np.arange(n), np.zeros(n)])}[layout]
    q = q + rng.uniform(-100, 100, 2)
    perm = bisect_assign(p, q, squared=squared)
    assert sorted(perm.tolist()) == list(range(n))
    exact = _travel(p, q, assign_slots(p, q, squared=squared), squared)
    # (A few splits are the worst case: 1.18 the worst of 800 random draws of 65-200
    # robots; large fleets come within a few parts in ten thousand.)
    assert exact <= _travel(p, q, perm, squared) <= 1.5 * exact


def test_a_large_fleet_is_assigned_by_bisection() -> None:
    rng = np.random.default_rng(3)
    n = EXACT_ASSIGNMENT + 200
    p, q = rng.uniform(0, 100, (n, 2)), rng.uniform(200, 300, (n, 2))
    perm = assign_slots(p, q)
    assert perm.tolist() == bisect_assign(p, q).tolist()
    assert sorted(perm.tolist()) == list(range(n))


def test_a_static_formation_of_thousands_loads_with_a_slot_each() -> None:
    # Assigned exactly, 5 000 robots needed 200 MB and minutes; 100 000, 75 GB.
    from formation_lib.scenario import parse_scenario

    sc = parse_scenario("""
        dt = 0.05
        duration = 1.0
        [fleet]
        count = 3000
        [formation]
        shape = "grid"
        spacing = 2.0
        anchor = [200.0, 0.0, 0.0]
        """)
    plan = sc.setup.plan
    assert plan is not None
    targets = plan.final_targets()
    assert len(targets) == 3000
    assert len({(round(x, 6), round(y, 6)) for x, y, _ in targets.values()}) == 3000


def test_circle_plan_builds_line_first_one_after_one() -> None:
    rng = np.random.default_rng(1)
    poses = {f"r{k}": (*rng.uniform(-10, 10, 2), rng.uniform(-3, 3)) for k in range(6)}
    anchor = (2.0, 3.0, 0.5)
    plan = plan_initialization(poses, "circle", anchor=anchor, spacing=2.0)
    phases = [s.phase for s in plan.steps]
    assert phases == ["line"] * 6 + ["shape"] * 6
    assert plan.steps[0].after is None
    for prev, step in itertools.pairwise(plan.steps):
        assert step.after == prev.robot  # strictly one after one
    # The line phase puts every robot on the line abreast through the anchor.
    line = {s.robot: s.target for s in plan.steps[:6]}
    normal = np.array([math.cos(anchor[2]), math.sin(anchor[2])])
    for x, y, th in line.values():
        assert_allclose(normal @ (np.array([x, y]) - anchor[:2]), 0.0, atol=1e-9)
        assert th == anchor[2]
    # The final targets are the graph's slots, and the graph is a circle.
    leader = plan.graph.roots[0]
    slots = plan.graph.slots({leader: plan.final_targets()[leader]})
    for r, t in plan.final_targets().items():
        assert_allclose(slots[r], t, atol=1e-9)
    assert_allclose(slots[leader], anchor, atol=1e-12)
    assert plan.to_dict()["graph"]["version"] == 0


def test_parallel_plan_for_a_line_goes_straight() -> None:
    poses = {"a": (0.0, 0.0, 0.0), "b": (1.0, 5.0, 0.0), "c": (2.0, -5.0, 1.0)}
    plan = plan_initialization(poses, "line", anchor=(10.0, 0.0, -math.pi / 4), spacing=2.0,
                               sequential=False)
    assert all(s.after is None and s.phase == "shape" for s in plan.steps)
    assert len(plan.steps) == 3


def test_plan_rejects_bad_input() -> None:
    with pytest.raises(FormationError, match="bad id"):
        plan_initialization({"a*": (0, 0, 0)}, "line", anchor=(0, 0, 0))
    with pytest.raises(FormationError, match="anchor"):
        plan_initialization({"a": (0, 0, 0)}, "line", anchor=(0, math.nan, 0))


# ----------------------------------------------------------------- the local tree's fast path
@pytest.mark.parametrize("name", sorted(SHAPES))
@pytest.mark.parametrize("n, orientation", [(40, 0.0), (301, 0.7), (1200, -2.1)])
def test_the_sparse_local_tree_is_the_dense_one_for_every_shape(name: str, n: int,
                                                               orientation: float) -> None:
    off = shape_offsets(name, n, spacing=1.7, orientation=orientation)
    assert _tree(off, "local", sparse_from=0) == _tree(off, "local", sparse_from=10**9)


@settings(max_examples=150, deadline=None)
@given(st.integers(3, 120), st.integers(0, 2**32 - 1), st.sampled_from(["scatter", "lattice",
                                                                       "line", "rings"]))
def test_the_sparse_local_tree_is_the_dense_one_for_any_points(n: int, seed: int,
                                                               kind: str) -> None:
    rng = np.random.default_rng(seed)
    if kind == "scatter":
        pts = rng.uniform(-20, 20, (n, 2))
    elif kind == "lattice":  # many equal distances: ties everywhere
        pts = rng.choice(12, (n * 3, 2)).astype(float) * 1.5
        pts = np.unique(pts, axis=0)[:n]
    elif kind == "line":
        pts = np.outer(rng.permutation(n) * 0.8 + rng.uniform(0, 0.3, n), [0.6, -0.8])
    else:  # points on two circles
        a = rng.uniform(0, 2 * np.pi, n)
        r = np.where(rng.random(n) < 0.5, 5.0, 9.0)
        pts = np.column_stack([r * np.cos(a), r * np.sin(a)])
    pts = pts - pts[0]
    assume(len(np.unique(np.round(pts, 6), axis=0)) == len(pts))
    assert _tree(pts, "local", sparse_from=0) == _tree(pts, "local", sparse_from=10**9)


class _PlainRunner:
    """PlanRunner's rule read literally (each step against every step before it): the
    reference the indexed runner is held to."""

    def __init__(self, steps: tuple[PlanStep, ...]) -> None:
        self.steps = steps
        self.started = [False] * len(steps)
        self.finished = [False] * len(steps)

    def _ok(self, k: int) -> bool:
        s = self.steps[k]
        return all(self.finished[j] for j in range(k)
                   if self.steps[j].robot in (s.robot, s.after))

    def start(self) -> list[str]:
        out = []
        for k, s in enumerate(self.steps):
            if not self.started[k] and self._ok(k):
                self.started[k] = True
                out.append(s.robot)
        return out

    def update(self, arrived: set[str]) -> list[str]:
        for k, s in enumerate(self.steps):
            if self.started[k] and not self.finished[k] and s.robot in arrived:
                self.finished[k] = True
        return self.start()

    def forget(self, robot: str) -> None:
        for k, s in enumerate(self.steps):
            if s.robot == robot:
                self.started[k] = self.finished[k] = True


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 12), sequential=st.booleans(),
       via_line=st.booleans())
def test_plan_runner_starts_what_the_plain_rule_starts(seed: int, n: int, sequential: bool,
                                                       via_line: bool) -> None:
    rng = np.random.default_rng(seed)
    poses = {f"r{k}": (*rng.uniform(-10, 10, 2), 0.0) for k in range(n)}
    plan = plan_initialization(poses, "diamond", anchor=(20.0, 0.0, 0.0), spacing=2.0,
                               sequential=sequential, via_line=via_line)
    # (and steps of robots waiting on robots that follow them in the list)
    steps = plan.steps + tuple(PlanStep(robot=s.robot, target=s.target,
                                        after=str(rng.choice(list(poses))), phase="shape")
                               for s in plan.steps[: n // 2])
    fast, plain = PlanRunner(InitPlan(steps=steps, graph=plan.graph)), _PlainRunner(steps)
    assert [s.robot for s in fast.start()] == plain.start()
    for _ in range(4 * len(steps)):
        if rng.random() < 0.1:
            r = str(rng.choice(list(poses)))
            fast.forget(r)
            plain.forget(r)
        arrived = {str(r) for r in rng.choice(list(poses), int(rng.integers(0, n + 1)))}
        assert [s.robot for s in fast.update(arrived)] == plain.update(arrived)
        assert (fast.started, fast.finished) == (plain.started, plain.finished)
        assert fast.done == all(plain.finished)
        assert list(fast.active()) == [s.robot for k, s in enumerate(steps)
                                       if plain.started[k] and not plain.finished[k]]
