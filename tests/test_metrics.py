"""Run metrics over time: the edge errors at every step and the settle time, against
analytic cases (the range term of deviated pursuit makes the range error an exact
exponential, docs/laws.md)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from test_scenario import GOOD

from formation_lib import parse_scenario
from formation_lib.errors import ParameterError
from formation_lib.metrics import edge_error_series, edge_errors, settle_time


def column(*, duration: float, x: float, k_s: float) -> str:
    """test_scenario's two-robot column, the follower at ``x`` (its slot: -2 m), kept by
    deviated pursuit from the first step with range gain ``k_s``."""
    return (GOOD.replace("duration = 10.0", f"duration = {duration}")
            .replace("pose = [-2.0, 0.0, 0.0]", f"pose = [{x}, 0.0, 0.0]")
            .replace('law = "relative"', 'law = "none"')
            .replace("[[robots]]", "[defaults]\nv_max = 2.0\nomega_max = 2.0\n\n[[robots]]", 1)
            + f"k_s = {k_s}\n")


def _steps_to(e1: float, k_s: float, dt: float, tol: float) -> int:
    """The first k >= 1 with ``|e1| (1 - k_s dt)^(k-1) <= tol``."""
    if abs(e1) <= tol:
        return 1
    return 1 + math.ceil(math.log(abs(e1) / tol) / -math.log(1 - k_s * dt))


@pytest.mark.parametrize(("k_s", "e0", "tol"), [(0.5, 1.0, 0.01), (1.0, 1.0, 1e-3),
                                                (0.25, -0.8, 0.05), (2.0, 0.5, 1e-4),
                                                (0.5, 0.0, 0.02)])
def test_settle_time_of_an_exponential_range_error(k_s: float, e0: float, tol: float) -> None:
    """A follower on its leader's line of sight, ``e0`` m off its range: deviated pursuit
    with the range term makes ``e' = -k_s e``. In steps of dt, at step k a robot acts on
    its leader's state of step k-1, so ``e_k = e_1 (1 - k_s dt)^(k-1)``; the first step
    differs, as the leader's speed of step 0 is 0 (the follower drives at ``k_s e0``, not
    below 0: a unicycle does not reverse) while the leader moves off at 0.5 m/s."""
    dt, v_leader = 0.05, 0.5
    sc = parse_scenario(column(duration=30.0, x=-2.0 - e0, k_s=k_s))
    res = sc.run("vector")
    edges, re, ae = edge_error_series(res)
    assert edges == [("a", "b")]
    e1 = e0 + v_leader * dt - max(0.0, k_s * e0) * dt
    k = np.arange(1, len(res.t))
    np.testing.assert_allclose(re[1:, 0], e1 * (1 - k_s * dt) ** (k - 1), rtol=1e-9,
                               atol=1e-12)
    assert re[0, 0] == pytest.approx(e0, abs=1e-12)
    np.testing.assert_allclose(ae, 0.0, atol=1e-9)
    got = settle_time(res, range_tol=tol)
    assert got is not None
    first = 0 if abs(e0) <= tol and abs(e1) <= tol else _steps_to(e1, k_s, dt, tol)
    assert math.isclose(got, first * dt, rel_tol=1e-12, abs_tol=1e-12)
    assert settle_time(res, range_tol=tol, angle_tol=1e-6) == got
    # Not yet within a tolerance it reaches only after the 30 s run.
    assert settle_time(res, range_tol=abs(e1) * (1 - k_s * dt) ** (len(res.t) + 5)) is None


def test_the_series_ends_on_the_final_edge_errors() -> None:
    sc = parse_scenario(column(duration=5.0, x=-3.5, k_s=0.5))
    res = sc.run("pymunk")
    edges, re, ae = edge_error_series(res)
    final = edge_errors(res.graph, res.ids, res.poses[-1])
    np.testing.assert_allclose(re[-1], [final[e][0] for e in edges], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ae[-1], [final[e][1] for e in edges], rtol=0, atol=1e-12)
    assert re.shape == ae.shape == (len(res.t), 1)


def test_an_absent_robot_is_not_settled() -> None:
    sc = parse_scenario(column(duration=5.0, x=-2.0, k_s=0.5))
    res = sc.run("vector")
    assert settle_time(res, range_tol=0.03) == 0.0  # in its slot but for step 1's 2.5 cm
    res.poses[-1, 1] = np.nan  # the follower gone at the end
    assert np.isnan(edge_error_series(res)[1][-1, 0])
    assert settle_time(res, range_tol=1.0) is None


@pytest.mark.parametrize("kw", [{"range_tol": -1.0}, {"range_tol": math.nan},
                                {"range_tol": 0.1, "angle_tol": -0.1}])
def test_a_tolerance_that_is_no_tolerance_is_refused(kw: dict[str, Any]) -> None:
    sc = parse_scenario(column(duration=1.0, x=-2.0, k_s=0.5))
    with pytest.raises(ParameterError, match="_tol must be a finite number >= 0"):
        settle_time(sc.run("vector"), **kw)


def test_a_graph_of_other_robots_is_refused_by_name() -> None:
    from formation_lib import FormationError, FormationGraph

    res = parse_scenario(column(duration=1.0, x=-2.0, k_s=0.5)).run("vector")
    other = FormationGraph(["a", "z"], {("a", "z"): (2.0, 0.0)})
    with pytest.raises(FormationError, match="the graph names robots the run does not have"
                       ) as exc:
        settle_time(res, range_tol=0.1, graph=other)
    assert exc.value.problems == ["no robot 'z' in the run"]


def test_pose_differences_compare_what_both_runs_have() -> None:
    """Steps both runs have, robots both have, poses both know; headings wrapped."""
    from formation_lib.metrics import pose_differences

    a = np.zeros((5, 2, 3))
    b = np.zeros((4, 2, 3))
    a[3, 0] = (0.3, 0.4, np.pi - 1e-3)  # 0.5 m off, heading 2e-3 rad off across +-pi
    b[3, 0, 2] = -np.pi + 1e-3
    a[1, 1] = np.nan  # robot y absent at step 1 of the run
    got = pose_differences(["x", "y"], a, ["y", "x"], b[:, ::-1], tol=0.1)
    assert got["steps"] == 4 and got["only_in_run"] == [] == got["only_in_reference"]
    x, y = got["robots"]["x"], got["robots"]["y"]
    assert x["steps_compared"] == 4 and x["first_over_tol"] == 3
    np.testing.assert_allclose([x["max_position_m"], x["max_heading_rad"]], [0.5, 2e-3],
                               rtol=1e-9)
    assert y == {"steps_compared": 3, "max_position_m": 0.0, "max_heading_rad": 0.0,
                 "first_over_tol": None}
    got = pose_differences(["x", "z"], a, ["x", "y"], b)
    assert got["only_in_run"] == ["z"] and got["only_in_reference"] == ["y"]
    assert list(got["robots"]) == ["x"]
    with pytest.raises(ParameterError, match=r"poses must be \(K, 3, 3\) for its 3 ids"):
        pose_differences(["x", "y", "z"], a, ["x"], b[:, :1])
    with pytest.raises(ParameterError, match="tol must be a finite number >= 0"):
        pose_differences(["x", "y"], a, ["x", "y"], b, tol=-1)
