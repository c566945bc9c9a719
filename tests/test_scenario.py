"""Scenario files: every example loads; bad files are refused with the field and line."""

from __future__ import annotations

import copy
import math
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_lib.errors import ScenarioError
from formation_lib.scenario import load_scenario, parse_scenario

EX = Path(__file__).resolve().parent.parent / "examples"

GOOD = """
name = "t"
angles = "degrees"
dt = 0.05
duration = 10.0

[[robots]]
id = "a"
pose = [0.0, 0.0, 0.0]
[[robots]]
id = "b"
pose = [-2.0, 0.0, 0.0]

[formation]
shape = "column"
spacing = 2.0

[leader]
motion = "straight"
speed = 0.5

[init]
law = "relative"

[keep]
law = "pursuit"
"""


@pytest.mark.parametrize("path", sorted(EX.glob("*.toml")), ids=lambda p: p.stem)
def test_every_example_loads(path: Path) -> None:
    sc = load_scenario(path)
    assert sc.setup.steps > 0 and sc.expect
    assert sc.name == sc.setup.name == path.stem  # (each file names itself after its file)


def test_good_minimal_scenario() -> None:
    sc = parse_scenario(GOOD)
    assert sc.name == sc.setup.name == "t"
    assert sc.setup.graph.leader_of("b") == "a"
    assert sc.setup.laws.static is False


def _problems(text: str) -> list[str]:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text)
    return info.value.problems


def test_syntax_error_names_the_line() -> None:
    probs = _problems(GOOD.replace('speed = 0.5', 'speed = = 0.5'))
    assert any("line 20" in p for p in probs), probs


@pytest.mark.parametrize("edit,expect", [
    (('pose = [-2.0, 0.0, 0.0]', 'pose = [-2.0, "x", 0.0]'),
     "robots[1].pose (line 12): must be a list of 3 finite numbers"),
    (('id = "b"', 'id = "b/c"'), "robots[1].id (line 11): bad id 'b/c'"),
    (('id = "b"', 'id = "a"'), "duplicate id 'a'"),
    (('shape = "column"', 'shape = "blob"'), "formation.shape (line 15): must be one of"),
    (('law = "pursuit"', 'law = "chase"'), "keep.law (line 26): must be one of"),
    (('duration = 10.0', 'duration = -1.0'), "duration (line 5): must be > 0"),
    (('speed = 0.5', 'speed = nan'), "leader.speed (line 20): must be a finite number"),
    (('dt = 0.05', 'dt = 0.05\nwibble = 3'), "wibble (line 5): unknown key"),
    (('law = "relative"', 'law = "lnf"'), "the leader must be stationary"),
    (('shape = "column"', 'shape = "column"\noptions = 3'),
     "formation.options (line 16): must be a table of the shape's options"),
    (('shape = "column"', 'shape = "wedge"\noptions = {span = 1.0}'),
     "wedge takes no option 'span'; its options are ['angle']"),
    (('shape = "column"', 'shape = "polygon"\noptions = {sides = 2.5}'),
     "polygon sides must be a whole number"),
    (('law = "pursuit"', 'law = "proportional"\nK = 2.5'),
     "keep.K (line 27): must be the proportional-angle gain, in [1, 2] (eq. 24), got 2.5"),
    (('law = "pursuit"', 'law = "pursuit"\nk_s = -0.5'),
     "keep.k_s (line 27): must be >= 0, the range gain (1/s)"),
])
def test_bad_fields_are_named(edit: tuple[str, str], expect: str) -> None:
    probs = _problems(GOOD.replace(*edit))
    assert any(expect in p for p in probs), probs


def test_all_problems_at_once() -> None:
    text = (GOOD.replace('speed = 0.5', 'speed = -1').replace('id = "b"', 'id = "*"')
            .replace('shape = "column"', 'shape = "nope"'))
    probs = _problems(text)
    assert len(probs) >= 3


