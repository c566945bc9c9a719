"""``zenoh_config``: what the shared flags make of a ``zenoh.Config``."""

from __future__ import annotations

import json
import logging
import threading
from pathlib import Path

import pytest
import zenoh

from services.procs import free_port
from services.zconf import from_args, isolated, zenoh_config


def _delay(cfg: zenoh.Config) -> object:
    return json.loads(cfg.get_json("scouting/delay"))


def test_a_router_without_multicast_does_not_sleep_out_the_scouting_delay() -> None:
    assert _delay(zenoh_config("router", listen=["tcp/127.0.0.1:0"])) == 0


def test_peers_clients_multicast_and_a_config_file_keep_their_delay(tmp_path: Path) -> None:
    # A peer's open waits (bounded by the delay) for its start conditions; with
    # multicast on, a router's sleep is what lets scouting find its peers.
    assert _delay(zenoh_config("peer")) is None
    assert _delay(zenoh_config("client")) is None
    assert _delay(zenoh_config("router", multicast=True)) is None
    f = tmp_path / "router.json5"
    f.write_text('{ scouting: { delay: 250 } }')
    assert _delay(zenoh_config("router", config=str(f))) == 250


def test_such_a_router_routes_between_clients_as_soon_as_it_is_open() -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    got = threading.Event()
    with zenoh.open(zenoh_config("router", listen=[ep])), \
            zenoh.open(zenoh_config("client", connect=[ep])) as a, \
            zenoh.open(zenoh_config("client", connect=[ep])) as b:
        with a.declare_subscriber("zconf/test", lambda s: got.set()):
            # (a subscription takes a moment to reach the router: put until one lands)
            with b.declare_publisher("zconf/test") as pub:
                for _ in range(100):
                    pub.put(b"x")
                    if got.wait(0.05):
                        break
        assert got.is_set()


def test_a_session_that_reaches_no_one_is_warned_about(
        caplog: pytest.LogCaptureFixture) -> None:
    """``formation graph`` with no flags was a peer with nothing to connect to, no known
    port and multicast off: it only timed out. It still runs (a peer may be meant to be
    connected to later), with a warning that says what to give."""
    from services.cli import build_parser

    p = build_parser()
    with caplog.at_level(logging.WARNING, logger="services.zconf"):
        from_args(p.parse_args(["graph"]))
    assert "reaches no one" in caplog.text and "--connect" in caplog.text
    for flags in (["--connect", "tcp/127.0.0.1:7447"], ["--listen", "tcp/127.0.0.1:0"],
                  ["--multicast"], ["--mode", "router"], ["--config", "z.json5"]):
        a = p.parse_args(["graph", *flags])
        assert isolated(a) is None, flags
    assert isolated(p.parse_args(["robot", "--id", "r1"])) is not None


def test_a_client_retries_its_router_for_the_wait_it_is_given(
        monkeypatch: pytest.MonkeyPatch) -> None:
    def wait(cfg: zenoh.Config) -> object:
        return json.loads(cfg.get_json("connect/timeout_ms"))["client"]

    monkeypatch.delenv("ZENOH_CONNECT_TIMEOUT_MS", raising=False)
    ep = ["tcp/127.0.0.1:7447"]
    assert wait(zenoh_config("client", connect=ep)) == 15000  # a service beside its router
    assert wait(zenoh_config("client", connect=ep, connect_wait=3.0)) == 3000  # a command
    monkeypatch.setenv("ZENOH_CONNECT_TIMEOUT_MS", "500")
    assert wait(zenoh_config("client", connect=ep, connect_wait=3.0)) == 500  # the user's
