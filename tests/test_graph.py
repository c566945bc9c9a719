"""The A/D/Gamma formation graph: model, validation, geometry, transformations."""

from __future__ import annotations

import cmath
import json
import math
import re
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from formation_lib import FormationError
from formation_lib.graph import FormationGraph, validate_matrices

ID = st.from_regex(r"[A-Za-z0-9_-]{1,8}", fullmatch=True)


@st.composite
def forests(draw: st.DrawFn, min_n: int = 1, max_n: int = 10) -> FormationGraph:
    ids = draw(st.lists(ID, min_size=min_n, max_size=max_n, unique=True))
    edges = {}
    for k in range(1, len(ids)):
        parent = draw(st.integers(-1, k - 1))
        if parent >= 0:
            edges[(ids[parent], ids[k])] = (
                draw(st.floats(0.1, 10.0)),
                draw(st.one_of(st.floats(-math.pi, math.pi, exclude_min=True), st.just(math.pi))))
    perm = draw(st.permutations(ids))
    version = draw(st.integers(0, 1000))
    if slots_meet(ids, edges):
        assume(False)  # two robots on one slot: no graph (tested on its own)
    return FormationGraph(perm, edges, version)


def _placed(ids: list[str], edges: dict) -> list[tuple[complex, str]]:  # type: ignore[type-arg]
    """Each robot's slot (a complex number, its root at 0 heading +x) and root, worked out
    here apart from the library: x_j = x_i - D e^(i Gamma) down each tree."""
    lead = {f: ld for ld, f in edges}

    def place(r: str) -> tuple[complex, str]:
        if r not in lead:
            return 0j, r
        z, root = place(lead[r])
        rng, ang = edges[(lead[r], r)]
        return z - rng * cmath.exp(1j * ang), root

    return [place(r) for r in ids]


def slots_meet(ids: list[str], edges: dict, within: float = 1e-6) -> bool:  # type: ignore[type-arg]
    """Whether two robots of one tree have slots closer than ``within`` (m)."""
    p = _placed(ids, edges)
    return any(ra == rb and abs(za - zb) < within
               for k, (za, ra) in enumerate(p) for zb, rb in p[k + 1:])


def _slots_array(g: FormationGraph, poses: dict) -> dict:  # type: ignore[type-arg]
    return {k: np.array(v) for k, v in g.slots(poses).items()}


# ------------------------------------------------------------------ round trips
@given(forests())
def test_forest_round_trips_through_matrices_and_dicts(g: FormationGraph) -> None:
    ids, A, D, G = g.to_matrices()
    assert validate_matrices(ids, A, D, G) == []
    assert FormationGraph.from_matrices(ids, A, D, G, g.version) == g
    d = g.to_dict()
    assert FormationGraph.from_dict(json.loads(json.dumps(d))) == g
    assert FormationGraph.from_dict(msgpack.unpackb(msgpack.packb(d))) == g
    assert all(isinstance(x, int) for row in d["A"] for x in row)
    # The dict's lists are the matrices, entry for entry (they are built apart).
    assert (d["ids"], d["A"], d["D"], d["Gamma"]) == (ids, A.astype(int).tolist(),
                                                      D.tolist(), G.tolist())
    assert d["version"] == g.version and d["roots"] == list(g.roots)


@given(forests())
def test_matrix_semantics(g: FormationGraph) -> None:
    ids, A, D, G = g.to_matrices()
    for (u, v), (rng, ang) in g.edges.items():
        i, j = ids.index(u), ids.index(v)
        assert A[i, j] == 1 and D[i, j] == rng and G[i, j] == ang
        assert g.leader_of(v) == u
    assert np.all(A.sum(axis=0) <= 1)
    assert A.sum() == len(g) - len(g.roots)


@given(forests())
def test_the_graph_reads_as_its_networkx_digraph(g: FormationGraph) -> None:
    """The graph is held as plain maps; networkx, over the digraph it hands out, gives
    every relation the same answer."""
    import networkx as nx

    dg = g.digraph
    assert list(dg.nodes) == list(g.ids)
    assert {(u, v): (d["range"], d["angle"]) for u, v, d in dg.edges(data=True)} == g.edges
    assert list(g.edges) == list(dg.edges)  # leaders in id order, as always listed
    assert g.roots == tuple(r for r in g.ids if dg.in_degree(r) == 0)
    for r in g.ids:
        assert r in g
        assert g.leader_of(r) == next(iter(dg.predecessors(r)), None)
        assert g.followers_of(r) == tuple(f for f in g.ids if dg.has_edge(r, f))
        assert set(g.subtree(r)) == nx.descendants(dg, r) | {r}
    assert g.order() == tuple(nx.lexicographical_topological_sort(dg, key=g.ids.index))
    with pytest.raises(nx.NetworkXError):
        dg.add_edge(g.ids[0], "new")  # a view: the graph cannot be changed through it
    assert "new" not in g and ["unhashable"] not in g