def test_infeasible_keep_law_is_caught_before_running() -> None:
    # A line abreast puts the leader at +-90 deg: deviated pursuit cannot hold it.
    probs = _problems(GOOD.replace('shape = "column"', 'shape = "line"'))
    assert any("|angle| < pi/2" in p for p in probs), probs


def test_events_are_replayed_at_load() -> None:
    bad = GOOD + '\n[[events]]\nt = 3.0\nkind = "split"\nat = "a"\n'
    probs = _problems(bad)
    assert any("events[0]" in p and "already a root" in p for p in probs), probs
    missing = GOOD + '\n[[events]]\nt = 3.0\nkind = "rejoin"\nsub_leader = "b"\n'
    probs = _problems(missing)
    assert any("events[0].leader" in p and "is required" in p for p in probs), probs
    ok = GOOD + ('\n[[events]]\nt = 3.0\nkind = "reshape"\nshape = "echelon"\nspacing = 2.0\n'
                 'angle = 30.0\n')
    sc = parse_scenario(ok)
    assert math.isclose(sc.setup.events[0].args["angle"], math.radians(30.0))


def test_slots_too_close_for_the_bodies_are_refused_at_load() -> None:
    # 0.25 m discs (the default) 0.4 m apart in their slots.
    probs = _problems(GOOD.replace("spacing = 2.0", "spacing = 0.4"))
    assert probs == ["formation.spacing (line 16): 'a' and 'b' would overlap in their slots: 0.4 m "
                     "apart, radii 0.25 + 0.25 m"], probs
    assert parse_scenario(GOOD.replace("spacing = 2.0", "spacing = 0.5"))  # touching: allowed
    big = GOOD.replace('id = "b"', 'id = "b"\nradius = 1.9')
    assert any("radii 0.25 + 1.9 m" in p for p in _problems(big))
    # An event that would: a robot added 0.3 m behind b.
    three = GOOD + ('\n[[robots]]\nid = "c"\npose = [5.0, 5.0, 0.0]\n'
                    '[[events]]\nt = 1.0\nkind = "split"\nat = "b"\n'
                    '[[events]]\nt = 2.0\nkind = "add"\nid = "d"\npose = [9.0, 0.0, 0.0]\n'
                    'leader = "b"\nrange = 0.3\nangle = 0.0\n')
    probs = _problems(three)
    assert any(p.startswith("events[1]") and "add at t = 2 s fails: cannot add" in p
               for p in probs), probs
    assert any("'b' and 'd' would overlap in their slots: 0.3 m apart" in p
               for p in probs), probs


def test_a_split_event_gives_the_new_root_its_own_motion() -> None:
    split = '\n[[events]]\nt = 3.0\nkind = "split"\nat = "b"\n'
    sc = parse_scenario(GOOD + split + 'motion = "circle"\nradius = 3.0\nheading = 90.0\n')
    assert sc.setup.events[0].args == {"at": "b", "motion": {
        "motion": "circle", "speed": 0.5, "heading": math.pi / 2, "radius": 3.0}}
    assert parse_scenario(GOOD + split).setup.events[0].args == {"at": "b"}
    probs = _problems(GOOD + split + 'motion = "warp"\n')
    assert any(p.startswith("events[0].motion") and "must be one of" in p for p in probs), probs
    probs = _problems(GOOD + split + 'motion = "straight"\nspeed = -1.0\n')
    assert any(p.startswith("events[0].speed") for p in probs), probs


def test_unreadable_file() -> None:
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario("/nonexistent/scenario.toml")


# TOML values, as text, that a file may put anywhere.
_scalar = st.sampled_from(["0", "-1", "1e400", "nan", "inf", "true", '"x"', '""', '"*"',
                           "9223372036854775807", "2.5", "45.0", '"line"', '"polygon"',
                           '"straight"', '"waypoints"', '"circle"', '"pursuit"', '"R1"',
                           '"R3"', '"R9"'])
