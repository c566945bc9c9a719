"""The compiled kernels (formation_lib.kernels) against the numpy path they replace:
the same numbers, each kernel alone and in a whole engine run."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_lib import kernels
from formation_lib.angles import wrap
from formation_lib.kinematics import unicycle_step
from formation_lib.proportional import proportional_angle
from formation_lib.proximity import overlapping_pairs
from formation_lib.pursuit import deviated_pursuit
from formation_lib.tracking import track_arrays

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from formation_lib.avoidance import AvoidanceParams, NeighbourTable
    from formation_lib.commands import LawConfig
    from formation_lib.engine import Setup

    Array = NDArray[np.float64]

pytestmark = pytest.mark.skipif(not kernels.available(), reason="numba does not load here")

# Relative to max(1, |value|): where a law divides by a small cosine its numbers reach
# thousands, and a compiled cos on another CPU (FMA, its own libm) differs in the last bits.
TOL = 1e-12
N = kernels.MIN_ROBOTS + 5  # (past the threshold: the functions take the kernels)
CROWD = 400  # robots of the cone tests (they call the kernels whatever the size)

seeds = st.integers(0, 2**32 - 1)


def both(fn: Callable[..., Any], *args: Any, **kw: Any) -> tuple[Any, Any]:
    """fn's result with the kernels and without."""
    with kernels.use(True):
        fast = fn(*args, **kw)
    with kernels.use(False):
        plain = fn(*args, **kw)
    return fast, plain


def close(a: Any, b: Any) -> None:
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    assert np.array_equal(np.isnan(a), np.isnan(b))
    ok = ~np.isnan(a)
    err = np.abs(a[ok] - b[ok]) / np.maximum(1.0, np.abs(b[ok]))
    assert np.max(err, initial=0.0) <= TOL


def poses(rng: np.random.Generator, n: int, scale: float = 50.0) -> np.ndarray:
    P = np.column_stack([rng.uniform(-scale, scale, (n, 2)), rng.uniform(-4, 4, n)])
    return P


@settings(max_examples=15, deadline=None)
@given(seeds)
def test_unicycle_matches_numpy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    P = poses(rng, N)
    v = rng.uniform(-1, 3, N)
    w = rng.choice([0.0, 1e-4, 0.3, -2.0, 25.0], N) * rng.uniform(0.5, 1.5, N)
    for dt in (0.01, 0.05, 0.5):
        fast, plain = both(unicycle_step, P, v, w, dt)
        close(fast, plain)
        assert np.all((fast[:, 2] > -math.pi) & (fast[:, 2] <= math.pi))


@settings(max_examples=15, deadline=None)
@given(seeds)
def test_keeping_laws_match_numpy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    F, L = poses(rng, N), poses(rng, N)
    lv = rng.uniform(0, 2, N)
    c0 = rng.uniform(-1.4, 1.4, N)
    ks, sd = rng.uniform(0, 1, N), rng.uniform(0.5, 5, N)
    fast, plain = both(deviated_pursuit, F, L, lv, c0=c0, k_s=ks, s_des=sd, cos_c0=np.cos(c0))
    close(fast, plain)
    K, turn = rng.uniform(1, 2, N), rng.uniform(-0.5, 0.5, N)
    fast, plain = both(proportional_angle, F, L, lv, K=K, k_s=ks, s_des=sd, turn=turn)
    close(fast, plain)


@settings(max_examples=15, deadline=None)
@given(seeds, st.booleans())
def test_tracker_matches_numpy(seed: int, limit: bool) -> None:
    rng = np.random.default_rng(seed)
    th = rng.uniform(-4, 4, N)
    v_cmd = rng.uniform(-3, 5, N)
    th_cmd = rng.uniform(-7, 7, N)
    v_cmd[rng.random(N) < 0.05] = np.nan  # no command: brake, hold the heading
    th_cmd[rng.random(N) < 0.05] = np.inf
    kw: dict[str, Any] = dict(v_max=rng.uniform(0.2, 3, N), omega_max=rng.uniform(0.3, 4, N),
              k_theta=rng.uniform(0.5, 5, N), omega_ff=rng.uniform(-1, 1, N),
              v_reverse=rng.choice([0.0, 0.5], N))
    if limit:
        kw.update(a_max=rng.choice([np.inf, 1.0], N), v_prev=rng.uniform(0, 2, N), dt=0.05)
    fast, plain = both(track_arrays, th, v_cmd, th_cmd, **kw)
    close(fast[0], plain[0])
    close(fast[1], plain[1])


