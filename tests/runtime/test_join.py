"""Robots that join together are attached in one change (an attach costs O(n): one each
made a burst of n joins cost O(n^2)), and one that cannot be attached keeps no one out."""

from __future__ import annotations

import threading
from typing import Any

from formation_lib.errors import FormationError
from services import keys
from services.coordinator import Coordinator, open_formation
from services.messages import decode_cmd

from .zfix import hub


def _coordinator(h: Any, fleet: str) -> Coordinator:
    coord = Coordinator(h.open(), fleet, open_formation("column", 1.0, architecture="global"),
                        clock="realtime")
    coord.started = True
    return coord


def _join(coord: Coordinator, fleet: str, rids: list[str]) -> None:
    for rid in rids:
        coord.inbox.put(("alive", (keys.alive(fleet, rid), True)))


def test_a_burst_of_joins_is_one_change_and_every_robot_gets_its_command() -> None:
    rids = [f"r{k}" for k in range(40)]
    with hub() as h:
        coord = _coordinator(h, "jn")
        watcher = h.open()
        got: dict[str, int] = {}
        done, heard = threading.Event(), threading.Event()

        def on(s: Any) -> None:
            rid = keys.robot_of(str(s.key_expr))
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
        coord.director.change = refuse_rx  # type: ignore[method-assign]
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
