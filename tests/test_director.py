"""Director snapshots: a restored director carries on exactly where the first one was."""

from __future__ import annotations

import json
import math
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from formation_lib.director import Director
from formation_lib.errors import FormationError
from formation_lib.graph import FormationGraph
from formation_lib.scenario import load_scenario
from formation_lib.shapes import SHAPES

_junk = st.recursive(
    st.none() | st.booleans() | st.floats() | st.integers(-2**64, 2**64) | st.text(max_size=6)
    | st.sampled_from(["R1", "R2", "R3", "R4", "local", "global"]),
    lambda ch: st.lists(ch, max_size=4) | st.dictionaries(st.text(max_size=4), ch, max_size=3),
    max_leaves=8)
_option_names = st.sampled_from(["spacing", "architecture", "order", "orientation", "angle",
                                 "span", "sides", "cols", "name", "n", "self", "shape",
                                 "version", "ids"]) | st.text(max_size=6)


def _poses(setup):
    start = {r.id: r.pose for r in setup.robots}
    return lambda rid: start[rid]


@pytest.mark.parametrize("example", ["ex2_diamond_init", "ex3_mobile_line_dp"])
def test_snapshot_round_trip_through_json(example: str) -> None:
    setup = load_scenario(f"examples/{example}.toml").setup
    pose_of = _poses(setup)
    d = Director(setup)
    d.start(0.0, pose_of)
    if d.runner is not None:
        d.step(0.1, pose_of, {d.runner.steps[0].robot})
    ids = list(d.graph.ids)
    d.change("reshape", {"shape": "column", "spacing": 1.5}, 1.0, pose_of)
    snap = json.loads(json.dumps(d.snapshot(1.0)))

    e = Director(setup)
    assert e.restore(snap) == 1.0
    assert e.graph.version == d.graph.version
    assert e.graph.to_dict() == d.graph.to_dict()
    assert {r: c.to_dict() for r, c in e.commands.items()} == {
        r: c.to_dict() for r, c in d.commands.items()}
    assert e.laws == d.laws and e.shape == d.shape
    if d.runner is not None:
        assert e.runner is not None
        assert e.runner.started == d.runner.started and e.runner.finished == d.runner.finished
    # The next change gives both the same commands and the same version.
    a = d.change("remove", {"id": ids[-1]}, 2.0, pose_of)
    b = e.change("remove", {"id": ids[-1]}, 2.0, pose_of)
    assert {r: c.to_dict() for r, c in a.commands.items()} == {
        r: c.to_dict() for r, c in b.commands.items()}
    assert e.graph.version == d.graph.version


def test_restore_refuses_a_broken_snapshot_and_keeps_its_state() -> None:
    setup = load_scenario("examples/ex3_mobile_line_dp.toml").setup
    d = Director(setup)
    before = d.graph.to_dict()
    snap = d.snapshot(0.0)
    snap["graph"]["A"] = [[1]]
    with pytest.raises(FormationError):
        d.restore(snap)
    with pytest.raises(FormationError, match="invalid snapshot"):
        d.restore({"graph": before})
    assert d.graph.to_dict() == before


@settings(max_examples=150, deadline=None)
@given(path=st.sampled_from([("t",), ("motions",), ("shape",), ("laws",), ("commands",),
                             ("plan",), ("plan", "started"), ("plan", "finished"),
                             ("graph", "D"), ("laws", "anchor"), ("motions", "R1")]),
       junk=_junk)
def test_a_snapshot_with_anything_in_one_field_restores_or_changes_nothing(
        path: tuple[str, ...], junk: object) -> None:
    # A state file is ours, but a hand edit or a bad disk may put anything anywhere.
    setup = load_scenario("examples/ex1_line_init.toml").setup  # (with a plan)
    d = Director(setup)
    snap = json.loads(json.dumps(d.snapshot(0.0)))
    node = snap
    for k in path[:-1]:
        node = node.setdefault(k, {}) if isinstance(node.get(k), dict) else node[k]
    node[path[-1]] = junk
    before = json.dumps(d.snapshot(0.0), sort_keys=True)
    try:
        d.restore(snap)
    except FormationError as exc:
        assert str(exc)
        assert json.dumps(d.snapshot(0.0), sort_keys=True) == before