@settings(max_examples=15, deadline=None)
@given(seeds)
def test_feed_forward_matches_numpy(seed: int) -> None:
    kernels.enabled(N)  # (loads them)
    rng = np.random.default_rng(seed)
    ok = rng.random(N) < 0.7
    th, prev, w_ff = rng.uniform(-4, 4, N), rng.uniform(-4, 4, N), rng.uniform(-1, 1, N)
    close(kernels.feed_forward(ok, th, prev, 0.05, w_ff),
          np.where(ok, wrap(th - prev) / 0.05, 0.0) + w_ff)


@settings(max_examples=15, deadline=None)
@given(seeds, st.sampled_from([0.3, 1.0, 3.0]))
def test_contact_grid_finds_the_pairs_the_tree_finds(seed: int, density: float) -> None:
    rng = np.random.default_rng(seed)
    P = rng.uniform(0, math.sqrt(N / density), (N, 2))
    r = rng.uniform(0.1, 0.3, N)
    fast, plain = both(overlapping_pairs, P, r)
    assert fast[0].tolist() == plain[0].tolist() and fast[1].tolist() == plain[1].tolist()


@settings(max_examples=10, deadline=None)
@given(seeds)
def test_circle_contacts_by_grid_are_the_plain_ones(seed: int) -> None:
    from formation_lib.proximity import obstacle_overlaps

    rng = np.random.default_rng(seed)
    side = math.sqrt(N)
    P = rng.uniform(0, side, (N, 2))
    r = rng.uniform(0.1, 0.3, N)
    circles = np.column_stack([rng.uniform(-5, side + 5, (30, 2)),
                               rng.choice([0.2, 1.0, 8.0], 30)])
    segments = np.array([[0.0, 0.0, side, side, 0.2]])
    fast, plain = both(obstacle_overlaps, P, r, circles, segments)
    assert fast == plain and len(fast) > 30


def test_contact_grid_gives_way_to_the_tree_where_it_would_be_too_large() -> None:
    rng = np.random.default_rng(3)
    P = rng.uniform(0, 30, (N, 2))
    P[0] = (1e6, 1e6)  # a grid of cells 0.6 m wide over a km square: the tree's job
    r = np.full(N, 0.3)
    fast, plain = both(overlapping_pairs, P, r)
    assert fast[0].tolist() == plain[0].tolist() and len(fast[0]) > 0
    assert kernels.overlapping_pairs(P, r) is None


def chain(n: int, laws: LawConfig) -> Setup:
    """A local column of n, each robot 1 m behind the one before, scattered 0.1 m."""
    from formation_lib.engine import RobotSpec, Setup
    from formation_lib.graph import FormationGraph
    from formation_lib.tracking import TrackerParams

    ids = [f"r{k}" for k in range(n)]
    g = FormationGraph(ids, {(a, b): (1.0, 0.0) for a, b in zip(ids[:-1], ids[1:], strict=True)})
    rng = np.random.default_rng(0)
    robots = tuple(RobotSpec(id=r, pose=(-k + rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1),
                                         0.0), tracker=TrackerParams(v_max=2.0, a_max=1.0))
                   for k, r in enumerate(ids))
    return Setup(robots=robots, graph=g, laws=laws, dt=0.05, duration=1e9)


@pytest.mark.parametrize("keep, motion", [
    ("pursuit", {"motion": "straight", "speed": 0.5, "heading": 0.0}),
    ("pursuit", {"motion": "circle", "speed": 0.5, "radius": 5000.0}),
    ("proportional", {"motion": "circle", "speed": 0.5, "radius": 5000.0}),
])
def test_an_engine_run_with_kernels_is_the_numpy_run(keep: str, motion: dict) -> None:
    from formation_lib.commands import LawConfig
    from formation_lib.engine import Simulation

    s = chain(N, LawConfig(keep=keep, motion=motion, init="none"))
    runs = []
    for on in (True, False):
        with kernels.use(on):
            sim = Simulation(s, "vector", record=False)
            for _ in range(60):
                sim.step()
            runs.append((sim.poses().copy(), sim.vel.copy(), sim.result().contacts))
    close(runs[0][0], runs[1][0])
    close(runs[0][1], runs[1][1])
    assert runs[0][2] == runs[1][2]
    assert np.abs(runs[0][1][:, 1]).max() > 0  # (it turned)


