"""The formation as a leader-follower graph and its A/D/Gamma matrices (paper §3.3).

Nodes are robot ids; edges run leader -> follower and carry the desired range
(D) and visibility angle (Gamma, in the leader's frame; see
``docs/conventions.md``). A graph is immutable: every change returns a new graph
with ``version + 1`` and a rejected change raises :class:`FormationError` and
changes nothing. Validation runs every check and reports every problem at once.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import networkx as nx
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .angles import wrap1
from .errors import FormationError, finite_number
from .ids import id_problem, validate_id
from .limits import MAX_RANGE
from .proximity import overlapping_pairs

__all__ = ["DENSE_IDS", "MAX_RANGE", "SLOT_TOL", "FormationGraph", "validate_edges",
           "validate_matrices"]

#: Slots closer than this (m) are one slot, which two robots of one formation cannot
#: both hold; bodies may overlap by as much before they are said to.
SLOT_TOL = 1e-6
#: Pairs named in a problem list; the rest are counted.
_SHOWN = 5

Array = NDArray[np.float64]
Pose = tuple[float, float, float]


def _as_matrix(name: str, value: object, n: int, problems: list[str]) -> Array | None:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        problems.append(f"{name} is not a numeric matrix")
        return None
    except OverflowError:  # (an int past a float's range; JSON carries any)
        problems.append(f"{name} holds a number too large for a float")
        return None
    if n == 0 and arr.size == 0:
        return arr.reshape(0, 0)  # an empty formation: [] is its 0 x 0 matrix
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1]:
        problems.append(f"{name} must be square, got shape {arr.shape}")
        return None
    if arr.shape != (n, n):
        problems.append(f"{name} has shape {arr.shape} but there are {n} ids")
        return None
    bad = np.argwhere(~np.isfinite(arr))
    for i, j in bad[:10]:
        problems.append(f"{name}[{i}, {j}] is not finite ({arr[i, j]})")
    if len(bad) > 10:
        problems.append(f"{name} has {len(bad)} non-finite entries in all")
    return arr


def _check_ids(ids: list[object] | tuple[object, ...], problems: list[str]) -> set[str]:
    """Append a problem for every bad or duplicate id; return the valid ones."""
    seen: set[str] = set()
    for k, rid in enumerate(ids):
        p = id_problem(rid)
        if p is not None:
            problems.append(f"ids[{k}]: {p}")
        elif rid in seen:
            problems.append(f"duplicate id {rid!r} (ids[{k}])")
        else:
            assert isinstance(rid, str)
            seen.add(rid)
    return seen


def validate_matrices(ids: object, A: object, D: object, Gamma: object) -> list[str]:
    """Every problem with a formation given as ids and A/D/Gamma matrices.

    Returns an empty list for a valid formation. Checks: ids (type, allowlist,
    duplicates), shapes (square, n x n), finite numbers, A in {0, 1}, self-loops,
    followers with two leaders, cycles (named), ``D <= 0`` on an edge, non-zero
    D or Gamma off the edges, Gamma outside (-pi, pi].

    Examples
    --------
    >>> validate_matrices(["a", "b"], [[0, 1], [1, 0]], [[0, 1], [1, 0]], [[0, 0], [0, 0]])
    ['cycle a -> b -> a']
    """
    if not isinstance(ids, (list, tuple)):
        return [f"ids must be a list of robot ids, got {type(ids).__name__}"]
    problems: list[str] = []
    _check_ids(ids, problems)
    n = len(ids)
    a = _as_matrix("A", A, n, problems)
    d = _as_matrix("D", D, n, problems)
    g = _as_matrix("Gamma", Gamma, n, problems)
    if a is None or d is None or g is None:
        return problems
    names = [str(x) for x in ids]
    fin_a = np.where(np.isfinite(a), a, 0.0)
    not01 = np.argwhere((fin_a != 0) & (fin_a != 1))
    for i, j in not01:
        problems.append(f"A[{i}, {j}] = {a[i, j]} must be 0 or 1")
    edge = fin_a == 1
    for i in np.flatnonzero(np.diag(edge)):
        problems.append(f"self-loop on {names[i]!r} (A[{i}, {i}] = 1)")
    for j in np.flatnonzero(edge.sum(axis=0) > 1):
        leaders = [names[i] for i in np.flatnonzero(edge[:, j])]
        problems.append(f"follower {names[j]!r} has {len(leaders)} leaders {leaders} "
                        f"(column {j} of A sums to {len(leaders)})")
    dg = nx.DiGraph()
    dg.add_nodes_from(range(n))
    dg.add_edges_from((int(i), int(j)) for i, j in np.argwhere(edge) if i != j)
    for cyc in nx.simple_cycles(dg):
        problems.append("cycle " + " -> ".join(names[k] for k in [*cyc, cyc[0]]))
        if sum(p.startswith("cycle") for p in problems) >= 10:
            problems.append("(more cycles not listed)")
            break
    for i, j in np.argwhere(edge & ~(d > 0)):
        problems.append(f"D[{i}, {j}] = {d[i, j]} on edge {names[i]!r} -> {names[j]!r} "
                        "must be > 0")
    for i, j in np.argwhere(edge & np.isfinite(d) & (d > MAX_RANGE))[:10]:
        problems.append(f"D[{i}, {j}] = {d[i, j]:g} m on edge {names[i]!r} -> {names[j]!r} "
                        f"is too long: at most {MAX_RANGE:g} m")
    for name, m in (("D", d), ("Gamma", g)):
        off = np.argwhere(~edge & np.isfinite(m) & (m != 0))
        for i, j in off[:10]:
            problems.append(f"{name}[{i}, {j}] = {m[i, j]} is off the edges (A[{i}, {j}] = 0) "
                            "and must be 0")
        if len(off) > 10:
            problems.append(f"{name} has {len(off)} non-zero entries off the edges in all")
    for i, j in np.argwhere(edge & np.isfinite(g) & ((g <= -math.pi) | (g > math.pi))):
        problems.append(f"Gamma[{i}, {j}] = {g[i, j]} on edge {names[i]!r} -> {names[j]!r} "
                        "is outside (-pi, pi]")
    return problems


def validate_edges(ids: object, edges: Mapping[tuple[str, str], object]) -> list[str]:
    """Every problem with a formation given as ids and ``{(leader, follower): (range, angle)}``.

    The same checks as :func:`validate_matrices`, in time and memory linear in
    the robots and edges (a formation of 100 000 robots has no n x n matrix).

    Examples
    --------
    >>> validate_edges(["a", "b"], {("a", "b"): (0.0, 0.0), ("b", "b"): (1.0, 0.0)})
    ["D on edge 'a' -> 'b' is 0.0: must be > 0", "self-loop on 'b'"]
    """
    if not isinstance(ids, (list, tuple)):
        return [f"ids must be a list of robot ids, got {type(ids).__name__}"]
    problems: list[str] = []
    seen = _check_ids(ids, problems)
    leaders: dict[str, list[str]] = {}
    parent: dict[str, str] = {}
    for key, value in edges.items():
        if not (isinstance(key, tuple) and len(key) == 2):
            problems.append(f"edge key {key!r} must be (leader, follower)")
            continue
        li, fj = key
        bad = False
        for role, rid in (("leader", li), ("follower", fj)):
            if rid not in seen:
                problems.append(f"edge {li!r} -> {fj!r}: unknown {role} id {rid!r}")
                bad = True
        if bad:
            continue
        if li == fj:
            problems.append(f"self-loop on {li!r}")
            continue
        try:
            rng, ang = float(value[0]), float(value[1])  # type: ignore[index]
        except (TypeError, ValueError, IndexError):
            problems.append(f"edge {li!r} -> {fj!r}: (range, angle) must be two numbers")
            continue
        if not math.isfinite(rng):
            problems.append(f"D on edge {li!r} -> {fj!r} is not finite ({rng})")
        elif not rng > 0:
            problems.append(f"D on edge {li!r} -> {fj!r} is {rng}: must be > 0")
        elif rng > MAX_RANGE:
            problems.append(f"D on edge {li!r} -> {fj!r} is {rng:g} m: at most "
                            f"{MAX_RANGE:g} m")
        if not math.isfinite(ang):
            problems.append(f"Gamma on edge {li!r} -> {fj!r} is not finite ({ang})")
        elif not -math.pi < ang <= math.pi:
            problems.append(f"Gamma on edge {li!r} -> {fj!r} = {ang} is outside (-pi, pi]")
        leaders.setdefault(fj, []).append(li)
        parent[fj] = li
    for fj, ls in leaders.items():
        if len(ls) > 1:
            problems.append(f"follower {fj!r} has {len(ls)} leaders {sorted(ls)}")
    # With one parent each, a cycle is found by walking up (each node visited once).
    state: dict[str, int] = {}
    for start in parent:
        path: list[str] = []
        node: str | None = start
        while node is not None and node not in state:
            state[node] = 1
            path.append(node)
            node = parent.get(node)
        if node is not None and state.get(node) == 1 and node in path:
            cyc = path[path.index(node):]
            problems.append("cycle " + " -> ".join([*reversed(cyc), cyc[-1]]))
        for n_ in path:
            state[n_] = 2
    return problems


#: Up to this many robots :meth:`FormationGraph.to_dict` gives the matrices, past it an
#: edge list.
DENSE_IDS = 200


class FormationGraph:
    """An immutable leader-follower formation: robots, edges with (range, angle), version.

    Build one from matrices (:meth:`from_matrices`), from edges (the
    constructor), from a dict (:meth:`from_dict`) or from a named shape
    (:meth:`from_shape`).

    Parameters
    ----------
    ids : sequence of str
        Robot ids, in the matrix order.
    edges : mapping (leader, follower) -> (range, angle)
        Range in m (> 0), angle (Gamma) in rad, in the leader's frame.
    version : int
        Starts at 0; every change adds 1.

    Examples
    --------
    >>> g = FormationGraph(["L", "f1"], {("L", "f1"): (2.0, 0.0)})
    >>> g.leader_of("f1"), g.roots, g.version
    ('L', ('L',), 0)
    """

    # A forest with one leader per robot is held as plain maps; the networkx view is
    # made when asked for (:attr:`digraph`). A graph of 100 robots is built in a fifth
    # of the time, and the coordinator builds one for every change.
    __slots__ = ("_ids", "_pos", "_edges", "_lead", "_kids", "_version", "_links", "_g",
                 "_plane")

    def __init__(self, ids: Sequence[str], edges: Mapping[tuple[str, str], tuple[float, float]],
                 version: int = 0) -> None:
        ids_l = list(ids)
        problems = validate_edges(ids_l, edges)
        if not isinstance(version, int) or isinstance(version, bool) or version < 0:
            problems.append(f"version must be an integer >= 0, got {version!r}")
        if problems:
            raise FormationError("invalid formation graph", problems)
        pos = {r: k for k, r in enumerate(ids_l)}
        # Edges in the leaders' id order (each leader's as given): the order they have
        # always been listed in.
        items = sorted(edges.items(), key=lambda kv: pos[kv[0][0]])
        self._edges: dict[tuple[str, str], tuple[float, float]] = {
            (li, fj): (float(v[0]), float(v[1])) for (li, fj), v in items}
        self._lead: dict[str, str] = {fj: li for li, fj in self._edges}
        self._kids: dict[str, list[str]] = {}
        for li, fj in self._edges:
            self._kids.setdefault(li, []).append(fj)
        self._ids: tuple[str, ...] = tuple(ids_l)
        self._pos = pos
        self._version = int(version)
        self._links: tuple[tuple[str, str | None, float, float], ...] | None = None
        self._g: nx.DiGraph | None = None
        self._plane: tuple[Array, NDArray[np.intp]] | None = None
        # Two robots on one slot (a rejoin or a new leader that puts a subtree on
        # another robot, ranges and angles that cancel) can never both be in place.
        if problems := self.slot_problems():
            raise FormationError("invalid formation graph", problems)

    # ----------------------------------------------------------------- builders
    @classmethod
    def from_matrices(cls, ids: Sequence[str], A: ArrayLike, D: ArrayLike, Gamma: ArrayLike,
                      version: int = 0) -> FormationGraph:
        """Build from the paper's matrices (``A[i, j] = 1``: i leads j)."""
        problems = validate_matrices(list(ids) if isinstance(ids, (list, tuple)) else ids,
                                     A, D, Gamma)
        if problems:
            raise FormationError("invalid formation matrices", problems)
        a, d, g = (np.asarray(m, dtype=float) for m in (A, D, Gamma))
        ids_l = list(ids)
        edges = {(ids_l[i], ids_l[j]): (float(d[i, j]), float(g[i, j]))
                 for i, j in np.argwhere(a == 1)}
        return cls(ids_l, edges, version)

    @classmethod
    def from_dict(cls, data: object) -> FormationGraph:
        """Build from :meth:`to_dict` output (plain types; msgpack/JSON safe).

        Keys: ``ids``, ``A``, ``D``, ``Gamma`` (nested lists), optional
        ``version``. The alias ``G`` is accepted for ``Gamma``.
        """
        if not isinstance(data, Mapping):
            raise FormationError("invalid formation dict",
                                 [f"expected a map, got {type(data).__name__}"])
        if "edges" in data and "A" not in data:
            return cls._from_edges(data)
        missing = [k for k in ("ids", "A", "D") if k not in data]
        if "Gamma" not in data and "G" not in data:
            missing.append("Gamma")
        if missing:
            raise FormationError("invalid formation dict", [f"missing field {k!r}"
                                                            for k in missing])
        version = data.get("version", 0)
        return cls.from_matrices(data["ids"], data["A"], data["D"],
                                 data["Gamma"] if "Gamma" in data else data["G"], version)

    @classmethod
    def _from_edges(cls, data: Mapping[str, Any]) -> FormationGraph:
        ids, edges, version = data.get("ids"), data.get("edges"), data.get("version", 0)
        if not (isinstance(ids, list) and all(isinstance(r, str) for r in ids)):
            raise FormationError("invalid formation dict", ["ids must be a list of robot ids"])
        if not isinstance(edges, list):
            raise FormationError("invalid formation dict",
                                 ["edges must be a list of [leader, follower, range, angle]"])
        out: dict[tuple[str, str], tuple[float, float]] = {}
        problems = []
        for k, e in enumerate(edges):
            if not (isinstance(e, (list, tuple)) and len(e) == 4 and isinstance(e[0], str)
                    and isinstance(e[1], str) and finite_number(e[2])
                    and finite_number(e[3])):
                problems.append(f"edges[{k}] must be [leader, follower, range m, angle rad], "
                                f"got {e!r:.80}")
            elif (e[0], e[1]) in out:
                problems.append(f"edges[{k}]: {e[0]!r} -> {e[1]!r} given twice")
            else:
                out[(e[0], e[1])] = (float(e[2]), float(e[3]))
        if problems:
            raise FormationError("invalid formation dict", problems)
        return cls(ids, out, version)

    @classmethod
    def from_shape(cls, ids: Sequence[str], shape: str, /, *, spacing: float = 1.0,
                   architecture: str = "global", version: int = 0,
                   **options: Any) -> FormationGraph:
        """A named shape (see :mod:`formation_lib.shapes`) over ``ids``; ``ids[0]`` leads."""
        from .shapes import make_shape

        # The ids alone first (a list of valid, distinct ids; a string is refused, not
        # read as one-letter ids): built into edges, a duplicate would also show as a
        # self-loop.
        problems = validate_edges(ids, {})
        if problems:
            raise FormationError("invalid formation graph", problems)
        ids = list(ids)
        spec = make_shape(shape, len(ids), spacing=spacing, architecture=architecture,
                          **options)
        return cls(ids, spec.edges(ids), version)

    # ----------------------------------------------------------------- reading
    @property
    def ids(self) -> tuple[str, ...]:
        """Robot ids in matrix order."""
        return self._ids

    @property
    def version(self) -> int:
        """Version: 0 when built, +1 per change."""
        return self._version

    @property
    def digraph(self) -> nx.DiGraph:
        """A read-only view of the graph (edges carry ``range`` and ``angle``)."""
        if self._g is None:
            g = nx.DiGraph()
            g.add_nodes_from(self._ids)
            g.add_edges_from((li, fj, {"range": rng, "angle": ang})
                             for (li, fj), (rng, ang) in self._edges.items())
            self._g = g
        return self._g.copy(as_view=True)

    def __len__(self) -> int:
        return len(self._ids)

    def __contains__(self, rid: object) -> bool:
        try:
            return rid in self._pos
        except TypeError:  # unhashable: not an id
            return False

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, FormationGraph):
            return NotImplemented
        return (self._ids == other._ids and self._version == other._version
                and self.edges == other.edges)

    def __hash__(self) -> int:
        return hash((self._ids, self._version))

    def __repr__(self) -> str:
        return (f"FormationGraph(v{self._version}, {len(self._ids)} robots, "
                f"roots={list(self.roots)})")

    @property
    def edges(self) -> dict[tuple[str, str], tuple[float, float]]:
        """``{(leader, follower): (range, angle)}``."""
        return dict(self._edges)

    @property
    def roots(self) -> tuple[str, ...]:
        """Robots without a leader, in id order (several after a split)."""
        return tuple(r for r in self._ids if r not in self._lead)

    @property
    def architecture(self) -> str:
        """``"global"`` (one leader, every other robot follows it), else ``"local"``."""
        roots = self.roots
        if len(roots) == 1 and all(lead is None or lead == roots[0]
                                   for _, lead, *_ in self._chain()):
            return "global"
        return "local"

    def _known(self, rid: object, role: str = "robot") -> str:
        validate_id(rid)
        if rid not in self._pos:
            raise FormationError(f"unknown {role} id", [f"{role} {rid!r} is not in the formation"])
        assert isinstance(rid, str)
        return rid

    def leader_of(self, rid: str) -> str | None:
        """The leader of ``rid``, or ``None`` for a root."""
        self._known(rid)
        return self._lead.get(rid)

    def followers_of(self, rid: str) -> tuple[str, ...]:
        """Direct followers of ``rid``, in id order."""
        self._known(rid)
        return tuple(sorted(self._kids.get(rid, ()), key=self._pos.__getitem__))

    def edge(self, leader: str, follower: str) -> tuple[float, float]:
        """``(range, angle)`` of an edge."""
        self._known(leader, "leader")
        self._known(follower, "follower")
        e = self._edges.get((leader, follower))
        if e is None:
            raise FormationError("no such edge", [f"{leader!r} does not lead {follower!r}"])
        return e

    def root_of(self, rid: str) -> str:
        """The root of the tree that holds ``rid``."""
        self._known(rid)
        r = rid
        while (up := self.leader_of(r)) is not None:
            r = up
        return r

    def subtree(self, rid: str) -> tuple[str, ...]:
        """``rid`` and everything below it, in id order."""
        self._known(rid)
        below, todo = {rid}, [rid]
        while todo:
            for f in self._kids.get(todo.pop(), ()):
                below.add(f)
                todo.append(f)
        return tuple(r for r in self._ids if r in below)

    def order(self) -> tuple[str, ...]:
        """Leaders before followers (a topological order, ties in id order)."""
        return tuple(r for r, *_ in self._chain())

    def links(self) -> tuple[tuple[str, str | None, float, float], ...]:
        """``(robot, leader, range, angle)`` of every robot in :meth:`order` (a root's
        leader is None, its range and angle 0): the whole graph in one pass.

        Examples
        --------
        >>> FormationGraph(["L", "f"], {("L", "f"): (2.0, 0.5)}).links()
        (('L', None, 0.0, 0.0), ('f', 'L', 2.0, 0.5))
        """
        return self._chain()

    def roots_of(self) -> dict[str, str]:
        """The root of every robot's tree (:meth:`root_of` of each), in :meth:`order`."""
        out: dict[str, str] = {}
        for r, lead, *_ in self._chain():
            out[r] = r if lead is None else out[lead]
        return out

    def _chain(self) -> tuple[tuple[str, str | None, float, float], ...]:
        # (robot, its leader, range, angle) in topological order. A graph never changes
        # (a change makes a new one), so this is worked out once: the coordinator asks
        # for slots and the order several times a step. (A heap of the robots whose
        # leader is placed, smallest id index first: networkx's
        # lexicographical_topological_sort, at a third of its cost with one leader each.)
        if self._links is None:
            pos, lead_of, kids, edges = self._pos, self._lead, self._kids, self._edges
            ready = [pos[r] for r in self._ids if r not in lead_of]
            heapq.heapify(ready)
            links: list[tuple[str, str | None, float, float]] = []
            while ready:
                r = self._ids[heapq.heappop(ready)]
                lead = lead_of.get(r)
                if lead is None:
                    links.append((r, None, 0.0, 0.0))
                else:
                    links.append((r, lead, *edges[lead, r]))
                for f in kids.get(r, ()):
                    heapq.heappush(ready, pos[f])
            self._links = tuple(links)
        return self._links

    def to_matrices(self) -> tuple[list[str], Array, Array, Array]:
        """``(ids, A, D, Gamma)`` in id order."""
        n, index = len(self._ids), self._pos
        A, D, G = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
        for (u, v), (rng, ang) in self._edges.items():
            i, j = index[u], index[v]
            A[i, j], D[i, j], G[i, j] = 1.0, rng, ang
        return list(self._ids), A, D, G

    def to_dict(self) -> dict[str, Any]:
        """Plain types only (str, int, float, nested lists): safe for msgpack and JSON.

        The matrices ``A``, ``D``, ``Gamma`` up to :data:`DENSE_IDS` robots; past that an
        edge list, ``edges = [[leader, follower, range, angle], ...]`` (the matrices grow
        as the square of the fleet). :meth:`from_dict` takes either.

        Examples
        --------
        >>> FormationGraph(["L", "f"], {("L", "f"): (2.0, 0.5)}).to_dict()["D"]
        [[0.0, 2.0], [0.0, 0.0]]
        >>> ids = [f"r{k}" for k in range(DENSE_IDS + 1)]
        >>> big = FormationGraph.from_shape(ids, "column", spacing=1.0)
        >>> d = big.to_dict()
        >>> "A" in d, d["edges"][0], FormationGraph.from_dict(d).edges == big.edges
        (False, ['r0', 'r1', 1.0, 0.0], True)
        """
        n, index = len(self._ids), self._pos
        if n > DENSE_IDS:
            # n^2 numbers: 19 MB at 1 000 robots, in every graph reply and event.
            return {"version": self._version, "ids": list(self._ids),
                    "edges": [[u, v, rng, ang] for (u, v), (rng, ang) in self._edges.items()],
                    "roots": list(self.roots)}
        # The lists built directly: n^2 numbers through numpy's tolist cost 5x as much,
        # and the coordinator answers every change with this.
        A = [[0] * n for _ in range(n)]
        D = [[0.0] * n for _ in range(n)]
        G = [[0.0] * n for _ in range(n)]
        for (u, v), (rng, ang) in self._edges.items():
            i, j = index[u], index[v]
            A[i][j], D[i][j], G[i][j] = 1, rng, ang
        return {"version": self._version, "ids": list(self._ids), "A": A, "D": D,
                "Gamma": G, "roots": list(self.roots)}

    # ----------------------------------------------------------------- geometry
    def slots(self, root_poses: Mapping[str, ArrayLike]) -> dict[str, Pose]:
        """Desired pose of every robot, given the poses of the roots.

        Offsets chain down each tree in the formation frame: every slot's
        heading is its root's, and follower j of leader i sits at
        ``x_i - D_ij e(theta + Gamma_ij)``.

        Examples
        --------
        >>> g = FormationGraph(["L", "f"], {("L", "f"): (2.0, 0.0)})
        >>> [round(v, 9) for v in g.slots({"L": (1.0, 1.0, np.pi / 2)})["f"]]
        [1.0, -1.0, 1.570796327]
        """
        missing = [r for r in self.roots if r not in root_poses]
        if missing:
            raise FormationError("slots need a pose for every root",
                                 [f"no pose for root {r!r}" for r in missing])
        out: dict[str, Pose] = {}
        for r, lead, rng, ang in self._chain():
            if lead is None:
                p = np.asarray(root_poses[r], dtype=float)
                if p.shape != (3,) or not np.isfinite(p).all():
                    raise FormationError("bad root pose", [f"root {r!r}: {p!r}"])
                out[r] = (float(p[0]), float(p[1]), wrap1(float(p[2])))
                continue
            x, y, th = out[lead]
            out[r] = (x - rng * math.cos(th + ang), y - rng * math.sin(th + ang), th)
        return out

    def offsets(self) -> dict[str, tuple[float, float]]:
        """Slot positions in each root's frame (root at the origin heading +x)."""
        P, _ = self._layout()
        pos = self._pos
        return {r: (float(P[pos[r], 0]), float(P[pos[r], 1])) for r, *_ in self._chain()}

    def too_close(self, radius: float | Mapping[str, float] = 0.0, *, column: bool = False
                  ) -> list[tuple[str, str, float]]:
        """Robots of one formation whose bodies would overlap in their slots.

        Two robots of radii ``r_a`` and ``r_b`` overlap when their slots are closer
        than ``r_a + r_b`` by more than :data:`SLOT_TOL` (a shape spaced ``2 r`` lays
        its bodies out touching, which is allowed); with radius 0 (the default, and for
        robots a mapping does not name) when their slots are one, within
        :data:`SLOT_TOL` - which no graph may have. Robots of different trees follow
        different roots and are not compared.

        Parameters
        ----------
        radius : float or mapping of id -> float
            m.
        column : bool
            Test the robots where a law that holds the ranges and not the angles
            (proportional angle, eqs. 24-25) takes them behind a leader driving
            straight: every link of a tree on one line, each robot behind its root by
            the ranges on its way to it.

        Returns
        -------
        list of (str, str, float)
            ``(a, b, distance)`` for each such pair, ``a`` before ``b`` in id order.

        Examples
        --------
        >>> g = FormationGraph(["L", "a", "b"], {("L", "a"): (0.4, 0.0), ("L", "b"): (2.0, 0.0)})
        >>> [(a, b, round(d, 9)) for a, b, d in g.too_close(0.25)]
        [('L', 'a', 0.4)]
        """
        if not self._edges:
            return []
        P, root = self._layout(column)
        ids = self._ids
        r = (np.array([float(radius.get(x, 0.0)) for x in ids]) if isinstance(radius, Mapping)
             else np.full(len(ids), float(radius)))
        # A superset (closer than r_a + r_b + SLOT_TOL), then each pair's own test.
        i, j = overlapping_pairs(P, r + SLOT_TOL / 2)
        out = []
        for a, b in zip(i.tolist(), j.tolist(), strict=True):
            d = math.dist(P[a], P[b])
            if root[a] == root[b] and d < max(r[a] + r[b] - SLOT_TOL, SLOT_TOL):
                out.append((ids[a], ids[b], d))
        return out

    def frame_offsets(self) -> tuple[Array, NDArray[np.intp]]:
        """:meth:`offsets` as arrays in id order: ``(P, root)``, each robot's slot
        ``P[k]`` (m) in the frame of its root ``ids[root[k]]``.

        >>> g = FormationGraph(["L", "f"], {("L", "f"): (2.0, 0.0)})
        >>> P, root = g.frame_offsets()
        >>> P.tolist(), root.tolist()
        ([[0.0, 0.0], [-2.0, 0.0]], [0, 0])
        """
        P, root = self._layout()
        return P.copy(), root.copy()

    def _layout(self, column: bool = False) -> tuple[Array, NDArray[np.intp]]:
        # Every robot's slot in its root's frame, in id order, and its root's index: the
        # offsets without a dict, kept (a graph never changes) for the check the
        # constructor makes and the one with radii the director makes after it.
        if column:
            P, root = self._layout()
            depth = np.zeros(len(self._ids))
            pos = self._pos
            for r, lead, rng, _ in self._chain():
                if lead is not None:
                    depth[pos[r]] = depth[pos[lead]] + rng
            return np.column_stack((-depth, np.zeros(len(depth)))), root
        if self._plane is None:
            pos = self._pos
            xs = [0.0] * len(self._ids)
            ys = [0.0] * len(self._ids)
            top = list(range(len(self._ids)))
            cos, sin = math.cos, math.sin
            for r, lead, rng, ang in self._chain():
                if lead is not None:
                    k, kl = pos[r], pos[lead]
                    xs[k] = xs[kl] - rng * cos(ang)
                    ys[k] = ys[kl] - rng * sin(ang)
                    top[k] = top[kl]
            self._plane = (np.column_stack((xs, ys)), np.array(top, dtype=np.intp))
        return self._plane

    def slot_problems(self, radius: float | Mapping[str, float] = 0.0, *, column: bool = False
                      ) -> list[str]:
        """:meth:`too_close` as problems, one a pair: the first five, then how many more.

        >>> g = FormationGraph(["L", "a", "b"], {("L", "a"): (0.4, 0.0), ("L", "b"): (2.0, 0.0)})
        >>> g.slot_problems(0.25)
        ["'L' and 'a' would overlap in their slots: 0.4 m apart, radii 0.25 + 0.25 m"]
        """
        pairs = self.too_close(radius, column=column)
        out = []
        for a, b, d in pairs[:_SHOWN]:
            ra, rb = ((float(radius.get(a, 0.0)), float(radius.get(b, 0.0)))
                      if isinstance(radius, Mapping) else (float(radius),) * 2)
            if ra + rb > 0:
                where = "in that column" if column else "in their slots"
                out.append(f"{a!r} and {b!r} would overlap {where}: {d:.3g} m apart, radii "
                           f"{ra:g} + {rb:g} m")
            elif column:
                out.append(f"{a!r} and {b!r} would meet in that column ({d:.2g} m apart)")
            else:
                out.append(f"{a!r} and {b!r} share a slot ({d:.2g} m apart)")
        if len(pairs) > _SHOWN:
            out.append(f"and {len(pairs) - _SHOWN} more pairs")
        return out

    # ----------------------------------------------------------------- changes
    def _changed(self, ids: Iterable[str],
                 edges: Mapping[tuple[str, str], tuple[float, float]]) -> FormationGraph:
        return FormationGraph(list(ids), dict(edges), self._version + 1)

    def reshape(self, D: ArrayLike | None = None, Gamma: ArrayLike | None = None
                ) -> FormationGraph:
        """New ranges and/or angles on the same edges (A unchanged)."""
        ids, A, D0, G0 = self.to_matrices()
        d = D0 if D is None else D
        g = G0 if Gamma is None else Gamma
        problems = validate_matrices(ids, A, d, g)
        if problems:
            raise FormationError("invalid reshape", problems)
        return FormationGraph.from_matrices(ids, A, d, g, self._version + 1)

    def reshape_to(self, shape: str, /, *, spacing: float = 1.0, architecture: str | None = None,
                   order: Sequence[str] | None = None, **options: Any) -> FormationGraph:
        """The same robots in a named shape; ``order[0]`` (default: the first root) leads.

        ``architecture`` defaults to the current one.
        """
        from .shapes import make_shape

        if not self._ids and not order:
            # No robots yet (an open formation before anyone joined): the shape is
            # checked and the graph stays empty; robots that join take its slots.
            make_shape(shape, 1, spacing=spacing, architecture=architecture or "global",
                       **options)
            return self._changed([], {})
        if order is None:
            first = self.roots[0]
            order = [first] + [r for r in self.order() if r != first]
        if not isinstance(order, (list, tuple)) or not all(isinstance(r, str) for r in order):
            raise FormationError("reshape order must list every robot once",
                                 [f"order must be a list of robot ids, got {order!r:.200}"])
        order = list(order)
        if sorted(order) != sorted(self._ids):
            raise FormationError("reshape order must list every robot once",
                                 [f"got {order}, robots are {list(self._ids)}"])
        spec = make_shape(shape, len(order), spacing=spacing,
                          architecture=(self.architecture if architecture is None
                                        else architecture), **options)
        return self._changed(self._ids, spec.edges(order))

    def split(self, at: str) -> FormationGraph:
        """The subtree under ``at`` becomes its own formation with ``at`` as its leader."""
        self._known(at)
        lead = self.leader_of(at)
        if lead is None:
            raise FormationError("cannot split", [f"{at!r} is already a root"])
        edges = self.edges
        del edges[(lead, at)]
        return self._changed(self._ids, edges)

    def rejoin(self, sub_leader: str, leader: str, range_: float, angle: float
               ) -> FormationGraph:
        """Merge the formation rooted at ``sub_leader`` under ``leader``."""
        self._known(sub_leader, "sub_leader")
        self._known(leader, "leader")
        if self.leader_of(sub_leader) is not None:
            raise FormationError("cannot rejoin", [f"{sub_leader!r} is not a root"])
        if leader in self.subtree(sub_leader):
            raise FormationError("cannot rejoin", [
                f"{leader!r} is in the formation of {sub_leader!r}: that would be a cycle"])
        edges = self.edges
        edges[(leader, sub_leader)] = (range_, angle)
        return self._changed(self._ids, edges)

    def add_robot(self, rid: str, leader: str | None, range_: float = 0.0,
                  angle: float = 0.0) -> FormationGraph:
        """A new robot following ``leader`` (or a new root if ``leader`` is None)."""
        validate_id(rid)
        if rid in self._pos:
            raise FormationError("cannot add", [f"duplicate id {rid!r}: already in the formation"])
        edges = self.edges
        if leader is not None:
            self._known(leader, "leader")
            edges[(leader, rid)] = (range_, angle)
        return self._changed([*self._ids, rid], edges)

    def set_leader(self, follower: str, new_leader: str, range_: float, angle: float
                   ) -> FormationGraph:
        """Make ``new_leader`` the leader of ``follower`` (the subtree comes along)."""
        self._known(follower, "follower")
        self._known(new_leader, "leader")
        if new_leader == follower:
            raise FormationError("cannot set leader", [f"self-loop on {follower!r}"])
        if new_leader in self.subtree(follower):
            raise FormationError("cannot set leader", [
                f"{new_leader!r} follows {follower!r} (directly or not): that would be a cycle"])
        edges = self.edges
        old = self.leader_of(follower)
        if old is not None:
            del edges[(old, follower)]
        edges[(new_leader, follower)] = (range_, angle)
        return self._changed(self._ids, edges)

    def remove_robot(self, rid: str) -> FormationGraph:
        """Remove a robot; every remaining robot keeps its absolute slot.

        Its followers re-attach to its leader with composed offsets (vector sum in
        the formation frame). Removing a root promotes its follower nearest the
        root's slot; the root's other followers re-attach to the promoted robot,
        whose slot (from the old root pose) then anchors the tree.
        """
        self._known(rid)
        edges = self.edges
        lead = self.leader_of(rid)
        kids = self.followers_of(rid)
        for k in kids:
            del edges[(rid, k)]
        problems: list[str] = []

        def vec(rng: float, ang: float) -> np.ndarray:
            # Vector from a follower to its leader, in the formation frame.
            return rng * np.array([math.cos(ang), math.sin(ang)])

        def attach(new_lead: str, k: str, v: np.ndarray) -> None:
            rng = float(np.hypot(*v))
            if not rng > 1e-9:
                problems.append(f"{k!r} would sit on the slot of {new_lead!r} (range 0)")
                return
            edges[(new_lead, k)] = (rng, wrap1(math.atan2(v[1], v[0])))

        if lead is not None:
            del edges[(lead, rid)]
            up = vec(*self.edge(lead, rid))
            for k in kids:
                attach(lead, k, up + vec(*self.edge(rid, k)))
        elif (heir := self.heir_of(rid)) is not None:
            to_heir = vec(*self.edge(rid, heir))
            for k in kids:
                if k != heir:
                    attach(heir, k, vec(*self.edge(rid, k)) - to_heir)
        if problems:
            raise FormationError(f"cannot remove {rid!r}", problems)
        return self._changed([r for r in self._ids if r != rid], edges)

    def heir_of(self, root: str) -> str | None:
        """The follower :meth:`remove_robot` promotes when ``root`` goes (None if none)."""
        self._known(root)
        kids = self.followers_of(root)
        if self.leader_of(root) is not None or not kids:
            return None
        pos = {r: i for i, r in enumerate(self._ids)}
        return min(kids, key=lambda k: (self.edge(root, k)[0], pos[k]))
