"""Compiled kernels for large fleets: the same IEEE operations as the numpy path, in one
pass a robot.

At 100 000 robots the numpy step pays for its dispatch and its temporaries (a pass over
the fleet per operation), not for the arithmetic. Each kernel here mirrors one numpy
function operation for operation (same order, same libm functions, no fast-math), so
the two agree to the bit on this machine, and the tests hold them to 1e-12:

============================  ==============================================
kernel                        mirrors
============================  ==============================================
:func:`unicycle`              :func:`formation_lib.kinematics.unicycle_step`
:func:`pursuit`               :func:`formation_lib.pursuit.pursuit_law`
:func:`proportional`          :func:`formation_lib.proportional.proportional_law`
                              (leader frame)
:func:`track`                 :func:`formation_lib.tracking.track_law`
:func:`feed_forward`          the controller's commanded-heading rate
:func:`overlapping_pairs`     :func:`formation_lib.proximity.overlapping_pairs`
                              (a grid in place of a KD-tree)
:func:`circle_overlaps`       the circles' part of
                              :func:`formation_lib.proximity.obstacle_overlaps`
:func:`avoid_commands`        the controller's collision-cone pass
                              (:func:`formation_lib.avoidance.clear_commands`,
                              then :func:`~formation_lib.avoidance.avoid` for
                              each robot under a threat)
:func:`safe_speeds`           :func:`formation_lib.avoidance.safe_speeds`
============================  ==============================================

The numpy functions call them themselves, past :data:`MIN_ROBOTS` robots, when numba
is importable; the numpy path stays the reference and the fallback. numba is imported
and the kernels compiled (cached on disk, ``cache=True``) only on the first large call:
a robot process never loads it.

Examples
--------
>>> import numpy as np
>>> P = np.zeros((3, 3)); v = np.ones(3); w = np.zeros(3)
>>> out = unicycle(P, v, w, 0.5) if available() else P + [[0.5, 0.0, 0.0]] * 3
>>> out[:, 0].tolist()
[0.5, 0.5, 0.5]
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["GRID_CELLS", "MIN_CONES", "MIN_ROBOTS", "available", "avoid_commands",
           "circle_overlaps", "compiled_signatures", "enabled", "feed_forward", "forced",
           "overlapping_pairs", "proportional", "pursuit", "safe_speeds", "track",
           "unicycle", "use"]

Array = NDArray[np.float64]

#: Fleets from this size on take the kernels: below it numpy's per-call cost is small
#: beside the arithmetic, and a host process of a few hundred robots need not load numba.
MIN_ROBOTS = 2048

#: The collision cones take their kernels from this many robots on. A robot's cone pass
#: is a few dozen numpy calls on arrays of its neighbours, 5-25x the compiled loop's time
#: (and far more in a crowd), but the cone kernel takes about 12 s to compile the first
#: time on a machine (cached after): a small fleet's run would pay more for it than it
#: saves. A process that must answer in time compiles them before it starts
#: (:func:`formation_lib.warmup.warm_kernels`).
MIN_CONES = 64

#: The most grid cells a disc that :func:`overlapping_pairs` allocates (a fleet spread
#: wider is searched by a KD-tree).
GRID_CELLS = 8

_lock = threading.Lock()
_compiled: ModuleType | None = None
_missing = False
_on = True
_force = threading.local()  # (this thread's calls take the kernels at any size)


def _load() -> ModuleType | None:
    global _compiled, _missing
    if _compiled is not None or _missing:
        return _compiled
    with _lock:
        if _compiled is None and not _missing:
            try:
                from . import _compiled_kernels
            except Exception:  # numba absent, or built for another numpy: numpy it is
                _missing = True
                return None
            _compiled = _compiled_kernels
    return _compiled


def available() -> bool:
    """Whether the kernels are on and numba loads (importing it on the first call)."""
    return _on and _load() is not None


def enabled(n: int, at_least: int | None = None) -> bool:
    """Whether a call over ``n`` robots takes the kernels (from ``at_least`` on,
    :data:`MIN_ROBOTS` if None; at any size inside :func:`forced`)."""
    big = getattr(_force, "on", False) or n >= (MIN_ROBOTS if at_least is None else at_least)
    return big and _on and _load() is not None


@contextlib.contextmanager
def use(on: bool) -> Iterator[None]:
    """Switch the kernels on or off inside a ``with`` block (process-wide): the numpy
    path is the reference, and a test or a comparison runs both."""
    global _on
    before = _on
    _on = on
    try:
        yield
    finally:
        _on = before


@contextlib.contextmanager
def forced() -> Iterator[None]:
    """Inside a ``with`` block, this thread's calls take the kernels at any size (when
    they are on and load): a warm-up compiles them on a small case, with the argument
    types the large ones pass."""
    before = getattr(_force, "on", False)
    _force.on = True
    try:
        yield
    finally:
        _force.on = before


def compiled_signatures() -> dict[str, int]:
    """How many argument-type signatures each kernel has compiled (or loaded) in this
    process; {} where numba does not load."""
    ck = _load()
    if ck is None:
        return {}
    return {name: len(f.signatures) for name in dir(ck)
            if hasattr(f := getattr(ck, name), "signatures")}


def _k() -> Any:
    assert _compiled is not None, "kernels.enabled() first"
    return _compiled


def _f(a: Any, n: int) -> Array:
    """``a`` as n float64s (a scalar broadcast), for a kernel's uniform arguments."""
    out = np.asarray(a, dtype=float)
    return out if out.shape == (n,) else np.broadcast_to(out, (n,))


