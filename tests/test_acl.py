"""Access control, enforced by `formation router` loaded with the compose setup's config
(zenoh/router.json5, the output of `formation acl`): real sessions logging in as robots,
the coordinator and the logger."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from services import keys
from services.acl import read_credentials, render, router_config
from services.client import ask
from services.procs import free_port, stop
from services.zconf import zenoh_config

ROOT = Path(__file__).resolve().parent.parent
ROBOTS = ["r1", "r2", "r3", "r4"]
FLEET = "demo"


def _passwords() -> dict[str, str]:
    return read_credentials(ROOT / "zenoh" / "credentials.txt")


def test_checked_in_config_is_the_generated_one() -> None:
    want = render(router_config(ROBOTS, "/app/zenoh/credentials.txt"), ROBOTS)
    assert (ROOT / "zenoh" / "router.json5").read_text() == want


@pytest.fixture(scope="module")
def router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    tmp = tmp_path_factory.mktemp("acl")
    cfg = (ROOT / "zenoh" / "router.json5").read_text().replace("/app/", f"{ROOT}/")
    (tmp / "router.json5").write_text(cfg)
    ep = f"tcp/127.0.0.1:{free_port()}"
    log = (tmp / "router.log").open("wb")
    p = subprocess.Popen([sys.executable, "-m", "services.cli", "router", "--listen", ep,
                          "--config", str(tmp / "router.json5")], stdout=log,
                         stderr=subprocess.STDOUT)
    try:
        yield ep
    finally:
        stop([p])
        log.close()


def _login(ep: str, user: str | None, password: str | None = None,
           wait_ms: int = 15000) -> zenoh.Session:
    cfg = zenoh_config("client", connect=[ep])
    cfg.insert_json5("connect/timeout_ms", json.dumps({"client": wait_ms}))
    if user is not None:
        cfg.insert_json5("transport/auth/usrpwd", json.dumps(
            {"user": user, "password": password if password is not None
             else _passwords()[user]}))
    return zenoh.open(cfg)


class Inbox:
    def __init__(self) -> None:
        self.got: list[tuple[str, bytes]] = []
        self.cond = threading.Condition()

    def __call__(self, s: zenoh.Sample) -> None:
        with self.cond:
            self.got.append((str(s.key_expr), s.payload.to_bytes()))
            self.cond.notify_all()

    def wait(self, payload: bytes, timeout: float = 5.0) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: any(p == payload for _, p in self.got), timeout)


def test_robots_publish_only_under_their_own_keys(router: str) -> None:
    logger, r1, coord = _login(router, "logger"), _login(router, "r1"), _login(router,
                                                                              "coordinator")
    try:
        inbox = Inbox()
        sub = logger.declare_subscriber(keys.everything(FLEET), inbox)
        other = logger.declare_subscriber("other/**", inbox)
        # Forbidden first, then an allowed marker: once the marker is in, anything the
        # router let through before it would be too (one session, one link, in order).
        r1.put(keys.pose(FLEET, "r2"), b"r1 as r2")
        r1.put(keys.cmd(FLEET, "r2"), b"r1 commanding r2")
        r1.put(keys.clock(FLEET), b"r1 ticking")
        r1.put("other/x", b"outside formation")
        ok = False
        for _ in range(50):  # the subscription needs a moment to reach the router
            r1.put(keys.pose(FLEET, "r1"), b"r1 own pose")
            if inbox.wait(b"r1 own pose", 0.1):
                ok = True
                break
        assert ok, "a robot's own pose must be delivered"
        r1.put(keys.pose(FLEET, "r2"), b"r1 as r2 again")
        r1.put(keys.pose(FLEET, "r1"), b"marker")
        assert inbox.wait(b"marker")
        coord.put(keys.clock(FLEET), b"tick")
        coord.put(keys.cmd(FLEET, "r2"), b"cmd for r2")
        assert inbox.wait(b"tick") and inbox.wait(b"cmd for r2")
        refused = {b"r1 as r2", b"r1 commanding r2", b"r1 ticking", b"outside formation",
                   b"r1 as r2 again"}
        assert not refused & {p for _, p in inbox.got}, inbox.got
        sub.undeclare()
        other.undeclare()
    finally:
        for s in (logger, r1, coord):
            s.close()


def test_only_the_coordinator_answers_coordinator_queries(router: str) -> None:
    op, r1, coord = _login(router, "operator"), _login(router, "r1"), _login(router,
                                                                            "coordinator")
    try:
        key = keys.coordinator(FLEET, "graph")
        fake = r1.declare_queryable(key, lambda q: q.reply(q.key_expr, b'{"fake": true}'))
        real = coord.declare_queryable(key, lambda q: q.reply(
            q.key_expr, json.dumps({"real": True}).encode()))
        assert ask(op, FLEET, "graph", timeout=10.0) == {"real": True}
        replies = [r.ok.payload.to_bytes() for r in op.get(key, timeout=3.0) if r.ok]
        assert replies == [b'{"real": true}']
        fake.undeclare()
        real.undeclare()
    finally:
        for s in (op, r1, coord):
            s.close()


@pytest.mark.parametrize("user,password", [(None, None), ("r1", "wrong"), ("mallory", "x")])
def test_clients_without_a_valid_login_are_refused(router: str, user: str | None,
                                                   password: str | None) -> None:
    with pytest.raises(zenoh.ZError):
        _login(router, user, password, wait_ms=1500).close()


def test_only_the_coordinator_holds_the_coordinator_token(router: str) -> None:
    """The one-coordinator-per-fleet token: the coordinator's is seen, a robot's is not."""
    op, r1, coord = _login(router, "operator"), _login(router, "r1"), _login(router,
                                                                            "coordinator")
    try:
        key = keys.coordinator_alive(FLEET)
        fake = r1.liveliness().declare_token(key)
        own = r1.liveliness().declare_token(keys.alive(FLEET, "r1"))  # (allowed: a marker)
        deadline = time.monotonic() + 10
        while not any(r.ok is not None for r in op.liveliness().get(keys.alive(FLEET, "r1"),
                                                                     timeout=1.0)):
            assert time.monotonic() < deadline, "r1's own token never arrived"
        assert not [r for r in op.liveliness().get(key, timeout=1.0) if r.ok is not None]
        real = coord.liveliness().declare_token(key)
        while not any(r.ok is not None for r in op.liveliness().get(key, timeout=1.0)):
            assert time.monotonic() < deadline, "the coordinator's token never arrived"
        for t in (fake, own, real):
            t.undeclare()
    finally:
        for s in (op, r1, coord):
            s.close()


def _answered(session: zenoh.Session, key_list: list[str], timeout: float = 2.0) -> set[str]:
    """Which of the keys answered one query each (sent together, collected together)."""
    pending = [(k, session.get(k, timeout=timeout)) for k in key_list]
    return {k for k, replies in pending if any(r.ok is not None for r in replies)}


def test_reading_is_for_everyone_and_commanding_for_operators(router: str) -> None:
    """A robot or the logger could run ``formation remove`` and ``sim pause``: every user
    could query under formation/**, and commands are queries. Now only an operator's
    command queries reach the coordinator; everyone's reads do."""
    coord = _login(router, "coordinator")
    readers = {u: _login(router, u) for u in ("r2", "logger", "operator", "coordinator")}
    reads = [keys.coordinator(FLEET, q) for q in keys.READS]
    commands = [keys.coordinator(FLEET, q) for q in keys.COMMANDS]
    decls = [coord.declare_queryable(k, lambda q: q.reply(q.key_expr, b"done"))
             for k in reads + commands]
    try:
        op = readers["operator"]
        deadline = time.monotonic() + 15  # until every route is known, by the operator's
        while _answered(op, reads + commands) != set(reads + commands):
            assert time.monotonic() < deadline, "the coordinator's queryables never came up"
        for user, s in readers.items():
            while _answered(s, reads) != set(reads):
                assert time.monotonic() < deadline, f"{user} could not read"
            got = _answered(s, commands)
            if user == "operator":
                assert got == set(commands)
            else:
                assert got == set(), f"{user} commanded {sorted(got)}"
    finally:
        for d in decls:
            d.undeclare()
        for s in [coord, *readers.values()]:
            s.close()


def test_acl_creates_and_checks_the_credentials_file(tmp_path: Path) -> None:
    creds = tmp_path / "creds.txt"
    run = [sys.executable, "-m", "services.cli", "acl", "--robots", "r1,r2",
           "--credentials", str(creds)]
    made = subprocess.run([*run, "--new-credentials"], capture_output=True, text=True)
    assert made.returncode == 0, made.stderr
    assert f"wrote {creds}" in made.stderr and "operator (operator)" in made.stderr
    have = dict(line.split(":", 1) for line in creds.read_text().split())
    assert set(have) == {"r1", "r2", "coordinator", "logger", "operator", "router"}
    assert len(set(have.values())) == 6 and all(len(p) >= 20 for p in have.values())
    cfg = json.loads(made.stdout[made.stdout.index("{"):])
    assert cfg["transport"]["auth"]["usrpwd"]["password"] == have["router"]
    again = subprocess.run([*run, "--new-credentials"], capture_output=True, text=True)
    assert again.returncode == 2 and "not overwritten" in again.stderr
    creds.write_text("".join(f"{u}:{p}\n" for u, p in have.items() if u != "r2"))
    short = subprocess.run(run, capture_output=True, text=True)
    assert short.returncode == 2 and "no password for user 'r2'" in short.stderr