@pytest.mark.parametrize("architecture", ["local", "global"])
def test_a_robot_back_from_a_hang_takes_the_slot_nearest_to_it(architecture: str) -> None:
    """Removed (hung), then back where it was: the nearest slot, not the column's tail;
    a robot that joins anew still goes to the tail."""
    from formation_lib.scenario import open_formation

    setup = open_formation("column", 1.0, architecture=architecture).setup
    pose = {f"r{k}": (-1.0 * k, 0.0, 0.0) for k in range(6)}
    d = Director(setup)
    for rid in pose:
        d.change("attach", {"id": rid}, 0.0, pose.__getitem__)
    slots = d.graph.slots({"r0": pose["r0"]})
    assert [round(slots[r][0], 9) for r in pose] == [-1.0 * k for k in range(6)]
    d.change("remove", {"id": "r2"}, 1.0, pose.__getitem__)
    pose["r2"] = (-2.1, 0.2, 0.0)  # it barely moved while it was out
    d.change("attach", {"id": "r2", "slot": "nearest"}, 2.0, pose.__getitem__)
    slots = d.graph.slots({"r0": pose["r0"]})
    assert_allclose([slots[r][:2] for r in pose], [(-1.0 * k, 0.0) for k in range(6)],
                    atol=1e-9)
    # A newcomer at the same place goes to the tail (the next free slot), and nobody
    # else moves - r2, now last in id order, included.
    pose["r6"] = (-2.1, 0.2, 0.0)
    d.change("attach", {"id": "r6"}, 3.0, pose.__getitem__)
    slots = d.graph.slots({"r0": pose["r0"]})
    assert_allclose([slots[r][:2] for r in pose], [(-1.0 * k, 0.0) for k in range(7)],
                    atol=1e-9)
    # A hole closes by one slot each behind it; the newcomer goes behind them.
    d.change("remove", {"id": "r3"}, 4.0, pose.__getitem__)
    d.change("attach", {"id": "r7"}, 5.0, pose.__getitem__)
    slots = d.graph.slots({"r0": pose["r0"]})
    want = {"r0": 0, "r1": 1, "r2": 2, "r4": 3, "r5": 4, "r6": 5, "r7": 6}
    assert_allclose([slots[r][:2] for r in want], [(-1.0 * k, 0.0) for k in want.values()],
                    atol=1e-9)


def test_a_robot_joins_after_a_reshape_that_named_its_order() -> None:
    from formation_lib.scenario import open_formation

    setup = open_formation("column", 1.0).setup
    pose = {f"r{k}": (-1.0 * k, 0.0, 0.0) for k in range(4)}
    d = Director(setup)
    for rid in pose:
        d.change("attach", {"id": rid}, 0.0, pose.__getitem__)
    d.change("reshape", {"shape": "line", "spacing": 1.5, "order": ["r2", "r0", "r1", "r3"]},
             1.0, pose.__getitem__)
    pose["r4"] = (-5.0, 0.0, 0.0)
    d.change("attach", {"id": "r4"}, 2.0, pose.__getitem__)
    # Into the line's next slot, the others where the ordered reshape put them.
    want = FormationGraph.from_shape(["r2", "r0", "r1", "r3", "r4"], "line", spacing=1.5)
    got, slots = d.graph.slots({"r2": (0.0, 0.0, 0.0)}), want.slots({"r2": (0.0, 0.0, 0.0)})
    assert sorted(got) == sorted(slots)
    assert_allclose([got[r] for r in slots], list(slots.values()), atol=1e-12)


def test_attach_nearest_without_poses_goes_to_the_tail_and_works_on_a_split() -> None:
    from formation_lib.scenario import open_formation

    setup = open_formation("column", 1.0, architecture="local").setup
    pose = {f"r{k}": (-1.0 * k, 0.0, 0.0) for k in range(5)}
    d = Director(setup)
    for rid in pose:
        d.change("attach", {"id": rid}, 0.0, pose.__getitem__)
    d.change("remove", {"id": "r1"}, 1.0, pose.__getitem__)

    def no_pose(rid: str) -> tuple[float, float, float]:
        raise FormationError("no pose", [f"robot {rid!r} has not published a pose"])
    d.change("attach", {"id": "r1", "slot": "nearest"}, 2.0, no_pose)
    assert d.graph.order()[-1] == "r1"  # no pose to go by: the tail
    # A split formation: attach deals the whole shape again (as it always has), the
    # robot coming back near the leader gets the slot behind it.
    d.change("split", {"at": "r3"}, 3.0, pose.__getitem__)
    d.change("remove", {"id": "r2"}, 4.0, pose.__getitem__)
    pose["r2"] = (-1.1, 0.0, 0.0)
    d.change("attach", {"id": "r2", "slot": "nearest"}, 5.0, pose.__getitem__)
    g = d.graph
    assert sorted(g.ids) == sorted(pose) and len(g.roots) == 1
    assert g.leader_of("r2") == "r0"


