"""Robots that join together are attached in one change (an attach costs O(n): one each
made a burst of n joins cost O(n^2)), and one that cannot be attached keeps no one out."""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from formation_lib.errors import FormationError
from formation_lib.scenario import load_scenario
from formation_lib.spec import RobotSpec
from services import keys
from services.client import ask, robot_stats
from services.config import Clock, CoordinatorConfig
from services.coordinator import Coordinator, open_formation
from services.messages import decode_cmd, unpack
from services.queries import decode_request

from .zfix import fleet, hub, joins, open_run, until

EX = Path(__file__).resolve().parents[2] / "examples"


def _coordinator(h: Any, fleet: str) -> Coordinator:
    coord = Coordinator(h.open(), fleet, open_formation("column", 1.0, architecture="global"),
                        config=CoordinatorConfig(clock=Clock.REALTIME))
    coord.started = True
    return coord


def _join(coord: Coordinator, fleet: str, rids: list[str]) -> None:
    for rid in rids:
        joins(coord, rid)


def test_a_burst_of_joins_is_one_change_and_every_robot_gets_its_command() -> None:
    rids = [f"r{k}" for k in range(40)]
    with hub() as h:
        coord = _coordinator(h, "jn")
        watcher = h.open()
        got: dict[str, int] = {}
        done, heard = threading.Event(), threading.Event()

        def on(s: Any) -> None:
            rid = keys.robot_of(str(s.key_expr))
            assert rid is not None
            if rid == "probe":
                heard.set()
                return
            got[rid] = decode_cmd(s.payload.to_bytes()).version
            if len(got) == len(rids):
                done.set()
        sub = watcher.declare_subscriber(keys.all_cmds("jn"), on)
        try:
            # The subscription must reach the coordinator's session before its commands
            # go out: probe until one arrives.
            for _ in range(200):
                coord.session.put(keys.cmd("jn", "probe"), b"probe")
                if heard.wait(0.05):
                    break
            assert heard.is_set(), "the watcher's subscription never reached the coordinator"
            _join(coord, "jn", rids)
            coord.drain(0.0, budget=5.0)
            g = coord.director.graph
            assert sorted(g.ids) == sorted(rids) and g.version == 1
            assert g.roots == ("r0",) and g.architecture == "global"
            assert done.wait(10), f"commands for {sorted(set(rids) - set(got))} never came"
            assert set(got.values()) == {1}
            # Two more in a later drain: one more change, at the tail.
            _join(coord, "jn", ["r40", "r41"])
            coord.drain(0.0)
            assert coord.director.graph.version == 2
            assert coord.director.graph.order()[-2:] == ("r40", "r41")
        finally:
            sub.undeclare()
            coord.close()


def test_one_robot_that_cannot_be_attached_keeps_no_one_out() -> None:
    with hub() as h:
        coord = _coordinator(h, "jb")
        change = coord.director.change

        def refuse_rx(kind: str, args: dict[str, Any], *a: Any, **k: Any) -> Any:
            if kind == "attach" and "rx" in args.get("ids", []):
                raise FormationError("cannot attach", ["rx: refused by the test"])
            return change(kind, args, *a, **k)
        coord.director.change = refuse_rx  # type: ignore[method-assign,assignment]
        errors: list[str] = []
        coord.event = lambda kind, **d: errors.append(d.get("message", ""))  # type: ignore
        try:
            _join(coord, "jb", ["r0", "rx", "r1", "r2"])
            coord.drain(0.0, budget=5.0)
            assert sorted(coord.director.graph.ids) == ["r0", "r1", "r2"]
            bad = [e for e in errors if "rx" in e]
            assert len(bad) == 1 and bad[0].startswith("could not attach 'rx'")
            assert "refused by the test" in bad[0]
        finally:
            coord.close()


def test_a_robot_lost_before_its_attach_is_not_attached() -> None:
    with hub() as h:
        coord = _coordinator(h, "jl")
        try:
            _join(coord, "jl", ["r0", "r1", "r2"])
            coord.inbox.put(("alive", (keys.alive("jl", "r1"), False)))
            coord.drain(0.0, budget=5.0)
            assert sorted(coord.director.graph.ids) == ["r0", "r2"]
        finally:
            coord.close()


def _events(h: Any, coord: Coordinator) -> tuple[Any, list[dict[str, Any]], Any]:
    """A subscriber to the coordinator's events, matched before the caller goes on."""
    watcher = h.open()
    seen: list[dict[str, Any]] = []
    sub = watcher.declare_subscriber(keys.events(coord.fleet),
                                     lambda s: seen.append(unpack(s.payload.to_bytes())))
    deadline = time.monotonic() + 10
    # (the stub says matching_status is a bool; it is a MatchingStatus)
    while not coord.pub_events.matching_status.matching:  # type: ignore[attr-defined]
        assert time.monotonic() < deadline, "the events subscription never matched"
        threading.Event().wait(0.01)
    return watcher, seen, sub