_toml = st.recursive(
    _scalar, lambda ch: st.lists(ch, max_size=3).map(lambda xs: "[" + ", ".join(xs) + "]")
    | st.dictionaries(st.sampled_from(["motion", "speed", "heading", "waypoints", "x"]), ch,
                      max_size=2).map(
        lambda d: "{" + ", ".join(f"{k} = {v}" for k, v in d.items()) + "}"),
    max_leaves=5)
_EVENT_FIELDS = {
    "reshape": ["shape", "spacing", "architecture", "order", "angle", "sides", "orientation",
                "D", "Gamma"],
    "split": ["at", "motion", "speed"], "rejoin": ["sub_leader", "leader", "range", "angle"],
    "add": ["id", "leader", "range", "angle", "pose"], "remove": ["id"],
    "set_leader": ["follower", "leader", "range", "angle"],
    "move": ["motion", "init", "keep", "speed"]}
_EX3 = (EX / "ex3_mobile_line_dp.toml").read_text()


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_an_event_with_any_fields_loads_or_is_refused_by_name(data: st.DataObject) -> None:
    kind = data.draw(st.sampled_from(sorted(_EVENT_FIELDS)))
    fields = data.draw(st.lists(st.sampled_from(_EVENT_FIELDS[kind]), unique=True,
                                max_size=4))
    text = (_EX3 + f'\n[[events]]\nt = {data.draw(st.sampled_from(["1.0", "nan", "-1.0"]))}'
            f'\nkind = "{kind}"\n' + "".join(f"{f} = {data.draw(_toml)}\n" for f in fields))
    try:
        parse_scenario(text)
    except ScenarioError as exc:
        assert exc.problems  # each naming the field (the cases below check how)


@pytest.mark.parametrize(("event", "field", "expect"), [
    ('kind = "split"\nmotion = {motion = "stationary"}', "events[0].at", "is required"),
    ('kind = "reshape"\nGamma = ["R1"]', "events[0].Gamma", "must be a square matrix of angles"),
    ('kind = "reshape"\nshape = ["line"]', "events[0].shape", "must be one of"),
])
def test_a_bad_event_field_is_named(event: str, field: str, expect: str) -> None:
    probs = _problems(_EX3 + "\n[[events]]\nt = 1.0\n" + event + "\n")
    assert any(p.startswith(field) and expect in p for p in probs), probs


def test_a_static_shape_takes_its_option_angles_in_the_files_unit() -> None:
    # The plan of a static formation was handed [formation].options unconverted: a
    # wedge's angle = 60 (degrees) reached it as 60 rad and the file was refused.
    text = """
name = "w"
angles = "degrees"
dt = 0.05
duration = 30.0
[[robots]]
id = "a"
pose = [0.0, 0.0, 0.0]
[[robots]]
id = "b"
pose = [-3.0, 2.0, 0.0]
[[robots]]
id = "c"
pose = [-3.0, -2.0, 0.0]
[formation]
shape = "wedge"
spacing = 2.0
options = { angle = 60.0 }
anchor = [5.0, 0.0, 0.0]
[init]
law = "lnf"
"""
    setup = parse_scenario(text).setup
    assert setup.shape is not None and setup.shape["angle"] == pytest.approx(math.radians(60))
    assert sorted(abs(g) for _, g in setup.graph.edges.values()) == pytest.approx(
        [math.radians(60)] * 2)


