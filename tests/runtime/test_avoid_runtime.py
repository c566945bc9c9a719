"""Robots in separate sessions see each other (ghosts, collision cone): a head-on swap."""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import pytest

from formation_lib.engine import simulate
from formation_lib.scenario import parse_scenario
from services import keys
from services.messages import unpack

from .zfix import fleet, hub

SWAP = """
name = "swap"
dt = 0.05
duration = 40.0
[defaults]
radius = 0.25
v_max = 1.0
[[robots]]
id = "A"
pose = [-5.0, 0.0, 0.0]
[[robots]]
id = "B"
pose = [5.0, 0.0, 3.141592653589793]
[formation]
ids = ["A", "B"]
A = [[0, 1], [0, 0]]
D = [[0, 10.0], [0, 0]]
Gamma = [[0, 0.0], [0, 0]]
anchor = [5.0, 0.0, 0.0]
[init]
law = "lnf"
[avoidance]
enabled = true
horizon = 3.0
"""


@pytest.mark.parametrize("hosts", [0, 1])
def test_head_on_swap_over_zenoh_keeps_clear_and_matches_the_engine(hosts: int) -> None:
    # hosts=1: both robots in one host, each other's neighbours from the host's own state.
    sc = parse_scenario(SWAP)
    steps = 500
    ref = simulate(sc.setup, "pymunk")
    poses: dict[str, dict[int, tuple[float, float]]] = {"A": {}, "B": {}}
    with hub() as h, fleet(h, sc, f"swap{hosts}", hosts=hosts) as (coord, nodes, stop):
        w = h.open()

        def on_pose(s: Any) -> None:
            m = unpack(s.payload.to_bytes())
            poses[m["id"]][m["seq"]] = (m["x"], m["y"])

        sub = w.declare_subscriber(keys.all_poses(f"swap{hosts}"), on_pose)
        assert coord.run(stop, steps=steps)
        final = {n.id: n.pose().copy() for n in nodes}
        sub.undeclare()
    common = sorted(set(poses["A"]) & set(poses["B"]))
    gap = min(np.hypot(*(np.subtract(poses["A"][k], poses["B"][k]))) for k in common)
    assert gap >= 0.5  # never closer than r_A + r_B
    for k, rid in enumerate(ref.ids):
        assert np.abs(final[rid][:2] - ref.poses[steps, k, :2]).max() <= 1e-9
    assert threading.active_count() < 50
