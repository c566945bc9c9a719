"""The coordinator's REST-like queryables: good changes land, bad ones change nothing."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest

from formation_lib.graph import FormationGraph
from formation_lib.scenario import load_scenario
from services import keys
from services.client import QueryError, _matching, ask
from services.config import Clock, CoordinatorConfig, RobotConfig

from .zfix import fleet, hub

EX = Path(__file__).resolve().parents[2] / "examples"
FLEET = "qtest"
_HUB_PORT: list[int] = []


@pytest.fixture(scope="module")
def live() -> Iterator[tuple[Any, Any, list[Any]]]:
    """A paused lockstep fleet (ex3: R1 leads a local echelon R2, R3, R4)."""
    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    with hub() as h, fleet(h, sc, FLEET, paused=True) as (coord, nodes, stop):
        _HUB_PORT[:] = [h.port]
        th = threading.Thread(target=coord.run, args=(stop, 100000), daemon=True)
        th.start()
        client = h.open()
        # Wait on replies (not sleeps): the coordinator answers once the link is up,
        # and reports every robot once they have all joined (and said their clock, an
        # answer to the coordinator's own query that may come after the first pose).
        deadline = time.monotonic() + 20
        while True:
            try:
                robots = ask(client, FLEET, "robots", timeout=1.0)
                if len(robots) == 4 and all(r["alive"] and r["pose"] is not None
                                            and r["clock"] is not None
                                            for r in robots.values()):
                    break
            except QueryError:
                pass
            assert time.monotonic() < deadline, "the coordinator never came up"
        yield client, coord, nodes
        stop.set()
        th.join(timeout=10)


def _raw(client: Any, name: str, payload: bytes | None, params: str = "") -> tuple[bool, Any]:
    key = keys.coordinator(FLEET, name) + (f"?{params}" if params else "")
    kw: dict[str, Any] = {"timeout": 5.0}
    if payload is not None:
        kw["payload"] = payload
    for r in client.get(key, **kw):
        if r.ok is not None:
            data = r.ok.payload.to_bytes()
            return True, json.loads(data) if data[:1] == b"{" else msgpack.unpackb(data)
        data = r.err.payload.to_bytes()
        return False, json.loads(data) if data[:1] == b"{" else msgpack.unpackb(data)
    raise AssertionError("no reply")


def test_read_graph_and_robots(live: Any) -> None:
    client, coord, nodes = live
    g = ask(client, FLEET, "graph")
    assert g["ids"] == ["R1", "R2", "R3", "R4"] and g["roots"] == ["R1"]
    ok, gj = _raw(client, "graph", None, "format=json")
    assert ok and gj["version"] == g["version"]
    robots = ask(client, FLEET, "robots")
    assert robots["R2"]["leader"] == "R1" and robots["R2"]["alive"]
    assert {r["clock"] for r in robots.values()} == {"lockstep"}  # as each robot said
    assert {(r["radius"], r["v_max"]) for r in robots.values()} == {(0.25, 1.5)}


def test_good_changes_msgpack_and_json_reach_the_robots(live: Any) -> None:
    client, coord, nodes = live
    v0 = ask(client, FLEET, "graph")["version"]
    g = ask(client, FLEET, "shape", {"shape": "column", "spacing": 1.5,
                                     "architecture": "global"})
    assert g["version"] == v0 + 1 and g["roots"] == ["R1"]
    ok, g2 = _raw(client, "leader", json.dumps({"follower": "R4", "leader": "R2", "range": 2.0,
                                                "angle": 0.2}).encode())
    assert ok and g2["version"] == v0 + 2  # JSON in, JSON out
    assert g2["A"][g2["ids"].index("R2")][g2["ids"].index("R4")] == 1
    ask(client, FLEET, "sim", {"action": "step", "steps": 2})
    r4 = next(n for n in nodes if n.id == "R4")
    for _ in range(100):  # the command reaches the robot on the next tick
        if r4.cmd is not None and r4.cmd.version == v0 + 2:
            break
        ask(client, FLEET, "robots")
    assert r4.cmd is not None and r4.cmd.leader == "R2" and r4.cmd.range == 2.0
    s = ask(client, FLEET, "split", {"at": "R3"})
    assert "R3" in s["roots"]
    j = ask(client, FLEET, "rejoin", {"sub_leader": "R3", "leader": "R1", "range": 2.0,
                                      "angle": 0.5, "expect_version": s["version"]})
    assert j["roots"] == ["R1"] and j["version"] == s["version"] + 1


def test_step_takes_its_steps_then_reads_paused(live: Any) -> None:
    """``step`` runs the paused clock for its steps and pauses it again, and the clock
    says so (it read "running" forever once the steps were taken)."""
    client, coord, nodes = live
    k0 = ask(client, FLEET, "sim")["step"]
    assert not ask(client, FLEET, "sim")["running"]
    ask(client, FLEET, "sim", {"action": "step", "steps": 3})
    deadline = time.monotonic() + 20
    while (clock := ask(client, FLEET, "sim"))["running"]:
        assert time.monotonic() < deadline, "the steps were never taken"
    assert clock["step"] == k0 + 3
    # Paused: the robots answered tick k0 + 3 and no tick came after it.
    while {r["seq"] for r in ask(client, FLEET, "robots").values()} != {k0 + 3}:
        assert time.monotonic() < deadline, "the robots never took the last step"
    assert ask(client, FLEET, "sim")["step"] == k0 + 3
    assert {n.seq for n in nodes} == {k0 + 3}


def test_pause_and_step_are_refused_in_real_time() -> None:
    from services.coordinator import Coordinator, open_formation
    from services.queries import SimAction

    with hub() as h:
        coord = Coordinator(h.open(), "rtsim", open_formation("column", 1.5),
                            config=CoordinatorConfig(clock=Clock.REALTIME))
        try:
            for action in ("pause", "step", "start"):
                with pytest.raises(ValueError, match=f"{action} needs a lockstep clock"):
                    coord.sim(SimAction(action))
            assert coord.sim()["clock"] == "realtime"  # reading the clock is fine
            assert coord.running
        finally:
            coord.close()


@pytest.mark.parametrize("name,payload,expect", [
    ("leader", {"follower": "R1", "leader": "R4", "range": 1.0, "angle": 0.0}, "cycle"),
    ("leader", {"follower": "R2", "leader": "R2", "range": 1.0, "angle": 0.0}, "self-loop"),
    ("split", {"at": "nobody"}, "unknown"),
    ("split", {"at": "a/b"}, "bad id 'a/b'"),
    ("remove", {"id": "*"}, "bad id '*'"),
    ("remove", {"id": "$*"}, "bad id"),
    ("rejoin", {"sub_leader": "R2"}, "missing field 'leader'"),
    ("leader", {"follower": "R3", "leader": "R1", "range": float("nan"), "angle": 0.0},
     "finite"),
    ("leader", {"follower": "R3", "leader": "R1", "range": "far", "angle": 0.0}, "finite"),
    ("leader", {"follower": "R3", "leader": "R1", "range": -1.0, "angle": 0.0}, "must be > 0"),
    ("shape", {"shape": "line", "spacing": 2.0}, "pi/2"),
    ("graph", {"ids": ["R1", "R2", "R3", "R4"], "A": [[0, 1, 1, 0], [0, 0, 1, 0], [0] * 4,
                                                       [0] * 4],
               "D": [[0, 1, 1, 0], [0, 0, 1, 0], [0] * 4, [0] * 4], "Gamma": [[0] * 4] * 4},
     "2 leaders"),
    ("add", {"id": "ghost", "leader": "R1", "range": 1.0, "angle": 0.0}, "not alive"),
    # Ex. 3's robots are 0.25 m discs.
    ("shape", {"shape": "column", "spacing": 0.3},
     "'R1' and 'R2' would overlap in their slots: 0.3 m apart, radii 0.25 + 0.25 m"),
    ("graph", {"ids": ["R1", "R2", "R3", "R4"], "A": [[0, 1, 1, 1]] + [[0] * 4] * 3,
               "D": [[0, 2, 2, 3]] + [[0] * 4] * 3, "Gamma": [[0, 0.5, 0.5, 0.5]] + [[0] * 4] * 3},
     "'R2' and 'R3' share a slot"),
    ("sim", {"action": "fly"}, "action"),
    # (A version the graph never reaches here: 0 was the one it starts at.)
    ("split", {"at": "R3", "expect_version": 999_999}, "expected version 999999"),
])
def test_bad_changes_are_refused_and_change_nothing(live: Any, name: str, payload: Any,
                                                    expect: str) -> None:
    client, coord, nodes = live
    before = ask(client, FLEET, "graph")
    with pytest.raises(QueryError) as info:
        ask(client, FLEET, name, payload)
    err = info.value.reply
    assert err["error"] in ("invalid", "conflict", "bad_payload")
    assert expect in err["message"] + "\n".join(err["problems"]), err
    after = ask(client, FLEET, "graph")
    assert after == before


@pytest.mark.parametrize("payload", [b"\xc1\xff garbage", b"{not json", b"\x93\x01\x02\x03",
                                     json.dumps([1, 2]).encode(), b"x" * 10000])
def test_malformed_payloads_get_clear_errors(live: Any, payload: bytes) -> None:
    client, coord, nodes = live
    before = ask(client, FLEET, "graph")
    ok, err = _raw(client, "split", payload)
    assert not ok and err["error"] in ("bad_payload", "invalid") and err["message"]
    assert ask(client, FLEET, "graph") == before
    # And it still answers a normal query.
    assert ask(client, FLEET, "robots")["R1"]["alive"]


def test_angles_stay_radians_on_the_wire(live: Any) -> None:
    client, coord, nodes = live
    g = ask(client, FLEET, "graph")
    assert all(-math.pi < a <= math.pi for row in g["Gamma"] for a in row)


def test_client_commands_on_the_command_line(live: Any) -> None:
    client, coord, nodes = live
    out = _cli("graph", "--json")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["ids"] == ["R1", "R2", "R3", "R4"]
    bad = _cli("split", "R1")
    assert bad.returncode == 1 and "already a root" in bad.stderr
    clock = _cli("sim", "--json")
    assert clock.returncode == 0, clock.stderr
    assert json.loads(clock.stdout)["clock"] == "lockstep"
    zero = _cli("sim", "step", "--steps", "0")
    assert zero.returncode == 1 and "steps must be an integer >= 1" in zero.stderr
    # A shape's own options from the command line: refused by name where they do not
    # belong (nothing changed), and otherwise the graph the library lays out.
    before = ask(client, FLEET, "graph")
    wrong = _cli("shape", "wedge", "--sides", "5")
    assert wrong.returncode == 1 and "wedge takes no option 'sides'" in wrong.stderr
    assert ask(client, FLEET, "graph") == before
    good = _cli("shape", "polygon", "--sides", "4", "--spacing", "1.5", "--orientation", "30",
                "--order", "R2,R1,R3,R4")
    assert good.returncode == 0, good.stderr
    want = FormationGraph.from_matrices(before["ids"], before["A"], before["D"],
                                        before["Gamma"]).reshape_to(
        "polygon", spacing=1.5, sides=4, orientation=math.radians(30),
        order=["R2", "R1", "R3", "R4"])
    got = ask(client, FLEET, "graph")
    ids, A, D, Gamma = want.to_matrices()
    assert got["ids"] == ids and got["roots"] == ["R2"]
    np.testing.assert_array_equal(got["A"], A)
    np.testing.assert_allclose(got["D"], D, atol=1e-12)
    np.testing.assert_allclose(got["Gamma"], Gamma, atol=1e-12)


def test_split_on_waypoints_and_rejoin_from_the_command_line(live: Any) -> None:
    """The new root gets the waypoints as its own program; a rejoin that expects the
    split's version lands."""

    client, coord, nodes = live
    res = _cli("split", "R3", "--motion", "waypoints", "--waypoints", "4,1 6,-2", "--loop",
               "--speed", "0.4", "--json")
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    assert "R3" in s["roots"]
    r3 = next(n for n in nodes if n.id == "R3")
    for _ in range(100):  # the command reaches the robot on the next tick
        ask(client, FLEET, "sim", {"action": "step", "steps": 1})
        if r3.cmd is not None and r3.cmd.version == s["version"]:
            break
    assert r3.cmd is not None and r3.cmd.law == "path"
    p = r3.cmd.params
    assert p["motion"] == "waypoints" and p["loop"] is True and p["speed"] == 0.4
    np.testing.assert_array_equal(p["waypoints"], [[4.0, 1.0], [6.0, -2.0]])
    (top,) = [r for r in s["roots"] if r != "R3"]  # (an earlier test may have moved it)
    # 6 m back on the top's right, away from the rest: a slot too close to another
    # robot's for their bodies is refused.
    res = _cli("rejoin", "R3", top, "--range", "6", "--angle", "60",
               "--expect-version", str(s["version"]), "--json")
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["roots"] == [top]


