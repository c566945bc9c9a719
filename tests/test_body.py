"""pymunk robot bodies: exact kinematic mode, tank drive limits, contacts, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from formation_lib import ParameterError, unicycle_step, wrap
from formation_lib.body import BodyParams, World


def _drive(world: World, steps: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = len(world.bodies)
    for _ in range(steps):
        world.step(rng.uniform(0, 1, n), rng.uniform(-1, 1, n), 0.05)
    return world.poses()


def test_kinematic_mode_lands_on_the_exact_arc() -> None:
    rng = np.random.default_rng(1)
    P = np.column_stack([rng.uniform(-10, 10, (6, 2)), rng.uniform(-3, 3, 6)])
    world = World(P, mode="kinematic", substeps=4)
    Q = P.copy()
    for _ in range(400):
        v, w = rng.uniform(0, 1.5, 6), rng.uniform(-2, 2, 6)
        world.step(v, w, 0.05)
        Q = unicycle_step(Q, v, w, 0.05)
    got = world.poses()
    assert_allclose(got[:, :2], Q[:, :2], atol=1e-11)
    assert_allclose(wrap(got[:, 2] - Q[:, 2]), 0.0, atol=1e-11)


@pytest.mark.parametrize("mode", ["kinematic", "dynamic"])
def test_same_inputs_give_bit_identical_states(mode: str) -> None:
    P = [[0.0, 0.0, 0.0], [1.0, 0.2, 3.0], [0.5, 1.0, -1.0]]
    a = _drive(World(P, mode=mode, circles=[[2.0, 2.0, 0.5]]), 300)
    b = _drive(World(P, mode=mode, circles=[[2.0, 2.0, 0.5]]), 300)
    assert np.array_equal(a, b)


def test_dynamic_drive_is_acceleration_limited_and_does_not_slip() -> None:
    bp = BodyParams(radius=0.25, mass=10.0, a_max=2.0)
    world = World([[0.0, 0.0, 0.0]], bp, mode="dynamic", substeps=4)
    speeds = []
    for _ in range(20):
        world.step([1.0], [0.0], 0.05)
        speeds.append(world.velocities()[0, 0])
    # dv/dt <= a_max: after 0.25 s at most 0.5 m/s; it reaches 1 m/s after 0.5 s.
    assert speeds[4] <= 2.0 * 0.25 + 1e-9
    assert_allclose(speeds[-1], 1.0, atol=1e-6)
    # Turning at speed: the velocity stays along the heading (no lateral slip).
    for _ in range(40):
        world.step([1.0], [1.0], 0.05)
    b = world.bodies[0]
    lateral = -b.velocity.x * math.sin(b.angle) + b.velocity.y * math.cos(b.angle)
    assert abs(lateral) < 0.05 * abs(world.velocities()[0, 0])


@pytest.mark.parametrize("mode", ["kinematic", "dynamic"])
def test_contacts_are_counted(mode: str) -> None:
    # Two robots driven head-on, a third into a wall segment.
    world = World([[0.0, 0.0, 0.0], [3.0, 0.0, math.pi], [0.0, 5.0, math.pi / 2]], mode=mode,
                  segments=[[-2.0, 6.0, 2.0, 6.0, 0.05]])
    for _ in range(80):
        world.step([1.0, 1.0, 1.0], [0.0, 0.0, 0.0], 0.05)
    assert world.contact_pairs.get(("robot0", "robot1")) == 1
    assert world.contact_pairs.get(("robot2", "segment0")) == 1
    assert world.contacts == 2
    if mode == "dynamic":  # real contacts stop them apart
        P = world.poses()
        assert np.hypot(*(P[0, :2] - P[1, :2])) >= 0.5 - 0.02
        assert P[2, 1] <= 6.0 - 0.05 - 0.25 + 0.02


def test_bad_parameters_are_rejected() -> None:
    with pytest.raises(ParameterError, match="mode"):
        World([[0.0, 0.0, 0.0]], mode="ghost")
    with pytest.raises(ParameterError, match="radius"):
        BodyParams(radius=0.0)
    with pytest.raises(ParameterError, match="finite"):
        World([[np.nan, 0.0, 0.0]])


def _crowd(seed: int, mode: str) -> tuple[World, np.random.Generator]:
    rng = np.random.default_rng(seed)
    n = 40
    P = np.column_stack([rng.uniform(-6, 6, (n, 2)), rng.uniform(-3, 3, n)])
    return World(P, mode=mode, circles=[[0.0, 0.0, 1.0], [3.0, -2.0, 0.5]],
                 segments=[[-5.0, 5.0, 5.0, 5.0, 0.1]]), rng


@pytest.mark.parametrize("mode", ["kinematic", "dynamic"])
def test_many_bodies_read_and_driven_in_one_call_equal_body_by_body(
        mode: str, monkeypatch: pytest.MonkeyPatch) -> None:
    # pymunk's batch API (one call for every body) and body-by-body attribute access
    # must give the same bits, through ghosts coming and going and a robot added;
    # pymunk documents the batch API as experimental.
    import formation_lib.body as body

    if body._batch is None:
        pytest.skip("this pymunk has no batch layouts")

    def run() -> tuple[np.ndarray, int]:
        world, rng = _crowd(3, mode)
        out = []
        for k in range(120):
            n = len(world.bodies)
            world.step(rng.uniform(0, 1.2, n), rng.uniform(-1.5, 1.5, n), 0.05)
            if k == 20:
                world.set_ghosts({"g1": (1.0, 1.0, 0.0, 0.3), "g2": (-2.0, 0.5, 1.0, 0.3)})
            if k == 50:
                world.set_ghosts({"g2": (-2.0, 0.6, 1.0, 0.3)})
            if k == 60:
                world.add_robot([0.5, -1.0, 0.3])
            out.append(world.poses())
        return np.concatenate(out), world.contacts

    batched, hits = run()
    monkeypatch.setattr(body, "_MANY", 10**9)
    one_by_one, hits1 = run()
    np.testing.assert_array_equal(batched, one_by_one)
    assert hits == hits1 > 0  # they met, so the ghosts and obstacles took part


def test_a_spatial_hash_finds_the_same_contacts_as_the_tree(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # A large crowd's space switches its broad phase to a spatial hash: in kinematic
    # mode (sensors: contacts do not push) poses and contacts must not change.
    import formation_lib.body as body

    def run(hash_from: int) -> tuple[np.ndarray, int, dict]:
        monkeypatch.setattr(body, "_HASH", hash_from)
        world, rng = _crowd(5, "kinematic")
        assert (world._hashed_for > 0) == (hash_from <= len(world.bodies))
        for _ in range(100):
            n = len(world.bodies)
            world.step(rng.uniform(0, 1.2, n), rng.uniform(-1.5, 1.5, n), 0.05)
        world.add_robot([0.0, 3.0, 0.0])  # one more, after the hash was sized
        for _ in range(50):
            n = len(world.bodies)
            world.step(rng.uniform(0, 1.2, n), rng.uniform(-1.5, 1.5, n), 0.05)
        return world.poses(), world.contacts, world.contact_pairs

    hashed = run(10)
    tree = run(10**9)
    np.testing.assert_array_equal(hashed[0], tree[0])
    assert hashed[1] == tree[1] > 0 and hashed[2] == tree[2]


def test_a_lone_world_steps_in_floats_and_only_while_it_is_alone() -> None:
    # A robot process's world: one kinematic body, nothing else. Its float step lands
    # on the exact arc, as step() does; ghosts make it not alone (and step1 says why),
    # and once they leave it is alone again (their shapes forgotten, not kept).
    w = World([[0.0, 0.0, 3.0]])
    assert w.lone
    w.step1(1.0, 0.8, 0.5)
    assert_allclose(w.pose1(), unicycle_step(np.array([0.0, 0.0, 3.0]), 1.0, 0.8, 0.5),
                    atol=1e-12)
    assert -math.pi < w.pose1()[2] <= math.pi
    w.set_ghosts({"g": (3.0, 0.0, 0.0, 0.25)})
    assert not w.lone
    with pytest.raises(ParameterError, match="1 robots and 1 other shapes"):
        w.step1(1.0, 0.0, 0.1)
    w.set_ghosts({})
    assert w.lone and len(w._names) == 1
    for world in (World([[0.0, 0.0, 0.0]], mode="dynamic"), World([[0, 0, 0], [2, 0, 0]]),
                  World([[0.0, 0.0, 0.0]], circles=[[5.0, 0.0, 1.0]])):
        assert not world.lone
        with pytest.raises(ParameterError, match="step1 drives one robot alone"):
            world.step1(1.0, 0.0, 0.1)