def test_diamond_of_four_matches_the_paper_entry_by_entry() -> None:
    # Fig. 5: R1 leads; R2 left-behind, R3 right-behind, R4 behind; side s = 2 m.
    g = FormationGraph.from_shape(["R1", "R2", "R3", "R4"], "diamond", spacing=2.0)
    ids, A, D, G = g.to_matrices()
    assert ids == ["R1", "R2", "R3", "R4"]
    assert_allclose(A, [[0, 1, 1, 1], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]])
    # s1 = s2 = side, s3 = diagonal; gamma seen from each follower towards R1.
    zero = [0.0] * 4
    assert_allclose(D, [[0.0, 2.0, 2.0, 2 * math.sqrt(2)], zero, zero, zero], atol=1e-12)
    assert_allclose(G, [[0.0, -math.pi / 4, math.pi / 4, 0.0], zero, zero, zero], atol=1e-12)
    slots = g.slots({"R1": (0.0, 0.0, 0.0)})
    a = math.sqrt(2)
    assert_allclose(np.array([slots[r][:2] for r in ids]),
                    [[0.0, 0.0], [-a, a], [-a, -a], [-2 * a, 0.0]], atol=1e-12)
    assert g.architecture == "global"
    loc = FormationGraph.from_shape(["R1", "R2", "R3", "R4"], "diamond", spacing=2.0,
                                    architecture="local")
    assert loc.architecture == "local" and loc.leader_of("R4") == "R2"
    # R4 sees R2 ahead and to its left.
    assert_allclose(loc.edge("R2", "R4"), (2.0, math.pi / 4), atol=1e-12)


def test_gamma_is_in_the_leader_frame() -> None:
    # The formation turns with its leader: a follower straight behind stays behind.
    g = FormationGraph(["L", "f"], {("L", "f"): (2.0, 0.0)})
    for th in (0.0, 1.0, -2.5):
        x, y, _ = g.slots({"L": (1.0, 2.0, th)})["f"]
        assert_allclose([x, y], [1 - 2 * math.cos(th), 2 - 2 * math.sin(th)], atol=1e-12)


# ------------------------------------------------------------------ validation
def _valid() -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    ids, A, D, G = FormationGraph.from_shape(["a", "b", "c", "d"], "column", spacing=1.5,
                                             architecture="local").to_matrices()
    return ids, A, D, G


@pytest.mark.parametrize("corrupt,expect", [
    (lambda i, A, D, G: A.__setitem__((0, 2), 1) or D.__setitem__((0, 2), 1.0), "2 leaders"),
    (lambda i, A, D, G: A.__setitem__((3, 0), 1) or D.__setitem__((3, 0), 1.0),
     "cycle a -> b -> c -> d -> a"),
    (lambda i, A, D, G: A.__setitem__((1, 1), 1), "self-loop on 'b'"),
    (lambda i, A, D, G: D.__setitem__((0, 1), -1.0), "must be > 0"),
    (lambda i, A, D, G: D.__setitem__((2, 0), 4.0), "off the edges"),
    (lambda i, A, D, G: G.__setitem__((2, 0), 0.1), "off the edges"),
    (lambda i, A, D, G: G.__setitem__((0, 1), -math.pi), "outside (-pi, pi]"),
    (lambda i, A, D, G: D.__setitem__((0, 1), math.nan), "not finite"),
    (lambda i, A, D, G: A.__setitem__((0, 1), 0.5), "must be 0 or 1"),
    (lambda i, A, D, G: i.__setitem__(2, "a/b"), "bad id 'a/b'"),
    (lambda i, A, D, G: i.__setitem__(2, "*"), "bad id '*'"),
    (lambda i, A, D, G: i.__setitem__(2, "a"), "duplicate id 'a'"),
])
def test_corruptions_are_named(corrupt, expect: str) -> None:  # type: ignore[no-untyped-def]
    ids, A, D, G = _valid()
    corrupt(ids, A, D, G)
    with pytest.raises(FormationError) as info:
        FormationGraph.from_matrices(ids, A, D, G)
    assert any(expect in p for p in info.value.problems), info.value.problems
    assert expect in str(info.value)