def _w(a: Any, dtype: Any = float) -> Any:
    """``a`` as a writable C-contiguous array of ``dtype`` (copied only if it is not one):
    numba compiles a kernel again for each layout and read-only flag it is given, and the
    warm-up (:mod:`formation_lib.warmup`) compiles the one of these."""
    a = np.asarray(a, dtype=dtype)
    return a if a.flags.c_contiguous and a.flags.writeable else np.array(a, dtype=dtype)


def unicycle(P: Array, v: Array, omega: Array, dt: float) -> Array:
    """:func:`~formation_lib.kinematics.unicycle_step` of ``(N, 3)`` poses."""
    n = len(P)
    out = np.empty((n, 3))
    _k().unicycle(P, _f(v, n), _f(omega, n), float(dt), out)
    return out


def pursuit(x_i: Array, y_i: Array, theta_i: Array, x_j: Array, y_j: Array, v_i: Array,
            c0: Any, k_s: Any, s_des: Any, cos_c0: Any) -> tuple[Array, Array]:
    """:func:`~formation_lib.pursuit.pursuit_law` on arrays, ``cos_c0`` given."""
    n = len(x_j)
    v, th = np.empty(n), np.empty(n)
    _k().pursuit(x_i, y_i, theta_i, x_j, y_j, _f(v_i, n), _f(c0, n), _f(k_s, n),
                 _f(s_des, n), _f(cos_c0, n), v, th)
    return v, th


def proportional(x_i: Array, y_i: Array, theta_i: Array, x_j: Array, y_j: Array,
                 v_i: Array, K: Any, k_s: Any, s_des: Any, cos_min: float,
                 turn: Any) -> tuple[Array, Array]:
    """:func:`~formation_lib.proportional.proportional_law` on arrays, leader frame."""
    n = len(x_j)
    v, th = np.empty(n), np.empty(n)
    _k().proportional(x_i, y_i, theta_i, x_j, y_j, _f(v_i, n), _f(K, n), _f(k_s, n),
                      _f(s_des, n), float(cos_min), _f(turn, n), v, th)
    return v, th


def track(theta: Array, v_cmd: Any, theta_cmd: Any, omega_ff: Any, k_theta: Any,
          omega_max: Any, v_max: Any, v_prev: Any, dv: Any, v_rev: Any
          ) -> tuple[Array, Array]:
    """:func:`~formation_lib.tracking.track_law` on arrays (``dv`` None: no limit)."""
    n = len(theta)
    v, w = np.empty(n), np.empty(n)
    limit = dv is not None
    vp = _f(v_prev if limit else 0.0, n)
    _k().track(theta, _f(v_cmd, n), _f(theta_cmd, n), _f(omega_ff, n), _f(k_theta, n),
               _f(omega_max, n), _f(v_max, n), vp, _f(dv if limit else 0.0, n), limit,
               _f(v_rev, n), v, w)
    return v, w


def feed_forward(ok: NDArray[np.bool_], theta_cmd: Array, prev: Array, dt: float,
                 w_ff: Array) -> Array:
    """``where(ok, wrap(theta_cmd - prev) / dt, 0) + w_ff``: the rate of the commanded
    heading, where it is a rate, plus the law's own turn rate."""
    out = np.empty(len(theta_cmd))
    _k().feed_forward(ok, theta_cmd, prev, float(dt), w_ff, out)
    return out