def test_a_static_slot_on_an_obstacle_is_refused_at_load() -> None:
    # Example 2's diamond: R1's slot is its anchor (4, 0), R4's (-0.24, 0).
    ex2 = (EX / "ex2_diamond_init.toml").read_text()
    on_r1 = ex2 + '\n[avoidance]\nenabled = true\n\n[[obstacles]]\ncircle = [4.0, 0.5, 0.6]\n'
    assert _problems(on_r1) == [
        "obstacles: 'R1' would stand on circle0 at its target (4, 0), radius 0.25 m"]
    # Touching (0.25 + 0.25 m from the slot) is not standing on it; a wall through R4's is.
    near = ex2 + '\n[[obstacles]]\ncircle = [4.0, 0.5, 0.25]\n'
    assert parse_scenario(near)
    wall = near + '\n[[obstacles]]\nsegment = [-0.24, -1.0, -0.24, 1.0, 0.1]\n'
    assert _problems(wall) == [
        "obstacles: 'R4' would stand on segment0 at its target (-0.243, 0), radius 0.25 m"]
    # Built one robot after another on a line first (Example 1's shape, sequential):
    # a step of the plan is checked as well as the slot it ends on.
    seq = ex2.replace('law = "lnf"', 'law = "lnf"\nsequential = true\nvia_line = true')
    sc = parse_scenario(seq)
    assert sc.setup.plan is not None
    line = [s for s in sc.setup.plan.steps if s.phase == "line"]
    x, y = line[-1].target[:2]
    probs = _problems(seq + f'\n[[obstacles]]\ncircle = [{x}, {y}, 0.1]\n')
    assert len(probs) == 1 and f"'{line[-1].robot}' would stand on circle0" in probs[0], probs


def test_a_slot_faster_than_its_robot_is_refused_at_load() -> None:
    # A wedge on a 4 m circle at 0.9 m/s: its outer wing's far slot, 3.46 m back and 2 m
    # out, moves at 1.56 m/s, more than the robots' 1.5 (that run ended 4.9 m off).
    text = GOOD.replace('shape = "column"', 'shape = "wedge"').replace(
        'motion = "straight"\nspeed = 0.5', 'motion = "circle"\nspeed = 0.9\nradius = 4.0')
    text = text.replace('law = "pursuit"', 'law = "direct"')
    more = "".join(f'[[robots]]\nid = "{r}"\npose = [{-3 * k}.0, 5.0, 0.0]\nv_max = 1.5\n'
                   for k, r in enumerate(["c", "d", "e"], start=1))
    text = text.replace("[formation]", more + "\n[formation]")
    probs = _problems(text)
    assert len(probs) == 1 and probs[0].startswith(
        "leader.speed (line "), probs
    assert "'e' would need 1.56 m/s to keep its slot behind 'a' (on a circle of radius 4 m " \
           "at 0.9 m/s), more than its v_max 1.5 m/s" in probs[0], probs
    assert parse_scenario(text.replace("speed = 0.9", "speed = 0.8"))
    # A root driving faster than it can (1 m/s, the default v_max), and an event that
    # would make a slot too fast: b 2 m straight behind a on a 1 m circle.
    assert any("'a' is to drive at 2 m/s, more than its v_max 1 m/s" in p
               for p in _problems(GOOD.replace("speed = 0.5", "speed = 2.0")))
    move = GOOD + ('\n[[events]]\nt = 1.0\nkind = "move"\nmotion = "circle"\nspeed = 0.5\n'
                   'radius = {}\n')
    probs = _problems(move.format(1.0))
    assert len(probs) == 1 and "move at t = 1 s fails: cannot move" in probs[0], probs
    assert ("'b' would need 1.12 m/s to keep its slot behind 'a' (on a circle of radius 1 m at "
            "0.5 m/s), more than its v_max 1 m/s") in probs[0], probs
    assert parse_scenario(move.format(3.0))  # 0.6 m/s
    # A new root's own motion counts while it leads.
    wide = GOOD + (
        '\n[[events]]\nt = 1.0\nkind = "split"\nat = "b"\nmotion = "straight"\n'
        'speed = {}\n[[events]]\nt = 2.0\nkind = "rejoin"\nsub_leader = "b"\n'
        'leader = "a"\nrange = 3.0\nangle = 0.0\n')
    assert any(p.startswith("events[0]") and "'b' is to drive at 1.2 m/s" in p
               for p in _problems(wide.format(1.2)))
    assert parse_scenario(wide.format(0.9))


