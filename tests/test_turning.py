"""Turning formations hold their slots: behind a leader on a circle the keeping laws hold
the bearing they were given (with the leader's turn rate fed forward), not the bearing
``Gamma - asin(D cos Gamma / R)`` deviated pursuit alone settles at."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_lib.engine import simulate
from formation_lib.metrics import edge_errors
from formation_lib.pursuit import turn_offset
from formation_lib.scenario import parse_scenario
from formation_lib.xp import SCALAR, VECTOR


def _circle(keep: str, n: int, radius: float, speed: float, shape: str = "column",
            angle: float | None = None, duration: float = 240.0, architecture: str = "local",
            last: float = 40.0, side: float = 0.0) -> tuple[float, float]:
    """Worst angle error (deg) and range error (m) over the ``last`` s of a formation
    of ``n`` robots, 2 m apart, behind a leader on a circle, the followers starting
    ``side`` m to the left of their slots."""
    options = "" if angle is None else f"options = {{ angle = {angle} }}\n"
    robots = "".join(f'[[robots]]\nid = "R{k + 1}"\n'
                     f'pose = [{-2.0 * k}, {side if k else 0.0}, 0.0]\n' for k in range(n))
    text = f'''name = "turn"
angles = "degrees"
dt = 0.05
duration = {duration}
[defaults]
radius = 0.25
v_max = 1.5
omega_max = 2.0
{robots}
[formation]
shape = "{shape}"
spacing = 2.0
architecture = "{architecture}"
{options}
[leader]
motion = "circle"
speed = {speed}
radius = {radius}
[init]
law = "relative"
[keep]
law = "{keep}"
'''
    res = simulate(parse_scenario(text).setup, "vector", track_contacts=False)
    worst_a = worst_r = 0.0
    for k in np.flatnonzero(res.t >= duration - last):
        for r, a in edge_errors(res.graph, res.ids, res.poses[k]).values():
            worst_a, worst_r = max(worst_a, abs(a)), max(worst_r, abs(r))
    return math.degrees(worst_a), worst_r


@pytest.mark.parametrize("keep", ["pursuit", "proportional", "direct"])
@pytest.mark.parametrize("radius", [6.0, 12.0])
def test_a_follower_behind_a_circling_leader_holds_its_slot(keep: str, radius: float) -> None:
    # R >= 3 D. Without the turn fed forward deviated pursuit settled 19.5 and 9.6 deg
    # off (asin(D / R)), proportional angle 12.9 and 6.4 deg.
    angle, rng = _circle(keep, 2, radius, 0.4)
    assert angle <= 1.0 and rng <= 0.01, (angle, rng)


def test_an_echelon_slot_on_a_circle_is_held_by_pursuit() -> None:
    angle, rng = _circle("pursuit", 2, 12.0, 0.4, shape="echelon", angle=30.0)
    assert angle <= 1.0 and rng <= 0.01, (angle, rng)


@pytest.mark.parametrize("keep", ["pursuit", "proportional", "direct"])
def test_a_long_local_column_on_a_circle_holds_its_slots(keep: str) -> None:
    # 20 robots, each behind the one before, on a 36 m circle: 3.3 and 2.1 deg off
    # before. Each follower feeds its own leader's turn rate forward, smoothed: fed raw,
    # every link amplified the corrections of the one before and the column broke up.
    angle, rng = _circle(keep, 20, 36.0, 0.3, duration=300.0)
    assert angle <= 1.0 and rng <= 0.01, (angle, rng)


@pytest.mark.parametrize("keep", ["pursuit", "proportional"])
def test_a_far_slot_behind_a_circling_root_is_held_from_the_hand_over(keep: str) -> None:
    # A global column of 10 on a 40 m circle, the last slot 18 m behind the root, the
    # followers taking their slots as it circles. The turn fed forward began at 0 when
    # a follower took its slot and rose over the smoothing time (tens of seconds that far
    # back): the last follower drifted 6 deg off and took a minute more to come back.
    angle, rng = _circle(keep, 10, 40.0, 0.4, architecture="global", duration=80.0,
                         last=50.0, side=1.0)
    assert angle <= 0.5 and rng <= 0.01, (angle, rng)


def test_the_turn_offset_is_the_slots_own_heading() -> None:
    # The slot of a leader turning at w, at range D and bearing beta, moves at
    # v + w x (slot - leader): its heading, by finite differences of the slot itself.
    v, w, D, beta, h = 0.7, 0.2, 2.5, 0.4, 1e-6
    def slot(t: float) -> np.ndarray:
        th = w * t  # the leader on its circle, heading th
        L = np.array([math.sin(th), 1.0 - math.cos(th)]) * (v / w)
        return L - D * np.array([math.cos(th + beta), math.sin(th + beta)])
    d = (slot(h) - slot(-h)) / (2 * h)
    assert math.atan2(d[1], d[0]) == pytest.approx(turn_offset(SCALAR, v, w, D, beta),
                                                   abs=1e-8)
    assert float(turn_offset(VECTOR, np.array([v]), np.array([0.0]), D, beta)[0]) == 0.0


@pytest.mark.parametrize("keep", ["pursuit", "proportional"])
@pytest.mark.parametrize("manoeuvre", ["corner", "weave"])
def test_a_local_column_does_not_grow_its_roots_manoeuvre(keep: str, manoeuvre: str) -> None:
    """String stability: a 20-robot local column on its slots, the root turning a 90 deg
    corner or weaving: no link's peak range error is more than twice the first's (they
    grew to metres when each follower fed its leader's whole turn forward), and all
    are within 5 cm again at the end."""
    from bench.strings import Chain, run_chain

    out = run_chain(Chain(n=20, shape="column", manoeuvre=manoeuvre, keep=keep))
    assert out.refused is None and len(out.peaks) == 19
    assert max(out.peaks) <= 2.0 * out.peaks[0], out.peaks
    assert out.final <= 0.05


@pytest.mark.parametrize(("shape", "manoeuvre"), [("column", "corner"), ("column", "weave"),
                                                  ("line", "corner")])
def test_a_local_chain_kept_directly_does_not_grow_its_roots_manoeuvre(
        shape: str, manoeuvre: str) -> None:
    """The same for ``keep = "direct"``, whose slots are rigid in each leader's frame:
    through the lagged slot frame no link's peak is over twice the first's (a column
    of 20 peaked at 28 m by link 12 at the corner before it, and did not settle on the
    weave). The weave goes on to the end of the run: there the tail follows a slot that
    keeps moving, within 15 cm."""
    from bench.strings import Chain, run_chain

    out = run_chain(Chain(n=20, shape=shape, manoeuvre=manoeuvre, keep="direct"))
    assert out.refused is None
    assert max(out.peaks) <= 2.0 * out.peaks[0], out.peaks
    assert out.final <= (0.15 if manoeuvre == "weave" else 0.05), out.final


@pytest.mark.parametrize("chain", [False, True])
def test_a_leaders_wobble_is_not_passed_on_down_a_chain(chain: bool) -> None:
    """A follower kept directly on its slot, 2 m behind a leader at 0.4 m/s whose heading
    flips by 1 mrad every step (the period-2 wobble a settled chain of 10 links grew
    from rounding noise): behind a root (``chain`` false) the slot swings with it and
    the follower turns with each flip; behind a leader that follows too, through the
    lagged slot frame, it turns a hundred times less."""
    from formation_lib.commands import Command
    from formation_lib.controller import FleetController
    from formation_lib.tracking import TrackerParams

    dt, v, D = 0.05, 0.4, 2.0
    ctrl = FleetController(1, TrackerParams(v_max=1.5, omega_max=2.0), dt)
    cmd = Command(law="follow", leader="L", range=D, angle=0.0,
                  params={"init": "none", "keep": "direct", "chain": chain})
    pose = np.array([-D, 0.0, 0.0])
    ctrl.set_command(0, cmd, pose, 0.0)
    turns = []
    for k in range(400):
        t = k * dt
        lead = np.array([[v * t, 0.0, 1e-3 * (-1) ** k]])
        lw = 2e-3 * (-1) ** k / dt
        u, w = ctrl.step(t, pose[None], np.array([[v, 0.0]]), lead, np.array([[v, lw]]),
                         np.ones(1, dtype=bool))
        pose = pose + dt * np.array([u[0] * math.cos(pose[2]), u[0] * math.sin(pose[2]),
                                     w[0]])
        turns.append(abs(float(w[0])))
    peak = max(turns[200:])
    if chain:
        assert peak <= 0.05, peak
    else:
        assert peak >= 1.0, peak  # (its 2 rad/s limit, for a leader turning 0.04 rad/s)


def _chained(turn_rate: float, turn_for: float, t_end: float = 60.0) -> list[tuple[float, float]]:
    """A chained follower (its leader follows too) kept directly 2 m behind a leader that
    drives at 0.4 m/s and turns at ``turn_rate`` from t = 10 s for ``turn_for`` s: the
    follower's bearing error (deg) at each step's end time."""
    from formation_lib import TrackerParams, unicycle_step, wrap
    from formation_lib.commands import Command
    from formation_lib.controller import FleetController

    dt = 0.05
    ctrl = FleetController(1, TrackerParams(v_max=1.5, omega_max=2.0), dt)
    P = np.array([[-2.0, 0.0, 0.0]])
    ctrl.set_command(0, Command(version=1, law="follow", leader="L", range=2.0, angle=0.0,
                                params={"init": "relative", "keep": "direct", "chain": True}),
                     P[0], 0.0)
    L, V, out = np.array([[0.0, 0.0, 0.0]]), np.zeros((1, 2)), []
    for k in range(int(round(t_end / dt))):
        t = k * dt
        lw = turn_rate if 10.0 <= t < 10.0 + turn_for else 0.0
        v, w = ctrl.step(t, P, V, L, np.array([[0.4, lw]]), np.array([True]))
        P = unicycle_step(P, v, w, dt)
        L = unicycle_step(L, np.array([0.4]), np.array([lw]), dt)
        V = np.column_stack([v, w])
        g = math.atan2(L[0, 1] - P[0, 1], L[0, 0] - P[0, 0])
        out.append((t + dt, math.degrees(float(wrap(g - L[0, 2])))))
    return out


def test_a_chained_follower_is_not_led_astray_by_a_sharp_turn() -> None:
    # Its slot frame feeds its leader's turn rate forward through a slow lag (a steady
    # circle held exactly); a sharp turn held there led the frame by a third of the turn
    # for many lag times: 40 s after a 90 deg turn at 1 rad/s the bearing was still
    # over 3 deg off. Only the turn rate of a circle of 3 ranges or wider is fed forward:
    # within 3 deg 15 s after the turn, and a circle of radius 3 D is still held.
    turn = _chained(1.0, math.pi / 2)
    late = [t for t, a in turn if abs(a) > 3.0]
    assert late[-1] <= 10.0 + math.pi / 2 + 16.0, late[-1]
    circle = _chained(0.4 / 6.0, math.inf, t_end=100.0)
    assert max(abs(a) for t, a in circle if t >= 70.0) <= 1.0
