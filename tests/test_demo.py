"""`formation demo` end to end: separate OS processes, a killed robot, a clean exit."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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
    assert summ["max_range_error"] <= 0.05 and summ["steps"] == 2800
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


@pytest.mark.parametrize(("robots", "why"), [("2", "at least 4 robots"),
                                              ("201", "at most 200, got 201")])
def test_demo_refuses_a_robot_count_it_cannot_run(tmp_path: Path, robots: str,
                                                   why: str) -> None:
    """Refused before anything starts or is made: no process, no output directory."""
    out = tmp_path / "demo"
    res = subprocess.run([sys.executable, "-m", "services.cli", "demo", "--robots", robots,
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
    from services.demo import KILL_AT, demo_scenario

    for n in [*range(4, 41), 200]:
        sc = load_scenario(demo_scenario(n, None, tmp_path / "demo.toml", kill_at))
        su = sc.setup
        kill = Event(t=KILL_AT * su.duration if kill_at is None else kill_at, kind="remove",
                     args={"id": f"R{n}"})  # (the coordinator removes a robot it lost)
        g, laws, motions = su.graph, su.laws, {}
        before = None
        for ev in sorted([*su.events, kill], key=lambda e: e.t):
            if ev.kind == "split":
                root = g.roots[0]
                before = g.slots({root: (0.0, 0.0, 0.0)})["R3"]
            g, laws, motions = apply_change(g, laws, motions, ev.kind, ev.args)
            if ev.kind == "rejoin":
                assert before is not None
                after = g.slots({g.roots[0]: (0.0, 0.0, 0.0)})["R3"]
                assert g.roots == (root,)
                np.testing.assert_allclose(after, before, rtol=0, atol=1e-9, err_msg=str(n))


@pytest.mark.slow  # about 70 s: eight whole stories in process
def test_the_story_holds_its_tolerances_up_to_ten_robots_and_twenty_in_240_s(
        tmp_path: Path) -> None:
    """What the README says of ``--robots``: in process, the story ends within its own
    ``[expect]`` for every count from 4 to 10 robots, and for 20 robots given 240 s. (From
    11 on the tail of the column and of the line takes longer than the 140 s.)"""
    from formation_lib.scenario import load_scenario
    from services.demo import demo_scenario

    for n, duration in [*((n, None) for n in range(4, 11)), (20, 240.0)]:
        sc = load_scenario(demo_scenario(n, duration, tmp_path / "demo.toml"))
        assert sc.check(sc.summary(sc.run())) == [], n
