"""A lockstep run steered by hand is replayed in-process: the changes asked of the
coordinator are made at a step's end and recorded, and ``formation compare`` makes them
at the same steps in the engine."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from formation_lib.scenario import load_scenario
from services.client import ask
from services.logger import LoggerNode
from services.replay import read_recording

from .zfix import finish_logging, fleet, hub

EX = Path(__file__).resolve().parents[2] / "examples"

#: (R1's step to ask at, query, payload): while the line still closes up and turns, so
#: that a change made on the poses of two steps would show.
STEERING: list[tuple[int, str, dict[str, Any]]] = [
    (30, "split", {"at": "R3"}),
    (60, "rejoin", {"sub_leader": "R3", "leader": "R2", "range": 2.0, "angle": 0.5}),
    (90, "shape", {"shape": "column", "spacing": 1.5}),
    (120, "remove", {"id": "R4"}),
    (150, "add", {"id": "R4", "leader": "R3", "range": 2.0, "angle": -0.3}),
    (180, "leader", {"follower": "R4", "leader": "R2", "range": 2.5, "angle": 0.4}),
]


@pytest.mark.parametrize("relay", [False, True])
def test_a_run_steered_by_hand_equals_the_engine_given_the_same_changes(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], relay: bool) -> None:
    from services.cli import main

    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    name = f"steer{int(relay)}"
    out = tmp_path / "run.mcap"
    steps = 240
    with hub() as h:
        logger = LoggerNode(h.open(), name, out)
        lstop = threading.Event()
        lt = threading.Thread(target=logger.run, args=(lstop,), daemon=True)
        lt.start()
        with fleet(h, sc, name, relay=relay) as (coord, nodes, stop):
            result: list[bool] = []
            th = threading.Thread(target=lambda: result.append(coord.run(stop, steps)),
                                  daemon=True)
            th.start()
            client = h.open()
            r1 = next(n for n in nodes if n.id == "R1")
            versions = []
            deadline = time.monotonic() + 60
            for at, query, payload in STEERING:
                while r1.seq < at:  # asked while the robots step, not between steps
                    assert time.monotonic() < deadline and th.is_alive(), "the run stalled"
                    stop.wait(0.001)
                versions.append(ask(client, name, query, payload)["version"])
            th.join(timeout=60)
            assert result == [True]
            published = {n.id: n.seq for n in nodes}
        # (every pose in before the logger stops)
        finish_logging(logger, lstop, lt, name, published, deadline)
    assert versions == list(range(1, len(STEERING) + 1))
    assert main(["compare", str(out), str(EX / "ex3_mobile_line_dp.toml")]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["changes_replayed"] == len(STEERING)
    assert got["graph_version"] == {"run": len(STEERING), "engine": len(STEERING)}
    assert all(d["max_position_m"] <= 1e-9 and d["max_heading_rad"] <= 1e-9
               for d in got["robots"].values()), got["robots"]
    # Every step of every robot, R4's while it was out too (it stood where it stopped).
    assert {r: d["steps_compared"] for r, d in got["robots"].items()} == {
        r: steps + 1 for r in ("R1", "R2", "R3", "R4")}
    step_of = {e["detail"]["change"]: e["detail"]["step"]
               for e in read_recording(out).events if e["kind"] == "change"}
    assert step_of["add"] - step_of["remove"] >= 20  # (it was out a while)
    # Without them the engine runs the scenario as written, and the run is not that.
    assert main(["compare", str(out), str(EX / "ex3_mobile_line_dp.toml"),
                 "--no-changes"]) == 1
    assert "R3 from step" in capsys.readouterr().err


def test_a_robot_removed_before_the_start_stays_out_until_it_is_added() -> None:
    from services.queries import decode_request

    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    with hub() as h, fleet(h, sc, "early-out") as (coord, nodes, stop):
        # (Asked before the run starts.)
        coord.change("remove", *decode_request("remove", {"id": "R4"}))
        result: list[bool] = []
        th = threading.Thread(target=lambda: result.append(coord.run(stop, 60)), daemon=True)
        th.start()
        client = h.open()
        r1, r4 = (next(n for n in nodes if n.id == r) for r in ("R1", "R4"))
        deadline = time.monotonic() + 30
        while r1.seq < 20:
            assert time.monotonic() < deadline and th.is_alive(), "the run stalled"
            stop.wait(0.001)
        assert "R4" not in ask(client, "early-out", "graph")["ids"]  # not attached at start
        assert r4.cmd is not None and r4.cmd.law == "idle"
        ask(client, "early-out", "add", {"id": "R4", "leader": "R3", "range": 2.0, "angle": 0.0})
        assert "R4" in coord.live()  # a member again: the barrier waits for it
        th.join(timeout=30)
        assert result == [True]
        assert r4.seq == 60 and r4.cmd is not None and r4.cmd.leader == "R3"


def test_a_change_held_mid_step_is_made_after_hold_max_or_refused_at_a_stop() -> None:
    """Mid-step a change waits for the step's end; a step that does not end within
    ``HOLD_MAX`` makes it anyway, and a coordinator that stops first refuses it
    (``stopped``) instead of leaving the querier to its timeout."""
    from services.client import QueryError
    from services.coordinator import HOLD_MAX, Coordinator, open_formation

    with hub() as h:
        coord = Coordinator(h.open(), "held", open_formation("column", 1.5))
        client = h.open()
        try:
            coord.barrier.boundary = False  # as between a tick and the last pose of its step
            for outcome in ("made", "stopped"):
                v0 = coord.director.graph.version
                got: list[Any] = []
                asker = threading.Thread(target=lambda got=got: got.append(_try(
                    lambda: ask(client, "held", "shape", {"shape": "line", "spacing": 2.0},
                                timeout=5.0))))
                t0 = time.monotonic()
                asker.start()
                while not coord.barrier.held:  # it came in and is held
                    coord.drain(0.05)
                    assert time.monotonic() - t0 < 5.0, "the change never came in"
                assert not got and coord.director.graph.version == v0
                if outcome == "made":
                    while coord.barrier.held:  # the barrier's loop, stuck on a step
                        coord.drain(0.05)
                        coord._release(coord.barrier.overdue(time.monotonic()))
                    asker.join(timeout=5)
                    assert time.monotonic() - t0 >= HOLD_MAX
                    assert got[0]["version"] == v0 + 1 == coord.director.graph.version
                else:
                    coord.close()
                    asker.join(timeout=5)
                    assert isinstance(got[0], QueryError) and "stopped" in str(got[0])
                    assert coord.director.graph.version == v0  # nothing changed
        finally:
            coord.close()


def _try(fn: Any) -> Any:
    try:
        return fn()
    except Exception as exc:  # noqa: BLE001 - handed to the test's thread to look at
        return exc
