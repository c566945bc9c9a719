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
def _grid(x: Any, y: Any, cell: float, max_cells: int) -> Any:
    """Items at ``(x, y)`` on a grid of cells ``cell`` wide over their bounding box:
    ``(ok, x0, y0, width, height, start, order, cx, cy, cell)``, the items of cell ``c``
    being ``order[start[c]:start[c + 1]]``; ok is False where the grid would need more
    than ``max_cells`` cells or a centre is not finite."""
    n = x.shape[0]
    x0, y0, x1, y1 = x[0], y[0], x[0], y[0]
    empty = np.zeros(1, dtype=np.int64)
    for k in range(n):
        if not (math.isfinite(x[k]) and math.isfinite(y[k])):
            return False, 0.0, 0.0, 0, 0, empty, empty, empty, empty, cell
        x0, x1 = min(x0, x[k]), max(x1, x[k])
        y0, y1 = min(y0, y[k]), max(y1, y[k])
    fw, fh = (x1 - x0) / cell + 1.0, (y1 - y0) / cell + 1.0
    if fw * fh > max_cells:
        return False, 0.0, 0.0, 0, 0, empty, empty, empty, empty, cell
    width, height = int(fw), int(fh)
    cx = np.empty(n, dtype=np.int64)
    cy = np.empty(n, dtype=np.int64)
    for k in range(n):
        cx[k] = min(int((x[k] - x0) / cell), width - 1)
        cy[k] = min(int((y[k] - y0) / cell), height - 1)
    start = np.zeros(width * height + 1, dtype=np.int64)
    for k in range(n):
        start[cy[k] * width + cx[k] + 1] += 1
    for c in range(width * height):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for k in range(n):
        c = cy[k] * width + cx[k]
        order[fill[c]] = k
        fill[c] += 1
    return True, x0, y0, width, height, start, order, cx, cy, cell


@_jit  # type: ignore[misc]
def overlapping_pairs(x: Any, y: Any, r: Any, cell: float, max_cells: int, out_i: Any,
                      out_j: Any) -> int:
    """Pairs of discs closer than their radii summed, on a grid of cells ``cell`` wide
    (at least the largest reach): each disc meets the discs of its own cell and of four
    neighbours, so each pair is met once. Fills ``out_i``/``out_j`` (smaller index
    first) as far as they go and returns how many pairs there are; -1 where the grid
    would need more than ``max_cells`` cells or a centre is not finite."""
    n = x.shape[0]
    ok, _, _, width, height, start, order, cx, cy, _ = _grid(x, y, cell, max_cells)
    if not ok:
        return -1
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


# ---------------------------------------------------------------- collision cones
# The items a robot's cone may see: `off` robots outside the fleet (each as large as the
# robot that sees it), the fleet's n robots, then the static discs, with centres X, Y,
# velocities VX, VY and radii RAD (avoidance.neighbour_table's rows, in the same order);
# fleet robot i is item off + i. A robot sees those within `far` of it but itself and
# the fleet's lost robots.


@_jit  # type: ignore[misc]
def _cells(x: Any, y: Any, cell: float, max_cells: int) -> Any:
    """:func:`_grid` with cells at least ``cell`` wide, wider where a fleet spread far
    would need more than ``max_cells`` of them (a wider cell finds a superset)."""
    n = x.shape[0]
    x0, y0, x1, y1 = x[0], y[0], x[0], y[0]
    for k in range(n):
        x0, x1 = min(x0, x[k]), max(x1, x[k])
        y0, y1 = min(y0, y[k]), max(y1, y[k])
    while ((x1 - x0) / cell + 1.0) * ((y1 - y0) / cell + 1.0) > max_cells:
        cell *= 2.0
    return _grid(x, y, cell, max_cells)


