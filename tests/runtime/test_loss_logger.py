"""A robot whose session closes is repaired within a second; the logger's MCAP is complete."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from formation_lib.scenario import load_scenario
from services import keys
from services.config import Clock, CoordinatorConfig, RobotConfig
from services.logger import LoggerNode
from services.messages import unpack
from services.replay import read_recording

from .zfix import fleet, hub, joins, open_run

EX = Path(__file__).resolve().parents[2] / "examples"


def test_closing_a_robot_reparents_its_followers_within_a_second() -> None:
    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")  # R1 <- R2 <- R3 <- R4 (local)
    name = "loss"
    events: list[tuple[float, dict[str, Any]]] = []
    got = threading.Event()
    with hub() as h, fleet(h, sc, name) as (coord, nodes, stop):
        watcher = h.open()

        def on_event(s: Any) -> None:
            e = unpack(s.payload.to_bytes())
            events.append((time.monotonic(), e))
            if e["kind"] == "graph" and e["detail"].get("why") == "remove":
                got.set()

        sub = watcher.declare_subscriber(keys.events(name), on_event)
        th = threading.Thread(target=coord.run, args=(stop, 900), daemon=True)
        th.start()
        victim = next(n for n in nodes if n.id == "R2")
        while victim.seq < 100 and th.is_alive():  # let it run a little first
            got.wait(0.05)
        t_close = time.monotonic()
        victim.stopped.set()
        victim.session.close()  # its liveliness token vanishes with the session
        assert got.wait(5.0), [e for _, e in events]
        t_fixed = next(t for t, e in events if e["kind"] == "graph"
                       and e["detail"].get("why") == "remove")
        assert t_fixed - t_close <= 1.0
        th.join(timeout=60)
        g = coord.director.graph
        assert "R2" not in g and g.leader_of("R3") == "R1"
        # The pose keys of the live robots stay declared (routed from a cache); the
        # lost robot's is let go.
        assert keys.pose(name, "R2") not in coord.routes
        assert all(keys.pose(name, r) in coord.routes for r in ("R1", "R3", "R4"))
        r3 = next(n for n in nodes if n.id == "R3")
        assert r3.cmd is not None and r3.cmd.leader == "R1"
        sub.undeclare()


def test_logger_mcap_holds_every_pose(tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    name = "logtest"
    out = tmp_path / "run.mcap"
    with hub() as h:
        logger = LoggerNode(h.open(), name, out)
        lstop = threading.Event()
        lt = threading.Thread(target=logger.run, args=(lstop,), daemon=True)
        lt.start()
        with fleet(h, sc, name) as (coord, nodes, stop):
            assert coord.run(stop, steps=150)
            published = {n.id: n.seq for n in nodes}
            # Each robot's pose key was declared when its token came (routed from a cache).
            assert all(keys.pose(name, r) in logger.routes for r in published)
        # Every robot's pose of every step is in before the logger stops. The robots
        # have closed: as their tokens go, their keys are let go.
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if sum(1 for k in list(logger.log.counts) if k.endswith("/pose")) == 4 and all(
                    logger.log.counts.get(keys.pose(name, r), 0) >= s + 1
                    for r, s in published.items()) and not any(
                    keys.pose(name, r) in logger.routes for r in published):
                break
            lstop.wait(0.05)
        assert not any(keys.pose(name, r) in logger.routes for r in published)
        assert keys.clock(name) in logger.routes
        lstop.set()
        lt.join(timeout=10)
        logger.close()
    with out.open("rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {c.topic for c in summary.channels.values()}
        assert keys.pose(name, "R1") in topics and keys.clock(name) in topics
        assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
        assert all(c.message_encoding == "json" for c in summary.channels.values())
    rec = read_recording(out)
    for rid, seq in published.items():
        # seq 0 is republished while waiting for the first tick: count distinct steps.
        j = rec.ids.index(rid)
        assert int((~__import__("numpy").isnan(rec.poses[:, j, 0])).sum()) == seq + 1
    # What the logger wrote is the engine's run, step for step (formation compare).
    from services.cli import main

    assert main(["compare", str(out), str(EX / "ex3_mobile_line_dp.toml")]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["steps"] == 151 and sorted(got["robots"]) == ["R1", "R2", "R3", "R4"]
    assert all(d["steps_compared"] == 151 and d["max_position_m"] <= 1e-9
               and d["max_heading_rad"] <= 1e-9 for d in got["robots"].values()), got
    other = tmp_path / "other.toml"  # the same story with another range gain
    other.write_text((EX / "ex3_mobile_line_dp.toml").read_text()
                     .replace("k_s = 0.5", "k_s = 0.6"))
    assert main(["compare", str(out), str(other)]) == 1
    err = capsys.readouterr().err
    assert "formation compare: differs from the engine beyond 1e-06: R2 from step" in err


def test_a_robot_outside_the_graph_is_attached_to_the_next_free_slot() -> None:
    from formation_lib.engine import RobotSpec

    from .zfix import RobotNode

    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    name = "attach"
    seen: list[Any] = []
    with hub() as h, fleet(h, sc, name) as (coord, nodes, stop):
        w = h.open()
        sub = w.declare_subscriber(keys.events(name), lambda s: seen.append(
            unpack(s.payload.to_bytes())))
        extra = RobotNode(h.open(), name, RobotSpec(id="R5", pose=(-10.0, 8.0, 0.0),
                                                    tracker=sc.setup.robots[0].tracker),
                          config=RobotConfig(dt=sc.setup.dt))
        th = threading.Thread(target=extra.run, args=(stop,), daemon=True)
        th.start()
        try:
            # Run once R5's token is visible (an answered liveliness query, not a sleep).
            deadline = time.monotonic() + 20
            while not any(r.ok is not None for r in w.liveliness().get(
                    keys.alive(name, "R5"), timeout=1.0)):
                assert time.monotonic() < deadline, "R5 never came up"
            assert coord.run(stop, steps=200)
            g = coord.director.graph
            assert "R5" in g and len(g) == 5 and g.version == 1, [
                e for e in seen if e["kind"] != "graph"]
            # The echelon grew by one: R5 behind R4 on the same slant.
            assert g.leader_of("R5") == "R4"
            assert abs(g.edge("R4", "R5")[0] - 2.0) < 1e-9
            assert extra.cmd is not None and extra.cmd.leader == "R4"
        finally:
            stop.set()
            th.join(timeout=5)
            extra.close()
            sub.undeclare()



def test_a_robot_joining_mid_run_is_attached_and_keeps_step() -> None:
    from formation_lib.engine import RobotSpec

    from .zfix import RobotNode

    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    name = "midrun"
    # Paced (4x real time): unpaced, the 300 steps of four robots can end before the
    # fifth is up (it failed 2 runs of 3 once a robot's step got 4x cheaper).
    with hub() as h, fleet(h, sc, name, rtf=4.0) as (coord, nodes, stop):
        ct = threading.Thread(target=coord.run, args=(stop, 300), daemon=True)
        ct.start()
        r1 = nodes[0]
        while r1.seq < 50 and ct.is_alive():  # the run is well under way
            stop.wait(0.02)
        extra = RobotNode(h.open(), name, RobotSpec(id="R5", pose=(-12.0, 9.0, 0.0),
                                                    tracker=sc.setup.robots[0].tracker),
                          config=RobotConfig(dt=sc.setup.dt))
        et = threading.Thread(target=extra.run, args=(stop,), daemon=True)
        et.start()
        ct.join(timeout=120)
        try:
            g = coord.director.graph
            assert "R5" in g and g.leader_of("R5") == "R4" and len(g) == 5
            assert extra.seq == 300 and all(n.seq == 300 for n in nodes)
        finally:
            stop.set()
            et.join(timeout=5)
            extra.close()


def test_a_coordinator_without_scenario_forms_whoever_joins() -> None:
    from formation_lib.engine import RobotSpec
    from formation_lib.tracking import TrackerParams
    from services.coordinator import Coordinator, open_formation

    with hub() as h:
        coord = Coordinator(h.open(), "open", open_formation("column", 2.0),
                            config=CoordinatorConfig(rtf=20.0))
        with open_run(h, coord, steps=1000) as (start, _, ct):
            for rid, pose in (("a", (0.0, 0.0, 0.0)), ("b", (-1.0, 1.5, 0.5))):
                start(RobotSpec(id=rid, pose=pose, tracker=TrackerParams(v_max=1.0)))
            ct.join(timeout=120)
            g = coord.director.graph
            assert sorted(g.ids) == ["a", "b"] and len(g.roots) == 1
            follower = next(r for r in g.ids if g.leader_of(r) is not None)
            assert g.edge(g.roots[0], follower)[0] == 2.0


def test_a_logger_that_cannot_write_stops_and_says_why(
        capsys: Any) -> None:
    """A full disk (/dev/full: every write is ENOSPC): the logger ends its recording with
    exit 1 and the reason, instead of a traceback from its loop."""
    import msgpack

    from services import logger
    from services.zconf import zenoh_config

    with hub() as h:
        rc: list[int] = []
        stop = threading.Event()
        th = threading.Thread(target=lambda: rc.append(logger.main(
            zenoh_config("peer", connect=[h.endpoint]), fleet="full", out="/dev/full",
            stop=stop)))
        th.start()
        pub = h.open()
        deadline = time.monotonic() + 20
        try:
            while th.is_alive():  # until its subscription is up and the write fails
                pub.put(keys.events("full"), msgpack.packb({"t": 0.0, "kind": "note"}))
                th.join(0.05)
                assert time.monotonic() < deadline, "the logger never stopped"
        finally:
            stop.set()
            th.join(10)
    assert rc == [1]
    err = capsys.readouterr().err
    assert "formation logger: stopped recording: cannot write /dev/full" in err
    assert "No space left on device" in err


def test_telemetry_with_a_root_attached_before_its_first_pose() -> None:
    """A robot's token can come before its first pose: it is attached only once it has
    published one (a token alone, which anyone can hold, must not reshape the formation).
    Telemetry meanwhile has no tree to report; it used to raise (a root pose of NaN) and
    end the coordinator's loop, so no one else was attached."""
    from services.coordinator import Coordinator, open_formation
    from services.messages import encode_pose

    with hub() as h:
        c = Coordinator(h.open(), "tn", open_formation("column", 2.0),
                        config=CoordinatorConfig(clock=Clock.REALTIME))
        try:
            c.started = True
            joins(c, "a", pose=None)
            c.drain(0.0)
            assert c.director.graph.ids == () and "a" not in c.poses
            c.telemetry()  # (raised FormationError: bad root pose)
            c.handle("pose", (keys.pose("tn", "a"),
                              encode_pose("a", 0, 0.0, (1.0, 2.0, 0.0), 0.0, 0.0, "hold"),
                              time.monotonic()))
            joins(c, "b")
            c.drain(0.0)
            assert c.director.graph.leader_of("b") == "a"
            c.telemetry()
        finally:
            c.close()


def test_a_second_logger_on_the_same_file_is_refused_and_the_first_goes_on(
        tmp_path: Path, capsys: Any) -> None:
    """Two loggers (or two demos) given one output: the second used to truncate the
    recording the first was writing. Now it is refused before it touches the file."""
    from services import logger
    from services.logger import McapLog
    from services.zconf import zenoh_config

    path = tmp_path / "run.mcap"
    first = McapLog(path)
    first.write("formation/f/events", {"t": 0.0, "kind": "note"}, "events")
    with pytest.raises(OSError, match="another logger is writing it"):
        McapLog(path)
    assert logger.main(zenoh_config("peer"), fleet="f", out=path) == 2
    assert "another logger is writing it" in capsys.readouterr().err
    first.write("formation/f/events", {"t": 1.0, "kind": "note"}, "events")
    first.close()
    with path.open("rb") as fh:
        msgs = [m.log_time for _, _, m in make_reader(fh, validate_crcs=True).iter_messages()]
    assert len(msgs) == 2
    again = McapLog(path)  # free once the first has closed it
    again.close()