def test_all_problems_reported_together() -> None:
    ids, A, D, G = _valid()
    A[1, 1] = 1
    D[0, 1] = 0.0
    G[3, 3] = 9.0
    ids[0] = "$x"
    problems = validate_matrices(ids, A, D, G)
    assert len(problems) >= 4
    text = "\n".join(problems)
    for piece in ("self-loop", "must be > 0", "off the edges", "bad id '$x'"):
        assert piece in text


def test_a_shape_over_bad_ids_says_only_what_is_wrong_with_them() -> None:
    # A duplicate id also came out as a self-loop (its edge built from one id to itself),
    # and a string was taken as ids one letter each.
    with pytest.raises(FormationError) as exc:
        FormationGraph.from_shape(["a", "a"], "line", spacing=2.0)
    assert exc.value.problems == ["duplicate id 'a' (ids[1])"]
    with pytest.raises(FormationError) as exc:
        FormationGraph.from_shape(["a", "b/c"], "column")
    assert exc.value.problems == [
        "ids[1]: bad id 'b/c': ids match ^[A-Za-z0-9_-]{1,64}$"]
    with pytest.raises(FormationError, match="ids must be a list of robot ids, got str"):
        FormationGraph.from_shape("R1", "line")


def test_shape_problems() -> None:
    with pytest.raises(FormationError, match="must be square"):
        FormationGraph.from_matrices(["a", "b"], [[0, 1]], [[0, 1]], [[0, 0]])
    with pytest.raises(FormationError, match="there are 3 ids"):
        FormationGraph.from_matrices(["a", "b", "c"], np.zeros((2, 2)), np.zeros((2, 2)),
                                     np.zeros((2, 2)))
    with pytest.raises(FormationError, match="not a numeric matrix"):
        FormationGraph.from_matrices(["a"], [["x"]], [[0]], [[0]])
    with pytest.raises(FormationError, match="D holds a number too large for a float"):
        FormationGraph.from_matrices(["a", "b"], [[0, 1], [0, 0]], [[0, 10**400], [0, 0]],
                                     [[0, 0], [0, 0]])
    with pytest.raises(FormationError, match="missing field 'Gamma'"):
        FormationGraph.from_dict({"ids": ["a"], "A": [[0]], "D": [[0]]})
    with pytest.raises(FormationError, match="unknown follower id 'zz'"):
        FormationGraph(["a"], {("a", "zz"): (1.0, 0.0)})
    for name in ("ring", ["line"], {"shape": "line"}, None):  # (a payload can say anything)
        with pytest.raises(FormationError, match="unknown shape"):
            FormationGraph.from_shape(["a", "b"], name)  # type: ignore[arg-type]


@settings(max_examples=60)
@given(g=forests(min_n=2), data=st.data())
def test_random_corruption_is_rejected(g: FormationGraph, data: st.DataObject) -> None:
    ids, A, D, G = g.to_matrices()
    n = len(ids)
    kind = data.draw(st.sampled_from(["two_leaders", "cycle", "self", "dneg", "off", "nan"]))
    i, j = data.draw(st.integers(0, n - 1)), data.draw(st.integers(0, n - 1))
    if kind == "two_leaders":
        col = data.draw(st.sampled_from([c for c in range(n)]))
        lead = [r for r in range(n) if r != col and A[r, col] == 0]
        assume(A[:, col].sum() == 1 and lead)
        r = data.draw(st.sampled_from(lead))
        A[r, col], D[r, col] = 1, 1.0
        expect = "leaders"
    elif kind == "cycle":
        edges = [(int(a), int(b)) for a, b in np.argwhere(A == 1)]
        assume(edges)
        a, b = data.draw(st.sampled_from(edges))
        # b -> a closes a 2-cycle: a follower with two leaders too, but the cycle is named.
        A[b, a], D[b, a] = 1, 1.0
        expect = "cycle"
    elif kind == "self":
        A[i, i] = 1
        expect = "self-loop"
    elif kind == "dneg":
        edges = [(int(a), int(b)) for a, b in np.argwhere(A == 1)]
        assume(edges)
        a, b = data.draw(st.sampled_from(edges))
        D[a, b] = -data.draw(st.floats(0, 5))
        expect = "must be > 0"
    elif kind == "off":
        assume(A[i, j] == 0)
        D[i, j] = 1.0
        expect = "off the edges"
    else:
        assume(A[i, j] == 1)
        G[i, j] = math.inf
        expect = "not finite"
    with pytest.raises(FormationError) as info:
        FormationGraph.from_matrices(ids, A, D, G)
    assert any(expect in p for p in info.value.problems), (kind, info.value.problems)