def test_small_fleets_and_the_switch_keep_numpy() -> None:
    assert not kernels.enabled(kernels.MIN_ROBOTS - 1)
    with kernels.use(False):
        assert not kernels.enabled(10**6) and not kernels.available()
    assert kernels.enabled(10**6)


def test_forced_takes_the_kernels_at_any_size_in_its_thread_only() -> None:
    import threading

    seen: list[bool] = []
    with kernels.forced():
        assert kernels.enabled(1) and kernels.enabled(1, kernels.MIN_CONES)
        other = threading.Thread(target=lambda: seen.append(kernels.enabled(1)))
        other.start()
        other.join()
        with kernels.use(False):
            assert not kernels.enabled(1)
    assert seen == [False] and not kernels.enabled(1)


def test_what_a_process_warms() -> None:
    from formation_lib.warmup import needs_warming, warm_kernels

    assert needs_warming(kernels.MIN_CONES - 1, avoidance=True) == (False, False)
    assert needs_warming(kernels.MIN_CONES, avoidance=True) == (True, False)
    assert needs_warming(kernels.MIN_CONES, avoidance=False) == (False, False)
    assert needs_warming(kernels.MIN_ROBOTS, avoidance=False) == (False, True)
    assert warm_kernels(cones=False, step=False) == 0.0


WARM_THEN_RUN = """
import json, sys
from formation_lib import kernels
from formation_lib.engine import simulate
from formation_lib.scenario import parse_scenario
from formation_lib.warmup import warm_kernels
warm_kernels()
before = kernels.compiled_signatures()
for text, engine in json.loads(sys.argv[1]):
    simulate(parse_scenario(text).setup, engine)
print(json.dumps([before, kernels.compiled_signatures()]))
"""

BIG = """
name = "big"
dt = 0.05
duration = {duration}
engine = "{engine}"
[defaults]
radius = 0.25
v_max = 1.5
[fleet]
count = {n}
layout = "grid"
area = [-100.0, -40.0, 0.0, 40.0]
spacing = 2.0
[formation]
spacing = 2.0
architecture = "{arch}"
{shape}
[leader]
motion = "straight"
speed = 0.3
[init]
law = "relative"
[keep]
law = "{law}"
[avoidance]
enabled = {cones}
[[obstacles]]
circle = [-20.0, 5.0, 1.0]
"""


GRID = 'shape = "grid"\noptions = { cols = 25 }'


