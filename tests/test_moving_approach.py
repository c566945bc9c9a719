"""A follower forming up behind a moving leader (the relative approach, the controller's
direct approach to its slot): it starts the short way from rest, does not drive off the
wrong way while it turns, and plans again as soon as a leader that raced slows down."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_lib import TrackerParams, unicycle_step
from formation_lib.approach import slot_error
from formation_lib.commands import Command
from formation_lib.controller import FleetController

TRK = TrackerParams(v_max=1.5, omega_max=2.0)
DT = 0.05
RANGE = 2.0


def _approach(start: tuple[float, float, float], leader_v: list[float], t_end: float,
              leader: tuple[float, float, float] = (0.0, 0.0, 0.0)
              ) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """One follower (init relative, keep direct) behind a leader driving straight, its
    speed ``leader_v[k]`` at step k (the last one after): the follower's slot errors,
    its poses and its approach gain ``m``, step by step."""
    ctrl = FleetController(1, TRK, DT)
    P = np.array([start], dtype=float)
    ctrl.set_command(0, Command(version=1, law="follow", leader="L", range=RANGE, angle=0.0,
                                params={"init": "relative", "keep": "direct"}), P[0], 0.0)
    L = np.array([leader], dtype=float)
    V = np.zeros((1, 2))
    errs, m, poses = [], [], []
    for k in range(int(round(t_end / DT))):
        lv = leader_v[min(k, len(leader_v) - 1)]
        errs.append(float(slot_error(P[0], L[0], range_=RANGE, angle=0.0)))
        poses.append(P[0].copy())
        v, w = ctrl.step(k * DT, P, V, L, np.array([[lv, 0.0]]), np.array([True]))
        m.append(float(ctrl.m[0]))
        P = unicycle_step(P, v, w, DT)
        L = unicycle_step(L, np.array([lv]), np.array([0.0]), DT)
        V = np.column_stack([v, w])
    return np.array(errs), np.array(poses), m


@pytest.mark.parametrize("heading", [math.pi, 0.5 * math.pi, -2.5])
def test_a_follower_at_rest_facing_away_turns_before_it_drives(heading: float) -> None:
    # 6 m behind its slot (which drives on along +x), facing away from it. The tracker
    # drives a robot along the heading it has: told to go the other way at speed, it
    # drove off backwards at up to 1 m/s while it turned. The approach asks for the part
    # of its velocity along that heading (none while it faces away): it never gets
    # behind where it started, and arrives.
    errs, poses, _ = _approach((-8.0, 0.0, heading), [0.4], 30.0)
    assert poses[:, 0].min() >= -8.0 - 1e-9
    assert errs[-1] <= 0.05


def test_a_follower_behind_a_racing_leader_plans_again_when_it_slows() -> None:
    # The leader races at 1.4 m/s (the follower's plan is left 0.1 m/s to close with, a
    # tiny m) and slows to 0.4 m/s at 3 s: the follower plans again within the step, not
    # after the 5 s re-plan period, with the room it now has.
    slow = round(3.0 / DT)
    errs, _, m = _approach((-12.0, 3.0, 0.0), [1.4] * slow + [0.4], 8.0)
    before = m[slow - 1]
    assert m[slow] >= 5 * before, (before, m[slow])
    assert errs[-1] < errs[slow] - 3.0  # closing at once