@_jit  # type: ignore[misc]
def _sees_any(i: int, n: int, off: int, X: Any, Y: Any, lost: Any, far: float, grid: Any
              ) -> bool:
    """Whether robot i sees anything within ``far`` (grid cells at least ``far`` wide)."""
    _, x0, y0, width, height, start, order, cx, cy, _ = grid
    me = off + i
    ci, cj = cx[me], cy[me]
    for gy in range(max(cj - 1, 0), min(cj + 2, height)):
        for gx in range(max(ci - 1, 0), min(ci + 2, width)):
            c = gy * width + gx
            for b in range(start[c], start[c + 1]):
                j = order[b]
                if j != me and not (off <= j < off + n and lost[j - off]) and \
                        math.hypot(X[j] - X[me], Y[j] - Y[me]) <= far:
                    return True
    return False


@_jit  # type: ignore[misc]
def _reached(i: int, n: int, off: int, v: float, rho: float, P: Any, X: Any, Y: Any,
             VX: Any, VY: Any, VN: Any, RAD: Any, lost: Any, far: float, clearance: float,
             horizon: float, grid: Any, cell: float, cellvn: Any, rmax: float, buf: Any,
             dx: Any, dy: Any, vbx: Any, vby: Any, R: Any, ordered: bool) -> int:
    """What robot i sees within ``far`` and could reach within ``horizon`` at speed
    ``v`` (avoidance._within_reach and avoid's own filter): offsets, velocities and
    combined radii, packed (in the table's order if ``ordered``); returns how many.
    ``rho``: a bound on that reach (m); ``VN``: the items' speeds, ``cellvn`` the
    fastest of each grid cell, ``rmax`` the largest radius."""
    _, x0, y0, width, height, start, order, cx, cy, _ = grid
    count = 0
    me = off + i
    ri = RAD[me]
    ci, cj = cx[me], cy[me]
    px, py = P[i, 0], P[i, 1]
    rings = int(math.ceil(rho / cell))
    rho2 = rho * rho
    check_far = rho > far
    # The farthest any item of a cell could be reached from: its fastest item's speed,
    # the largest radius (a hair over, and the cell's box a micrometre larger).
    base = (v * horizon + ri + rmax + clearance) * (1.0 + 1e-9) + 1e-6
    for gy in range(max(cj - rings, 0), min(cj + rings + 1, height)):
        by = max(y0 + gy * cell - py, py - (y0 + (gy + 1) * cell), 0.0)
        for gx in range(max(ci - rings, 0), min(ci + rings + 1, width)):
            c = gy * width + gx
            bx = max(x0 + gx * cell - px, px - (x0 + (gx + 1) * cell), 0.0)
            lim = base + cellvn[c] * horizon * (1.0 + 1e-9)
            if bx * bx + by * by > lim * lim:
                continue
            for b in range(start[c], start[c + 1]):
                j = order[b]
                ox = X[j] - px
                oy = Y[j] - py
                d2 = ox * ox + oy * oy
                if d2 > rho2 or j == me or (off <= j < off + n and lost[j - off]):
                    continue  # (out of any reach: the exact tests below would say so)
                r = (ri if j < off else RAD[j]) + ri + clearance
                bound = (v + VN[j]) * horizon + r
                if d2 > bound * bound * (1.0 + 1e-9) + 1e-12:
                    continue  # (out of this pair's reach, as above: no hypot needed)
                s = math.hypot(ox, oy)
                if (not check_far or s <= far) and s - r <= (v + VN[j]) * horizon:
                    buf[count] = j
                    count += 1
    if ordered:
        buf[:count].sort()
    for m in range(count):
        j = buf[m]
        dx[m], dy[m] = X[j] - px, Y[j] - py
        vbx[m], vby[m], R[m] = VX[j], VY[j], (ri if j < off else RAD[j]) + ri + clearance
    return count


