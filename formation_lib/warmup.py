"""Compile the kernels before a run that must answer in time.

The first call of a compiled kernel on a machine compiles it (the collision cones' about
12 s; cached on disk after, a later process loads them in about a second). A host
process that did that at its first lockstep step would miss the coordinator's barrier
and be counted as hung, its robots removed. :func:`warm_kernels` runs a few steps of
tiny fleets through the real paths (:class:`formation_lib.engine.Simulation`, both
engines, both keeping laws, avoidance and an obstacle) with the kernels forced on, so
every kernel is compiled with the argument types a large fleet passes it.

Examples
--------
>>> seconds = warm_kernels(cones=False, step=False)  # (nothing asked: nothing done)
>>> seconds
0.0
"""

from __future__ import annotations

import time

import numpy as np

from . import kernels

__all__ = ["needs_warming", "warm_kernels"]

_CASE = """
name = "warm-up"
dt = 0.05
duration = 0.25
engine = "{engine}"
[defaults]
radius = 0.25
v_max = 1.0
[[robots]]
id = "a"
pose = [0.0, 0.0, 0.0]
[[robots]]
id = "b"
pose = [-1.1, 0.1, 0.0]
[[robots]]
id = "c"
pose = [-2.0, -0.1, 0.2]
[formation]
shape = "column"
spacing = 1.0
architecture = "local"
[leader]
motion = "straight"
speed = 0.5
[init]
law = "none"
[keep]
law = "{law}"
[avoidance]
enabled = {cones}
[[obstacles]]
circle = [1.2, 0.4, 0.3]
"""


def needs_warming(n: int, *, avoidance: bool) -> tuple[bool, bool]:
    """``(cones, step)``: which kernels a process stepping ``n`` robots will call
    (the cones from :data:`~formation_lib.kernels.MIN_CONES` robots with avoidance on,
    the step from :data:`~formation_lib.kernels.MIN_ROBOTS`)."""
    return (avoidance and kernels.enabled(n, kernels.MIN_CONES),
            kernels.enabled(n, kernels.MIN_ROBOTS))


def warm_kernels(*, cones: bool = True, step: bool = True) -> float:
    """Compile (or load from the disk cache) the cone kernels (``cones``) and the step's
    (``step``) in this process, now; returns the seconds it took (0 where nothing was
    asked or numba does not load)."""
    if not (cones or step) or not kernels.available():
        return 0.0
    from .engine import simulate  # (here: the engine imports the modules that use kernels)
    from .scenario import parse_scenario

    t0 = time.monotonic()
    with kernels.forced():
        for engine in ("vector", "pymunk"):
            for law in ("pursuit", "proportional"):
                if not step and (engine, law) != ("pymunk", "pursuit"):
                    continue  # (the cones: one run is every call they make)
                sc = parse_scenario(_CASE.format(engine=engine, law=law,
                                                 cones=str(cones).lower()))
                simulate(sc.setup, engine)
        if step:  # (contacts: the engine's small fleets take the dense test instead)
            P = np.zeros((3, 3))
            P[:, 0] = [0.0, 0.4, 5.0]
            kernels.overlapping_pairs(P[:, :2], np.full(3, 0.25))
    return time.monotonic() - t0