def _open(architecture: str, shape: str = "column") -> Director:
    from formation_lib.scenario import open_formation

    return Director(open_formation(shape, 1.0, architecture=architecture).setup)


@pytest.mark.parametrize("architecture", ["local", "global"])
@pytest.mark.parametrize("shape", ["column", "line", "wedge", "echelon"])
def test_robots_attached_together_get_the_slots_they_get_one_by_one(architecture: str,
                                                                    shape: str) -> None:
    """One attach of several robots (one version) deals the slots that attaching them one
    at a time deals, a hole closing up first, in both architectures. (Shapes whose slot
    k stays put as the shape grows: a grid or a circle re-lays its slots at every size,
    so one by one and together differ by the ties on the way.)"""
    pose = {f"r{k}": (-1.0 * k, 0.0, 0.0) for k in range(12)}
    one, many = _open(architecture, shape), _open(architecture, shape)
    for rid in list(pose)[:8]:
        one.change("attach", {"id": rid}, 0.0, pose.__getitem__)
    many.change("attach", {"ids": list(pose)[:8]}, 0.0, pose.__getitem__)
    assert many.graph.version == 1 and one.graph.version == 8
    for d in (one, many):
        d.change("remove", {"id": "r3"}, 1.0, pose.__getitem__)
    for rid in list(pose)[8:]:
        one.change("attach", {"id": rid}, 2.0, pose.__getitem__)
    v = many.graph.version
    ch = many.change("attach", {"ids": list(pose)[8:]}, 2.0, pose.__getitem__)
    assert many.graph.version == v + 1
    assert many.graph.architecture == one.graph.architecture == architecture
    a = one.graph.slots({"r0": (0.0, 0.0, 0.0)})
    b = many.graph.slots({"r0": (0.0, 0.0, 0.0)})
    assert sorted(a) == sorted(b)
    assert_allclose([b[r] for r in sorted(a)], [a[r] for r in sorted(a)], atol=1e-9)
    # Every robot whose command changed is told, the newcomers among them.
    assert {"r8", "r9", "r10", "r11"} <= set(ch.commands)
    assert all(c.version == many.graph.version for c in ch.commands.values())


def test_robots_back_together_from_a_hang_take_the_slots_nearest_to_them() -> None:
    pose = {f"r{k}": (-1.0 * k, 0.0, 0.0) for k in range(8)}
    d = _open("global")
    d.change("attach", {"ids": list(pose)}, 0.0, pose.__getitem__)
    for rid in ("r2", "r5"):
        d.change("remove", {"id": rid}, 1.0, pose.__getitem__)
    pose["r9"] = (-3.0, 0.1, 0.0)  # a newcomer, but with no slot to go by: the tail
    d.change("attach", {"ids": ["r5", "r9", "r2"], "slot": "nearest"}, 2.0,
             lambda r: pose[r] if r != "r9" else (math.nan,) * 3)
    slots = d.graph.slots({"r0": pose["r0"]})
    assert_allclose([slots[f"r{k}"][:2] for k in range(8)], [(-1.0 * k, 0.0) for k in range(8)],
                    atol=1e-9)
    assert_allclose(slots["r9"][:2], (-8.0, 0.0), atol=1e-9)


def test_an_attach_that_cannot_be_made_changes_nothing() -> None:
    pose = {f"r{k}": (-1.0 * k, 0.0, 0.0) for k in range(4)}
    d = _open("local")
    d.change("attach", {"ids": ["r0", "r1"]}, 0.0, pose.__getitem__)
    before = d.graph
    for ids, why in ((["r2", "r2"], "named twice"), (["r3", "r1"], "already in"),
                     ([], "no robot"), ("r2", "must be a list")):
        with pytest.raises(FormationError, match="cannot attach") as exc:
            d.change("attach", {"ids": ids}, 1.0, pose.__getitem__)
        assert why in str(exc.value.problems)
        assert d.graph is before
    with pytest.raises(FormationError, match="invalid formation graph") as exc:
        d.change("attach", {"ids": ["r2", "a/b"]}, 1.0, pose.__getitem__)
    assert "bad id 'a/b'" in str(exc.value.problems)
    assert d.graph is before