@_jit  # type: ignore[misc]
def _reach_bounds(n: int, off: int, v: Any, cap: Any, VX: Any, VY: Any, RAD: Any,
                  clearance: float, horizon: float) -> Any:
    """Each moving robot's widest reach (its speed ``v`` capped at ``cap``, the fastest
    item's, for ``horizon``, with the largest radius); a grid cell half the mean reach
    at the items' mean speed; the items' speeds; the largest radius."""
    VN = np.empty(VX.shape[0])
    vb = 0.0
    vmean = 0.0
    rmax = 0.0
    for j in range(VX.shape[0]):
        VN[j] = math.hypot(VX[j], VY[j])
        vb = max(vb, VN[j])
        vmean += VN[j] / VX.shape[0]
        rmax = max(rmax, RAD[j])
    rho = np.zeros(n)
    total = 0.0
    moving = 0
    for i in range(n):
        if v[i] > 0:
            own = _min(v[i], cap[i])
            # (a hair over: the reach test's own rounding must stay inside)
            ri = RAD[off + i]
            rho[i] = ((own + vb) * horizon + ri + rmax + clearance) * (1.0 + 1e-9) + 1e-9
            total += (own + vmean) * horizon + ri + rmax + clearance
            moving += 1
    cell = 0.5 * total / moving if moving else 1.0
    return rho, max(cell, 1e-3), VN, rmax


@_jit  # type: ignore[misc]
def _cell_speeds(grid: Any, VN: Any) -> Any:
    _, x0, y0, width, height, start, order, cx, cy, _ = grid
    out = np.zeros(width * height)
    for j in range(VN.shape[0]):
        c = cy[j] * width + cx[j]
        out[c] = max(out[c], VN[j])
    return out


@_jit  # type: ignore[misc]
def _threatened(vx: float, vy: float, dx: Any, dy: Any, vbx: Any, vby: Any, R: Any, k: int,
                horizon: float) -> bool:
    # avoidance._threat of one candidate velocity over k obstacles.
    for m in range(k):
        s2 = dx[m] * dx[m] + dy[m] * dy[m]
        wx = vx - vbx[m]
        wy = vy - vby[m]
        dw = wx * dx[m] + wy * dy[m]
        ww = wx * wx + wy * wy
        closing = dw > 0
        if math.sqrt(s2) <= R[m]:
            if closing or vx * dx[m] + vy * dy[m] > 0:
                return True
            continue
        disc = dw * dw - ww * (s2 - R[m] * R[m])
        if closing and disc >= 0 and dw - math.sqrt(_max(disc, 0.0)) <= horizon * ww:
            return True
    return False


@_jit  # type: ignore[misc]
def _deflect(v_cmd: float, th_cmd: float, dx: Any, dy: Any, vbx: Any, vby: Any, R: Any,
             k: int, margin: float, horizon: float, ring: Any) -> Any:
    """avoidance.avoid past its first threat test, on the reached obstacles: the
    admissible velocity closest to the command, ``(v, theta, True)``."""
    wx, wy = v_cmd * math.cos(th_cmd), v_cmd * math.sin(th_cmd)
    ex = np.empty(2 * k)
    ey = np.empty(2 * k)
    bx = np.empty(2 * k)
    by = np.empty(2 * k)
    for m in range(k):
        gamma = math.atan2(dy[m], dx[m])
        half = math.asin(_min(_max(R[m] / _max(math.hypot(dx[m], dy[m]), 1e-300), 0.0), 1.0))
        for side in range(2):
            edge = gamma + half + margin if side == 0 else gamma - half - margin
            q = side * k + m
            ex[q], ey[q] = math.cos(edge), math.sin(edge)
            bx[q], by[q] = vbx[m], vby[m]
    best_x = best_y = 0.0
    best = math.inf
    found = False
    for speed in (v_cmd, 0.5 * v_cmd):
        for q in range(2 * k + ring.shape[0]):
            if q < 2 * k:
                be = bx[q] * ex[q] + by[q] * ey[q]
                disc = be * be - (bx[q] * bx[q] + by[q] * by[q]) + speed * speed
                lam = -be + math.sqrt(_max(disc, 0.0))
                if not (disc >= 0 and lam >= 0):
                    continue
                cx, cy = bx[q] + lam * ex[q], by[q] + lam * ey[q]
            else:
                a = ring[q - 2 * k] + th_cmd
                cx, cy = speed * math.cos(a), speed * math.sin(a)
            if _threatened(cx, cy, dx, dy, vbx, vby, R, k, horizon):
                continue
            turn = math.atan2(cy, cx) - th_cmd
            turn = (turn + math.pi) % (2 * math.pi) - math.pi
            cost = (cx - wx) * (cx - wx) + (cy - wy) * (cy - wy) + 1e-9 * (1.0 if turn > 0
                                                                       else 0.0)
            if cost < best:
                best, best_x, best_y, found = cost, cx, cy, True
    if not found:
        return 0.0, th_cmd, True
    return math.hypot(best_x, best_y), math.atan2(best_y, best_x), True


