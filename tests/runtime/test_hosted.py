"""A Host steps several robots together, each still its own component on the wire; the
runtime under overload."""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import pytest

from formation_lib.errors import ParameterError
from formation_lib.scenario import parse_scenario
from formation_lib.spec import RobotSpec
from services import keys
from services.client import robot_stats
from services.messages import pack, unpack
from services.robot import Host

from .zfix import fleet, hub

COLUMN = """
name = "hosted"
dt = 0.05
duration = 1000.0
[defaults]
radius = 0.25
v_max = 2.0
omega_max = 2.0
{robots}
[formation]
shape = "column"
spacing = 1.0
architecture = "local"
[leader]
motion = "straight"
speed = 0.5
heading = 0.0
[init]
law = "none"
[keep]
law = "pursuit"
"""


def _column(n: int) -> Any:
    robots = "\n".join(f'[[robots]]\nid = "r{k}"\npose = [{-1.0 * k}, 0.0, 0.0]'
                       for k in range(n))
    return parse_scenario(COLUMN.format(robots=robots))


def _until(pred: Any, timeout: float, what: str) -> Any:
    """Poll ``pred`` (a query each time, no fixed sleep) until it holds."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = pred()
        if got:
            return got
    raise AssertionError(f"timed out waiting for {what}")


def test_hosted_real_time_chain_keeps_its_slots_and_each_robot_answers_for_itself() -> None:
    # A chain r0 <- r1 <- ... <- r5 dealt over two hosts: every link crosses hosts.
    sc = _column(6)
    seen: dict[str, dict[str, Any]] = {}
    lock = threading.Lock()
    rt: dict[str, Any] = {"clock": "realtime", "rate": 20.0}
    with hub() as h, fleet(h, sc, "hrt", hosts=2, robot_kw=rt, **rt) as (coord, nodes, stop):
        obs = h.open()

        def on(s: Any) -> None:
            m = unpack(s.payload.to_bytes())
            with lock:
                seen[m["id"]] = m

        sub = obs.declare_subscriber(keys.all_poses("hrt"), on)
        runner = threading.Thread(target=coord.run, args=(stop,), kwargs={"steps": 80},
                                  daemon=True)
        runner.start()
        def all_past_40() -> list[Any] | None:
            st = [robot_stats(obs, "hrt", f"r{k}") for k in range(6)]
            return st if all(x and x["seq"] >= 40 for x in st) else None

        stats = _until(all_past_40, 30, "40 steps")
        runner.join(30)
        sub.undeclare()
    assert [st["id"] for st in stats] == [f"r{k}" for k in range(6)]
    assert [st["leader"] for st in stats] == [None] + [f"r{k}" for k in range(5)]
    assert all(not st["dropped"] for st in stats), stats
    with lock:
        last = dict(seen)
    # Started in their slots behind a leader at 0.5 m/s: each stays ~1 m behind the one
    # ahead (a cross-host link is a period late at most: 2.5 cm at this speed).
    gaps = [last[f"r{k}"]["x"] - last[f"r{k + 1}"]["x"] for k in range(5)]
    np.testing.assert_allclose(gaps, 1.0, atol=0.15)
    assert all(last[f"r{k}"]["mode"] == "keep" for k in range(1, 6))


def test_a_bad_command_counts_against_its_own_robot_only() -> None:
    with hub() as h:
        specs = [RobotSpec(id=r, pose=(float(k), 0.0, 0.0)) for k, r in enumerate("ABC")]
        host = Host(h.open(), "hbad", specs)
        stop = threading.Event()
        th = threading.Thread(target=host.run, args=(stop,), daemon=True)
        th.start()
        obs = h.open()
        up: set[str] = set()
        cv = threading.Condition()

        def on_alive(s: Any) -> None:
            with cv:
                up.add(str(s.key_expr))
                cv.notify_all()
        live = obs.liveliness().declare_subscriber(keys.all_alive("hbad"), on_alive,
                                                   history=True)
        try:
            with cv:  # the tokens come after the subscriptions: then a put reaches them
                assert cv.wait_for(lambda: len(up) == 3, 10), up
            # The last is well formed but for its gain (K out of [1, 2], eq. 24): taken, it
            # failed the law at every step of the robot.
            gain = pack({"version": 1, "law": "follow", "leader": "A", "range": 1.0,
                         "angle": 0.2, "params": {"keep": "proportional", "K": 5.0}})
            for junk in (b"\xc1", b"\x93\x01\x02\x03", b'{"law": "fly"}', gain):
                obs.put(keys.cmd("hbad", "B"), junk)
            def b_dropped_4() -> dict[str, Any] | None:
                st = robot_stats(obs, "hbad", "B")
                return st if st and st["dropped"].get("cmd", 0) >= 4 else None

            st = _until(b_dropped_4, 20, "B's drops")
            assert st["id"] == "B" and st["dropped"] == {"cmd": 4}
            for r in "AC":
                other = robot_stats(obs, "hbad", r)
                assert other is not None and other["id"] == r and not other["dropped"], other
        finally:
            live.undeclare()
            stop.set()
            th.join(10)
            host.close()


def test_a_host_refuses_repeated_ids() -> None:
    with hub() as h, pytest.raises(ParameterError, match="distinct"):
        Host(h.open(), "hdup", [RobotSpec(id="A", pose=(0.0, 0.0, 0.0))] * 2)


def test_an_overloaded_coordinator_still_returns_to_its_loop() -> None:
    # Poses can come in faster than a starved coordinator handles them: its drain must
    # hand back to the loop (to see a stop, to step) rather than chase the queue.
    from services.coordinator import Coordinator

    with hub() as h:
        coord = Coordinator(h.open(), "flood", _column(2))
        try:
            for k in range(200_000):
                coord.inbox.put(("pose", (keys.pose("flood", "r0"), b"\xc1%d" % k, 0.0)))
            coord.drain(0.0, budget=0.01)
            left = coord.inbox.qsize()
            assert 0 < left < 200_000  # some handled (counted as bad), the rest left queued
            assert coord.dropped["pose"] == 200_000 - left
        finally:
            coord.close()


def test_reading_the_mail_stops_at_what_was_there() -> None:
    """Poses that keep coming while the loop reads its mail wait for the next read: a
    storm must not keep a robot from stepping."""
    with hub() as h:
        host = Host(h.open(), "hmail", [RobotSpec(id="A", pose=(0.0, 0.0, 0.0))])
        try:
            handled = []
            real = host._handle

            def arriving(*item: Any) -> Any:
                handled.append(item)
                if len(handled) <= 1000:  # a storm: one more comes in meanwhile
                    host.mail.append(("lpose", "L", b"late", None))
                return real(*item)
            host._handle = arriving  # type: ignore[method-assign,assignment]
            host.mail.extend(("lpose", "L", b"early", None) for _ in range(100))
            host._read_mail()
            assert len(handled) == 100 and all(x[2] == b"early" for x in handled)
            assert len(host.mail) == 100 and all(x[2] == b"late" for x in host.mail)
        finally:
            host.close()