def test_attach_keeps_the_architecture_of_a_shape_named_without_one() -> None:
    """A global formation reshaped by name alone stays global as robots join (the grown
    graph, with the newcomer not yet linked, has two roots and read as local)."""
    pose = {f"r{k}": (-1.0 * k, 0.0, 0.0) for k in range(5)}
    d = _open("global")
    d.change("attach", {"ids": list(pose)[:4]}, 0.0, pose.__getitem__)
    d.change("reshape", {"shape": "line", "spacing": 1.0}, 1.0, pose.__getitem__)
    assert d.graph.architecture == "global"
    d.change("attach", {"id": "r4"}, 2.0, pose.__getitem__)
    assert d.graph.architecture == "global"


_OPS = st.lists(st.tuples(st.sampled_from(["join", "back", "remove"]),
                          st.integers(1, 4), st.integers(0, 10_000)), min_size=1, max_size=12)


@settings(max_examples=40, deadline=None)
@given(shape=st.sampled_from(["column", "line", "wedge", "grid", "circle"]),
       architecture=st.sampled_from(["global", "local"]), ops=_OPS)
def test_any_joins_and_removals_keep_the_shape_dealt_to_everyone(shape: str, architecture: str,
                                                                 ops: list) -> None:
    """Over random batches of joins (new robots at the tail, robots back near where they
    were) and removals: one version per change, the graph holds exactly the robots in it,
    and after every attach its slots are the shape's own for that many robots, one each."""
    from formation_lib.shapes import make_shape

    d = _open(architecture, shape)
    pose: dict[str, tuple[float, float, float]] = {}
    inside: list[str] = []
    out: list[str] = []  # removed: may come back
    fresh = 0
    for kind, k, seed in ops:
        v = d.graph.version
        if kind == "remove":
            if len(inside) < 2:
                continue
            rid = inside[seed % len(inside)]
            d.change("remove", {"id": rid}, 0.0, pose.__getitem__)
            inside.remove(rid)
            out.append(rid)
        else:
            if kind == "back" and out:
                rids = out[:k]
                del out[:k]
            else:
                rids = [f"n{fresh + i}" for i in range(k)]
                fresh += k
            for i, rid in enumerate(rids):
                pose[rid] = (-(seed % 7) - 1.3 * i, 0.1 * i, 0.0)
            d.change("attach", {"ids": rids, "slot": "nearest" if kind == "back" else "tail"},
                     0.0, pose.__getitem__)
            inside += rids
            n = len(inside)
            got = d.graph.offsets().values()
            want = make_shape(shape, n, spacing=1.0, architecture=architecture).offsets.tolist()
            # (in one order: rounded, so that -6e-17 and 0.0 sort alike)
            assert_allclose(sorted(got, key=lambda p: (round(p[0], 6), round(p[1], 6))),
                            sorted(want, key=lambda p: (round(p[0], 6), round(p[1], 6))),
                            atol=1e-9)
            assert len(d.graph.roots) == 1
        assert d.graph.version == v + 1
        assert sorted(d.graph.ids) == sorted(inside)


def test_split_takes_a_motion_of_its_own_and_refuses_bad_ones_changing_nothing() -> None:
    from formation_lib.errors import ParameterError

    sc = load_scenario("examples/ex3_mobile_line_dp.toml")
    d, pose = Director(sc.setup), _poses(sc.setup)
    before, cmds, motions = d.graph, dict(d.commands), dict(d.motions)
    # A falsy motion that is not None is no less wrong than "fast".
    for motion, why in (("fast", "motion must be a map"), (False, "motion must be a map"),
                        (0, "motion must be a map"), ("", "motion must be a map"),
                        ({"motion": "warp"}, "params.motion must be one of"),
                        ({"motion": "straight", "speed": -3.0}, "params.speed must be >= 0"),
                        ({"motion": "straight", "speed": "x"},
                         "params.speed must be a finite number")):
        with pytest.raises((FormationError, ParameterError)) as exc:
            d.change("split", {"at": "R4", "motion": motion}, 1.0, pose)
        text = str(exc.value)
        assert text.count(why) == 1, text  # named, and once
        assert d.graph is before and d.commands == cmds and d.motions == motions
    d.change("split", {"at": "R4", "motion": {"motion": "stationary"}}, 1.0, pose)
    assert d.graph.leader_of("R4") is None
    assert d.commands["R4"].law == "path" and d.commands["R4"].params["motion"] == "stationary"
    # Without a motion of its own, a new root goes on as the formation does, from its
    # own heading.
    d.change("split", {"at": "R3"}, 2.0, pose)
    p3 = d.commands["R3"].params
    assert p3["motion"] == sc.setup.laws.motion["motion"]
    assert p3["speed"] == sc.setup.laws.motion["speed"]
    assert_allclose(p3["heading"], pose("R3")[2])