def test_graph_read_edited_and_set_from_the_command_line(live: Any, tmp_path: Path) -> None:
    """`formation graph > g.json`, an edit, `formation graph --set g.json`: the change
    lands, and the same file again is a conflict (the graph moved on) that changes
    nothing."""

    client, coord, nodes = live
    read = _cli("graph", "--json")
    assert read.returncode == 0, read.stderr
    g = json.loads(read.stdout)
    D = np.array(g["D"])
    D[np.array(g["A"]) == 1] *= 1.25
    g["D"] = D.tolist()
    f = tmp_path / "g.json"
    f.write_text(json.dumps(g))
    res = _cli("graph", "--set", str(f))
    assert res.returncode == 0, res.stderr
    now = ask(client, FLEET, "graph")
    assert now["version"] == g["version"] + 1
    np.testing.assert_allclose(now["D"], D, rtol=1e-12)
    again = _cli("graph", "--set", str(f))
    assert again.returncode == 1 and "version conflict" in again.stderr
    assert ask(client, FLEET, "graph") == now


def coord_port(live: Any) -> int:
    return int(_HUB_PORT[0])


def _argv(*args: str, mode: str = "peer") -> list[str]:
    """A `formation` command line against the live fleet's router."""
    return [sys.executable, "-m", "services.cli", *args, "--mode", mode, "--connect",
            f"tcp/127.0.0.1:{_HUB_PORT[0]}", "--fleet", FLEET]