@_jit  # type: ignore[misc]
def _finite(X: Any, Y: Any) -> bool:
    for k in range(X.shape[0]):
        if not (math.isfinite(X[k]) and math.isfinite(Y[k])):
            return False
    return True


@_jit  # type: ignore[misc]
def _search(n: int, off: int, v: Any, cap: Any, X: Any, Y: Any, VX: Any, VY: Any, RAD: Any,
            clearance: float, horizon: float, max_cells: int) -> Any:
    """What :func:`_reached` works with: the reach bounds, the items' speeds, the
    largest radius, the grid, its cell width and its cells' fastest speeds, and
    scratch buffers as long as the items."""
    rho, cell, VN, rmax = _reach_bounds(n, off, v, cap, VX, VY, RAD, clearance, horizon)
    fine = _cells(X, Y, cell, max_cells)
    size = X.shape[0]
    return (rho, VN, rmax, fine, fine[9], _cell_speeds(fine, VN), np.empty(size, dtype=np.int64),
            np.empty(size), np.empty(size), np.empty(size), np.empty(size), np.empty(size))


@_jit  # type: ignore[misc]
def avoid_commands(P: Any, n: int, off: int, X: Any, Y: Any, VX: Any, VY: Any, RAD: Any, lost: Any,
                   v_cmd: Any, th_cmd: Any, v_max: Any, far: float, horizon: float,
                   margin: float, clearance: float, ring: Any, max_cells: int, status: Any,
                   v_out: Any, th_out: Any) -> bool:
    """The controller's ``_avoid`` over the fleet: per robot ``status`` 0 (not moving),
    1 (moving, sees nothing), 2 (sees something, clear), 3 (deflected: ``v_out``,
    ``th_out``); near robots' ``v_out`` is their command capped at ``v_max``. False
    (nothing done) where a centre is not finite."""
    if not _finite(X, Y):
        return False
    rho, VN, rmax, fine, cell, cellvn, buf, dx, dy, vbx, vby, R = _search(
        n, off, v_cmd, v_max, X, Y, VX, VY, RAD, clearance, horizon, max_cells)
    coarse = _cells(X, Y, far, max_cells)
    for i in range(n):
        status[i] = 0
        if not v_cmd[i] > 0:
            continue
        vc = _min(v_cmd[i], v_max[i])
        v_out[i], th_out[i] = vc, th_cmd[i]
        k = _reached(i, n, off, vc, rho[i], P, X, Y, VX, VY, VN, RAD, lost, far, clearance,
                     horizon, fine, cell, cellvn, rmax, buf, dx, dy, vbx,
                     vby, R, False)
        if k == 0:
            status[i] = 2 if _sees_any(i, n, off, X, Y, lost, far, coarse) else 1
            continue
        if not (vc > 0 and _threatened(vc * math.cos(th_cmd[i]), vc * math.sin(th_cmd[i]),
                                       dx, dy, vbx, vby, R, k, horizon)):
            status[i] = 2
            continue
        # The deflection's candidates come in the order of the obstacles: the table's.
        k = _reached(i, n, off, vc, rho[i], P, X, Y, VX, VY, VN, RAD, lost, far, clearance,
                     horizon, fine, cell, cellvn, rmax, buf, dx, dy, vbx,
                     vby, R, True)
        v_out[i], th_out[i], _ = _deflect(vc, th_cmd[i], dx, dy, vbx, vby, R, k, margin,
                                          horizon, ring)
        status[i] = 3
    return True