_EX3 = load_scenario("examples/ex3_mobile_line_dp.toml")


@settings(max_examples=150, deadline=None)
@given(shape=st.sampled_from(sorted(SHAPES)), opts=st.dictionaries(_option_names, _junk,
                                                                   max_size=4))
def test_a_reshape_with_any_options_applies_or_is_refused_changing_nothing(
        shape: str, opts: dict[str, object]) -> None:
    # Every shape is a valid name here (the coordinator's fuzz test cannot send one, as it
    # must not change the graph): what its options do is refused by our own checks, never
    # by a Python error from deep inside.
    from formation_lib.errors import ParameterError

    d, pose = Director(_EX3.setup), _poses(_EX3.setup)
    before, cmds = d.graph, dict(d.commands)
    try:
        d.change("reshape", {"shape": shape, **opts}, 0.0, pose)
    except (FormationError, ParameterError) as exc:
        assert str(exc)
        assert d.graph is before and d.commands == cmds
    else:
        assert d.graph.version == before.version + 1


def test_a_removed_robot_is_told_to_stop_and_its_followers_are_re_attached() -> None:
    setup = load_scenario("examples/ex3_mobile_line_dp.toml").setup
    pose_of = _poses(setup)
    d = Director(setup)
    d.start(0.0, pose_of)
    assert d.graph.leader_of("R3") == "R2"
    out = d.change("remove", {"id": "R2"}, 1.0, pose_of)
    assert out.removed == ["R2"]
    idle = out.commands["R2"]
    assert (idle.law, idle.version) == ("idle", d.graph.version)
    assert out.commands["R3"].leader == "R1"  # re-attached, in the same change
    assert "R2" not in d.commands  # (no robot of the formation runs it)


def test_an_open_formation_reshaped_before_anyone_joined_gives_them_that_shape() -> None:
    """``formation shape polygon`` before any robot joined: kept, in the architecture the
    formation was to have, and the robots that join take its slots."""
    from formation_lib.scenario import open_formation

    d = Director(open_formation("column", 1.5, architecture="local").setup)
    d.start(0.0, lambda r: (0.0, 0.0, 0.0))
    d.change("reshape", {"shape": "polygon", "spacing": 2.0, "sides": 5}, 0.0,
             lambda r: (0.0, 0.0, 0.0))
    poses = {f"r{k}": (math.cos(k), math.sin(k), 0.0) for k in range(5)}
    d.change("attach", {"ids": list(poses)}, 0.0, lambda r: poses[r])
    want = FormationGraph.from_shape(d.graph.order(), "polygon", spacing=2.0, sides=5,
                                     architecture="local")
    assert d.graph.architecture == "local"
    assert d.graph.edges == want.edges


