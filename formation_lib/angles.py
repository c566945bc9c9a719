"""Angle helpers. All angles are radians, wrapped to (-pi, pi]."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["wrap", "wrap1", "angle_diff"]

_TWO_PI = 2.0 * math.pi


def wrap(angle: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles to the half-open interval (-pi, pi].

    Examples
    --------
    >>> float(wrap(np.pi)), float(wrap(-np.pi)), round(float(wrap(3 * np.pi / 2)), 6)
    (3.141592653589793, 3.141592653589793, -1.570796)
    """
    a = np.asarray(angle, dtype=float)
    if a.size <= _SMALL:
        # A robot process wraps one angle at a time, where numpy's per-call cost is
        # ten times the maths: the same IEEE operations in Python floats (round() is
        # half-to-even like np.rint), so both paths give the same bits.
        return np.array([wrap1(x) for x in a.ravel().tolist()]).reshape(a.shape)
    # Rounding is several times faster than np.mod on large arrays (np.rint: the
    # ufunc itself, without np.round's wrapper); -pi (and the rounding's other
    # edge) map to +pi so that the interval is (-pi, pi].
    # In place, one temporary: at 100 000 angles the version with a fresh array per
    # operation (two np.where) cost 1.9 ms against 0.2-0.3, the same bits.
    w = a / _TWO_PI
    np.rint(w, out=w)
    w *= _TWO_PI
    np.subtract(a, w, out=w)
    lo, hi = w <= -np.pi, w > np.pi
    if lo.any():
        w[lo] += _TWO_PI
    if hi.any():
        w[hi] -= _TWO_PI
    return w


_SMALL = 4


def wrap1(x: float) -> float:
    """:func:`wrap` of one Python float (the same bits as :func:`wrap`).

    Examples
    --------
    >>> wrap1(-math.pi) == math.pi
    True
    """
    w = x - _TWO_PI * round(x / _TWO_PI) if math.isfinite(x) else math.nan
    return w + _TWO_PI if w <= -math.pi else (w - _TWO_PI if w > math.pi else w)


def angle_diff(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Signed smallest difference ``a - b``, wrapped to (-pi, pi].

    Examples
    --------
    >>> round(float(angle_diff(np.radians(170), np.radians(-170))), 6)
    -0.349066
    """
    return wrap(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))