# ------------------------------------------------------------------ transformations
def _check_new(old: FormationGraph, new: FormationGraph, before: dict) -> None:  # type: ignore[type-arg]
    assert new.version == old.version + 1
    assert old.to_dict() == before  # never mutated
    assert validate_matrices(*new.to_matrices()) == []


@settings(max_examples=80)
@given(g=forests(min_n=2), data=st.data())
def test_every_transformation_yields_a_valid_graph(g: FormationGraph,
                                                   data: st.DataObject) -> None:
    before = g.to_dict()
    r = data.draw(st.sampled_from(g.ids))
    others = [x for x in g.ids if x != r]
    op = data.draw(st.sampled_from(["split", "rejoin", "add", "remove", "set_leader",
                                    "reshape", "reshape_to"]))
    try:
        if op == "split":
            new = g.split(r)
        elif op == "rejoin":
            new = g.rejoin(r, data.draw(st.sampled_from(others)), 1.0, 0.5)
        elif op == "add":
            new = g.add_robot("newbie", r, 2.0, -1.0)
        elif op == "remove":
            new = g.remove_robot(r)
        elif op == "set_leader":
            new = g.set_leader(r, data.draw(st.sampled_from(others)), 1.5, 0.2)
        elif op == "reshape":
            ids, A, D, G = g.to_matrices()
            new = g.reshape(D=D * 2, Gamma=np.where(A == 1, -G * 0.5, 0.0))
        else:
            new = g.reshape_to("wedge", spacing=1.0, architecture="local")
    except FormationError:
        assert g.to_dict() == before  # a rejected change changes nothing
        return
    _check_new(g, new, before)


@pytest.mark.parametrize("order", [False, 3.5, "r1r2r3", ["r1", "r2", {"r": 3}],
                                   ["r1", "r2", ["r3"]], ["r1", "r2"], ["r1", "r2", "r2"]])
def test_reshape_to_refuses_an_order_that_is_not_every_robot_once(order: Any) -> None:
    g = FormationGraph.from_shape(["r1", "r2", "r3"], "line", spacing=2.0)
    before = g.to_dict()
    with pytest.raises(FormationError, match="reshape order must list every robot once"):
        g.reshape_to("column", order=order)
    assert g.to_dict() == before
    assert g.reshape_to("column", order=("r3", "r1", "r2")).roots == ("r3",)


@settings(max_examples=100)
@given(g=forests(min_n=2), data=st.data())
def test_remove_robot_keeps_every_remaining_slot(g: FormationGraph,
                                                 data: st.DataObject) -> None:
    r = data.draw(st.sampled_from(g.ids))
    poses = {root: (data.draw(st.floats(-10, 10)), data.draw(st.floats(-10, 10)),
                    data.draw(st.floats(-math.pi, math.pi))) for root in g.roots}
    old = _slots_array(g, poses)
    try:
        new = g.remove_robot(r)
    except FormationError as exc:
        assert "range 0" in str(exc)  # two slots coincide: cannot compose
        return
    heir = g.heir_of(r)
    new_poses = {root: poses[root] for root in new.roots if root in poses}
    if heir is not None:
        new_poses[heir] = tuple(old[heir])
    slots = _slots_array(new, new_poses)
    assert set(slots) == set(g.ids) - {r}
    for k, p in slots.items():
        assert_allclose(p[:2], old[k][:2], atol=1e-9)


def test_remove_root_promotes_nearest_follower() -> None:
    g = FormationGraph.from_shape(["L", "a", "b", "c", "d"], "wedge", spacing=2.0)
    far = g.edge("L", "c")[0]
    assert far > g.edge("L", "a")[0]
    new = g.remove_robot("L")
    assert new.roots == ("a",)
    assert new.architecture == "global"


