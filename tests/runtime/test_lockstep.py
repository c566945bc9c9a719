"""A lockstep run over Zenoh equals the in-process pymunk engine, pose for pose."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from formation_lib.engine import simulate
from formation_lib.scenario import load_scenario
from formation_lib.spec import Event
from services import keys
from services.messages import unpack

from .zfix import fleet, hub, until

EX = Path(__file__).resolve().parents[2] / "examples"


@pytest.mark.parametrize("name,steps,hosts,relay", [
    # (ex1 robot by robot, 7 s, in the slow suite: the default suite keeps to its budget)
    pytest.param("ex1_line_init", 400, 0, False, marks=pytest.mark.slow),
    ("ex3_mobile_line_dp", 300, 0, False),
    # Batch hosts: all robots in one (every leader at hand), and a chain dealt out over
    # two, so that every link crosses between hosts.
    ("ex1_line_init", 400, 1, False), ("ex3_mobile_line_dp", 300, 2, False),
    # Leaders' poses relayed in the ticks: robots alone, and across two hosts.
    ("ex3_mobile_line_dp", 300, 0, True), ("ex3_mobile_line_dp", 300, 2, True)])
def test_lockstep_equals_the_engine(name: str, steps: int, hosts: int, relay: bool) -> None:
    sc = load_scenario(EX / f"{name}.toml")
    ref = simulate(sc.setup, "pymunk")
    fl = f"lock-{name.replace('_', '-')}-{hosts}{'-relay' if relay else ''}"
    relayed: set[str] = set()  # every robot whose pose a tick carried
    with hub() as h, fleet(h, sc, fl, hosts=hosts, relay=relay) as (coord, nodes, stop):
        sub = h.open().declare_subscriber(keys.clock(fl), lambda s: relayed.update(
            unpack(s.payload.to_bytes()).get("poses", {})))
        assert coord.run(stop, steps=steps)
        sub.undeclare()
        got = {n.id: (n.seq, n.pose().copy()) for n in nodes}
        leaders = {n.cmd.leader for n in nodes if n.cmd is not None and n.cmd.leader}
        dropped = {n.id: dict(n.counters.dropped) for n in nodes}
        runners = {getattr(n, "host", n) for n in nodes}
        remote = [tr for r in runners for tr in r.leaders.values()]
        # Relayed, no robot listens to a leader's key; else every remote leader is heard.
        assert all((tr.sub is None) == relay for tr in remote)
        # and each robot's stats say so
        vias = {r.stats(m)["leader_via"] for r in runners for m in r.members
                if m.leader is not None and m.leader not in r.index}
        assert vias == (({"tick"} if relay else {"key"}) if remote else set()), vias
        assert remote or name == "ex1_line_init"  # (its robots follow no one)
    # Relayed, the ticks carry the leaders' poses and no one else's.
    assert relayed == (leaders if relay else set()), (relayed, leaders)
    assert_equals_engine(got, ref, steps)
    assert all(not d for d in dropped.values()), dropped


def assert_equals_engine(got: dict, ref, steps: int) -> None:
    """Every robot ``got`` (its seq and pose) at step ``steps`` of the engine's ``ref``,
    to 1e-9 (m, rad)."""
    for k, rid in enumerate(ref.ids):
        seq, pose = got[rid]
        assert seq == steps
        d = np.abs(pose - ref.poses[steps, k])
        d[2] = abs(np.angle(np.exp(1j * (pose[2] - ref.poses[steps, k, 2]))))
        assert d.max() <= 1e-9, (rid, d)


def test_lockstep_paced_to_a_real_time_factor() -> None:
    import time

    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    ref = simulate(sc.setup, "vector")
    steps, rtf = 40, 4.0
    with hub() as h, fleet(h, sc, "lock-rtf", rtf=rtf) as (coord, nodes, stop):
        t0 = time.monotonic()
        assert coord.run(stop, steps=steps)
        wall = time.monotonic() - t0
        got = {n.id: n.pose().copy() for n in nodes}
    assert wall >= (steps - 1) * sc.setup.dt / rtf  # 2 s simulated at 4x: at least 0.49 s
    for k, rid in enumerate(ref.ids):
        assert np.abs(got[rid][:2] - ref.poses[steps, k, :2]).max() <= 1e-6


def test_telemetry_reports_the_formation_errors_of_the_run() -> None:
    """Every 10 steps the coordinator publishes each edge's range and angle errors and
    each robot's slot errors (docs/protocol.md); in lockstep they are those of the
    engine's poses of the step before the tick (the poses the barrier passed on)."""
    import threading

    from formation_lib.metrics import edge_errors

    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    ref = simulate(sc.setup, "pymunk")
    steps = 100
    got: list[dict] = []
    cond = threading.Condition()

    def on(sample: object) -> None:
        with cond:
            got.append(unpack(sample.payload.to_bytes()))  # type: ignore[attr-defined]
            cond.notify_all()
    with hub() as h, fleet(h, sc, "lock-tel") as (coord, nodes, stop):
        sub = h.open().declare_subscriber(keys.telemetry("lock-tel"), on)
        assert coord.run(stop, steps=steps)
        with cond:
            assert cond.wait_for(lambda: len(got) >= steps // 10, timeout=10), len(got)
        graph = coord.director.graph
        sub.undeclare()
    assert [m["step"] for m in got] == list(range(10, steps + 1, 10))
    for m in got:
        assert set(m) == {"t", "step", "version", "edges", "robots"}
        k = m["step"] - 1
        want = edge_errors(graph, list(ref.ids), ref.poses[k])
        edges = {(e["leader"], e["follower"]): (e["range_error"], e["angle_error"])
                 for e in m["edges"]}
        assert set(edges) == set(graph.edges)
        for edge, (rng, ang) in edges.items():
            np.testing.assert_allclose([rng, ang], want[edge], atol=1e-9, err_msg=str(edge))
        assert {r["id"] for r in m["robots"]} <= set(graph.ids)
        assert all(np.isfinite([r["slot_error"], r["heading_error"]]).all()
                   for r in m["robots"])


def test_robots_listen_again_when_the_ticks_stop_relaying() -> None:
    """Relayed for 100 steps, then ticks without poses (as from a coordinator started
    again without ``--relay``): each robot subscribes to its leader's key again, fetches
    the pose it missed, and the run still equals the engine."""
    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    ref = simulate(sc.setup, "pymunk")
    steps = 200
    with hub() as h, fleet(h, sc, "lock-unrelay", relay=True) as (coord, nodes, stop):
        advance = coord._advance

        def stop_relaying_at_100(t: float) -> None:
            if coord.step >= 100:
                coord.relay = False
            advance(t)
        coord._advance = stop_relaying_at_100  # type: ignore[method-assign]
        assert coord.run(stop, steps=steps)
        got = {n.id: (n.seq, n.pose().copy()) for n in nodes}
        remote = [tr for n in nodes for tr in n.leaders.values()]
        assert remote and all(tr.sub is not None for tr in remote)
        dropped = {n.id: dict(n.counters.dropped) for n in nodes}
    for k, rid in enumerate(ref.ids):
        seq, pose = got[rid]
        assert seq == steps
        np.testing.assert_allclose(pose[:2], ref.poses[steps, k, :2], rtol=0, atol=1e-9)
    assert all(not d for d in dropped.values()), dropped


def test_a_robot_removed_from_the_formation_stops_and_the_rest_equal_the_engine() -> None:
    """``remove`` takes a robot out of the formation: its followers are re-attached and it
    is sent ``idle``. Its own process stops where it was and steps on standing still, as
    the engine keeps it, and every robot equals the engine."""
    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    # R2 (led by R1, leading R3) leaves at step 60, while the line still closes up.
    sc = dataclasses.replace(sc, setup=dataclasses.replace(
        sc.setup, duration=10.0, events=(Event(t=3.0, kind="remove", args={"id": "R2"}),)))
    steps = 160
    ref = simulate(sc.setup, "pymunk")
    k2 = ref.ids.index("R2")
    moving = np.flatnonzero(ref.v[:, k2] != 0)
    assert 50 < moving[-1] < steps  # (it left within the run)
    with hub() as h, fleet(h, sc, "lock-remove") as (coord, nodes, stop):
        assert coord.run(stop, steps=steps)
        # The coordinator waits on the formation's robots alone: R2, out of it, may still
        # be taking the last tick when the run ends.
        r2 = next(n for n in nodes if n.id == "R2")
        until(lambda: r2.seq >= steps, "R2 takes the last tick")
        got = {n.id: (n.seq, n.pose().copy(), n.cmd) for n in nodes}
        assert "R2" not in coord.director.graph
        assert coord.director.graph.leader_of("R3") == "R1"
    seq, pose, cmd = got["R2"]
    assert cmd is not None and cmd.law == "idle", cmd
    assert seq == steps  # it still steps with the fleet, standing still
    assert_allclose(pose, ref.poses[moving[-1], k2], rtol=0, atol=1e-9)
    for k, rid in enumerate(ref.ids):
        seq, pose, _ = got[rid]
        assert seq == steps
        assert_allclose(pose, ref.poses[steps, k], rtol=0, atol=1e-9, err_msg=rid)


THOUSAND = """
name = "thousand"
angles = "degrees"
dt = 0.05
duration = 30.0
engine = "pymunk"
[defaults]
radius = 0.25
v_max = 1.5
[fleet]
count = 1000
layout = "grid"
area = [-100.0, -30.0, 0.0, 30.0]
spacing = 2.0
[formation]
shape = "grid"
spacing = 2.0
architecture = "global"
options = { cols = 25 }
[leader]
motion = "straight"
speed = 0.3
[init]
law = "relative"
[keep]
law = "direct"
[avoidance]
enabled = true
[[obstacles]]
circle = [-20.0, 5.0, 1.0]
[[obstacles]]
circle = [-60.0, -10.0, 1.5]
"""


@pytest.mark.slow
def test_a_thousand_robots_in_four_hosts_equal_the_engine() -> None:
    # Four hosts of 250 (the cones of each see the other hosts' robots as outside ones,
    # compiled), against the engine's one fleet of 1 000.
    from formation_lib.scenario import parse_scenario

    sc = parse_scenario(THOUSAND)
    steps = 120
    ref = simulate(sc.setup, "pymunk")
    # (A generous barrier: four hosts and the coordinator share one interpreter here, and
    # the first steps plan and add 750 ghosts a host. Equality is the point, not timing.)
    with hub() as h, fleet(h, sc, "lock-thousand", hosts=4, barrier_timeout=60.0) as (
            coord, nodes, stop):
        assert coord.run(stop, steps=steps)
        got = {n.id: (n.seq, n.pose().copy()) for n in nodes}
    assert_equals_engine(got, ref, steps)
    moved = max(float(np.hypot(*(got[rid][1][:2] - ref.poses[0, k, :2])))
                for k, rid in enumerate(ref.ids))
    assert moved > 1.0
