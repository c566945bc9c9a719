"""A robot id runs in one process at a time: a second process with the same id is
refused at start (it would publish on the first one's key), by name, and changes
nothing on the wire; once the first is gone the id is free again."""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest
import zenoh

from formation_lib.tracking import TrackerParams
from services import keys, robot
from services.config import Clock, CoordinatorConfig
from services.robot import RobotIdInUse, RobotSpec, running_elsewhere
from services.zconf import zenoh_config

from .zfix import RobotNode, hub

FLEET = "dup"


def _spec(rid: str) -> RobotSpec:
    return RobotSpec(id=rid, pose=(0.0, 0.0, 0.0), tracker=TrackerParams(v_max=1.0))


def _tokens(session: Any) -> list[str]:
    return sorted(str(r.ok.key_expr) for r in session.liveliness().get(
        keys.all_alive(FLEET), timeout=2.0) if r.ok is not None)


def _client(h: Any) -> Any:
    """A session that reaches the fleet through the router as a client, as the demo's
    and compose's services do: the router answers for every token at once. (A peer
    that has just opened may not have met the peer holding a token yet.)"""
    s = zenoh.open(zenoh_config("client", connect=[h.endpoint]))
    h.sessions.append(s)
    return s


def test_a_second_process_with_a_running_id_is_refused(
        capsys: pytest.CaptureFixture[str]) -> None:
    with hub() as h:
        first = RobotNode(h.open(), FLEET, _spec("r1"))
        watch = _client(h)
        deadline = time.monotonic() + 10
        while _tokens(watch) != [keys.alive(FLEET, "r1")]:  # until the router has it
            assert time.monotonic() < deadline, "r1's token never reached the router"
        with pytest.raises(RobotIdInUse, match="robot 'r1' is already running in fleet 'dup'"):
            RobotNode(_client(h), FLEET, _spec("r1"))
        # A host that would take it among others is refused whole, naming only it.
        with pytest.raises(RobotIdInUse) as exc:
            robot.Host(_client(h), FLEET, [_spec("r2"), _spec("r1"), _spec("r3")])
        assert len(exc.value.problems) == 1 and "'r1'" in exc.value.problems[0]
        # The service: exit 2 and the reason, before it declares anything.
        rc = robot.main(zenoh_config("client", connect=[h.endpoint]), fleet=FLEET,
                        specs=[_spec("r1")], stop=threading.Event())
        assert rc == 2
        assert "formation robot: robot id in use" in capsys.readouterr().err
        assert _tokens(watch) == [keys.alive(FLEET, "r1")]
        # Other ids, and the same id in another fleet, are free.
        assert running_elsewhere(watch, FLEET, ["r2", "r3"]) == []
        assert running_elsewhere(watch, "other", ["r1"]) == []
        # Each id is asked for on its own key: the taken ones come back in order.
        fourth = RobotNode(h.open(), FLEET, _spec("r4"))
        while running_elsewhere(watch, FLEET, ["r4"]) != ["r4"]:
            assert time.monotonic() < deadline, "r4's token never reached the router"
        assert running_elsewhere(watch, FLEET, ["r4", "r2", "r1"]) == ["r4", "r1"]
        fourth.close()
        first.close()
        deadline = time.monotonic() + 10
        while running_elsewhere(watch, FLEET, ["r1"]):  # its token goes with it
            assert time.monotonic() < deadline, "r1's token outlived its node"
        again = RobotNode(_client(h), FLEET, _spec("r1"))
        while _tokens(watch) != [keys.alive(FLEET, "r1")]:
            assert time.monotonic() < deadline + 10, "the new r1's token never came"
        again.close()


def test_one_coordinator_per_fleet(capsys: pytest.CaptureFixture[str]) -> None:
    from formation_lib.scenario import open_formation
    from services import coordinator

    with hub() as h:
        cfg = lambda: zenoh_config("client", connect=[h.endpoint])  # noqa: E731
        stop = threading.Event()
        rc: list[int] = []
        first = threading.Thread(target=lambda: rc.append(coordinator.main(
            cfg(), fleet=FLEET, scenario=open_formation("column", 1.5),
                                                                           config=CoordinatorConfig(clock=Clock.REALTIME),
            stop=stop)))
        first.start()
        try:
            watch = _client(h)
            deadline = time.monotonic() + 20
            while not any(r.ok is not None for r in watch.liveliness().get(
                    keys.coordinator_alive(FLEET), timeout=1.0)):
                assert time.monotonic() < deadline, "the first coordinator never came up"
            assert coordinator.main(cfg(), fleet=FLEET, scenario=open_formation("line", 1.0),
                                    config=CoordinatorConfig(clock=Clock.REALTIME),
                                    stop=threading.Event()) == 2
            assert "a coordinator is already running for fleet 'dup'" in capsys.readouterr().err
            # The first one still answers, with its own formation.
            from services.client import ask
            assert ask(watch, FLEET, "sim")["clock"] == "realtime"
        finally:
            stop.set()
            first.join(timeout=20)
        assert len(rc) == 1 and rc[0] != 2  # the first was not refused
        # Another fleet has its own.
        stop2 = threading.Event()
        stop2.set()
        assert coordinator.main(cfg(), fleet="other", scenario=open_formation("line", 1.0),
                                config=CoordinatorConfig(clock=Clock.REALTIME), stop=stop2) != 2
        assert "already running" not in capsys.readouterr().err
