"""`formation demo` end to end: separate OS processes, a killed robot, a clean exit."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader


@pytest.mark.slow  # 30-60 s here: .ci/run runs it after the default suite
def test_demo_with_four_robots(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    res = subprocess.run([sys.executable, "-m", "services.cli", "demo", "--robots", "4",
                          "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "killed robot R4" in res.stdout
    summ = json.loads((out / "summary.json").read_text())
    assert summ["failures"] == [] and summ["lost"] == ["R4"]
    assert summ["max_range_error"] <= 0.05 and summ["steps"] == 4300
    # Every phase held the story's tolerances as it ended, read back from the recording.
    assert [p["until"] for p in summ["phases"]] == ["move + reshape", "reshape", "kill R4",
                                                   "split", "rejoin"]
    assert all(p["held"] for p in summ["phases"]), summ["phases"]
    assert (out / "demo.png").stat().st_size > 0
    # The run's own scenario is kept with its outputs, and is the story for 4 robots.
    from formation_lib.scenario import load_scenario
    sc = load_scenario(out / "demo.toml")
    assert [r.id for r in sc.setup.robots] == ["R1", "R2", "R3", "R4"]
    with (out / "run.mcap").open("rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        n = sum(1 for _ in reader.iter_messages())
    assert n > summ["pose_messages"]
    # The recording replays into a figure.
    png = tmp_path / "replay.png"
    res = subprocess.run([sys.executable, "-m", "services.cli", "plot", str(out / "run.mcap"),
                          "-o", str(png)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and png.stat().st_size > 0, res.stderr
    # Every process ended (the demo waits for them); no stray session kept one alive.
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert str(out) not in ps


@pytest.mark.slow  # about 25 s
def test_demo_with_its_robots_in_two_host_processes(tmp_path: Path) -> None:
    """--hosts: the same story, its robots shared out over two processes and the robot it
    kills alone in a third (killing it kills one robot)."""
    out = tmp_path / "demo"
    res = subprocess.run([sys.executable, "-m", "services.cli", "demo", "--robots", "8",
                          "--hosts", "2", "--out", str(out)], capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "8 robots in 2 host processes (and R8 alone)" in res.stdout
    assert "killed robot R8" in res.stdout
    summ = json.loads((out / "summary.json").read_text())
    assert summ["failures"] == [] and summ["lost"] == ["R8"]
    assert all(p["held"] for p in summ["phases"]), summ["phases"]
    assert sorted(f.name for f in out.glob("*.log")) == [
        "R8.log", "coordinator.log", "hostR1.log", "hostR2.log", "logger.log", "router.log"]


@pytest.mark.parametrize(("args", "why"), [
    (["--robots", "2"], "at least 4 robots"),
    (["--robots", "201"], "at most 200, got 201 (for more robots on one machine, host them"),
    (["--robots", "10001", "--hosts", "4"], "at most 10000 robots in host processes"),
    (["--robots", "8", "--hosts", "65"], "--hosts must be 0 (a process per robot) to 64"),
])
def test_demo_refuses_a_robot_count_it_cannot_run(tmp_path: Path, args: list[str],
                                                   why: str) -> None:
    """Refused before anything starts or is made: no process, no output directory."""
    out = tmp_path / "demo"
    res = subprocess.run([sys.executable, "-m", "services.cli", "demo", *args,
                          "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and why in res.stderr
    assert not out.exists()


def test_a_second_demo_in_the_same_directory_is_refused(tmp_path: Path) -> None:
    """While a demo holds its directory (here: this test holds the lock as a running
    demo does), another one there is refused before it starts anything."""
    import fcntl

    out = tmp_path / "demo"
    out.mkdir()
    with (out / ".demo.lock").open("w") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        res = subprocess.run([sys.executable, "-m", "services.cli", "demo", "--out", str(out)],
                             capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "another demo is running in" in res.stderr
    assert sorted(p.name for p in out.iterdir()) == [".demo.lock"]  # nothing written


@pytest.mark.parametrize("kill_at", [None, 10.0])
def test_the_story_for_any_robot_count_rejoins_the_robot_split_off_where_it_left(
        tmp_path: Path, kill_at: float | None) -> None:
    """The story's rejoin puts R3 back in the slot it left, whoever leads it there (that
    depends on the robot count, and on a robot killed before the reshapes): the loader
    refuses a rejoin onto a taken slot. A fixed leader and offset were refused for 16
    counts from 4 to 40 (``formation demo --robots 10`` stopped at once)."""
    from formation_lib.director import apply_change
    from formation_lib.engine import Event
    from formation_lib.scenario import load_scenario
    from services.demo import KILL_AT, demo_scenario, story_victim

    for n in [*range(4, 41), 200]:
        sc = load_scenario(demo_scenario(n, None, tmp_path / "demo.toml", kill_at))
        su = sc.setup
        t_kill = KILL_AT * su.duration if kill_at is None else kill_at
        kill = Event(t=t_kill, kind="remove", args={"id": story_victim(su, t_kill)})
        # (the coordinator removes a robot it lost)
        motions: dict[str, Mapping[str, Any]] = {}
        g, laws = su.graph, su.laws
        before = None
        for ev in sorted([*su.events, kill], key=lambda e: e.t):
            if ev.kind == "split":
                root = g.roots[0]
                before = g.slots({root: (0.0, 0.0, 0.0)})["R3"]
            g, laws, motions = apply_change(g, laws, motions, ev.change)
            if ev.kind == "rejoin":
                assert before is not None
                after = g.slots({g.roots[0]: (0.0, 0.0, 0.0)})["R3"]
                assert g.roots == (root,)
                np.testing.assert_allclose(after, before, rtol=0, atol=1e-9, err_msg=str(n))


@pytest.mark.slow  # about 80 s: ten whole stories in process
def test_every_phase_of_the_story_holds_its_tolerances_for_4_to_20_robots(
        tmp_path: Path) -> None:
    """What the README says of ``--robots``: in process, with the robot the demo kills
    taken out when it is killed, the formation of every phase of the story is within the
    story's ``[expect]`` as the phase ends, and at the end, for every count from 4 to 10
    robots and for 12, 15 and 20 (the story told slower in proportion past 6). Before,
    with the story's clock fixed, only the end was: the diamond was 1 m out when it moved
    off at 6 robots, the column 13 m and the line abreast 10 m as each gave way."""
    import dataclasses

    from formation_lib.engine import Event, Simulation
    from formation_lib.scenario import load_scenario
    from services.demo import KILL_AT, demo_scenario, phase_errors, story_phases, story_victim

    for n in [*range(4, 11), 12, 15, 20]:
        sc = load_scenario(demo_scenario(n, None, tmp_path / "demo.toml"))
        su = sc.setup
        t_kill = KILL_AT * su.duration
        victim = story_victim(su, t_kill)
        kill = Event(t=t_kill, kind="remove", args={"id": victim})
        res = Simulation(dataclasses.replace(su, events=(*su.events, kill)), "pymunk").run()
        phases = phase_errors(story_phases(su, victim, t_kill), res.ids, res.t, res.poses,
                              sc.expect["max_range_error"],
                              math.degrees(sc.expect["max_angle_error"]))
        assert len(phases) == 6 and all(p["held"] for p in phases), (n, phases)
        assert sc.check(sc.summary(res)) == [], n


def test_the_robot_the_demo_kills_leads_another_when_one_can(tmp_path: Path) -> None:
    """The coordinator has followers to re-attach: the demo kills the last robot that
    leads another in the line abreast (not R1, nor R3, which splits off), the last robot
    when none does. Killing the last robot, a tail at 4, 5, 6 and 10 robots, changed
    nothing else."""
    from formation_lib.scenario import load_scenario
    from services.demo import KILL_AT, demo_scenario, story_phases, story_victim

    for n in [*range(4, 16), 40]:
        su = load_scenario(demo_scenario(n, None, tmp_path / "demo.toml")).setup
        t_kill = KILL_AT * su.duration
        victim = story_victim(su, t_kill)
        line = [g for _, why, g in story_phases(su, victim, t_kill)
                if why == f"kill {victim}"][0]
        leads = [r.id for r in su.robots if r.id not in ("R1", "R3") and line.followers_of(r.id)]
        if leads:
            assert victim == leads[-1] and line.followers_of(victim), n
        else:
            assert victim == f"R{n}", n
    six = load_scenario(demo_scenario(6, None, tmp_path / "d.toml")).setup
    assert story_victim(six, 120.0) == "R4"  # R6 follows it, re-attached to R3
    # Killed at the start, in the diamond, or never (past the end): still a robot.
    assert story_victim(six, 0.0) in {r.id for r in six.robots} - {"R1", "R3"}
    assert story_victim(six, 1e6) in {r.id for r in six.robots} - {"R1", "R3"}


def test_a_longer_run_tells_the_whole_story_slower(tmp_path: Path) -> None:
    """``--duration`` stretches the story: every event at the same fraction of the run, and
    the leader's path with it (its speed kept, it turns at the same fraction)."""
    import tomllib

    from services.demo import demo_scenario

    short = tomllib.loads(demo_scenario(6, None, tmp_path / "a.toml").read_text())
    long = tomllib.loads(demo_scenario(6, 430.0, tmp_path / "b.toml").read_text())
    assert short["duration"] == 215.0 and long["duration"] == 430.0
    assert [2 * e["t"] for e in short["events"]] == [e["t"] for e in long["events"]]
    move = [e for e in long["events"] if e["kind"] == "move"][0]
    assert move["waypoints"] == [[24.0, 0.0], [198.0, 100.0]] and move["speed"] == 0.4
    # Past 6 robots, by default in proportion.
    ten = tomllib.loads(demo_scenario(10, None, tmp_path / "c.toml").read_text())
    assert math.isclose(ten["duration"], 215.0 * 10 / 6)
