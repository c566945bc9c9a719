"""Engines: pymunk and vector agree, both are deterministic, events change the formation."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from formation_lib import FormationGraph, TrackerParams
from formation_lib.commands import LawConfig
from formation_lib.controller import MODES
from formation_lib.engine import Event, RobotSpec, Setup, Simulation, simulate
from formation_lib.errors import ParameterError
from formation_lib.metrics import edge_errors, summary
from formation_lib.scenario import load_scenario

EX = Path(__file__).resolve().parent.parent / "examples"


# (ex1's 7 s in the slow suite: the default suite keeps to its budget, pyproject.toml)
@pytest.mark.parametrize("name", [pytest.param("ex1_line_init", marks=pytest.mark.slow),
                                  "ex3_mobile_line_dp"])
def test_vector_engine_agrees_with_pymunk_kinematic(name: str) -> None:
    sc = load_scenario(EX / f"{name}.toml")
    a = simulate(sc.setup, "pymunk")
    b = simulate(sc.setup, "vector")
    assert a.contacts == b.contacts == 0
    d = np.abs(a.poses - b.poses)
    d[..., 2] = np.abs(np.angle(np.exp(1j * (a.poses[..., 2] - b.poses[..., 2]))))
    assert np.nanmax(d) <= 1e-6


@pytest.mark.parametrize("engine", ["vector", "pymunk"])
def test_runs_are_deterministic(engine: str) -> None:
    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    a = simulate(sc.setup, engine)
    b = simulate(sc.setup, engine)
    assert np.array_equal(a.poses, b.poses, equal_nan=True)
    assert np.array_equal(a.v, b.v) and np.array_equal(a.modes, b.modes)


def _column(n: int = 5) -> Setup:
    ids = [f"r{k}" for k in range(n)]
    g = FormationGraph.from_shape(ids, "column", spacing=2.0, architecture="local")
    robots = tuple(RobotSpec(id=r, pose=(-2.0 * k - 0.5, 0.3 * (-1) ** k, 0.0),
                             tracker=TrackerParams(v_max=1.5)) for k, r in enumerate(ids))
    laws = LawConfig(motion={"motion": "straight", "speed": 0.5, "heading": 0.0})
    return Setup(robots=robots, graph=g, laws=laws, dt=0.05, duration=80.0)


def test_one_step_information_delay() -> None:
    # A follower's law at step k sees its leader's pose of step k-1: after one step
    # the leader has moved but the follower's first command used the start pose.
    s = _column(2)
    sim = Simulation(s, "vector")
    lead0 = sim.poses()[0].copy()
    sim.step()
    assert sim.poses()[0, 0] > lead0[0]
    c = sim.ctrl
    assert c.commands[1] is not None and c.commands[1].leader == "r0"


def test_remove_reattaches_followers_and_the_column_closes() -> None:
    s = _column(5)
    s = Setup(**{**s.__dict__, "events": (Event(t=30.0, kind="remove", args={"id": "r2"}),)})
    r = simulate(s, "vector")
    assert r.graph.leader_of("r3") == "r1"
    assert_allclose(r.graph.edge("r1", "r3"), (4.0, 0.0), atol=1e-12)  # composed offset
    errs = edge_errors(r.graph, r.ids, r.poses[-1])
    assert max(abs(e[0]) for e in errs.values()) < 1e-3
    # Out of the formation it stops, and stands where it stopped (its process would).
    k, at = r.ids.index("r2"), int(round(30.0 / s.dt))
    assert_allclose(r.poses[at:, k], np.broadcast_to(r.poses[at, k], r.poses[at:, k].shape),
                    rtol=0, atol=0)
    assert (r.modes[at + 1:, k] == MODES.index("idle")).all()
    assert (r.v[at + 1:, k] == 0).all() and (r.omega[at + 1:, k] == 0).all()
    assert any(e["kind"] == "graph" and e["detail"]["why"] == "remove" for e in r.events)


@pytest.mark.parametrize("engine", ["vector", "pymunk"])
def test_a_removed_robot_added_again_goes_on_from_where_it_stopped(engine: str) -> None:
    """``remove`` then ``add`` of the same robot: out, it stands where it stopped (idle,
    still a body); back, it starts at rest from there and takes its new slot. (Before,
    it was put in the graph but never stepped again.)"""
    s = _column(4)
    s = Setup(**{**s.__dict__, "duration": 60.0, "events": (
        Event(t=10.0, kind="remove", args={"id": "r3"}),
        Event(t=15.0, kind="add", args={"id": "r3", "leader": "r1", "range": 2.0,
                                        "angle": 0.8}))})
    r = simulate(s, engine)
    k = r.ids.index("r3")
    # Out from step 200 (t = 10 s: row 200 is its pose then) to step 300 (t = 15 s).
    assert not np.isnan(r.poses[:, k]).any()
    assert (r.poses[201:301, k] == r.poses[200, k]).all()
    idle = np.flatnonzero(r.modes[:, k] == MODES.index("idle"))
    assert_allclose(idle, np.arange(201, 301))
    # Back, its first step starts from its pose of step 200: one step's reach from it.
    step = r.poses[301, k] - r.poses[200, k]
    assert 0 < math.hypot(step[0], step[1]) <= 1.5 * 0.05 + 1e-12
    assert abs(step[2]) <= s.robots[3].tracker.omega_max * 0.05 + 1e-12
    assert r.graph.leader_of("r3") == "r1"
    errs = edge_errors(r.graph, r.ids, r.poses[-1])
    assert abs(errs["r1", "r3"][0]) < 1e-2 and abs(errs["r1", "r3"][1]) < 1e-2, errs


def test_split_rejoin_reshape_add_events() -> None:
    s = _column(4)
    events = (
        Event(t=20.0, kind="split", args={"at": "r2"}),
        Event(t=30.0, kind="rejoin", args={"sub_leader": "r2", "leader": "r0", "range": 2.0,
                                          "angle": -0.6}),
        Event(t=40.0, kind="add", args={"id": "new", "pose": [-12.0, 3.0, 0.0],
                                        "leader": "r3", "range": 2.0, "angle": 0.0}),
        Event(t=50.0, kind="reshape", args={"shape": "wedge", "spacing": 2.0,
                                            "architecture": "global"}),
    )
    s = Setup(**{**s.__dict__, "events": events, "duration": 140.0})
    r = simulate(s, "vector")
    assert r.graph.version == 4
    assert r.graph.architecture == "global" and len(r.graph) == 5
    summ = summary(r)
    assert summ["max_slot_error"] < 0.02, summ["slots"]
    assert summ["errors"] == []


def test_a_root_split_off_a_path_goes_on_not_back_to_its_first_waypoint() -> None:
    """Split off a column on waypoints past its first corner, a new root without a motion
    of its own drove back to the path's first waypoint (it started the path over) and
    took its sub-formation round with it. It goes straight on at the path's speed, on
    its heading at the split, as the formation did."""
    s = _column(4)
    path = {"motion": "waypoints", "speed": 0.5, "waypoints": [[5.0, 0.0], [92.0, 50.0]]}
    s = Setup(**{**s.__dict__, "laws": LawConfig(motion=path), "duration": 70.0,
                 "events": (Event(t=40.0, kind="split", args={"at": "r2"}),)})
    r = simulate(s, "vector")
    k = int(round(40.0 / s.dt))
    sub = r.poses[k:, r.ids.index("r2")]
    turn = math.atan2(50.0, 87.0)  # the path's heading past its corner
    assert abs(sub[0, 2] - turn) < math.radians(3)  # (the column had turned)
    assert_allclose(sub[:, 2], sub[0, 2], atol=1e-9)  # straight on, as it was heading
    step = np.hypot(*np.diff(sub[:, :2], axis=0).T)
    assert_allclose(step, 0.5 * s.dt, rtol=1e-9)  # at the path's speed
    # Its follower r3 keeps its slot behind it, and the rest go on along the path.
    errs = edge_errors(r.graph, r.ids, r.poses[-1])
    assert r.graph.roots == ("r0", "r2")
    assert max(abs(e[0]) for e in errs.values()) < 0.01, errs
    assert r.poses[-1, 0, 0] > 30.0 and abs(r.poses[-1, 0, 2] - turn) < math.radians(0.5)


def test_a_failing_event_is_logged_not_fatal() -> None:
    s = _column(3)
    s = Setup(**{**s.__dict__, "events": (Event(t=5.0, kind="split", args={"at": "r0"}),),
                 "duration": 10.0})
    r = simulate(s, "vector")
    errs = [e for e in r.events if e["kind"] == "error"]
    assert errs and "already a root" in errs[0]["detail"]["message"]
    assert r.graph.version == 0


def test_leader_on_a_circle_is_followed() -> None:
    s = _column(3)
    laws = LawConfig(motion={"motion": "circle", "speed": 0.5, "radius": 8.0})
    s = Setup(**{**s.__dict__, "laws": laws, "duration": 120.0})
    r = simulate(s, "vector")
    lead = r.poses[:, 0]
    # The leader's path is the circle of radius 8 m about (x0, y0 + 8).
    c = np.array([lead[0, 0], lead[0, 1] + 8.0])
    assert_allclose(np.hypot(*(lead[:, :2] - c).T), 8.0, atol=1e-9)
    errs = edge_errors(r.graph, r.ids, r.poses[-1])
    assert max(abs(e[0]) for e in errs.values()) < 0.01  # ranges held while turning
    assert math.isfinite(summary(r)["min_clearance"])


def test_static_diamond_moves_off_and_holds_a_line_abreast(tmp_path: Path) -> None:
    # The demo's story in-process: LNF diamond, "move" (static -> mobile) as a column on
    # a path, then a line abreast kept by the direct approach (deviated pursuit cannot
    # hold +-90 deg), a split and a rejoin.
    from services.demo import demo_scenario

    sc = load_scenario(demo_scenario(4, None, tmp_path / "demo.toml"))
    r = simulate(sc.setup, "vector")
    s = summary(r)
    assert r.graph.version == 4 and s["errors"] == []  # move changes laws, not the graph
    assert s["max_range_error"] < 0.01 and s["max_angle_error_deg"] < 0.5
    assert all(x["mode"] == "keep" for x in s["slots"])
    lead = r.poses[:, r.ids.index("R1")]
    k30 = int(round(30.0 / sc.setup.dt))
    assert np.allclose(lead[: k30 + 1, :2], lead[0, :2])  # static until the move
    assert lead[-1, 1] > 5.0  # then along the path, past the turn to the north-east
    gam = [math.degrees(a) for _, (_, a) in r.graph.edges.items()]
    assert sorted(round(abs(g)) for g in gam) == [90, 90, 90]  # a line abreast


def test_move_event_is_checked_at_load() -> None:
    from formation_lib.errors import ScenarioError
    from formation_lib.scenario import parse_scenario

    base = (EX / "ex1_line_init.toml").read_text()
    bad = base + '\n[[events]]\nt = 5.0\nkind = "move"\nmotion = "warp"\n'
    with pytest.raises(ScenarioError, match="events\\[0\\].motion"):
        parse_scenario(bad)
    # A line abreast kept by deviated pursuit is refused before anything runs.
    dp = base + '\n[[events]]\nt = 5.0\nkind = "move"\nmotion = "straight"\nkeep = "pursuit"\n'
    with pytest.raises(ScenarioError, match="pi/2"):
        parse_scenario(dp)
    ok = base + '\n[[events]]\nt = 5.0\nkind = "move"\nmotion = "straight"\nkeep = "direct"\n'
    assert parse_scenario(ok).setup.events[0].args["keep"] == "direct"


def test_neighbours_are_every_robot_and_disc_within_reach_and_pack_as_they_are() -> None:
    from formation_lib.avoidance import make_neighbours, pack_neighbours

    sc = load_scenario(Path(__file__).resolve().parent.parent / "examples"
                       / "obstacle_field_20.toml")
    sim = Simulation(sc.setup, "vector")
    for _ in range(10):
        sim.step()
    P = sim.poses() + [30.0, 0.0, 0.0]  # into the field: discs within reach too
    P[3] = (1e4, 1e4, 0.0)  # far off: it sees nothing and no one sees it
    nb = sim.stepper.neighbours(P)
    assert len(nb) == len(P) and nb.rows(3) == []
    assert sc.setup.avoidance is not None
    reach = float(sim.ctrl.v_max.max()) * 2 * sc.setup.avoidance.horizon + 2
    for i in range(len(P)):
        if i == 3:
            continue
        mates = [j for j in range(len(P)) if j not in (i, 3)
                 and math.dist(P[i, :2], P[j, :2]) <= reach]
        discs = [k for k, d in enumerate(sim.stepper.discs) if math.dist(P[i, :2], d[:2]) <= reach]
        assert discs, "a robot with no disc near tests nothing here"
        got = nb[i]
        assert got is not None
        # What one robot's neighbours are made of, to the bit.
        like = make_neighbours(P[mates], sim.vel[mates, 0], sim.radii[mates],
                               sim.stepper.discs[discs])
        o = np.lexsort(like.centres.T)
        np.testing.assert_array_equal(like.velocities[o],
                                      got.velocities[np.lexsort(got.centres.T)])
        want_c = np.concatenate([P[mates, :2], sim.stepper.discs[discs, :2]])
        order = np.lexsort(got.centres.T), np.lexsort(want_c.T)
        assert_allclose(got.centres[order[0]], want_c[order[1]])
        assert_allclose(got.radii[order[0]],
                        np.concatenate([sim.radii[mates], sim.stepper.discs[discs, 2]])[order[1]])
    last, some = nb[-1], nb[1:3]
    by_index, second = nb[len(P) - 1], nb[2]
    assert last is not None and by_index is not None and second is not None
    assert np.array_equal(last.centres, by_index.centres)
    assert len(some) == 2 and some[1] is not None and np.array_equal(some[1].radii, second.radii)
    with pytest.raises(IndexError):
        nb[len(P)]
    # Gathered for many robots at once: the same rows as each robot's, padded.
    idx = np.array([0, 3, 5, 7, 19])
    near, packed, rest = nb.gather(idx)
    assert near.tolist() == [0, 5, 7, 19] and rest == [3]
    each = pack_neighbours([nb[i] for i in near])
    assert all(np.array_equal(a, b) for a, b in zip(packed, each, strict=True))
    near, packed, rest = nb.gather(np.array([3]))  # no one with neighbours
    assert len(near) == 0 and packed[0].shape[0] == 0 and rest == [3]


def test_avoidance_of_the_whole_fleet_at_once_steers_as_robot_by_robot() -> None:
    # The controller tests every moving robot's command at once and calls avoid only
    # for those under a threat; robot by robot, as it first did, must give the same bits.
    from formation_lib.avoidance import avoid
    from formation_lib.controller import FleetController

    class OneByOne(FleetController):
        def _avoid(self, P, v_cmd, th_cmd, neighbours):  # type: ignore[no-untyped-def]
            for i in np.flatnonzero(v_cmd > 0).tolist():
                nb = neighbours[i]
                if nb is None or len(nb.radii) == 0:
                    self.avoided[i] = False
                    continue
                v_i, th_i, hit = avoid(P[i], float(min(v_cmd[i], self.v_max[i])),
                                       float(th_cmd[i]), float(self.radius[i]),
                                       obstacles=nb.centres, obstacle_radii=nb.radii,
                                       obstacle_vel=nb.velocities, params=self.avoidance)
                v_cmd[i], th_cmd[i] = v_i, th_i
                if hit or self.avoided[i]:
                    self.ff_ok[i] = False
                self.avoided[i] = hit

    sc = load_scenario(Path(__file__).resolve().parent.parent / "examples"
                       / "obstacle_field_20.toml")
    a, b = Simulation(sc.setup, "vector"), Simulation(sc.setup, "vector")
    b.ctrl.__class__ = OneByOne
    ever = np.zeros(len(a.ids), dtype=bool)
    with np.errstate(all="ignore"):
        for _ in range(25):  # (the start, where the robots cross to their slots)
            a.step()
            b.step()
            ever |= a.ctrl.avoided
            np.testing.assert_array_equal(a.poses(), b.poses())
            np.testing.assert_array_equal(a.ctrl.ff_ok, b.ctrl.ff_ok)
    assert ever.sum() >= 3, "too few robots ever deflected to test anything"


@pytest.mark.parametrize("keep", ["direct", "pursuit"])
@pytest.mark.parametrize("motion", ["stationary", "straight"])
def test_robots_that_start_exactly_in_their_slots_stay_in_them(keep: str, motion: str) -> None:
    """A follower on its slot had no line of sight to plan its approach along, and the
    planner raised ("LNF leg needs the robot away from its target") at the first step,
    ending the run."""
    from formation_lib.approach import slot_error

    ids = [f"r{k}" for k in range(4)]
    g = FormationGraph.from_shape(ids, "column", spacing=2.0, architecture="local")
    robots = tuple(RobotSpec(id=r, pose=(-2.0 * k, 0.0, 0.0), tracker=TrackerParams(v_max=1.5))
                   for k, r in enumerate(ids))
    laws = LawConfig(motion={"motion": motion, "speed": 0.5, "heading": 0.0},
                     init="relative", keep=keep)
    r = simulate(Setup(robots=robots, graph=g, laws=laws, dt=0.05, duration=10.0), "pymunk")
    errs = np.array([[slot_error(r.poses[k, j], r.poses[k, j - 1], range_=2.0, angle=0.0)
                      for j in range(1, 4)] for k in range(len(r.t))])
    if motion == "straight":
        # A follower sees its leader's pose of the step before: as the leader sets off,
        # each is one step of 0.5 m/s behind (25 mm; 26.3 measured down the chain), and
        # closes up after.
        assert errs.max() <= 0.03, errs.max()
        assert errs[-1].max() <= 1e-3, errs[-1]
    else:
        assert errs.max() <= 1e-12, errs.max()  # nothing moves at all
    assert_allclose(r.poses[-1, 0, 0], 5.0 if motion == "straight" else 0.0, atol=1e-9)


@pytest.mark.parametrize(("kw", "why"), [
    ({"id": "a*"}, "bad id 'a*'"), ({"pose": (math.nan, 0.0, 0.0)}, "pose must be 3 finite"),
    ({"pose": (0.0, 0.0)}, "pose must be 3 finite"), ({"pose": "0,0,0"}, "pose must be 3"),
    ({"radius": 0.0}, "radius must be a finite number > 0"), ({"mass": math.inf}, "mass")])
def test_a_robot_that_cannot_be_is_refused_when_it_is_made(kw: dict[str, object],
                                                             why: str) -> None:
    # Before, a NaN pose or a bad id went in and failed later, elsewhere (in the body,
    # in a key) or not at all.
    with pytest.raises(ParameterError, match=re.escape(why)):
        RobotSpec(**{"id": "a", "pose": (0.0, 0.0, 0.0), **kw})  # type: ignore[arg-type]


@pytest.mark.parametrize(("kw", "why"), [
    ({"dt": 0.0}, "dt must be"), ({"dt": math.nan}, "dt must be"),
    ({"duration": math.nan}, "duration must be"), ({"duration": -1.0}, "duration must be"),
    ({"substeps": 0}, "substeps"), ({"substeps": 2.5}, "substeps"), ({"mode": "soft"}, "mode")])
def test_a_setup_that_cannot_run_is_refused_when_it_is_made(kw: dict[str, object],
                                                            why: str) -> None:
    # Before: dt = 0 divided by zero when the run counted its steps, a NaN duration
    # failed in round().
    s = _column(2)
    with pytest.raises(ParameterError, match=why):
        Setup(**{**s.__dict__, **kw})


@pytest.mark.parametrize("engine", ["vector", "pymunk"])
def test_contact_pairs_name_robots_by_id(engine: str) -> None:
    # Ids out of their sorted order: a pair named by body index (robot0, robot1) would
    # not say which robots met.
    ids = ["b", "a", "c"]
    g = FormationGraph(ids, {("b", "a"): (2.0, 0.0), ("b", "c"): (2.0, math.pi / 2)})
    robots = (RobotSpec(id="b", pose=(0.0, 0.0, 0.0)), RobotSpec(id="a", pose=(0.3, 0.0, 0.0)),
              RobotSpec(id="c", pose=(0.0, -6.0, 0.0)))
    laws = LawConfig(motion={"motion": "straight", "speed": 0.5, "heading": 0.0},
                     keep="direct")
    s = Setup(robots=robots, graph=g, laws=laws, dt=0.05, duration=5.0,
              circles=np.array([[0.0, -6.0, 0.5]]))
    r = simulate(s, engine)
    assert r.contacts == 2
    assert r.contact_pairs == {("a", "b"): 1, ("c", "circle0"): 1}
    assert sorted(summary(r)["contact_pairs"], key=lambda p: p["a"]) == [
        {"a": "a", "b": "b", "count": 1}, {"a": "c", "b": "circle0", "count": 1}]


@pytest.mark.parametrize("every", [1, 7, 40])
def test_a_decimated_record_keeps_every_kth_step_and_the_last(every: int) -> None:
    sc = load_scenario(Path(__file__).parent.parent / "examples" / "ex3_mobile_line_dp.toml")
    full = sc.run("vector", duration=10.0)
    some = sc.run("vector", duration=10.0, record_every=every)
    keep = sorted(set(range(0, len(full.t), every)) | {len(full.t) - 1})
    np.testing.assert_array_equal(some.t, full.t[keep])
    np.testing.assert_array_equal(some.poses, full.poses[keep])
    np.testing.assert_array_equal(some.modes, full.modes[keep])
    assert some.contacts == full.contacts


@pytest.mark.parametrize("bad", [0, -3, 1.5, True])
def test_a_bad_record_interval_is_refused(bad: object) -> None:
    sc = load_scenario(Path(__file__).parent.parent / "examples" / "ex3_mobile_line_dp.toml")
    with pytest.raises(ParameterError, match="record_every"):
        Simulation(sc.setup, "vector", record_every=bad)  # type: ignore[arg-type]