@_jit  # type: ignore[misc]
def safe_speeds(P: Any, n: int, off: int, X: Any, Y: Any, VX: Any, VY: Any, RAD: Any, lost: Any,
                v: Any, far: float, horizon: float, clearance: float, max_cells: int,
                out: Any) -> bool:
    """avoidance.safe_speeds of every moving robot that sees something (the others keep
    ``v``); False (nothing done) where a centre is not finite."""
    if not _finite(X, Y):
        return False
    rho, VN, rmax, fine, cell, cellvn, buf, dx, dy, vbx, vby, R = _search(
        n, off, v, v, X, Y, VX, VY, RAD, clearance, horizon, max_cells)
    for i in range(n):
        out[i] = v[i]
        if not v[i] > 0:
            continue
        k = _reached(i, n, off, v[i], rho[i], P, X, Y, VX, VY, VN, RAD, lost, far, clearance,
                     horizon, fine, cell, cellvn, rmax, buf, dx, dy, vbx,
                     vby, R, False)
        if k == 0:
            continue
        hx, hy = math.cos(P[i, 2]), math.sin(P[i, 2])
        out[i] = 0.0
        for speed in (v[i], v[i] / 2, v[i] / 4):
            if not _threatened(speed * hx, speed * hy, dx, dy, vbx, vby, R, k, horizon):
                out[i] = speed
                break
    return True


@_jit  # type: ignore[misc]
def circle_overlaps(x: Any, y: Any, r: Any, circles: Any, max_cells: int, out_i: Any,
                    out_k: Any) -> int:
    """proximity.obstacle_overlaps' circle part: ``(i, k)`` of disc i overlapping circle
    k (``np.hypot(x - cx, y - cy) < r + cr``), circle by circle, discs in order; fills
    the outputs as far as they go and returns how many; -1 where a centre is not
    finite."""
    n = x.shape[0]
    rmax = 0.0
    for i in range(n):
        rmax = max(rmax, r[i])
    grid = _cells(x, y, max(2.0 * rmax, 1e-3), max_cells)
    ok, x0, y0, width, height, start, order, cx, cy, cell = grid
    if not ok:
        return -1
    count = 0
    cap = out_i.shape[0]
    buf = np.empty(n, dtype=np.int64)
    for k in range(circles.shape[0]):
        ccx, ccy, cr = circles[k, 0], circles[k, 1], circles[k, 2]
        reach = (cr + rmax) * (1.0 + 1e-9) + 1e-6
        gx0 = max(int(math.floor((ccx - reach - x0) / cell)), 0)
        gx1 = min(int(math.floor((ccx + reach - x0) / cell)), width - 1)
        gy0 = max(int(math.floor((ccy - reach - y0) / cell)), 0)
        gy1 = min(int(math.floor((ccy + reach - y0) / cell)), height - 1)
        m = 0
        for gy in range(gy0, gy1 + 1):
            for gx in range(gx0, gx1 + 1):
                c = gy * width + gx
                for b in range(start[c], start[c + 1]):
                    i = order[b]
                    if math.hypot(x[i] - ccx, y[i] - ccy) < r[i] + cr:
                        buf[m] = i
                        m += 1
        buf[:m].sort()
        for q in range(m):
            if count < cap:
                out_i[count], out_k[count] = buf[q], k
            count += 1
    return count