# ------------------------------------------------------------- slots that meet
def test_two_robots_on_one_slot_make_no_graph() -> None:
    with pytest.raises(FormationError, match="'a' and 'b' share a slot"):
        FormationGraph(["L", "a", "b"], {("L", "a"): (2.0, 0.5), ("L", "b"): (2.0, 0.5)})
    # Through a chain: b sits 2 m behind a, which sits 2 m ahead of L.
    with pytest.raises(FormationError, match="'L' and 'b' share a slot"):
        FormationGraph(["L", "a", "b"], {("L", "a"): (2.0, math.pi), ("a", "b"): (2.0, 0.0)})
    # A wedge's right wing rejoined ahead-left of its leader, as far as it trailed: the
    # wing's own follower would stand on the leader.
    g = FormationGraph.from_shape(["L", "a", "b", "c", "d"], "wedge", spacing=2.0,
                                  architecture="local", angle=math.radians(30))
    wing = next(f for f in g.followers_of("L") if g.followers_of(f))
    tail = g.followers_of(wing)[0]
    rng, ang = g.edge(wing, tail)
    s = g.split(wing)
    before = s.to_dict()
    with pytest.raises(FormationError, match=f"'L' and '{tail}' share a slot"):
        s.rejoin(wing, "L", rng, math.remainder(ang + math.pi, 2 * math.pi))
    assert s.to_dict() == before
    back = s.rejoin(wing, "L", *g.edge("L", wing))
    assert back.slots({"L": (0, 0, 0)}) == g.slots({"L": (0, 0, 0)})


def test_two_formations_may_hold_the_same_slots_about_their_roots() -> None:
    g = FormationGraph(["L", "a", "M", "b"], {("L", "a"): (2.0, 0.0), ("M", "b"): (2.0, 0.0)})
    assert g.too_close() == [] and g.too_close(0.5) == []


@st.composite
def crowded_forests(draw: st.DrawFn) -> tuple[list[str], dict]:  # type: ignore[type-arg]
    # Few ranges and angles, so that slots meet often.
    ids = [f"r{k}" for k in range(draw(st.integers(2, 8)))]
    edges = {}
    for k in range(1, len(ids)):
        parent = draw(st.integers(-1, k - 1))
        if parent >= 0:
            edges[(ids[parent], ids[k])] = (
                draw(st.sampled_from([1.0, 2.0])),
                draw(st.sampled_from([math.pi, -math.pi / 2, 0.0, math.pi / 2, math.pi / 3])))
    return ids, edges


@settings(max_examples=200)
@given(crowded_forests())
def test_a_graph_is_refused_exactly_when_two_slots_meet(case: tuple) -> None:  # type: ignore[type-arg]
    ids, edges = case
    if slots_meet(ids, edges):
        with pytest.raises(FormationError, match="share a slot"):
            FormationGraph(ids, edges)
    else:
        assert FormationGraph(ids, edges).too_close() == []


@settings(max_examples=50)
@given(g=forests(min_n=2), data=st.data())
def test_too_close_names_the_pairs_whose_bodies_overlap(g: FormationGraph,
                                                        data: st.DataObject) -> None:
    radius = {r: data.draw(st.floats(0.0, 3.0)) for r in g.ids}
    placed = dict(zip(g.ids, _placed(list(g.ids), g.edges), strict=True))
    want = []
    for k, a in enumerate(g.ids):
        for b in g.ids[k + 1:]:
            (za, ra), (zb, rb) = placed[a], placed[b]
            need = max(radius[a] + radius[b] - 1e-6, 1e-6)
            assume(abs(abs(za - zb) - need) > 1e-9)  # not on the edge of the test
            if ra == rb and abs(za - zb) < need:
                want.append((a, b))
    got = g.too_close(radius)
    assert [(a, b) for a, b, _ in got] == want
    for a, b, d in got:
        assert_allclose(d, abs(placed[a][0] - placed[b][0]), atol=1e-9)
    assert len(g.slot_problems(radius)) == min(len(want), 5) + (len(want) > 5)


