"""Robots and the coordinator on different clocks: before, a lockstep coordinator waited
for real-time robots forever and a real-time coordinator ran lockstep robots that never
moved, and exited 0. Now the robots say their clock (stats) and the coordinator refuses
the run, or leaves a robot that joins later out, by name."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from formation_lib.engine import RobotSpec
from formation_lib.scenario import load_scenario
from formation_lib.tracking import TrackerParams
from services.client import robot_stats
from services.config import Clock, CoordinatorConfig
from services.coordinator import Coordinator, open_formation

from .zfix import fleet, hub, open_run

EX = Path(__file__).resolve().parents[2] / "examples"


@pytest.mark.parametrize(("coord_clock", "robot_clock"), [("lockstep", "realtime"),
                                                          ("realtime", "lockstep")])
def test_a_run_on_another_clock_than_its_robots_is_refused(
        coord_clock: str, robot_clock: str, caplog: pytest.LogCaptureFixture) -> None:
    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    name = f"clk{coord_clock[0]}"
    with hub() as h, fleet(h, sc, name, robot_kw={"clock": robot_clock},
                           clock=coord_clock, join_timeout=30) as (coord, nodes, stop):
        t0 = time.monotonic()
        assert coord.run(stop, steps=50) is False
        assert time.monotonic() - t0 < 20  # refused once the clocks are in, not timed out
        st = robot_stats(h.open(), name, "R2")
        assert st is not None and st["clock"] == robot_clock
    # (Read from the coordinator's log: the same words go out as its error event, which
    # a subscriber opened a moment before could miss.)
    errors = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"
              and r.name == "formation.coordinator"]
    assert errors and errors[-1].startswith("coordinator: the run cannot start: robot 'R1' "
                                            f"runs on the {robot_clock} clock and this "
                                            f"coordinator on {coord_clock}")
    assert all(f"robot '{r}'" in errors[-1] for r in ("R1", "R2", "R3", "R4"))


def test_a_robot_joining_on_the_other_clock_is_left_out_and_the_rest_run(
        caplog: pytest.LogCaptureFixture) -> None:
    with hub() as h:
        coord = Coordinator(h.open(), "clkopen", open_formation("column", 2.0),
                            config=CoordinatorConfig(clock=Clock.REALTIME))
        spec = lambda rid, x: RobotSpec(id=rid, pose=(x, 0.0, 0.0),  # noqa: E731
                                        tracker=TrackerParams(v_max=1.0))
        with open_run(h, coord) as (start, stop, _):
            for rid, x, clock in (("a", 0.0, "realtime"), ("b", -2.0, "lockstep"),
                                  ("c", -4.0, "realtime")):
                start(spec(rid, x), clock=clock)
            deadline = time.monotonic() + 30

            def refused() -> bool:
                return any("robot 'b' runs on the lockstep clock" in r.getMessage()
                           and "left out of the formation" in r.getMessage()
                           for r in list(caplog.records))
            while not (sorted(coord.director.graph.ids) == ["a", "c"] and refused()):
                assert time.monotonic() < deadline, (coord.director.graph.ids, coord.roster.entries)
                stop.wait(0.05)
        assert "b" not in coord.director.graph


def test_robots_that_never_join_are_counted_and_named(caplog: pytest.LogCaptureFixture
                                                      ) -> None:
    """A coordinator whose robots never come says how many, which, and what to look at
    (it exited 1 saying only a list cut at 300 characters)."""
    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    with hub() as h:
        coord = Coordinator(h.open(), "nojoin", sc, config=CoordinatorConfig(join_timeout=1.0))
        try:
            stop = threading.Event()
            assert coord.run(stop, steps=5) is False
        finally:
            coord.close()
    errors = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"
              and r.name == "formation.coordinator"]
    assert errors and errors[-1] == (
        "coordinator: 4 of 4 robots did not join within 1 s (--join-timeout): 4 never came "
        "alive (no liveliness token: not started, another fleet or router, or refused at "
        "start): R1, R2, R3, R4")
