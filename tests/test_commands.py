"""A command either is refused naming what is wrong, or every law can run it.

``Command.problems`` is the one gate between the wire and the controller: whatever it lets
through, ``FleetController.set_command`` must take without a Python error, or a robot would
keep half of a new command (``set_command`` writes its columns one by one).
"""

from __future__ import annotations

import inspect
import math
import re
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_lib import TrackerParams
from formation_lib.commands import INIT_LAWS, KEEP_LAWS, LAWS, Command
from formation_lib.controller import FleetController
from formation_lib.errors import ParameterError

TRK = TrackerParams(v_max=1.0, omega_max=2.0)
#: What each law needs besides its params, valid.
BASE: dict[str, dict[str, Any]] = {
    "follow": {"leader": "r0", "range": 1.5, "angle": 0.3},
    "goto": {"target": [2.0, 1.0, 0.5]},
    "path": {}, "idle": {}, "hold": {}}
#: Every params key the controller reads (checked against its source below).
PARAMS = ("init", "keep", "k_s", "K", "handover", "printed_m", "printed_a", "chain", "motion",
          "speed", "heading", "radius", "waypoints", "loop")
GOOD: dict[str, list[Any]] = {"init": list(INIT_LAWS), "keep": list(KEEP_LAWS), "k_s": [0.5],
        "K": [1.5], "handover": [0.05], "printed_m": [0.3], "printed_a": [1.0],
        "motion": ["stationary", "straight", "circle", "waypoints"], "speed": [0.4],
        "heading": [0.2], "radius": [3.0], "waypoints": [[[1.0, 0.0], [2.0, 1.0]]],
        "loop": [True, False], "chain": [True, False]}

junk = st.recursive(
    st.none() | st.booleans() | st.floats() | st.integers(-2**64, 2**64) | st.text(max_size=5)
    | st.sampled_from(["relative", "pursuit", "waypoints", "circle"]),
    lambda ch: st.lists(ch, max_size=3) | st.dictionaries(st.text(max_size=3), ch, max_size=2),
    max_leaves=6)


def test_the_params_listed_here_are_every_one_the_controller_reads() -> None:
    from formation_lib.controller import _follow_params

    src = inspect.getsource(FleetController._apply) + inspect.getsource(_follow_params)
    assert set(re.findall(r'prm\.get\("(\w+)"', src)) == set(PARAMS)
    assert set(BASE) == set(LAWS)


def _run(cmd: Command) -> None:
    c = FleetController(2, TRK, 0.05)
    c.set_command(1, cmd, (0.0, 0.0, 0.0), 0.0)
    u, w = c.step(0.05, np.zeros((2, 3)), np.zeros((2, 2)), np.array([[1.0, 1.0, 0.0]] * 2),
                  np.zeros((2, 2)), np.ones(2, dtype=bool))
    assert np.isfinite(u).all() and np.isfinite(w).all()


@settings(max_examples=200, deadline=None)
@given(law=st.sampled_from(LAWS),
       params=st.dictionaries(st.sampled_from(PARAMS), junk, max_size=3),
       good=st.dictionaries(st.sampled_from(PARAMS), st.integers(0, 3), max_size=3))
def test_junk_params_are_refused_or_run(law: str, params: dict[str, Any],
                                        good: dict[str, int]) -> None:
    prm = {k: GOOD[k][i % len(GOOD[k])] for k, i in good.items()} | params
    try:
        cmd = Command.from_dict({"law": law, **BASE[law], "params": prm})
    except ParameterError as exc:
        assert str(exc).startswith("invalid command: ")
        return
    _run(cmd)


