"""A robot process's float lane (``Host.lone``: one robot, no collision cone, its body
alone) gives the same bits as the general array path it stands in for, over random
commands and leader motions - a leader that stops, goes missing and comes back
included, where the lane hands the step over to the general path."""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_lib.commands import Command
from formation_lib.spec import RobotSpec
from formation_lib.tracking import TrackerParams
from services.robot import Host, Leader

from .zfix import Hub, hub

DT = 0.05


@contextmanager
def two_hosts(h: Hub, pose: tuple[float, float, float], a_max: float | None
              ) -> Iterator[tuple[Host, Host]]:
    """The same robot twice (two fleets): one on the float lane, one made to take the
    general path."""
    spec = RobotSpec(id="f", pose=pose, tracker=TrackerParams(v_max=1.5, a_max=a_max))
    fast, slow = Host(h.open(), "lone-a", [spec]), Host(h.open(), "lone-b", [spec])
    try:
        assert fast.lone and slow.lone
        slow.lone = False
        yield fast, slow
    finally:
        fast.close()
        slow.close()


commands = st.one_of(
    st.builds(lambda rng, ang, keep, init: Command(
        version=1, law="follow", leader="L", range=rng, angle=ang,
        params={"keep": keep, "init": init}),
        st.floats(0.5, 3.0), st.floats(-1.2, 1.2), st.sampled_from(["pursuit", "proportional"]),
        st.sampled_from(["none", "direct", "relative"])),
    st.builds(lambda sp, hd: Command(version=1, law="path",
                                     params={"motion": "straight", "speed": sp, "heading": hd}),
              st.floats(0.0, 1.2), st.floats(-3.0, 3.0)),
    st.builds(lambda sp, r: Command(version=1, law="path",
                                    params={"motion": "circle", "speed": sp, "radius": r}),
              st.floats(0.1, 1.0), st.floats(1.0, 6.0)),
    st.just(Command(version=1, law="hold")),
    st.just(Command(version=1, law="idle")),
)


@settings(max_examples=25, deadline=None)
@given(cmd=commands, pose=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3.1, 3.1)),
       a_max=st.sampled_from([None, 2.0]),
       speeds=st.lists(st.sampled_from([0.0, 0.4, 0.8, 1.0]), min_size=4, max_size=4),
       gone=st.sets(st.integers(0, 79), max_size=12))
def test_the_float_lane_gives_the_general_paths_bits(cmd, pose, a_max, speeds, gone) -> None:  # type: ignore[no-untyped-def]
    lanes = {True: 0, False: 0}
    with hub() as h, two_hosts(h, pose, a_max) as (fast, slow):
        lane = fast._advance1

        def counted(lead):  # type: ignore[no-untyped-def]
            took = lane(lead)
            lanes[took] += 1
            return took
        fast._advance1 = counted  # type: ignore[method-assign]
        for host in (fast, slow):
            host.ctrl.set_command(0, cmd, np.array(pose), 0.0)
            if cmd.law == "follow":
                host.members[0].leader = "L"
                host.leaders["L"] = Leader("L", None)
        x, y, th = pose[0] + 2.0, pose[1], 0.3
        for k in range(80):
            # The leader drives in quarters of the run at these speeds, turning gently;
            # in the steps of `gone` its pose is missing.
            v = speeds[k // 20]
            om = 0.2 * math.sin(0.1 * k)
            msg = {"x": x, "y": y, "theta": th, "v": v, "omega": om, "seq": k}
            for host in (fast, slow):
                host.t = k * DT
                if "L" in host.leaders and k not in gone:
                    host.leaders["L"].poses[k] = msg
                host._step(None, k, None)
            assert fast.world.pose1() == tuple(slow.world.poses()[0].tolist()), k
            assert fast.vel.tolist() == slow.vel.tolist(), k
            assert fast.ctrl.modes == slow.ctrl.modes, k
            x, y = x + v * DT * math.cos(th), y + v * DT * math.sin(th)
            th += om * DT
    assert lanes[True] + lanes[False] == 80
    if cmd.law != "follow":
        assert lanes[True] == 80  # (hold, idle, straight and circular paths: always)
    elif cmd.params["init"] == "none" and speeds[0] > 0 and 0 not in gone:
        assert lanes[True] > 0
