"""A robot process started again under its id (real time): it counts its steps from 0,
and the coordinator takes its poses as those of a new member, not as stale ones."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from services import keys
from services.client import ask
from services.config import Clock, CoordinatorConfig, RobotConfig
from services.logger import LoggerNode
from services.replay import read_recording

from .test_deadline import _coordinator, _pose
from .test_hosted import _column, _until
from .zfix import RobotNode, hub


@pytest.mark.parametrize("token_first", [True, False])
def test_a_new_life_of_a_robot_is_ordered_from_its_own_first_pose(token_first: bool) -> None:
    with _coordinator() as coord:
        now = time.monotonic()
        coord.started = True
        coord.handle("pose", _pose("r1", 500, now))
        coord.handle("pose", _pose("r1", 499, now))  # going back in one life: stale
        assert coord.poses["r1"]["seq"] == 500 and coord.dropped["out_of_order"] == 1
        coord.handle("alive", (keys.alive("dl", "r1"), False))
        # The last life's final pose, sent before its token went, can come after it
        # (Zenoh delivers a token's delete ahead of data still on its way). It goes on
        # from the last: the old life's.
        coord.handle("pose", _pose("r1", 501, time.monotonic()))
        assert coord.poses["r1"]["seq"] == 501
        # The new life's first pose can come ahead of its token, too.
        if token_first:
            coord.handle("alive", (keys.alive("dl", "r1"), True))
        coord.handle("pose", _pose("r1", 0, time.monotonic()))
        if not token_first:
            coord.handle("alive", (keys.alive("dl", "r1"), True))
        coord.handle("pose", _pose("r1", 1, time.monotonic()))
        assert coord.poses["r1"]["seq"] == 1 and coord.dropped["out_of_order"] == 1
        coord.handle("pose", _pose("r1", 0, time.monotonic()))  # and again within the new
        assert coord.poses["r1"]["seq"] == 1 and coord.dropped["out_of_order"] == 2


def test_a_robot_started_again_under_its_id_rejoins_and_is_not_called_hung(
        tmp_path: Path) -> None:
    fleet, rate, deadline = "again", 50.0, 1.0
    sc = _column(3)  # r0 <- r1 <- r2
    specs = {r.id: r for r in sc.setup.robots}

    def start(rid: str) -> tuple[RobotNode, threading.Event, threading.Thread]:
        node = RobotNode(h.open(), fleet, specs[rid],
                         config=RobotConfig(clock=Clock.REALTIME, rate=rate))
        ev = threading.Event()
        th = threading.Thread(target=node.run, args=(ev,), daemon=True)
        th.start()
        return node, ev, th

    def robots() -> dict[str, Any]:
        return ask(obs, fleet, "robots", timeout=5.0)  # type: ignore[no-any-return]

    with hub() as h:
        from services.coordinator import Coordinator
        coord = Coordinator(h.open(), fleet, sc,
                            config=CoordinatorConfig(clock=Clock.REALTIME, rate=rate,
                                                     deadline=deadline))
        stop = threading.Event()
        ct = threading.Thread(target=coord.run, args=(stop, 10**6), daemon=True)
        logger = LoggerNode(h.open(), fleet, tmp_path / "run.mcap")
        lt = threading.Thread(target=logger.run, args=(stop,), daemon=True)
        lt.start()
        running = {rid: start(rid) for rid in specs}
        ct.start()
        obs = h.open()
        try:
            _until(lambda: ((robots().get("r1") or {}).get("seq") or 0) >= 60, 30,
                   "r1 at step 60")
            node, ev, th = running.pop("r1")
            last = node.seq
            ev.set()
            th.join(5)
            ended = node.seq
            node.close()  # its token goes: lost, removed, r2 led by r0
            _until(lambda: not robots()["r1"]["in_graph"], 10, "r1 removed")
            running["r1"] = start("r1")  # the same id again, its seq from 0
            # Attached again, and heard from: the coordinator holds a pose of its new life.
            again = _until(lambda: (lambda r: r if r["in_graph"] and r["seq"] < last
                                    else None)(robots()["r1"]), 10, "r1 attached and heard")
            # Through twice the deadline its seq keeps rising, it is not called hung and
            # removed, and none of its poses is dropped as stale.
            first = again["seq"]
            end = time.monotonic() + 2 * deadline
            while time.monotonic() < end:
                r1 = robots()["r1"]
                assert r1["in_graph"] and r1["alive"], r1
            r1 = robots()["r1"]
            assert r1["seq"] > first, (first, r1)
            assert "r1" not in coord.roster.hung()
            assert coord.dropped.get("out_of_order", 0) == 0, dict(coord.dropped)
        finally:
            stop.set()
            ct.join(10)
            lt.join(10)
            logger.close()
            for node, ev, th in running.values():
                ev.set()
                th.join(5)
                node.close()
            coord.close()
    # (Read once it has stopped: it steps on until then, and the logger heard it.)
    again_seq = running["r1"][0].seq
    # The recording keeps both lives of r1, the first's rows not overwritten by the
    # second's (it counted from 0 again).
    rec = read_recording(tmp_path / "run.mcap")
    assert rec.lives["r1"] == ["r1", "r1#2"] and rec.lives["r0"] == ["r0"]
    lives = [np.flatnonzero(np.isfinite(rec.poses[:, rec.ids.index(c), 0]))
             for c in ("r1", "r1#2")]
    assert ended - 1 <= lives[0].max() <= ended and len(lives[0]) >= last - 1
    assert lives[1].min() == 0 and first < lives[1].max() <= again_seq