def _cli(*args: str, mode: str = "peer") -> subprocess.CompletedProcess[str]:
    return subprocess.run(_argv(*args, mode=mode), capture_output=True, text=True,
                          timeout=60)


def test_watch_prints_the_ticks_and_events_as_json_lines(live: Any) -> None:
    """`formation watch`: one JSON object a line, each message decoded, until --count."""

    client, coord, nodes = live
    w = subprocess.Popen(_argv("watch", "--what", "clock,events", "--count", "3"),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while w.poll() is None:  # until its subscriptions are up and three came
            ask(client, FLEET, "sim", {"action": "step", "steps": 1})
            assert time.monotonic() < deadline, "watch never saw three messages"
            try:
                w.wait(0.05)
            except subprocess.TimeoutExpired:
                pass
        out, err = w.communicate(timeout=10)
    finally:
        if w.poll() is None:
            w.kill()
            w.communicate()
    assert w.returncode == 0, err
    lines = [json.loads(x) for x in out.splitlines()]
    assert len(lines) == 3
    for m in lines:
        assert m["topic"] in ("clock", "events") and m["key"].startswith(f"formation/{FLEET}/")
    ticks = [m["message"] for m in lines if m["topic"] == "clock"]
    assert ticks and all(isinstance(t["step"], int) and "dt" in t for t in ticks)


def test_watch_in_process_decodes_what_it_can_and_stops_when_told() -> None:
    from services.client import watch

    with hub() as h:
        s, pub = h.open(), h.open()
        with pytest.raises(ValueError, match="unknown topics \\['nope'\\]"):
            watch(s, "w", ["events", "nope"], print, stop=threading.Event())
        assert watch(s, "w", ["events"], print, stop=threading.Event(), duration=0.2) == 0
        got: list[dict[str, Any]] = []
        done = threading.Event()

        def take(m: dict[str, Any]) -> None:
            got.append(m)
            if m["topic"] == "poses":
                done.set()
        th = threading.Thread(target=watch, args=(s, "w", ["events", "poses"], take),
                              kwargs={"stop": done})
        th.start()
        deadline = time.monotonic() + 20
        while not got:  # until the subscription is up
            pub.put(keys.events("w"), b"\xc1 not msgpack")
            done.wait(0.05)
            assert time.monotonic() < deadline
        pub.put(keys.pose("w", "r1"), msgpack.packb({"id": "r1", "seq": 3}))
        th.join(10)
        assert not th.is_alive()
        assert got[0] == {"topic": "events", "key": "formation/w/events",
                          "message": {"raw": b"\xc1 not msgpack".hex()}}
        assert got[-1] == {"topic": "poses", "key": "formation/w/robots/r1/pose",
                           "message": {"id": "r1", "seq": 3}}


def test_stats_of_every_robot_alive_or_of_the_ones_named(live: Any) -> None:

    client, coord, nodes = live
    # As a client of the router: it answers for every liveliness token at once (a peer
    # that has just opened may not have met every robot yet).
    res = _cli("stats", "--json", mode="client")
    assert res.returncode == 0, res.stderr
    st = json.loads(res.stdout)
    assert sorted(st) == ["R1", "R2", "R3", "R4"]
    assert all(s["id"] == rid and isinstance(s["seq"], int) and "dropped" in s
               for rid, s in st.items())
    # A robot with no token is named at once: the timeout (past the runner's own 60 s)
    # is not waited out for a queryable that no process serves.
    res = _cli("stats", "nobody", "R2", "--timeout", "300", "--json", mode="client")
    assert res.returncode == 1
    assert "not alive in fleet 'qtest' (no liveliness token): ['nobody']" in res.stderr
    assert "no answer" not in res.stderr
    st = json.loads(res.stdout)
    assert list(st) == ["nobody", "R2"]
    assert st["nobody"] is None and st["R2"]["id"] == "R2"
    # A peer may not have met every token yet: it asks, and waits out its timeout.
    res = _cli("stats", "nobody", "--timeout", "1", "--json")
    assert res.returncode == 1 and "no answer from ['nobody'] within 1.0 s" in res.stderr
    assert json.loads(res.stdout) == {"nobody": None}


def test_a_coordinator_started_paused_waits_at_step_0_for_start_or_step() -> None:
    """``formation coordinator --paused``: every robot joins, then nothing moves until a
    ``sim step`` (one step, paused again) or ``sim start``."""
    from services import coordinator
    from services.zconf import zenoh_config

    from .zfix import RobotNode

    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    name = "paused"
    with hub() as h:
        nodes = [RobotNode(h.open(), name, spec,
                           config=RobotConfig(dt=sc.setup.dt)) for spec in sc.setup.robots]
        stop = threading.Event()
        threads = [threading.Thread(target=n.run, args=(stop,), daemon=True) for n in nodes]
        rc: list[int] = []
        coord = threading.Thread(target=lambda: rc.append(coordinator.main(
            zenoh_config("client", connect=[h.endpoint]), fleet=name, scenario=sc,
            steps=50, config=CoordinatorConfig(paused=True), stop=stop)), daemon=True)
        try:
            for th in (*threads, coord):
                th.start()
            client = h.open()
            deadline = time.monotonic() + 30
            while True:  # joined: every robot's pose of step 0 is in
                try:
                    robots = ask(client, name, "robots", timeout=1.0)
                    if len(robots) == 4 and all(r["seq"] == 0 for r in robots.values()):
                        break
                except QueryError:
                    pass
                assert time.monotonic() < deadline, "the robots never joined"
            clock = ask(client, name, "sim")
            assert clock["step"] == 0 and not clock["running"]
            assert {n.seq for n in nodes} == {0}
            ask(client, name, "sim", {"action": "step"})
            while ask(client, name, "sim")["running"]:
                assert time.monotonic() < deadline, "the step was never taken"
            while {r["seq"] for r in ask(client, name, "robots").values()} != {1}:
                assert time.monotonic() < deadline, "the robots never took step 1"
            ask(client, name, "sim", {"action": "start"})
            coord.join(timeout=30)
            assert rc == [0] and {n.seq for n in nodes} == {50}
        finally:
            stop.set()
            coord.join(timeout=10)
            for th in threads:
                th.join(timeout=5)
            for n in nodes:
                n.close()


def test_robots_waiting_for_the_first_tick_say_so_less_and_less_often(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Before the first tick a lockstep robot says where it is again at 0.2, 0.6, 1.4,
    3.0 s ... (up to every 5 s), not every 0.2 s: a run paused at step 0 for an hour
    filled its log with 18 000 poses a robot. A coordinator that comes after the robots
    stopped repeating themselves asks for their poses."""
    from services import robot as robot_mod
    from services.coordinator import Coordinator

    from .zfix import RobotNode

    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    name = "quiet"
    with hub() as h:
        nodes = [RobotNode(h.open(), name, spec,
                           config=RobotConfig(dt=sc.setup.dt)) for spec in sc.setup.robots]
        heard: list[float] = []  # R1's poses
        said: set[str] = set()  # who has spoken since
        watch = h.open()

        def on_pose(s: Any) -> None:
            rid = keys.robot_of(str(s.key_expr))
            said.add(str(rid))
            if rid == "R1":
                heard.append(time.monotonic())

        subs = [watch.declare_subscriber(keys.pose(name, r.id), on_pose)
                for r in sc.setup.robots]
        stop = threading.Event()
        threads = [threading.Thread(target=n.run, args=(stop,), daemon=True) for n in nodes]
        try:
            t0 = time.monotonic()
            for th in threads:
                th.start()
            while time.monotonic() - t0 < 3.5:  # (counting what comes, not sleeping)
                stop.wait(0.05)
            assert 3 <= len(heard) <= 5, [round(t - t0, 2) for t in heard]
            # Now never again: only asking brings the coordinator the robots' poses.
            monkeypatch.setattr(robot_mod, "REPUBLISH", (1e9, 1e9))
            stop.set()
            for th in threads:
                th.join(timeout=5)
            assert not any(th.is_alive() for th in threads)
            stop = threading.Event()
            for n in nodes:
                n.stopped.clear()
            threads = [threading.Thread(target=n.run, args=(stop,), daemon=True)
                       for n in nodes]
            said.clear()
            for th in threads:
                th.start()
            deadline = time.monotonic() + 10
            while len(said) < len(nodes):  # each has said where it is, once, to no one
                assert time.monotonic() < deadline, f"only {sorted(said)} spoke"
                stop.wait(0.01)
            coord = Coordinator(h.open(), name, sc, config=CoordinatorConfig(join_timeout=10.0))
            try:
                assert coord.run(stop, steps=5)
            finally:
                coord.close()
            assert {n.seq for n in nodes} == {5}
        finally:
            for sub in subs:
                sub.undeclare()
            stop.set()
            for th in threads:
                th.join(timeout=5)
            for n in nodes:
                n.close()


def test_a_querier_matches_only_once_a_queryable_is_there() -> None:
    # The client waits for a coordinator's queryable before it asks. Read as a bool, the
    # querier's matching status (a MatchingStatus object) was always true, and that wait
    # never happened: the first query went out before the route did.
    with hub() as h:
        a, b = h.open(), h.open()
        key = keys.coordinator("mtest", "graph")
        querier = a.declare_querier(key)
        matched = threading.Event()
        listener = querier.declare_matching_listener(
            lambda st: matched.set() if st.matching else None)
        try:
            assert not _matching(querier)
            queryable = b.declare_queryable(key, lambda q: q.reply_err(b"no"))
            assert matched.wait(10), "the querier never matched"
            assert _matching(querier)
            queryable.undeclare()
        finally:
            listener.undeclare()
            querier.undeclare()
        with pytest.raises(QueryError, match="no coordinator answered"):
            ask(a, "nobody", "graph", timeout=0.5)
