"""The examples reproduce the paper's Examples 1-3 and Fig. 4, and cross an obstacle field."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from formation_lib.engine import Result, simulate
from formation_lib.metrics import summary
from formation_lib.scenario import Scenario, load_scenario

EX = Path(__file__).resolve().parent.parent / "examples"


def _run(name: str) -> tuple[dict[str, Any], Result, Scenario]:
    sc = load_scenario(EX / f"{name}.toml")
    r = simulate(sc.setup, sc.engine)
    s = summary(r, sc.anchor)
    assert sc.check(s) == [], sc.check(s)
    return s, r, sc


def test_example1_static_line_at_minus_45_degrees() -> None:
    s, r, sc = _run("ex1_line_init")
    assert len(s["slots"]) == 4
    for slot in s["slots"]:
        assert slot["slot_error"] <= 0.01
        assert abs(slot["heading_error_deg"]) <= 1.0
    final = r.poses[-1]
    assert np.all(np.abs(np.degrees(np.angle(np.exp(1j * (final[:, 2] + math.pi / 4))))) <= 1.0)
    assert r.contacts == 0
    # The robots end on one line through the anchor, perpendicular to -45 deg.
    normal = np.array([math.cos(-math.pi / 4), math.sin(-math.pi / 4)])
    assert np.all(np.abs((final[:, :2] - [2.0, 0.0]) @ normal) <= 0.01)


def test_example2_static_diamond() -> None:
    s, r, sc = _run("ex2_diamond_init")
    assert all(x["slot_error"] <= 0.01 and abs(x["heading_error_deg"]) <= 1.0
               for x in s["slots"])
    P = {rid: r.poses[-1, k] for k, rid in enumerate(r.ids)}
    a = 3.0 / math.sqrt(2)
    # Fig. 5 with R1 leading at (4, 0): R2 left-behind, R3 right-behind, R4 behind.
    for rid, (x, y) in {"R1": (4, 0), "R2": (4 - a, a), "R3": (4 - a, -a),
                        "R4": (4 - 2 * a, 0)}.items():
        assert math.hypot(P[rid][0] - x, P[rid][1] - y) <= 0.01
    assert r.contacts == 0


def test_example3_mobile_line_by_deviated_pursuit() -> None:
    s, r, sc = _run("ex3_mobile_line_dp")
    assert s["max_range_error"] <= 0.01 and s["max_angle_error_deg"] <= 1.0
    assert all(x["mode"] == "keep" for x in s["slots"])
    # The leader kept its straight line at 0.5 m/s the whole time.
    lead = r.poses[:, r.ids.index("R1")]
    assert np.allclose(lead[:, 1], 0.0, atol=1e-12)
    assert math.isclose(lead[-1, 0], 0.5 * r.t[-1], rel_tol=1e-9)


@pytest.mark.slow  # 8-10 s: the default suite keeps to its budget (see pyproject.toml)
def test_circle_from_line_one_after_another() -> None:
    s, r, sc = _run("circle_from_line")
    steps = [e for e in r.events if e["kind"] == "plan_step"]
    phases = [e["detail"]["phase"] for e in steps]
    assert phases == ["line"] * 6 + ["shape"] * 6
    # One after one: plan steps start at distinct, increasing times in the shape phase.
    t_shape = [e["t"] for e in steps if e["detail"]["phase"] == "shape"]
    assert all(b > a for a, b in zip(t_shape[1:], t_shape[2:], strict=False))
    assert s["max_slot_error"] <= 0.02 and r.contacts == 0


@pytest.mark.slow  # 9-12 s
def test_twenty_robots_cross_the_obstacle_field() -> None:
    s, r, sc = _run("obstacle_field_20")
    assert len(s["robots"]) == 20
    assert s["min_clearance"] >= 0.0 and s["contacts"] == 0
    assert s["max_slot_error"] <= 0.1
    # They really went through the field (x from 0 to beyond the last obstacle).
    assert np.nanmin(r.poses[-1, :, 0]) > r.circles[:, 0].max()


@pytest.mark.slow  # 8-9 s: three processes and a figure
def test_formation_run_writes_outputs_and_checks_expectations(tmp_path: Path) -> None:
    out = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "services.cli", "run",
                          str(EX / "ex3_mobile_line_dp.toml"), "--out", str(out), "--quiet"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    for suffix in (".npz", ".csv", ".summary.json", ".png"):
        assert (out / f"ex3_mobile_line_dp{suffix}").stat().st_size > 0
    summ = json.loads((out / "ex3_mobile_line_dp.summary.json").read_text())
    assert summ["expect_failures"] == [] and summ["engine"] == "pymunk"
    data = np.load(out / "ex3_mobile_line_dp.npz")
    assert data["poses"].shape[1:] == (4, 3)
    header = (out / "ex3_mobile_line_dp.csv").read_text().splitlines()[0]
    assert header == "t,id,x,y,theta,v,omega,mode"
    # An impossible expectation fails the run with exit code 1.
    strict = tmp_path / "strict.toml"
    strict.write_text((EX / "ex3_mobile_line_dp.toml").read_text()
                      .replace("duration = 120.0", "duration = 5.0")
                      .replace("max_slot_error = 0.02", "max_slot_error = 0.0001"))
    res = subprocess.run([sys.executable, "-m", "services.cli", "run", str(strict), "--out",
                          str(out), "--quiet", "--no-figure", "--engine", "vector"],
                         capture_output=True, text=True)
    assert res.returncode == 1 and "FAILED max_slot_error" in res.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("duration = -1\n")
    res = subprocess.run([sys.executable, "-m", "services.cli", "run", str(bad)],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "duration" in res.stderr


def test_sweep_example_compares_keep_laws_and_gains(tmp_path: Path) -> None:
    """examples/sweep.py: one row per combination, as the library measures it - deviated
    pursuit holds Example 3's echelon at every gain, proportional angle holds the range
    and ends a column (docs/laws.md); a gain out of range is a row that says why."""
    out = tmp_path / "sweep.csv"
    res = subprocess.run(
        [sys.executable, str(EX / "sweep.py"), str(EX / "ex3_mobile_line_dp.toml"),
         "--set", "keep=pursuit,proportional", "--set", "K=1.5,3", "--duration", "40",
         "--engine", "vector", "--csv", str(out)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert lines[0].startswith("| keep | K | settle_s |") and len(lines) == 2 + 4
    import csv

    rows = list(csv.DictReader(out.open()))
    assert [(r["keep"], r["K"]) for r in rows] == [
        ("pursuit", "1.5"), ("pursuit", "3.0"), ("proportional", "1.5"), ("proportional", "3.0")]
    dp, pa = rows[0], rows[2]
    assert dp["expect"] == "pass" and 0 < float(dp["settle_s"]) < 40
    assert float(dp["angle_err_deg"]) < 1.0 and float(dp["range_err_m"]) < 0.01
    assert float(pa["range_err_m"]) < 1e-3 and abs(float(pa["angle_err_deg"]) - 45.0) < 0.5
    assert pa["settle_s"] == "" and pa["expect"].startswith("max_slot_error")
    for bad in (rows[1], rows[3]):
        assert bad["expect"].startswith("refused: invalid law config: K must be")
    # The same runs as the library's, row for row.
    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    summ = sc.summary(sc.with_laws(keep="pursuit", K=1.5).run("vector", duration=40.0))
    assert math.isclose(float(dp["range_err_m"]), summ["max_range_error"], rel_tol=1e-9)


def test_sweep_example_refuses_what_it_cannot_sweep() -> None:
    for argv, why in ((["--set", "speed=1"], "NAME one of"), (["--set", "K=x"], "K: could not"),
                      (["--set", "K=1", "--set", "K=2"], "set twice")):
        res = subprocess.run([sys.executable, str(EX / "sweep.py"),
                              str(EX / "ex3_mobile_line_dp.toml"), *argv],
                             capture_output=True, text=True, timeout=60)
        assert res.returncode == 2 and why in res.stderr, res.stderr


def test_a_summary_says_when_the_run_met_its_range_and_angle_criteria() -> None:
    """Example 3's summary: ``settled_at`` is the step from which every edge stays within
    ``max_range_error`` and ``max_angle_error``, the step before it is not."""
    from formation_lib.metrics import edge_error_series

    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    res = sc.run("vector")
    s = sc.summary(res)
    at = s["settled_at"]
    assert at is not None and 0 < at < res.t[-1]
    k = int(round(at / sc.setup.dt))
    _, re, ae = edge_error_series(res)
    within = np.asarray(((np.abs(re) <= sc.expect["max_range_error"])
                         & (np.abs(ae) <= sc.expect["max_angle_error"])).all(axis=1))
    assert within[k:].all() and not within[k - 1]
    assert json.loads(json.dumps(s))["settled_at"] == at
    # No range criterion, no claim.
    assert "settled_at" not in load_scenario(EX / "ex1_line_init.toml").summary(res)
