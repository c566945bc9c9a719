"""A lockstep run over Zenoh equals the in-process pymunk engine, pose for pose."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from formation_lib.engine import simulate
from formation_lib.scenario import load_scenario

from .zfix import fleet, hub

EX = Path(__file__).resolve().parents[2] / "examples"


@pytest.mark.parametrize("name,steps,hosts", [
    ("ex1_line_init", 400, 0), ("ex3_mobile_line_dp", 300, 0),
    # Batch hosts: all robots in one (every leader at hand), and a chain dealt out over
    # two, so that every link crosses between hosts.
    ("ex1_line_init", 400, 1), ("ex3_mobile_line_dp", 300, 2)])
def test_lockstep_equals_the_engine(name: str, steps: int, hosts: int) -> None:
    sc = load_scenario(EX / f"{name}.toml")
    ref = simulate(sc.setup, "pymunk")
    fl = f"lock-{name.replace('_', '-')}-{hosts}"
    with hub() as h, fleet(h, sc, fl, hosts=hosts) as (coord, nodes, stop):
        assert coord.run(stop, steps=steps)
        got = {n.id: (n.seq, n.pose().copy()) for n in nodes}
        dropped = {n.id: dict(n.counters.dropped) for n in nodes}
    for k, rid in enumerate(ref.ids):
        seq, pose = got[rid]
        assert seq == steps
        d = np.abs(pose - ref.poses[steps, k])
        d[2] = abs(np.angle(np.exp(1j * (pose[2] - ref.poses[steps, k, 2]))))
        assert d.max() <= 1e-9, (rid, d)
    assert all(not d for d in dropped.values()), dropped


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