def test_split_rejoin_add_set_leader_errors() -> None:
    g = FormationGraph.from_shape(["L", "a", "b", "c"], "column", spacing=1.0,
                                  architecture="local")
    s = g.split("b")
    assert s.roots == ("L", "b") and s.subtree("b") == ("b", "c")
    assert s.slots({"L": (0, 0, 0), "b": (5, 5, 0)})["c"] == (4.0, 5.0, 0.0)
    j = s.rejoin("b", "a", 1.0, 0.0)
    assert j.roots == ("L",) and j.version == 2
    with pytest.raises(FormationError, match="already a root"):
        g.split("L")
    with pytest.raises(FormationError, match="cycle"):
        s.rejoin("b", "c", 1.0, 0.0)
    with pytest.raises(FormationError, match="not a root"):
        g.rejoin("a", "L", 1.0, 0.0)
    with pytest.raises(FormationError, match="duplicate id 'a'"):
        g.add_robot("a", "L", 1.0, 0.0)
    with pytest.raises(FormationError, match="bad id"):
        g.add_robot("x/y", "L", 1.0, 0.0)
    with pytest.raises(FormationError, match="unknown leader"):
        g.add_robot("x", "nobody", 1.0, 0.0)
    with pytest.raises(FormationError, match="must be > 0"):
        g.add_robot("x", "L", 0.0, 0.0)
    with pytest.raises(FormationError, match="cycle"):
        g.set_leader("a", "c", 1.0, 0.0)
    with pytest.raises(FormationError, match="self-loop"):
        g.set_leader("a", "a", 1.0, 0.0)
    with pytest.raises(FormationError, match="outside"):
        g.set_leader("c", "L", 1.0, 4.0)
    assert g.version == 0 and len(g) == 4


def test_empty_formation_round_trips() -> None:
    # A coordinator with no robots yet answers this graph; it must read back.
    g = FormationGraph([], {}, 3)
    back = FormationGraph.from_dict(g.to_dict())
    assert back.ids == () and back.version == 3


def test_an_empty_formation_takes_a_shape_for_the_robots_to_come() -> None:
    """An open formation before anyone joined: a reshape is checked and kept (it raised
    IndexError, which the coordinator answered as an internal error)."""
    g = FormationGraph([], {})
    g2 = g.reshape_to("polygon", spacing=2.0, sides=5)
    assert len(g2) == 0 and g2.version == g.version + 1
    with pytest.raises(FormationError, match="sides"):
        g.reshape_to("polygon", spacing=2.0, sides=2)
    with pytest.raises(FormationError):
        g.reshape_to("blob")


def test_ranges_and_spacings_past_the_limit_are_refused_with_the_limit() -> None:
    """``leader --range 1e300`` was accepted (the follower stopped dead), and a shape with
    spacing 1e300 was refused as "puts two robots on one slot"."""
    from formation_lib.limits import MAX_RANGE
    from formation_lib.shapes import make_shape

    FormationGraph(["a", "b"], {("a", "b"): (MAX_RANGE, 0.0)})  # (the limit itself: taken)
    for bad in (MAX_RANGE * 1.001, 1e6, 1e300):
        with pytest.raises(FormationError, match=f"at most {MAX_RANGE:g} m"):
            FormationGraph(["a", "b"], {("a", "b"): (bad, 0.0)})
        with pytest.raises(FormationError, match=f"at most {MAX_RANGE:g} m"):
            FormationGraph.from_matrices(["a", "b"], [[0, 1], [0, 0]],
                                         [[0.0, bad], [0.0, 0.0]], [[0, 0], [0, 0]])
        with pytest.raises(FormationError, match=re.escape(f"spacing is {bad:g} m: at most")):
            make_shape("line", 3, spacing=bad)


def test_a_large_graph_goes_as_an_edge_list_and_comes_back_whole() -> None:
    from formation_lib.graph import DENSE_IDS

    ids = [f"r{k}" for k in range(DENSE_IDS + 50)]
    g = FormationGraph.from_shape(ids, "wedge", spacing=2.0, architecture="local")
    d = g.to_dict()
    assert set(d) == {"version", "ids", "edges", "roots"} and len(d["edges"]) == len(ids) - 1
    back = FormationGraph.from_dict(d)
    assert back.edges == g.edges and back.ids == g.ids and back.version == g.version
    small = FormationGraph.from_shape(ids[:DENSE_IDS], "wedge", spacing=2.0).to_dict()
    assert "A" in small and "edges" not in small  # unchanged on the wire


@pytest.mark.parametrize(("edges", "says"), [
    ("x", "edges must be a list"),
    ([["a", "b", 1.0]], "edges[0] must be [leader, follower, range m, angle rad]"),
    ([["a", "b", float("nan"), 0.0]], "edges[0] must be"),
    ([["a", "b", 1.0, 0.0], ["a", "b", 2.0, 0.0]], "edges[1]: 'a' -> 'b' given twice"),
    ([["a", "zz", 1.0, 0.0]], "zz"),
])
def test_a_bad_edge_list_is_refused_saying_why(edges: object, says: str) -> None:
    with pytest.raises(FormationError, match=re.escape(says)):
        FormationGraph.from_dict({"ids": ["a", "b"], "edges": edges})