@pytest.mark.slow
def test_a_warmed_process_compiles_nothing_more_on_large_runs() -> None:
    # What a host relies on: after the warm-up its first large step compiles nothing
    # (a compile there, ~20 s cold, would miss the coordinator's barrier).
    import json
    import subprocess
    import sys

    runs = [(BIG.format(duration=1.0, engine="pymunk", n=300, arch="global", law="direct",
                        cones="true", shape=GRID), "pymunk"),
            (BIG.format(duration=0.5, engine="vector", n=kernels.MIN_ROBOTS + 2,
                        arch="global", law="pursuit", cones="false",
                        shape='shape = "column"'), "vector"),
            (BIG.format(duration=0.5, engine="vector", n=kernels.MIN_ROBOTS + 2,
                        arch="local", law="proportional", cones="false",
                        shape='shape = "column"'), "vector")]
    out = subprocess.run([sys.executable, "-c", WARM_THEN_RUN, json.dumps(runs)],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    before, after = json.loads(out.stdout.strip().splitlines()[-1])
    public = [k for k in kernels.__all__ if k in before]
    assert public and all(before[k] >= 1 for k in public), before
    assert after == before


def field(seed: int, n: int = CROWD, outside: int = 0
          ) -> tuple[Array, Array, Array, AvoidanceParams, NeighbourTable, Array, Array]:
    """A crowd of n robots on a square (0.6 a square metre) among discs, moving at
    random, with ``outside`` robots of other processes among them: the neighbour table
    both paths read, and the commands."""
    from formation_lib.avoidance import AvoidanceParams
    from formation_lib.controller import LOST, MODES
    from formation_lib.stepper import Outside, neighbour_table

    rng = np.random.default_rng(seed)
    side = math.sqrt((n + outside) / 0.6)
    P = np.column_stack([rng.uniform(0, side, (n, 2)), rng.uniform(-math.pi, math.pi, n)])
    v_prev = rng.uniform(0, 1.5, n) * (rng.random(n) < 0.8)
    radius = rng.choice([0.2, 0.25, 0.3], n)
    v_max = np.full(n, 1.5)
    modes = np.where(rng.random(n) < 0.05, LOST, MODES.index("keep"))
    discs = np.column_stack([rng.uniform(0, side, (20, 2)), rng.uniform(0.3, 2.0, 20)])
    others = Outside(np.column_stack([rng.uniform(0, side, (outside, 2)),
                                      rng.uniform(-math.pi, math.pi, outside)]),
                     rng.uniform(0, 1.5, outside))
    prm = AvoidanceParams()
    with kernels.use(True), kernels.forced():  # (a table with its field at any size)
        table = neighbour_table(P, v_prev, radius, v_max, modes, prm, discs, others)
    v_cmd = rng.uniform(0, 2.0, n) * (rng.random(n) < 0.9)
    th_cmd = rng.uniform(-math.pi, math.pi, n)
    return P, radius, v_max, prm, table, v_cmd, th_cmd


sizes = st.sampled_from([(CROWD, 0), (60, 0), (200, 80), (16, 5)])


@settings(max_examples=8, deadline=None)
@given(seeds, sizes)
def test_cone_pass_matches_clear_commands_and_avoid(seed: int, size: tuple[int, int]) -> None:
    from formation_lib.avoidance import avoid, clear_commands

    P, radius, v_max, prm, table, v_cmd, th_cmd = field(seed, *size)
    assert table.field is not None
    out = kernels.avoid_commands(
        *table.field.arrays(), v_cmd, th_cmd, v_max, far=table.field.far, horizon=prm.horizon,
        margin=prm.margin, clearance=prm.clearance, ring=prm.ring)
    assert out is not None
    status, v_out, th_out = out
    # The numpy path, as FleetController._avoid runs it.
    moving = np.flatnonzero(v_cmd > 0)
    near, nbs, lonely = table.gather(moving)
    assert sorted(np.flatnonzero(status == 1).tolist()) == sorted(lonely)
    assert np.flatnonzero(status >= 2).tolist() == near.tolist()
    vc = np.minimum(v_cmd[near], v_max[near])
    clear = clear_commands(P[near], vc, th_cmd[near], radius[near], nbs, prm)
    assert (status[near] == 2).tolist() == clear.tolist()
    if size[0] == CROWD:
        assert 0 < (~clear).sum() < len(near)  # (both kinds met)
    close(v_out[near[clear]], vc[clear])
    for r in np.flatnonzero(~clear).tolist():
        i = int(near[r])
        nb = table[i]
        assert nb is not None
        v_i, th_i, hit = avoid(P[i], float(vc[r]), float(th_cmd[i]), float(radius[i]),
                               obstacles=nb.centres, obstacle_radii=nb.radii,
                               obstacle_vel=nb.velocities, params=prm)
        assert hit
        close(v_out[i], v_i)
        close(th_out[i], th_i)


@settings(max_examples=12, deadline=None)
@given(seeds, sizes)
def test_safe_speed_pass_matches_safe_speeds(seed: int, size: tuple[int, int]) -> None:
    from formation_lib.avoidance import safe_speeds

    P, radius, v_max, prm, table, v_cmd, _ = field(seed, *size)
    v = np.minimum(v_cmd, v_max)
    assert table.field is not None
    fast = kernels.safe_speeds(*table.field.arrays(), v, far=table.field.far,
                               horizon=prm.brake_horizon, clearance=prm.clearance)
    plain = v.copy()
    near, nbs, _ = table.gather(np.flatnonzero(v > 0))
    plain[near] = safe_speeds(P[near], v[near], radius[near], nbs, prm)
    close(fast, plain)
    if size[0] == CROWD:
        assert (fast < v).any()  # (some slowed)


def test_an_engine_run_with_avoidance_is_the_numpy_run() -> None:
    from bench.engines import field_setup  # (columns among rows of discs, cones on)
    from formation_lib.engine import Simulation

    runs = []
    for on in (True, False):
        # (forced: every kernel of the step, the law's too, at a crowd's size)
        with kernels.use(on), (kernels.forced() if on else contextlib.nullcontext()):
            sim = Simulation(field_setup(CROWD, True), "vector", record=False)
            deflected = 0
            for _ in range(20):
                sim.step()
                deflected += int(sim.ctrl.avoided.sum())
            runs.append((sim.poses().copy(), sim.vel.copy(), deflected))
    close(runs[0][0], runs[1][0])
    close(runs[0][1], runs[1][1])
    assert runs[0][2] == runs[1][2] > 0