def overlapping_pairs(P: Array, r: Array
                      ) -> tuple[NDArray[np.intp], NDArray[np.intp]] | None:
    """:func:`~formation_lib.proximity.overlapping_pairs` of ``(N, 2)`` centres on a
    grid of cells as wide as the largest reach (O(N)), sorted by ``i`` then ``j``;
    None where the fleet is too spread for a grid (more than :data:`GRID_CELLS` cells
    a disc) or a centre is not finite, for the caller's KD-tree."""
    empty = np.zeros(0, dtype=np.intp)
    cell = 2.0 * float(r.max()) if len(P) else 0.0
    if not cell > 0.0:
        return empty, empty.copy()
    rr = _w(r)
    cap = 64
    while True:
        oi, oj = np.empty(cap, dtype=np.intp), np.empty(cap, dtype=np.intp)
        count = _k().overlapping_pairs(P[:, 0], P[:, 1], rr, cell, GRID_CELLS * len(P),
                                       oi, oj)
        if count < 0:
            return None
        if count <= cap:
            break
        cap = count
    oi, oj = oi[:count], oj[:count]
    order = np.lexsort((oj, oi))
    return oi[order], oj[order]


def circle_overlaps(P: Array, r: Array, circles: Array
                    ) -> tuple[NDArray[np.intp], NDArray[np.intp]] | None:
    """The circles' part of :func:`~formation_lib.proximity.obstacle_overlaps` by a grid:
    ``(i, k)`` of disc i overlapping circle k, circle by circle, discs in order; None
    where a centre is not finite."""
    rr = _w(r)
    C = _w(np.reshape(circles, (-1, 3)))
    cap = 64
    while True:
        oi, ok = np.empty(cap, dtype=np.intp), np.empty(cap, dtype=np.intp)
        count = _k().circle_overlaps(P[:, 0], P[:, 1], rr, C, GRID_CELLS * len(P), oi, ok)
        if count < 0:
            return None
        if count <= cap:
            return oi[:count], ok[:count]
        cap = count


def avoid_commands(P: Array, outside: int, X: Array, Y: Array, VX: Array, VY: Array,
                   RAD: Array, lost: NDArray[np.bool_], v_cmd: Array, th_cmd: Array,
                   v_max: Array, *, far: float, horizon: float, margin: float,
                   clearance: float, ring: int
                   ) -> tuple[NDArray[np.int8], Array, Array] | None:
    """The controller's collision-cone pass over a fleet (its ``_avoid``; the items a
    cone may see: ``outside`` robots not of the fleet, each as large as the robot that
    sees it, the fleet's robots, then the discs, as ``X, Y, VX, VY, RAD``): per
    robot a status (0 not moving, 1 sees nothing, 2 clear, 3 deflected), the speed
    (capped at ``v_max`` where it sees something; avoid's where deflected) and the
    heading. None where the fleet is too spread for a grid of ``far``-wide cells."""
    n = len(P)
    status = np.zeros(n, dtype=np.int8)
    v_out, th_out = np.empty(n), np.empty(n)
    offsets = np.linspace(-np.pi, np.pi, ring, endpoint=False)
    if not _k().avoid_commands(_w(P), n, outside, _w(X), _w(Y), _w(VX), _w(VY), _w(RAD),
                               _w(lost, np.bool_), _w(v_cmd), _w(th_cmd), _w(v_max),
                               float(far), float(horizon), float(margin), float(clearance),
                               offsets, GRID_CELLS * len(X), status, v_out, th_out):
        return None
    return status, v_out, th_out


def safe_speeds(P: Array, outside: int, X: Array, Y: Array, VX: Array, VY: Array,
                RAD: Array, lost: NDArray[np.bool_], v: Array, *, far: float, horizon: float,
                clearance: float) -> Array | None:
    """:func:`~formation_lib.avoidance.safe_speeds` of every moving robot that sees
    something (the others keep ``v``); None where the grid does not fit."""
    out = np.empty(len(P))
    if not _k().safe_speeds(_w(P), len(P), outside, _w(X), _w(Y), _w(VX), _w(VY), _w(RAD),
                            _w(lost, np.bool_), _w(v),
                            float(far), float(horizon), float(clearance),
                            GRID_CELLS * len(X), out):
        return None
    return out
