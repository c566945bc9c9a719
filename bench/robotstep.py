"""Inside one robot: the cost of a step (codec + law + physics) against its raw parts.

A follower keeping its slot by deviated pursuit, as a robot process steps it: decode
the leader's pose (msgspec, checked against the schema), run the law and the tracker
and step its pymunk body in Python floats (``FleetController.step1``,
``World.step1``), encode its own pose. Beside it the same law and body on one-row
arrays (the general path, ``FleetController.step``, ``World.step``). The raw parts: ``msgpack``
pack/unpack of the same map (the codec without the checks; msgspec with them is
faster), one pymunk ``Space.step`` of one body, the law alone. And the law and body step
of 50 robots in one host (one call for all), per robot.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial
from typing import Any

import msgpack
import numpy as np
import pymunk

from formation_lib.body import BodyParams, World
from formation_lib.commands import Command
from formation_lib.controller import FleetController
from formation_lib.tracking import TrackerParams
from services.messages import decode_pose, encode_pose

from .common import median_of


def _per_call(fn: Callable[[], Any], n: int) -> float:
    """µs per call of ``fn`` over ``n`` calls."""
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def run(quick: bool, repeats: int) -> dict[str, float]:
    n = 2000 if quick else 20000
    leader = encode_pose("r0", 10, 0.5, (1.0, 0.0, 0.0), 0.5, 0.0, "keep")
    obj = msgpack.unpackb(leader)
    ctrl = FleetController(1, TrackerParams(v_max=2.0), 0.05)
    ctrl.set_command(0, Command(version=1, law="follow", leader="r0", range=1.0,
                                angle=0.3, params={"init": "none", "keep": "pursuit"}),
                     np.array([0.0, 0.0, 0.0]), 0.0)
    world = World([(0.0, 0.0, 0.0)], BodyParams(radius=0.25, mass=10.0))
    vel = np.zeros((1, 2))
    ok = np.array([True])
    state = {"t": 0.0}

    def law() -> tuple[Any, Any]:
        m = decoded
        P = world.poses()
        return ctrl.step(state["t"], P, vel, np.array([[m["x"], m["y"], m["theta"]]]),
                         np.array([[m["v"], m["omega"]]]), ok)

    decoded = decode_pose(leader, expect_id="r0")

    def lane(m: dict[str, Any]) -> tuple[float, float]:
        # As a robot process steps: its float lane (Host._advance1).
        out = ctrl.step1(state["t"], world.pose1(), 0.5, (m["x"], m["y"], m["theta"], m["v"]))
        assert out is not None
        world.step1(out[0], out[1], 0.05)
        return out

    def full() -> None:
        v, w = lane(decode_pose(leader, expect_id="r0"))
        state["t"] += 0.05
        encode_pose("r1", 11, state["t"], world.pose1(), v, w, "keep")

    # A host of 50 followers (each behind the one ahead): the same law and body step, one
    # call for all - per robot.
    H = 50
    hctrl = FleetController(H, TrackerParams(v_max=2.0), 0.05)
    for i in range(H):
        hctrl.set_command(i, Command(version=1, law="follow", leader="r0", range=1.0,
                                     angle=0.3, params={"init": "none", "keep": "pursuit"}),
                          np.array([-1.0 * i, 0.0, 0.0]), 0.0)
    hworld = World([(-1.0 * i, 0.0, 0.0) for i in range(H)], BodyParams(radius=0.25, mass=10.0))
    hvel = np.zeros((H, 2))
    hok = np.ones(H, dtype=bool)

    def host() -> None:
        P = hworld.poses()
        LP = np.roll(P, 1, axis=0)
        LV = np.roll(hvel, 1, axis=0)
        v, w = hctrl.step(state["t"], P, hvel, LP, LV, hok)
        hworld.step(v, w, 0.05)
        hvel[:, 0], hvel[:, 1] = v, w

    space = pymunk.Space()
    body = pymunk.Body(10.0, 1.0)
    space.add(body, pymunk.Circle(body, 0.25))
    parts = {
        "robot step (codec + law + physics)": full,
        "decode_pose (msgspec, the schema checked)": lambda: decode_pose(leader,
                                                                         expect_id="r0"),
        "encode_pose (msgspec)": lambda: encode_pose("r1", 11, 0.5, (1.0, 0.0, 0.0), 0.5,
                                                     0.0, "keep"),
        "law + body step, floats (FleetController.step1, World.step1: a robot process)":
            lambda: lane(decoded),
        "law + tracker on arrays (FleetController.step, 1 robot)": law,
        "body step on arrays (World.step, one body alone)": lambda: world.step(
            np.array([0.5]), np.array([0.0]), 0.05),
        "raw msgpack.unpackb": lambda: msgpack.unpackb(leader),
        "raw msgpack.packb": lambda: msgpack.packb(obj),
        "raw pymunk Space.step, one body": lambda: space.step(0.0125),
    }
    out = {name: median_of(partial(_per_call, f, n), repeats)[0]
           for name, f in parts.items()}
    per_robot = median_of(lambda: _per_call(host, max(200, n // 20)), repeats)[0] / H
    rows = list(out.items())
    rows.insert(6, (f"law + body step, {H} robots in one host (per robot)", per_robot))
    return dict(rows)