def test_a_change_that_would_overlap_two_bodies_is_refused_changing_nothing() -> None:
    # Example 3's robots are 0.25 m discs: slots closer than 0.5 m cannot all be held.
    sc = load_scenario("examples/ex3_mobile_line_dp.toml")
    d, pose = Director(sc.setup), _poses(sc.setup)
    d.start(0.0, pose)
    assert {r: s.radius for r, s in d.specs.items()} == {r: 0.25 for r in ("R1", "R2", "R3", "R4")}
    before, cmds = d.graph, dict(d.commands)
    refused = [
        ("reshape", {"shape": "column", "spacing": 0.4},
         "'R1' and 'R2' would overlap in their slots: 0.4 m apart, radii 0.25 + 0.25 m"),
        ("add", {"id": "R5", "pose": [9.0, 9.0, 0.0], "leader": "R2", "range": 0.3,
                 "angle": 0.0},
         "'R2' and 'R5' would overlap in their slots: 0.3 m apart, radii 0.25 + 0.25 m"),
        # A body of its own size: 1 m across, 0.7 m behind R4.
        ("add", {"id": "R5", "pose": [9.0, 9.0, 0.0], "radius": 0.5, "leader": "R4",
                 "range": 0.7, "angle": 0.0}, "radii 0.25 + 0.5 m"),
        # R4 2 m behind R2 on the echelon's line: where R3 is.
        ("set_leader", {"follower": "R4", "leader": "R2", "range": 2.0,
                        "angle": -math.pi / 4}, "'R3' and 'R4' share a slot"),
    ]
    for kind, args, why in refused:
        with pytest.raises(FormationError) as exc:
            d.change(kind, args, 1.0, pose)
        assert why in str(exc.value), exc.value
        assert d.graph is before and d.commands == cmds and "R5" not in d.specs
    # Bodies that touch in their slots (spacing 2r) are allowed, and a robot the change
    # gives no body to (no pose: simulated elsewhere, its size unsaid) is only held to
    # a slot of its own.
    d.change("reshape", {"shape": "column", "spacing": 0.5}, 1.0, pose)
    d.change("add", {"id": "R5", "leader": "R4", "range": 0.3, "angle": 0.0}, 2.0, pose)
    assert "R5" not in d.specs and d.graph.edge("R4", "R5") == (0.3, 0.0)


def test_a_formation_whose_bodies_overlap_in_their_slots_is_refused_at_the_start() -> None:
    import dataclasses

    from formation_lib.engine import RobotSpec, simulate

    sc = load_scenario("examples/ex3_mobile_line_dp.toml")
    big = dataclasses.replace(sc.setup, robots=tuple(
        RobotSpec(id=r.id, pose=r.pose, radius=1.2, tracker=r.tracker)
        for r in sc.setup.robots))
    with pytest.raises(FormationError, match="invalid formation") as exc:
        simulate(big, "vector")
    assert "'R1' and 'R2' would overlap in their slots: 2 m apart, radii 1.2 + 1.2 m" in str(
        exc.value)


def test_a_static_change_that_puts_a_slot_on_an_obstacle_is_refused_changing_nothing() -> None:
    import dataclasses

    import numpy as np

    sc = load_scenario("examples/ex2_diamond_init.toml")
    # A column from the anchor (4, 0) heading +x, 3 m apart, ends R4 at (-5, 0).
    setup = dataclasses.replace(sc.setup, circles=np.array([[-5.0, 0.3, 0.5],
                                                            [4.0, -2.7, 0.3]]))
    d, pose = Director(setup), _poses(setup)
    d.start(0.0, pose)
    before, cmds = d.graph, dict(d.commands)
    with pytest.raises(FormationError, match="a slot on an obstacle") as exc:
        d.change("reshape", {"shape": "column", "spacing": 3.0}, 1.0, pose)
    assert "'R4' would stand on circle0 at its target (-5, 0), radius 0.25 m" in str(exc.value)
    assert d.graph is before and d.commands == cmds
    d.change("reshape", {"shape": "column", "spacing": 2.0}, 1.0, pose)  # R4 at (-2, 0)
    assert d.commands["R4"].target == pytest.approx((-2.0, 0.0, 0.0))
    # A robot added with a body of its own: 2 m right of R1, 0.7 m from circle1's centre,
    # clear for the fleet's 0.25 m robots but not for its 0.6 m.
    joining = {"id": "R5", "pose": [0.0, -6.0, 0.0], "leader": "R1", "range": 2.0,
               "angle": math.pi / 2}
    with pytest.raises(FormationError, match="'R5' would stand on circle1 at its target "
                                             r"\(4, -2\), radius 0.6 m"):
        d.change("add", {**joining, "radius": 0.6}, 2.0, pose)
    assert "R5" not in d.specs and "R5" not in d.graph
    d.change("add", joining, 2.0, pose)
    assert d.specs["R5"].radius == 0.25