def test_a_static_reshape_event_onto_an_obstacle_is_refused_at_load() -> None:
    # Example 2 reshaped into a column 3 m apart from its anchor (4, 0): R4 at (-5, 0).
    ex2 = (EX / "ex2_diamond_init.toml").read_text()
    event = '\n[[events]]\nt = 60.0\nkind = "reshape"\nshape = "column"\nspacing = {}\n'
    disc = '\n[[obstacles]]\ncircle = [-5.0, 0.3, 0.5]\n'
    probs = _problems(ex2 + disc + event.format(3.0))
    assert len(probs) == 1 and probs[0].startswith("events[0]"), probs
    assert "'R4' would stand on circle0 at its target (-5, 0), radius 0.25 m" in probs[0]
    assert parse_scenario(ex2 + disc + event.format(2.0))


_FOUR = GOOD.replace("[formation]", "".join(
    f'[[robots]]\nid = "{r}"\npose = [{-2.0 * k}, 0.0, 0.0]\n'
    for k, r in enumerate("cd", start=2)) + "\n[formation]")
_IDS = st.sampled_from("abcd")
_EVENT = st.one_of(
    st.builds(lambda at, v: ("split", {"at": at} | ({} if v is None else {
        "motion": {"motion": "straight", "speed": v}})), _IDS, st.sampled_from([None, 0.5, 1.2])),
    st.builds(lambda s, lead, r, a: ("rejoin", {"sub_leader": s, "leader": lead, "range": r,
                                                "angle": a}),
              _IDS, _IDS, st.sampled_from([0.3, 2.0, 3.0]), st.sampled_from([0.0, 30.0])),
    st.builds(lambda f, lead, r, a: ("set_leader", {"follower": f, "leader": lead, "range": r,
                                                    "angle": a}),
              _IDS, _IDS, st.sampled_from([0.3, 2.0, 3.0]), st.sampled_from([0.0, 30.0])),
    st.builds(lambda r: ("remove", {"id": r}), _IDS),
    st.builds(lambda s, d: ("reshape", {"shape": s, "spacing": d}),
              st.sampled_from(["column", "line", "wedge"]), st.sampled_from([0.3, 2.0])))


def _toml_event(t: float, kind: str, args: dict[str, object]) -> str:
    flat = {**{k: v for k, v in args.items() if k != "motion"},
            **dict(args.get("motion", {}))}  # type: ignore[call-overload]
    return f"\n[[events]]\nt = {t}\nkind = \"{kind}\"\n" + "".join(
        f"{k} = {v!r}\n".replace("'", '"') for k, v in flat.items())


@settings(max_examples=120, deadline=None)
@given(st.lists(_EVENT, min_size=1, max_size=4))
def test_the_loader_refuses_exactly_the_events_a_run_would_refuse(
        events: list[tuple[str, dict[str, object]]]) -> None:
    """A scenario's events are checked at load time as the director makes them in a run:
    the loader accepts them all iff a director applies them all, and otherwise names the
    first one the director refuses."""
    from formation_lib.director import Director
    from formation_lib.errors import FormationError, ParameterError

    base = parse_scenario(_FOUR).setup
    d = Director(base)
    start = {r.id: r.pose for r in base.robots}
    first_bad = None
    for k, (kind, args) in enumerate(events):
        a = dict(args)
        if "angle" in a:
            a["angle"] = math.radians(float(a["angle"]))  # type: ignore[arg-type]
        try:
            d.change(kind, a, float(k + 1), lambda r: start[r])
        except (FormationError, ParameterError, KeyError, TypeError):
            first_bad = k
            break
    text = _FOUR + "".join(_toml_event(float(k + 1), kind, a)
                           for k, (kind, a) in enumerate(events))
    if first_bad is None:
        assert len(parse_scenario(text).setup.events) == len(events)
    else:
        probs = _problems(text)
        assert len(probs) == 1 and probs[0].startswith(f"events[{first_bad}]"), probs


