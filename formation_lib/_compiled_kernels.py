"""The numba side of :mod:`formation_lib.kernels` (imported only from there).

Each loop body is its numpy twin's expression, operation for operation: the same
order of floating-point operations and the same libm calls, without fast-math, so
that the results agree to the bit. ``_max``/``_min`` are numpy's ``maximum``/
``minimum`` on scalars (NaN propagates).
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

_TWO_PI = 2.0 * math.pi
_PI = math.pi

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit  # type: ignore[misc]
def _max(a: float, b: float) -> float:
    return a if (a >= b or a != a) else b


@_jit  # type: ignore[misc]
def _min(a: float, b: float) -> float:
    return a if (a <= b or a != a) else b


@_jit  # type: ignore[misc]
def _wrap(a: float) -> float:
    # angles.wrap: a - rint(a / 2 pi) * 2 pi, then the two edges onto (-pi, pi].
    w = np.rint(a / _TWO_PI)
    w = a - w * _TWO_PI
    if w <= -_PI:
        w += _TWO_PI
    elif w > _PI:
        w -= _TWO_PI
    return w


@_jit  # type: ignore[misc]
def unicycle(P: Any, v: Any, w: Any, dt: float, out: Any) -> None:
    for i in range(P.shape[0]):
        half = 0.5 * w[i] * dt
        if abs(half) > 1e-2:
            s = math.sin(half) / half
        else:
            h2 = half * half
            s = 1.0 - h2 / 6.0 * (1.0 - h2 / 20.0 * (1.0 - h2 / 42.0))
        length = v[i] * dt * s
        th = P[i, 2]
        mid = th + half
        out[i, 0] = P[i, 0] + length * math.cos(mid)
        out[i, 1] = P[i, 1] + length * math.sin(mid)
        out[i, 2] = _wrap(th + w[i] * dt)


@_jit  # type: ignore[misc]
def pursuit(x_i: Any, y_i: Any, th_i: Any, x_j: Any, y_j: Any, v_i: Any, c0: Any, k_s: Any,
            s_des: Any, cc: Any, v: Any, th: Any) -> None:
    for n in range(x_j.shape[0]):
        dx = x_i[n] - x_j[n]
        dy = y_i[n] - y_j[n]
        s = math.sqrt(dx * dx + dy * dy)
        g = math.atan2(dy, dx)
        v[n] = (v_i[n] * math.cos(th_i[n] - g) + k_s[n] * (s - s_des[n])) / cc[n]
        th[n] = g + c0[n]


@_jit  # type: ignore[misc]
def proportional(x_i: Any, y_i: Any, th_i: Any, x_j: Any, y_j: Any, v_i: Any, K: Any,
                 k_s: Any, s_des: Any, cos_min: float, turn: Any, v: Any, th: Any) -> None:
    for n in range(x_j.shape[0]):
        dx = x_i[n] - x_j[n]
        dy = y_i[n] - y_j[n]
        s = math.sqrt(dx * dx + dy * dy)
        g = math.atan2(dy, dx)
        d = _wrap(g - th_i[n])
        den = _max(math.cos(turn[n] + (K[n] - 1.0) * d), cos_min)
        v[n] = (v_i[n] * math.cos(th_i[n] - g) + k_s[n] * (s - s_des[n])) / den
        th[n] = th_i[n] + turn[n] + K[n] * d


@_jit  # type: ignore[misc]
def track(theta: Any, v_cmd: Any, th_cmd: Any, ff: Any, k: Any, w_max: Any, v_max: Any,
          v_prev: Any, dv: Any, limit: bool, v_rev: Any, v: Any, w: Any) -> None:
    for n in range(theta.shape[0]):
        vc = v_cmd[n]
        tc = th_cmd[n]
        ok = math.isfinite(vc) and math.isfinite(tc)
        err = _wrap(tc - theta[n]) if ok else 0.0
        f = ff[n] if ok else 0.0
        w[n] = _min(_max(f + k[n] * err, -w_max[n]), w_max[n])
        lo = 0.0 - v_rev[n]
        out = _min(_max(vc if ok else 0.0, lo), v_max[n])
        if limit:
            vp = v_prev[n]
            out = _min(_max(_min(_max(out, vp - dv[n]), vp + dv[n]), lo), v_max[n])
        v[n] = out


@_jit  # type: ignore[misc]
def feed_forward(ok: Any, th_cmd: Any, prev: Any, dt: float, w_ff: Any, out: Any) -> None:
    for n in range(th_cmd.shape[0]):
        out[n] = (_wrap(th_cmd[n] - prev[n]) / dt if ok[n] else 0.0) + w_ff[n]



@_jit  # type: ignore[misc]
def overlapping_pairs(x: Any, y: Any, r: Any, cell: float, max_cells: int, out_i: Any,
                      out_j: Any) -> int:
    """Pairs of discs closer than their radii summed, on a grid of cells ``cell`` wide
    (at least the largest reach): each disc meets the discs of its own cell and of four
    neighbours, so each pair is met once. Fills ``out_i``/``out_j`` (smaller index
    first) as far as they go and returns how many pairs there are; -1 where the grid
    would need more than ``max_cells`` cells or a centre is not finite."""
    n = x.shape[0]
    x0, y0, x1, y1 = x[0], y[0], x[0], y[0]
    for k in range(n):
        if not (math.isfinite(x[k]) and math.isfinite(y[k])):
            return -1
        x0, x1 = min(x0, x[k]), max(x1, x[k])
        y0, y1 = min(y0, y[k]), max(y1, y[k])
    fw, fh = (x1 - x0) / cell + 1.0, (y1 - y0) / cell + 1.0
    if fw * fh > max_cells:
        return -1
    width, height = int(fw), int(fh)
    cx = np.empty(n, dtype=np.int64)
    cy = np.empty(n, dtype=np.int64)
    for k in range(n):
        cx[k] = min(int((x[k] - x0) / cell), width - 1)
        cy[k] = min(int((y[k] - y0) / cell), height - 1)
    n = x.shape[0]
    cells = width * height
    start = np.zeros(cells + 1, dtype=np.int64)
    for k in range(n):
        start[cy[k] * width + cx[k] + 1] += 1
    for c in range(cells):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for k in range(n):
        c = cy[k] * width + cx[k]
        order[fill[c]] = k
        fill[c] += 1
    count = 0
    cap = out_i.shape[0]
    for a in range(n):
        i = order[a]
        ci, cj = cx[i], cy[i]
        for d in range(5):
            # Own cell (the discs after this one), then right, and the row above.
            if d == 0:
                nx, ny = ci, cj
            elif d == 1:
                nx, ny = ci + 1, cj
            else:
                nx, ny = ci + d - 3, cj + 1
            if nx < 0 or nx >= width or ny >= height:
                continue
            c = ny * width + nx
            b0 = a + 1 if d == 0 else start[c]
            for b in range(b0, start[c + 1]):
                j = order[b]
                dx = x[i] - x[j]
                dy = y[i] - y[j]
                reach = r[i] + r[j]
                if dx * dx + dy * dy < reach * reach:
                    if count < cap:
                        out_i[count] = min(i, j)
                        out_j[count] = max(i, j)
                    count += 1
    return count