@pytest.mark.parametrize(("params", "why"), [
    ({"motion": "waypoints", "waypoints": 5}, "motion 'waypoints' needs a list of finite"),
    ({"motion": "straight", "waypoints": "ab"}, "motion 'waypoints' needs a list of finite"),
    ({"motion": "waypoints", "waypoints": [[1e9, 0.0]]}, "points within 1e+07 m of the origin"),
    ({"motion": "straight", "speed": 1e9},
     "params.speed must be at most 1000 m/s, got 1000000000.0"),
    ({"motion": "waypoints", "waypoints": [[1.0, 2.0]], "loop": "yes"},
     "params.loop must be true or false"),
    ({"printed_m": "x"}, "params.printed_m must be a finite number"),
    ({"printed_a": [1.0]}, "params.printed_a must be a finite number"),
    ({"k_s": math.nan}, "params.k_s must be a finite number"),
    ({"keep": "proportional", "K": 5.0}, "params.K must be the proportional-angle gain, in [1, 2]"),
    ({"K": 0.5}, "params.K must be the proportional-angle gain, in [1, 2] (eq. 24), got 0.5"),
    ({"k_s": -1.0}, "params.k_s must be >= 0, the range gain"),
    ({"handover": 0.0}, "params.handover must be > 0"),
    ({"printed_a": -1.0}, "params.printed_a must be > 0"),
])
def test_a_bad_param_is_named(params: dict[str, Any], why: str) -> None:
    law = "path" if "motion" in params else "follow"
    with pytest.raises(ParameterError) as exc:
        Command.from_dict({"law": law, **BASE[law], "params": params})
    assert str(exc.value).count(why) == 1, str(exc.value)


def test_a_refused_command_leaves_the_robot_as_it_was() -> None:
    c = FleetController(2, TRK, 0.05)
    old = Command.from_dict({"law": "path", "params": {"motion": "straight", "speed": 0.3}})
    c.set_command(1, old, (0.0, 0.0, 0.0), 0.0)
    before = (c.commands[1], int(c.law[1]), float(c.speed[1]), c.revision)
    bad = Command(law="follow", leader="r0", range=1.0, angle=0.2, params={"printed_m": "x"})
    with pytest.raises(ParameterError, match="printed_m"):
        c.set_command(1, bad, (0.0, 0.0, 0.0), 0.0)
    assert (c.commands[1], int(c.law[1]), float(c.speed[1]), c.revision) == before


@settings(max_examples=200, deadline=None)
@given(keep=st.sampled_from(KEEP_LAWS), init=st.sampled_from(INIT_LAWS),
       gain=st.sampled_from(["k_s", "K", "handover", "printed_m", "printed_a"]),
       value=st.floats(allow_nan=False, allow_infinity=False, min_value=-10, max_value=10))
def test_a_gain_out_of_its_range_is_refused_not_failed_at_every_step(
        keep: str, init: str, gain: str, value: float) -> None:
    """A K of 5 passed the check and then failed the proportional-angle law at every
    step: what the check lets through must run under every law that reads it."""
    try:
        cmd = Command.from_dict({"law": "follow", **BASE["follow"],
                                 "params": {"keep": keep, "init": init, gain: value}})
    except ParameterError as exc:
        assert f"params.{gain} must be" in str(exc)
        return
    c = FleetController(2, TRK, 0.05)
    c.set_command(1, cmd, (0.0, 0.0, 0.0), 0.0)
    for lead in ([1.0, 1.0, 0.0], [0.0, 1.5, 0.3]):  # far (init), then in the slot (keep)
        u, w = c.step(0.05, np.zeros((2, 3)), np.zeros((2, 2)), np.array([lead] * 2),
                      np.zeros((2, 2)), np.ones(2, dtype=bool))
        assert np.isfinite(u).all() and np.isfinite(w).all()


@pytest.mark.parametrize(("kw", "why"), [
    ({"K": 2.5}, "K must be the proportional-angle gain"), ({"k_s": -0.1}, "k_s must be >= 0"),
    ({"keep": "blob"}, "keep must be one of"), ({"init": "lnf"}, "init must be one of"),
    ({"handover": math.inf}, "handover must be a finite number")])
def test_a_law_config_out_of_range_is_refused_when_made(kw: dict[str, Any], why: str) -> None:
    """In the library too: a LawConfig with a gain out of range used to be taken and fail
    in the engine's first step (or, for a law it did not run, never)."""
    from formation_lib.commands import LawConfig

    with pytest.raises(ParameterError, match=f"invalid law config: {re.escape(why)}"):
        LawConfig(**kw)