def test_an_order_is_kept_through_a_line_first_and_one_after_another() -> None:
    # Example 2 names each robot's slot ([formation].order): by default each drives
    # straight to it (no line abreast first, as for every shape by default). Asked
    # for, the line first and the sequential strategy keep the order; they used to drop
    # it silently (the planner assigned the slots anew).
    ex2 = (EX / "ex2_diamond_init.toml").read_text()
    base = parse_scenario(ex2).setup
    assert base.plan is None
    for extra in ("via_line = true", "sequential = true", "sequential = true\nvia_line = true"):
        su = parse_scenario(ex2.replace('law = "lnf"', f'law = "lnf"\n{extra}')).setup
        assert su.plan is not None, extra
        assert su.graph.ids == base.graph.ids and su.graph.edges == base.graph.edges, extra
        assert ("line" in {s.phase for s in su.plan.steps}) == ("via_line" in extra), extra
        last = {s.robot: s.target for s in su.plan.steps}  # (each robot's final target)
        slots = base.graph.slots({"R1": (4.0, 0.0, 0.0)})  # (the scenario's anchor)
        assert all(math.dist(last[r][:2], slots[r][:2]) < 1e-9 for r in slots), extra


# --- robots declared by a rule ([fleet]) ---------------------------------------------

_FLEET_TAIL = '''
[formation]
shape = "column"
spacing = 2.0
architecture = "global"
[leader]
motion = "straight"
speed = 0.3
[init]
law = "relative"
[keep]
law = "pursuit"
'''


def _fleet_doc(fleet: str, robots: str = "") -> str:
    return f'duration = 1.0\nengine = "vector"\n[fleet]\n{fleet}\n{robots}{_FLEET_TAIL}'


@settings(max_examples=25, deadline=None)
@given(count=st.integers(1, 300), spacing=st.floats(0.5, 5.0), seed=st.integers(0, 1000),
       layout=st.sampled_from(["scatter", "grid"]))
def test_a_fleet_rule_lays_its_robots_out_apart_inside_its_area(
        count: int, spacing: float, seed: int, layout: str) -> None:
    side = spacing * (int(count ** 0.5) + 2)
    sc = parse_scenario(_fleet_doc(f'count = {count}\nspacing = {spacing}\nseed = {seed}\n'
                                   f'layout = "{layout}"\narea = [-1.0, 2.0, {side - 1}, '
                                   f'{side + 2}]'))
    P = np.array([r.pose for r in sc.setup.robots])
    assert [r.id for r in sc.setup.robots] == [f"R{k + 1}" for k in range(count)]
    assert (P[:, 0] >= -1.0).all() and (P[:, 0] <= side - 1).all()
    assert (P[:, 1] >= 2.0).all() and (P[:, 1] <= side + 2).all()
    if count > 1:
        d = np.hypot(*(P[:, None, :2] - P[None, :, :2]).transpose(2, 0, 1))
        np.fill_diagonal(d, np.inf)
        # Each robot within a third of the spacing of its own cell's centre.
        assert d.min() >= spacing / 3 - 1e-9
    again = parse_scenario(_fleet_doc(f'count = {count}\nspacing = {spacing}\nseed = {seed}\n'
                                      f'layout = "{layout}"\narea = [-1.0, 2.0, {side - 1}, '
                                      f'{side + 2}]'))
    assert [r.pose for r in again.setup.robots] == [r.pose for r in sc.setup.robots]


