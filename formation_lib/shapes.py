"""Named formation shapes: slot offsets and a leader-follower tree over them.

Every shape is laid out in the formation frame: the leader (robot 0) at the
origin, the formation heading along +x (so "behind" is -x and "left" is +y).
``orientation`` rotates the layout in that frame (a column at
``orientation = pi/2`` runs to the left). Two architectures (paper §3.1-3.2):

* ``"global"``: every follower follows robot 0 (a star);
* ``"local"``: each robot follows its nearest neighbour already in the tree,
  growing out from the leader (chains for a column or a line, two chains for a
  wedge or a circle, a tree for a grid).

Offsets become edges with ``D = |o_i - o_j|`` and ``Gamma = angle(o_i - o_j)``: the
vector from follower j to its leader i, in the leader's frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeGuard

import numpy as np
from numpy.typing import NDArray

from .angles import wrap
from .errors import FormationError, finite_number
from .limits import MAX_RANGE

__all__ = ["MAX_COUNT", "SHAPES", "SHAPE_OPTIONS", "ShapeSpec", "is_shape", "make_shape",
           "shape_offsets"]

Array = NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class ShapeSpec:
    """A laid-out shape.

    Attributes
    ----------
    name : str
    offsets : ndarray, shape (n, 2)
        Slot of robot k in the formation frame, m (robot 0 at the origin).
    parents : tuple of int or None
        Leader index of each robot (``None`` for robot 0).
    """

    name: str
    offsets: Array
    parents: tuple[int | None, ...]

    def edges(self, ids: Sequence[str]) -> dict[tuple[str, str], tuple[float, float]]:
        """``{(leader, follower): (range, angle)}`` with ``ids[k]`` in slot k."""
        if len(ids) != len(self.offsets):
            raise FormationError("shape size mismatch",
                                 [f"{self.name} has {len(self.offsets)} slots, got {len(ids)} ids"])
        kids = [j for j, i in enumerate(self.parents) if i is not None]
        lead = [i for i in self.parents if i is not None]
        v = self.offsets[lead] - self.offsets[kids]  # (one array pass, not one per edge)
        rng = np.hypot(v[:, 0], v[:, 1]).tolist()
        ang = np.atleast_1d(wrap(np.arctan2(v[:, 1], v[:, 0]))).tolist()
        return {(ids[i], ids[j]): (r, a)  # type: ignore[index]
                for i, j, r, a in zip(lead, kids, rng, ang, strict=True)}


def _alternate(n: int) -> list[int]:
    # 0, +1, -1, +2, -2, ...: slot k's signed index along a symmetric layout.
    return [0] + [(k + 1) // 2 * (1 if k % 2 else -1) for k in range(1, n)]


def _line(n: int, s: float) -> Array:
    """Line abreast: side by side, perpendicular to the heading (paper Fig. 2a)."""
    return np.array([[0.0, k * s] for k in _alternate(n)])


def _column(n: int, s: float) -> Array:
    """Column / convoy: one behind the other (paper Fig. 2b)."""
    return np.array([[-k * s, 0.0] for k in range(n)])


def _ring(n: int, s: float, span: float) -> Array:
    # Leader at the front of a circle of radius R, others alternating both ways
    # around; neighbours `s` apart along the chord.
    if n == 1:
        return np.zeros((1, 2))
    step = span / n if span >= 2 * math.pi - 1e-12 else span / (n - 1)
    R = s / (2 * math.sin(step / 2))
    ks: Sequence[float]
    if span < 2 * math.pi - 1e-12:
        ks = [k - (n - 1) / 2 for k in range(n)]
        lead = int(np.argmin(np.abs(ks)))
        ks = [ks[lead]] + [k for i, k in enumerate(ks) if i != lead]
    else:
        ks = _alternate(n)
    ang = np.array([k * step for k in ks])
    pts = np.stack([R * np.cos(ang) - R, R * np.sin(ang)], axis=-1)
    return pts - pts[0]


def _circle(n: int, s: float) -> Array:
    """Circle: n robots evenly on a circle, neighbours ``s`` apart (paper Fig. 4)."""
    return _ring(n, s, 2 * math.pi)


def _arc(n: int, s: float, span: float = math.pi) -> Array:
    """Arc of ``span`` rad opening backwards, leader in the middle; neighbours ``s`` apart."""
    if not 0 < span <= 2 * math.pi:
        raise FormationError("bad shape option", [f"arc span must be in (0, 2 pi], got {span}"])
    return _ring(n, s, span)


def _half_circle(n: int, s: float) -> Array:
    """Half circle: an arc of pi."""
    return _ring(n, s, math.pi)


def _polygon(n: int, s: float, sides: int | None = None) -> Array:
    """Regular polygon of ``sides`` sides (default n); robots evenly along the perimeter.

    With ``sides == n`` robots stand on the vertices and ``s`` is the side.
    Otherwise ``s`` is the spacing along the perimeter.
    """
    k = n if sides is None else int(sides)
    if k < 3:
        raise FormationError("bad shape option", [f"a polygon needs >= 3 sides, got {k}"])
    if n == 1:
        return np.zeros((1, 2))
    side = s * n / k  # perimeter n*s shared by k sides
    R = side / (2 * math.sin(math.pi / k))
    verts = np.array([[R * math.cos(2 * math.pi * i / k) - R, R * math.sin(2 * math.pi * i / k)]
                      for i in range(k)])
    pts = []
    for m in _alternate(n):
        d = (m * s) % (k * side)
        e = int(d // side) % k
        f = (d - e * side) / side
        pts.append(verts[e] + f * (verts[(e + 1) % k] - verts[e]))
    return np.array(pts)


def _diamond(n: int, s: float) -> Array:
    """Diamond (paper Fig. 5): a k x k grid turned 45 deg, leader at the front vertex.

    ``s`` is the side of a cell. For n = 4: front, left, right, back; a square n
    (4, 9, 16, ...) fills the diamond, any other n fills it front to back.
    """
    k = math.isqrt(n)
    if k * k < n:
        k += 1
    a = s / math.sqrt(2)
    pts = [(-(i + j) * a, (i - j) * a) for i in range(k) for j in range(k)]
    # Front to back, the centre first, then left before right: 4 robots are front,
    # left, right, back, and a partial diamond grows from the middle of each row.
    pts.sort(key=lambda p: (round(-p[0], 9), round(abs(p[1]), 9), -p[1]))
    return np.array(pts[:n], dtype=float)


def _wedge(n: int, s: float, angle: float = math.radians(30)) -> Array:
    """Wedge / V: leader at the apex, arms swept back by ``angle`` rad from -x."""
    if not 0 < angle < math.pi / 2 + 1e-12:
        raise FormationError("bad shape option", [f"wedge angle must be in (0, pi/2], got {angle}"])
    return np.array([[-abs(k) * s * math.cos(angle), math.copysign(abs(k) * s * math.sin(angle), k)]
                     for k in _alternate(n)])


def _echelon(n: int, s: float, angle: float = math.radians(45)) -> Array:
    """Echelon: a line slanted back from the leader, to its left at ``angle`` rad from -x
    (negative ``angle``: to the right)."""
    if not 0 < abs(angle) < math.pi / 2 + 1e-12:
        raise FormationError("bad shape option",
                             [f"echelon angle must be in (0, pi/2] in size, got {angle}"])
    return np.array([[-k * s * math.cos(angle), k * s * math.sin(angle)] for k in range(n)])


def _grid(n: int, s: float, cols: int | None = None) -> Array:
    """Grid of ``cols`` columns (default ceil(sqrt(n))), rows behind the front row."""
    c = cols if cols is not None else math.ceil(math.sqrt(n))
    if c < 1:
        raise FormationError("bad shape option", [f"grid needs cols >= 1, got {c}"])
    mid = min((c - 1) // 2, n - 1)
    # The leader stands in the middle of the front row; the rest row by row.
    cells = [(0, mid)] + [(k // c, k % c) for k in range(n) if (k // c, k % c) != (0, mid)]
    return np.array([[-r * s, -(col - mid) * s] for r, col in cells], dtype=float)


SHAPES: dict[str, Callable[..., Array]] = {
    "line": _line,
    "column": _column,
    "circle": _circle,
    "arc": _arc,
    "half_circle": _half_circle,
    "polygon": _polygon,
    "diamond": _diamond,
    "wedge": _wedge,
    "echelon": _echelon,
    "grid": _grid,
}


#: The options each shape takes beyond ``spacing`` and ``orientation``: a finite number
#: (``"real"``, rad) or a whole number of things (``"count"``); None means the default.
SHAPE_OPTIONS: dict[str, dict[str, str]] = {
    "arc": {"span": "real"}, "polygon": {"sides": "count"}, "wedge": {"angle": "real"},
    "echelon": {"angle": "real"}, "grid": {"cols": "count"}}
#: Most sides or columns a shape may ask for (a polygon lays out every side's vertex).
MAX_COUNT = 10_000


def is_shape(name: object) -> TypeGuard[str]:
    """Whether ``name`` is one of :data:`SHAPES`.

    Examples
    --------
    >>> is_shape("circle"), is_shape("blob"), is_shape(["line"])
    (True, False, False)
    """
    return isinstance(name, str) and name in SHAPES


def _option_problems(name: str, options: dict[str, Any]) -> list[str]:
    known = SHAPE_OPTIONS.get(name, {})
    out = []
    for k, v in options.items():
        kind = known.get(k)
        if kind is None:
            out.append(f"{name} takes no option {str(k)[:64]!r}; "
                       + (f"its options are {sorted(known)}" if known else "it has none"))
        elif v is None:
            continue
        elif kind == "real" and not finite_number(v):
            out.append(f"{name} {k} must be a finite number (rad), got {v!r:.64}")
        elif kind == "count" and not (finite_number(v) and v == int(v) and 1 <= v <= MAX_COUNT):
            out.append(f"{name} {k} must be a whole number in [1, {MAX_COUNT}], got {v!r:.64}")
    return out


def shape_offsets(name: str, n: int, /, *, spacing: float = 1.0, orientation: float = 0.0,
                  **options: Any) -> Array:
    """Slot offsets ``(n, 2)`` of a named shape (robot 0 at the origin).

    ``options`` are the shape's own (:data:`SHAPE_OPTIONS`); any other is refused.

    Examples
    --------
    >>> shape_offsets("column", 3, spacing=2.0).tolist()
    [[0.0, 0.0], [-2.0, 0.0], [-4.0, 0.0]]
    """
    if not is_shape(name):
        raise FormationError("unknown shape", [f"{name!r:.64}; known: {sorted(SHAPES)}"])
    if not isinstance(n, int) or n < 1:
        raise FormationError("bad shape size", [f"need >= 1 robot, got {n!r}"])
    probs = _option_problems(name, options)
    if not (finite_number(spacing) and spacing > 0):
        probs.insert(0, f"spacing must be a number > 0 (m), got {spacing!r:.64}")
    elif spacing > MAX_RANGE:
        probs.insert(0, f"spacing is {spacing:g} m: at most {MAX_RANGE:g} m")
    if not finite_number(orientation):
        probs.insert(0, f"orientation must be a finite number (rad), got {orientation!r:.64}")
    if probs:
        raise FormationError("bad shape option", probs)
    kw = {k: (int(v) if SHAPE_OPTIONS[name][k] == "count" else float(v))
          for k, v in options.items() if v is not None}
    pts = SHAPES[name](n, float(spacing), **kw)
    c, s = math.cos(orientation), math.sin(orientation)
    rot = np.array([[c, -s], [s, c]])
    return (pts @ rot.T) + 0.0


#: Past this many robots a local tree grows over the Delaunay triangulation's edges,
#: not over every pair: the same tree (see :func:`_grow`), in O(n log n) where the
#: dense growth is O(n^2).
SPARSE_TREE = 2_000


def _tree(offsets: Array, architecture: str, *, sparse_from: int = SPARSE_TREE
          ) -> tuple[int | None, ...]:
    n = len(offsets)
    if architecture == "global":
        return (None,) + (0,) * (n - 1)
    if architecture != "local":
        raise FormationError("unknown architecture", [f"{architecture!r}; use 'global' or 'local'"])
    if n > sparse_from:
        near = _delaunay_neighbours(offsets)
        if near is not None:
            return _grow(offsets, near)
    # Grow out from the leader (Prim's algorithm): each robot, nearest the tree
    # first, follows its nearest robot already in the tree. Distances are rounded
    # so that float noise does not break ties (first: lowest index).
    parents: list[int | None] = [None] * n
    inside = np.zeros(n, dtype=bool)
    inside[0] = True
    best = np.round(np.hypot(*(offsets - offsets[0]).T), 9)
    best[0] = np.inf
    par = np.zeros(n, dtype=int)
    for _ in range(n - 1):
        j = int(np.argmin(best))
        parents[j] = int(par[j])
        inside[j] = True
        best[j] = np.inf
        d = np.round(np.hypot(*(offsets - offsets[j]).T), 9)
        closer = ~inside & (d < best)
        best[closer] = d[closer]
        par[closer] = j
    return tuple(parents)


def _grow(offsets: Array, near: list[NDArray[np.intp]]) -> tuple[int | None, ...]:
    """The dense growth's tree over candidate edges only (``near[j]``: j's neighbours).

    The edge the dense growth takes next - the shortest from the tree out, to the
    lowest index among ties - has no other point in its closed diametral disc (such a
    point would be nearer both ends, so in the tree already, and nearer the robot), so
    it is an edge of every Delaunay triangulation; the same holds of each tie. Over
    those edges, a heap of ``(distance, index)`` picks as the dense ``argmin`` does, and
    a parent changes only on a strictly shorter edge, in the order the tree grew.
    """
    import heapq

    n = len(offsets)
    parents: list[int | None] = [None] * n
    inside = np.zeros(n, dtype=bool)
    best = np.full(n, np.inf)
    par = np.zeros(n, dtype=np.intp)
    best[0] = 0.0
    heap: list[tuple[float, int]] = [(0.0, 0)]
    x, y = offsets[:, 0], offsets[:, 1]
    while heap:
        d0, j = heapq.heappop(heap)
        if inside[j] or d0 != best[j]:
            continue  # (an entry a shorter edge replaced)
        inside[j] = True
        if j:
            parents[j] = int(par[j])
        nb = near[j]
        d = np.round(np.hypot(x[nb] - x[j], y[nb] - y[j]), 9)
        for k, dk in zip(nb.tolist(), d.tolist(), strict=True):
            if not inside[k] and dk < best[k]:
                best[k], par[k] = dk, j
                heapq.heappush(heap, (dk, k))
    return tuple(parents)


def _delaunay_neighbours(offsets: Array) -> list[NDArray[np.intp]] | None:
    """Each point's neighbours in a Delaunay triangulation (points on one line: the
    next along it); None when some point is left out (duplicates), and the dense
    growth is used."""
    from scipy.spatial import Delaunay, QhullError

    n = len(offsets)
    centred = offsets - offsets.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[-1] <= 1e-9 * max(sv[0], 1e-300):  # all on one line
        axis = np.linalg.svd(centred, full_matrices=False)[2][0]
        order = np.argsort(centred @ axis, kind="stable")
        if np.any(np.diff(centred[order] @ axis) <= 1e-12):
            return None
        near: list[list[int]] = [[] for _ in range(n)]
        for a, b in zip(order[:-1].tolist(), order[1:].tolist(), strict=True):
            near[a].append(b)
            near[b].append(a)
        return [np.array(v, dtype=np.intp) for v in near]
    try:
        # Joggled ("QJ"): the named shapes put many points on one circle or line, where
        # Qhull's exact handling of such ties is slow by orders of magnitude; a joggle
        # this small cannot move a point into the diametral disc of an edge the growth
        # takes.
        indptr, indices = Delaunay(offsets, qhull_options="QJ").vertex_neighbor_vertices
    except QhullError:
        return None
    out = [indices[indptr[k]:indptr[k + 1]] for k in range(n)]
    return None if any(len(v) == 0 for v in out) else out


def make_shape(name: str, n: int, /, *, spacing: float = 1.0, architecture: str = "global",
               orientation: float = 0.0, **options: Any) -> ShapeSpec:
    """Lay out a named shape and its leader-follower tree.

    Parameters
    ----------
    name : str
        One of :data:`SHAPES`: line, column, circle, arc (``span``), half_circle,
        polygon (``sides``), diamond, wedge (``angle``), echelon (``angle``), grid (``cols``).
    n : int
        Number of robots.
    spacing : float
        Neighbour spacing, m.
    architecture : {"global", "local"}
    orientation : float
        Rotation of the layout in the formation frame, rad.

    Examples
    --------
    >>> spec = make_shape("column", 3, spacing=2.0, architecture="local")
    >>> spec.parents
    (None, 0, 1)
    >>> spec.edges(["a", "b", "c"])[("b", "c")]
    (2.0, 0.0)
    """
    offsets = shape_offsets(name, n, spacing=spacing, orientation=orientation, **options)
    if len(np.unique(np.round(offsets, 9), axis=0)) != n:
        raise FormationError("bad shape", [f"{name} with these options puts two robots "
                                           "on one slot"])
    return ShapeSpec(name=name, offsets=offsets, parents=_tree(offsets, architecture))
