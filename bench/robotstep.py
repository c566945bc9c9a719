"""Inside one robot: the cost of a step (codec + law + physics) against its raw parts.

A follower keeping its slot by deviated pursuit, as a robot process steps it: decode
the leader's pose (msgspec, checked against the schema) into its leader feed, take
one :class:`FleetStepper` step (law, tracker and pymunk body, on the stepper's float
lane: ``FleetController.step1``, ``World.step1``), encode its own pose. Beside it the
same law and body on one-row arrays (the general path, ``FleetController.step``,
``World.step``). The raw parts: ``msgpack``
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
from formation_lib.stepper import FleetStepper, IndexedLeaders, LeaderInputs, LeaderState
from formation_lib.tracking import TrackerParams
from services.feed import LeaderFeed
from services.messages import decode_pose, encode_pose

from .common import median_of


def _per_call(fn: Callable[[], Any], n: int) -> float:
    """µs per call of ``fn`` over ``n`` calls."""
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


class _Feed:
    """The robot's leader as its host hands it to the stepper: from its feed's newest."""

    def __init__(self, feed: LeaderFeed) -> None:
        self.feed = feed

    def one(self) -> LeaderState | None:
        assert self.feed.latest is not None
        return self.feed.at(self.feed.latest[0]["seq"])

    def arrays(self, P: np.ndarray, vel: np.ndarray) -> LeaderInputs:
        lead = self.one()
        assert lead is not None
        return np.array([lead[:3]]), np.array([lead[3:]]), np.array([True])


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

    # The robot process's own path: its feed and its stepper (on the float lane).
    sctrl = FleetController(1, TrackerParams(v_max=2.0), 0.05)
    sctrl.set_command(0, Command(version=1, law="follow", leader="r0", range=1.0,
                                 angle=0.3, params={"init": "none", "keep": "pursuit"}),
                      np.array([0.0, 0.0, 0.0]), 0.0)
    stepper = FleetStepper(sctrl, World([(0.0, 0.0, 0.0)], BodyParams(radius=0.25, mass=10.0)))
    assert stepper.lone
    feed = LeaderFeed("r0", realtime=False)
    feed.take(decoded, 0.0, 0.0, 10)
    leaders = _Feed(feed)

    def lane() -> None:
        stepper.step(state["t"], leaders)

    def full() -> None:
        msg = decode_pose(leader, expect_id="r0")
        feed.poses.clear()  # (the same pose each time: not a duplicate)
        feed.take(msg, 0.0, 0.0, 10)
        stepper.step(state["t"], leaders)
        state["t"] += 0.05
        v, w = stepper.vel[0].tolist()
        encode_pose("r1", 11, state["t"], stepper.physics.pose1(), v, w, "keep")

    # A host of 50 followers (each behind the one ahead): the same law and body step, one
    # call for all - per robot.
    H = 50
    hctrl = FleetController(H, TrackerParams(v_max=2.0), 0.05)
    for i in range(H):
        hctrl.set_command(i, Command(version=1, law="follow", leader="r0", range=1.0,
                                     angle=0.3, params={"init": "none", "keep": "pursuit"}),
                          np.array([-1.0 * i, 0.0, 0.0]), 0.0)
    hworld = World([(-1.0 * i, 0.0, 0.0) for i in range(H)], BodyParams(radius=0.25, mass=10.0))
    hstepper = FleetStepper(hctrl, hworld)
    ahead = IndexedLeaders(np.arange(-1, H - 1))

    def host() -> None:
        hstepper.step(state["t"], ahead)

    space = pymunk.Space()
    body = pymunk.Body(10.0, 1.0)
    space.add(body, pymunk.Circle(body, 0.25))
    parts = {
        "robot step (codec + law + physics)": full,
        "decode_pose (msgspec, the schema checked)": lambda: decode_pose(leader,
                                                                         expect_id="r0"),
        "encode_pose (msgspec)": lambda: encode_pose("r1", 11, 0.5, (1.0, 0.0, 0.0), 0.5,
                                                     0.0, "keep"),
        "law + body step, floats (FleetStepper.step's float lane: a robot process)": lane,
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