def test_robots_entries_override_and_extend_a_fleet_rule() -> None:
    sc = parse_scenario(_fleet_doc(
        'count = 5\nprefix = "bot"\nlayout = "grid"\nheading = 0.5\n[defaults]\nv_max = 1.2\n',
        '[[robots]]\nid = "bot2"\nv_max = 2.5\n'
        '[[robots]]\nid = "bot4"\npose = [9.0, 9.0, 1.0]\n'
        '[[robots]]\nid = "extra"\npose = [-9.0, 0.0, 0.0]\n'))
    by = {r.id: r for r in sc.setup.robots}
    assert list(by) == ["bot1", "bot2", "bot3", "bot4", "bot5", "extra"]
    assert by["bot2"].tracker.v_max == 2.5 and by["bot1"].tracker.v_max == 1.2
    assert by["bot2"].pose == (2.0, 0.0, 0.5)  # its place on the grid kept
    assert by["bot4"].pose == (9.0, 9.0, 1.0)
    assert by["extra"].tracker.v_max == 1.2


@pytest.mark.parametrize(("fleet", "says"), [
    ("count = 0", "fleet.count"),
    ("count = true", "fleet.count"),
    ("count = 2000000", "fleet.count"),
    ('count = 3\nprefix = "a/b"', "fleet.prefix"),
    ('count = 100\narea = [0.0, 0.0, 4.0, 4.0]', "holds 9 robots 2 m apart, not 100"),
    ('count = 3\nlayout = "spiral"', "fleet.layout"),
    ("count = 3\nseed = -1", "fleet.seed"),
    ("count = 3\ncolour = 1", "fleet.colour"),
])
def test_a_bad_fleet_rule_is_refused_saying_why(fleet: str, says: str) -> None:
    with pytest.raises(ScenarioError, match=re.escape(says)):
        parse_scenario(_fleet_doc(fleet))


def test_a_shape_is_formed_straight_unless_the_line_is_asked_for() -> None:
    # A circle's robots drive straight to their slots by default; the paper's way
    # through a line abreast (section 4) is there when asked for, every robot's second
    # step starting from its line slot.
    text = (EX / "circle_from_line.toml").read_text()
    plain = text.replace("sequential = true\nvia_line = true\n", "")
    assert plain != text
    su = parse_scenario(plain).setup
    assert su.plan is not None
    assert {s.phase for s in su.plan.steps} == {"shape"}
    assert all(s.after is None for s in su.plan.steps)  # (all at once)
    lined = parse_scenario(plain.replace('law = "lnf"', 'law = "lnf"\nvia_line = true')).setup
    assert lined.plan is not None
    phases = [s.phase for s in lined.plan.steps]
    assert phases.count("line") == phases.count("shape") == len(su.robots)
    # Either way the robots end on the same graph's slots.
    for a in (su, lined):
        assert a.plan is not None
        last = {s.robot: s.target for s in a.plan.steps}
        slots = a.graph.slots({a.graph.roots[0]: (0.0, 0.0, 0.0)})
        assert all(math.dist(last[r][:2], slots[r][:2]) < 1e-9 for r in slots)


@pytest.mark.parametrize(("old", "new", "where"), [
    ("via_line = true", 'via_line = "no"', "init.via_line"),
    ("sequential = true", "sequential = 1", "init.sequential"),
    ("enabled = true", 'enabled = "off"', "avoidance.enabled"),
    ("[avoidance]", '[leader]\nmotion = "waypoints"\nspeed = 0.5\nwaypoints = [[1.0, 0.0]]\n'
     'loop = "yes"\n[avoidance]', "leader.loop"),
])
def test_a_switch_that_is_not_true_or_false_is_refused(old: str, new: str, where: str) -> None:
    # ("no" is a true value to Python: taken as it came, it turned the line on.)
    text = (EX / "circle_from_line.toml").read_text()
    assert old in text
    probs = _problems(text.replace(old, new))
    assert any(where in p and "must be true or false" in p for p in probs), probs