def test_a_robot_too_big_for_the_next_slot_is_refused_by_what_it_says() -> None:
    """Robots say their radius and top speed in their stats; a coordinator forming an
    open formation attaches each once it has said them, so a body that does not fit
    the next free slot is left out with the reason, and the others go on joining."""
    with hub() as h:
        coord = Coordinator(h.open(), "jz", open_formation("column", 1.0,
                                                           architecture="global"),
                            config=CoordinatorConfig(clock=Clock.REALTIME))
        watcher, seen, sub = _events(h, coord)
        spec = lambda rid, x, r: RobotSpec(id=rid, pose=(x, 0.0, 0.0), radius=r)  # noqa: E731

        def messages() -> list[str]:
            return [e["detail"]["message"] for e in list(seen) if e["kind"] == "error"]

        try:
            with open_run(h, coord) as (start, _, _):
                start(spec("a", 0.0, 0.25), clock="realtime")
                start(spec("b", -1.0, 0.25), clock="realtime")
                until(lambda: sorted(coord.director.graph.ids) == ["a", "b"],
                      "a and b attached")
                st = robot_stats(watcher, "jz", "b")
                assert st is not None and (st["radius"], st["v_max"]) == (0.25, 1.0)
                start(spec("big", -3.0, 0.8), clock="realtime")
                refusal = "could not attach 'big': cannot attach:"
                until(lambda: any(refusal in m for m in messages()), "no refusal")
                start(spec("c", -2.0, 0.25), clock="realtime")
                until(lambda: "c" in coord.director.graph, "c attached")
                assert "big" not in coord.director.graph and coord.roster.is_alive("big")
                assert coord.director.graph.edge("a", "c") is not None
                msg = next(m for m in messages() if refusal in m)
                assert msg.endswith("'b' and 'big' would overlap in their slots: 1 m apart, "
                                    "radii 0.25 + 0.8 m"), msg
                # Tried again after c's attach: now behind c, and said so once.
                until(lambda: any("'c' and 'big'" in m for m in messages()), "c-big refusal")
                out = ask(watcher, "jz", "robots")["big"]
                assert not out["in_graph"] and "'c' and 'big' would overlap" in out["left_out"]
                assert ask(watcher, "jz", "robots")["c"]["left_out"] is None
                # A wider spacing makes room: the robot left out is attached with no one
                # asking for it.
                ask(watcher, "jz", "shape", {"shape": "column", "spacing": 2.0})
                until(lambda: "big" in coord.director.graph, "big attached after the reshape")
                assert coord.director.graph.leader_of("big") == "a"  # (global: all follow a)
                assert ask(watcher, "jz", "robots")["big"]["left_out"] is None
                assert sum("'big'" in m for m in messages()) == 2, messages()
        finally:
            sub.undeclare()


def test_a_run_whose_robot_says_a_body_its_slot_cannot_hold_is_refused(
        caplog: pytest.LogCaptureFixture) -> None:
    """The scenario gives R2 a 0.25 m radius; its process was started with 1.9 m
    (``formation robot --radius``). The coordinator checks the formation with what the
    robot says and refuses the run, by name, before anything moves."""
    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    robots = [dataclasses.replace(r, radius=1.9) if r.id == "R2" else r
              for r in sc.setup.robots]
    with hub() as h, fleet(h, sc, "jr", robots=robots, clock="lockstep",
                           join_timeout=30) as (coord, _, stop):
        assert coord.run(stop, steps=50) is False
        assert coord.step == 0
    errors = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"
              and r.name == "formation.coordinator"]
    assert errors and errors[-1].startswith(
        "coordinator: the run cannot start: robot 'R2' says it has radius 1.9 m and v_max "), \
        errors
    assert "'R1' and 'R2' would overlap in their slots: 2 m apart, radii 0.25 + 1.9 m" \
        in errors[-1]


def test_a_body_said_wrong_is_counted_and_the_robot_joins_with_its_clock() -> None:
    """Bad input loses nothing: stats with a radius that is not a number still give the
    robot's clock; the body is not taken, the reply is counted as malformed, and the
    robot joins held to a slot of its own."""
    with hub() as h:
        coord = _coordinator(h, "jw")
        try:
            joins(coord, "a", clock="realtime", radius="big", v_max=1.0)
            joins(coord, "b", clock="lockstep", radius=float("nan"), v_max=1.0)
            coord.drain(0.0)
            assert {r: e.clock for r, e in coord.roster.entries.items() if e.said} == {
                "a": "realtime", "b": "lockstep"}
            assert coord.dropped["malformed"] == 2
            assert "a" not in coord.director.specs and "b" not in coord.director.specs
            assert coord.director.graph.ids == ("a",)
        finally:
            coord.close()


def test_a_robot_left_out_is_tried_after_each_change_until_asked_to_stay_out() -> None:
    """A robot no slot fits stays alive outside the graph and is tried again after each
    change of it; ``remove`` of it (outside the graph already) keeps it out, and a robot
    lost is forgotten."""
    with hub() as h:
        coord = _coordinator(h, "jl")
        try:
            joins(coord, "a", clock="realtime", radius=0.25, v_max=1.0)
            coord.drain(0.0)
            joins(coord, "big", clock="realtime", radius=0.8, v_max=1.0)
            joins(coord, "huge", clock="realtime", radius=0.9, v_max=1.0)
            coord.drain(0.0)
            assert coord.director.graph.ids == ("a",)
            assert coord.roster.left_out() == ["big", "huge"]
            assert "radii 0.25 + 0.8 m" in coord.robots_reply()["big"]["left_out"]
            # Stay out: no longer tried.
            coord.change("remove", *decode_request("remove", {"id": "huge"}))
            assert coord.roster.left_out() == ["big"] and "huge" in coord.roster.asked_out()
            coord.inbox.put(("alive", (keys.alive("jl", "big"), False)))
            coord.drain(0.0)
            assert coord.roster.left_out() == []  # (lost: nothing to try)
            assert "big" not in coord.director.specs  # (its body went with its process)
            joins(coord, "big", clock="realtime", radius=0.8, v_max=1.0)
            coord.drain(0.0)
            assert "big" in coord.roster.left_out()
            coord.change("shape", *decode_request("shape", {"shape": "column",
                                                            "spacing": 2.0}))
            coord.attach_joining()  # (as the drain that handled the query would)
            assert coord.director.graph.ids == ("a", "big") and coord.roster.left_out() == []
            assert "huge" not in coord.director.graph  # (asked out)
        finally:
            coord.close()
