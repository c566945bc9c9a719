"""Discs that overlap each other or an obstacle: contacts in the vector engine, slots
too close in a graph, slots on an obstacle.

One search for each, so that "two robots meet" means the same thing wherever it is
asked: a dense distance matrix for a few hundred discs, a k-d tree (scipy) beyond,
where the matrix would cost O(n²) memory. Obstacles are the engines' circles
``(x, y, r)`` and segments ``(x1, y1, x2, y2, r)`` (a wall of half-thickness r).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import kernels

__all__ = ["obstacle_overlaps", "overlapping_pairs", "segment_distance"]

#: Above this many discs the search builds a k-d tree instead of the distance matrix.
DENSE_MAX = 300


def overlapping_pairs(centres: ArrayLike, radii: ArrayLike
                      ) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Indices ``(i, j)``, ``i < j``, of the discs closer than their radii summed.

    Parameters
    ----------
    centres : array_like (N, 2)
        m.
    radii : array_like (N,) or float
        m, ``>= 0``. Discs that only touch (distance equal to the sum) do not overlap.

    Returns
    -------
    i, j : ndarray of int
        Sorted by ``i``, then ``j``.

    Examples
    --------
    >>> i, j = overlapping_pairs([[0.0, 0.0], [0.4, 0.0], [1.0, 0.0]], 0.25)
    >>> i.tolist(), j.tolist()
    ([0], [1])
    """
    P = np.asarray(centres, dtype=float).reshape(-1, 2)
    r = np.broadcast_to(np.asarray(radii, dtype=float), (len(P),))
    n = len(P)
    if n < 2:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty.copy()
    if n <= DENSE_MAX:
        # Squared distances: np.hypot costs 20 times as much here, and this runs every
        # step of the vector engine and for every graph made.
        x, y = P[:, 0], P[:, 1]
        dx, dy = x[:, None] - x, y[:, None] - y
        d2 = dx * dx + dy * dy
        d2.flat[:: n + 1] = np.inf  # (a disc and itself)
        reach = r[:, None] + r
        near = d2 < reach * reach
        if not near.any():
            empty = np.zeros(0, dtype=np.intp)
            return empty, empty.copy()
        i, j = np.nonzero(near)
        keep = i < j
        return i[keep].astype(np.intp), j[keep].astype(np.intp)
    if kernels.enabled(n):
        found = kernels.overlapping_pairs(P, r)
        if found is not None:
            return found
    from scipy.spatial import cKDTree

    pairs = cKDTree(P).query_pairs(2 * float(r.max()), output_type="ndarray")
    pairs = pairs[np.hypot(*(P[pairs[:, 0]] - P[pairs[:, 1]]).T)
                  < r[pairs[:, 0]] + r[pairs[:, 1]]]
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    return pairs[:, 0].astype(np.intp), pairs[:, 1].astype(np.intp)


def segment_distance(centres: ArrayLike, seg: ArrayLike) -> NDArray[np.float64]:
    """Distance (m) of each point to the segment ``seg[:4]`` (its axis, not its surface).

    >>> segment_distance([[0.0, 1.0], [3.0, 0.0]], [0.0, 0.0, 2.0, 0.0, 0.1]).tolist()
    [1.0, 1.0]
    """
    P = np.asarray(centres, dtype=float).reshape(-1, 2)
    s = np.asarray(seg, dtype=float)
    a, b = s[:2], s[2:4]
    ab = b - a
    L2 = float(ab @ ab)
    u = np.clip(((P - a) @ ab) / L2, 0.0, 1.0) if L2 > 0 else np.zeros(len(P))
    closest = a + u[:, None] * ab
    return np.hypot(*(P - closest).T)


def obstacle_overlaps(centres: ArrayLike, radii: ArrayLike, circles: ArrayLike,
                      segments: ArrayLike) -> list[tuple[int, str]]:
    """``(i, name)`` for each disc ``i`` that overlaps an obstacle, named ``circleK`` or
    ``segmentK`` (K its row), obstacle by obstacle.

    >>> obstacle_overlaps([[0.0, 0.0], [5.0, 0.0]], 0.25, [[0.5, 0.0, 0.3]],
    ...                   [[5.0, -1.0, 5.0, 1.0, 0.1]])
    [(0, 'circle0'), (1, 'segment0')]
    """
    P = np.asarray(centres, dtype=float).reshape(-1, 2)
    r = np.broadcast_to(np.asarray(radii, dtype=float), (len(P),))
    out: list[tuple[int, str]] = []
    C = np.asarray(circles, dtype=float).reshape(-1, 3)
    found = kernels.circle_overlaps(P, r, C) if len(C) and kernels.enabled(len(P)) else None
    if found is not None:
        out += [(i, f"circle{k}") for i, k in zip(*(a.tolist() for a in found), strict=True)]
        C = C[:0]
    for k, (cx, cy, cr) in enumerate(C):
        hit = np.hypot(P[:, 0] - cx, P[:, 1] - cy) < r + cr
        out += [(int(i), f"circle{k}") for i in np.flatnonzero(hit)]
    for k, seg in enumerate(np.asarray(segments, dtype=float).reshape(-1, 5)):
        hit = segment_distance(P, seg) < r + seg[4]
        out += [(int(i), f"segment{k}") for i in np.flatnonzero(hit)]
    return out