@pytest.mark.parametrize(("old", "new", "where", "says"), [
    ("pose = [-2.0, 0.0, 0.0]", "pose = [-1e308, 0.0, 0.0]", "robots[1].pose",
     "must lie within 1e+07 m of the origin along each axis"),
    ('id = "b"\n', 'id = "b"\nv_max = 1e308\n', "robots[1].v_max",
     "must be at most 1000 m/s in size"),
    ('id = "b"\n', 'id = "b"\nomega_max = 1e9\n', "robots[1].omega_max",
     "must be at most 1000 rad/s in size"),
    ('id = "b"\n', 'id = "b"\nradius = 1e300\n', "robots[1].radius",
     "must be at most 10000 m in size"),
    ("speed = 0.5", "speed = 1e5", "leader.speed", "must be at most 1000 m/s in size"),
    ('motion = "straight"\nspeed = 0.5', 'motion = "waypoints"\nspeed = 0.5\n'
     'waypoints = [[1e9, 0.0]]', "leader.waypoints", "at most 1e+07 m in size"),
    ('motion = "straight"', 'motion = "circle"\nradius = 1e12', "leader.radius",
     "must be at most 1e+07 m in size"),
    ("dt = 0.05", "dt = 1e-300", "duration", "at most 1e+08 are run"),
    ("duration = 10.0", "duration = 1e308", "duration", "at most 1e+08 are run"),
    ("[keep]", "[[obstacles]]\ncircle = [1e300, 0.0, 1.0]\n[keep]", "obstacles[0].circle",
     "must lie within 1e+07 m"),
])
def test_an_absurd_number_is_refused_saying_the_limit(old: str, new: str, where: str,
                                                      says: str) -> None:
    # Past these the arithmetic overflowed or lost its centimetres: a pose of -1e308 m
    # reached the slot assignment as an infinite distance ("cost matrix is infeasible",
    # a ValueError of scipy's), a dt of 1e-300 s asked for 2e301 steps.
    assert old in GOOD
    probs = _problems(GOOD.replace(old, new, 1))
    assert any(p.startswith(where) and says in p for p in probs), probs


def test_numbers_at_their_limits_load() -> None:
    text = (GOOD.replace("pose = [-2.0, 0.0, 0.0]", "pose = [-1e7, 0.0, 0.0]")
            .replace('id = "b"\n', 'id = "b"\nv_max = 1000.0\nomega_max = 1000.0\n'))
    sc = parse_scenario(text)
    assert sc.setup.robots[1].pose[0] == -1e7 and sc.setup.robots[1].tracker.v_max == 1e3


_ODD = [math.nan, math.inf, -1e308, 1e308, 2**70, 1e-300, -0.0, 0, -1, True, "", "**", "a/b",
        [], [1.0], [1.0, 2.0, 3.0], [[1.0, 2.0]], {}, {"a": 1}]


def _places(d: Any, at: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every key path of a parsed TOML document."""
    out: list[tuple[Any, ...]] = []
    items = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, list) else ()
    for k, v in items:
        out.append((*at, k))
        out.extend(_places(v, (*at, k)))
    return out


@settings(max_examples=150, deadline=None, derandomize=True)
@given(st.data())
def test_a_mangled_example_loads_or_is_refused_as_a_scenario(data: st.DataObject) -> None:
    # One to three values of an example file replaced by odd ones (NaN, 1e308, strings,
    # lists) or deleted: the loader loads it or raises a ScenarioError, nothing else.
    # (A pose of -1e308 m came out as scipy's ValueError from the slot assignment.)
    path = data.draw(st.sampled_from(sorted(EX.glob("*.toml"))), label="file")
    doc = tomllib.loads(path.read_text())
    for _ in range(data.draw(st.integers(1, 3), label="edits")):
        places = _places(doc)
        if not places:
            break
        *head, last = data.draw(st.sampled_from(places), label="where")
        box: Any = doc
        for k in head:
            box = box[k]
        if data.draw(st.booleans(), label="delete"):
            del box[last]
        else:
            box[last] = copy.deepcopy(data.draw(st.sampled_from(_ODD), label="value"))
    try:
        text = tomli_w.dumps(doc)
    except (TypeError, ValueError):
        return  # (no TOML holds it: None in a list, a NaN key)
    try:
        parse_scenario(text)
    except ScenarioError:
        pass