def test_what_a_robot_says_of_its_body_checks_what_it_is_given() -> None:
    """A robot simulated elsewhere (its own process) says its radius and top speed: the
    open formation it joins holds it to slots its body fits and it can keep."""
    from formation_lib.scenario import open_formation

    d = Director(open_formation("column", 1.0, architecture="global").setup)
    d.start(0.0, lambda r: (0.0, 0.0, 0.0))
    at = lambda r: (0.0, 0.0, 0.0)  # noqa: E731
    d.change("attach", {"ids": ["a", "b"]}, 0.0, at)  # (sizes unsaid: slots of their own)
    d.learn("b", radius=0.25, v_max=1.0)
    d.learn("big", radius=0.8, v_max=1.0)
    before = d.graph
    with pytest.raises(FormationError) as exc:
        d.change("attach", {"ids": ["big"]}, 0.0, at)
    assert ("'b' and 'big' would overlap in their slots: 1 m apart, radii 0.25 + 0.8 m"
            in str(exc.value))
    assert d.graph is before and d.problems() == []
    d.learn("big", radius=0.3, v_max=1.0)
    d.change("attach", {"ids": ["big"]}, 0.0, at)  # 1 m apart, 0.25 + 0.3 m: it fits
    # Said later, by a robot already in its slot: reported, not applied to the graph.
    d.learn("a", radius=0.8, v_max=1.0)
    assert d.problems() == ["'a' and 'b' would overlap in their slots: 1 m apart, "
                            "radii 0.8 + 0.25 m"]
    # The root to drive at 1.2 m/s: a follower whose top speed is 1 m/s cannot keep up.
    d.learn("a", radius=0.25, v_max=2.0)
    with pytest.raises(FormationError, match=re.escape(
            "'b' would need 1.2 m/s to keep its slot behind 'a' (driving at 1.2 m/s), "
            "more than its v_max 1 m/s")):
        d.change("move", {"motion": {"motion": "straight", "speed": 1.2}}, 0.0, at)
    assert d.specs["b"].pose == (0.0, 0.0, 0.0) and d.specs["b"].radius == 0.25


def test_a_setup_robot_that_says_its_body_keeps_its_start_pose_and_other_limits() -> None:
    sc = load_scenario("examples/ex3_mobile_line_dp.toml")
    d = Director(sc.setup)
    first = d.specs["R2"]
    d.learn("R2", radius=0.3, v_max=1.4)
    now = d.specs["R2"]
    assert (now.pose, now.mass, now.tracker.omega_max) == (first.pose, first.mass,
                                                          first.tracker.omega_max)
    assert (now.radius, now.tracker.v_max) == (0.3, 1.4)


def test_what_a_robot_said_goes_with_its_process() -> None:
    """``unlearn``: a robot's process is gone, and what it said of its body with it; the
    robot is known again as the setup made it, or not at all, however often it said."""
    sc = load_scenario("examples/ex3_mobile_line_dp.toml")
    d = Director(sc.setup)
    first = d.specs["R2"]
    d.learn("R2", radius=0.3, v_max=1.4)
    d.learn("R2", radius=0.4, v_max=1.2)
    d.learn("new", radius=0.8, v_max=1.0)
    d.unlearn("R2")
    d.unlearn("new")
    d.unlearn("R3")  # (said nothing: nothing to forget)
    assert d.specs["R2"] == first and "new" not in d.specs
    assert d.specs["R3"] == next(r for r in sc.setup.robots if r.id == "R3")
    d.learn("R2", radius=0.5, v_max=1.0)  # a new life says its own
    assert d.specs["R2"].radius == 0.5
    d.unlearn("R2")
    assert d.specs["R2"] == first


def test_a_split_motion_with_an_unknown_field_is_refused_by_name() -> None:
    """Unknown keys inside ``split.motion`` were taken silently (a typo of ``speed`` ran
    the default speed); unknown top-level keys were already refused."""
    from formation_lib.changes import Split
    from formation_lib.commands import LawConfig
    from formation_lib.director import apply_change

    g = FormationGraph.from_shape(["a", "b", "c"], "column", spacing=1.0, architecture="local")
    with pytest.raises(FormationError, match=r"unknown fields \['sped'\]"):
        apply_change(g, LawConfig(), {},
                     Split(at="b", motion={"motion": "straight", "sped": 0.3}))
    new, _, motions = apply_change(g, LawConfig(), {},
                                   Split(at="b", motion={"motion": "straight", "speed": 0.3}))
    assert motions["b"] == {"motion": "straight", "speed": 0.3}