# ----------------------------------------------------------------- many commands at once
def _state(c: FleetController) -> dict[str, Any]:
    return {k: (v.copy() if isinstance(v, np.ndarray) else list(v) if isinstance(v, list)
                else v) for k, v in vars(c).items() if not k.startswith("_lone")
            and not k.startswith("_group") and k != "revision"}


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(sorted(LAWS)), st.sampled_from(INIT_LAWS),
                          st.sampled_from(KEEP_LAWS), st.floats(0.3, 5.0),
                          st.floats(-1.4, 1.4)), min_size=1, max_size=12),
       st.randoms(use_true_random=False))
def test_set_commands_is_set_command_for_each(rows: list[tuple[str, str, str, float, float]],
                                              rnd: Any) -> None:
    n = len(rows) + 1
    P = np.array([[rnd.uniform(-5, 5), rnd.uniform(-5, 5), rnd.uniform(-3, 3)]
                  for _ in range(n)])
    shared = {"init": "relative", "keep": "pursuit", "k_s": 0.7}
    cmds = []
    for k, (law, init, keep, rng, ang) in enumerate(rows):
        params = ({"init": init, "keep": keep, "K": 1.2} if law == "follow" and k % 2
                  else shared if law == "follow" else
                  {"motion": "circle", "speed": 0.3, "radius": 4.0} if law == "path" else {})
        cmds.append((k + 1, Command(version=k, law=law, params=params,
                                    **{**BASE[law], **({"range": rng, "angle": ang}
                                                       if law == "follow" else {})})))
    one, many = FleetController(n, TRK, 0.05), FleetController(n, TRK, 0.05)
    for i, cmd in cmds:
        one.set_command(i, cmd, P[i], 1.5)
    many.set_commands(cmds, P, 1.5)
    a, b = _state(one), _state(many)
    assert a.keys() == b.keys()
    for key in a:
        _same(a[key], b[key], key)


def _same(a: Any, b: Any, what: str) -> None:
    if isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=what)
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b), what
        for x, y in zip(a, b, strict=True):
            _same(x, y, what)
    else:
        assert a == b, what


def test_set_commands_changes_nothing_when_one_is_bad() -> None:
    c = FleetController(3, TRK, 0.05)
    before = _state(c)
    good = Command(law="follow", leader="r0", range=2.0, angle=0.0)
    with pytest.raises(ParameterError, match="range must be finite"):
        c.set_commands([(1, good), (2, Command(law="follow", leader="r0", range=-1.0))],
                       np.zeros((3, 3)), 0.0)
    with pytest.raises(ParameterError, match="pose must be finite"):
        c.set_commands([(1, good)], np.full((3, 3), np.nan), 0.0)
    with pytest.raises(ParameterError, match="at most once"):
        c.set_commands([(1, good), (1, good)], np.zeros((3, 3)), 0.0)
    after = _state(c)
    for k in before:
        if isinstance(before[k], np.ndarray):
            np.testing.assert_array_equal(before[k], after[k], err_msg=k)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.fixed_dictionaries({
    "version": st.one_of(st.integers(-1, 3), st.just(True), st.floats(0, 2)),
    "law": st.sampled_from(sorted(LAWS) + ["fly"]),
    "leader": st.one_of(st.none(), st.sampled_from(["r0", "a/b", "*", "ok-1"])),
    "range": st.one_of(st.floats(allow_nan=True), st.integers(-2, 3), st.just("2")),
    "angle": st.one_of(st.floats(-4, 4), st.just(math.nan), st.just(math.pi)),
    "keep": st.sampled_from(list(KEEP_LAWS))}), min_size=1, max_size=6))
def test_links_ok_is_every_command_passing_its_own_checks(rows: list[dict[str, Any]]) -> None:
    from formation_lib.commands import links_ok

    cmds = [Command(version=r["version"], law=r["law"], leader=r["leader"], range=r["range"],
                    angle=r["angle"], params={"keep": r["keep"]},
                    target=(1.0, 2.0, 0.0) if r["law"] == "goto" else None) for r in rows]
    assert links_ok(cmds) == all(not c._link_problems() for c in cmds)


def test_a_goto_target_past_the_coordinate_limit_is_refused() -> None:
    with pytest.raises(ParameterError, match=re.escape("a target within 1e+07 m of the origin")):
        Command.from_dict({"law": "goto", "target": [0.0, -1e300, 0.0]})
    assert Command.from_dict({"law": "goto", "target": [1e7, -1e7, 0.0]}).target is not None
