"""``formation router``: a Zenoh router in a tiny process of our own (an eclipse-zenoh
session in router mode), so one machine needs no zenohd. It stays separate from
the coordinator: a coordinator crash does not cut the robots off each other."""

from __future__ import annotations

import threading

import zenoh

from . import keys

__all__ = ["main"]


def main(config: zenoh.Config, *, stop: threading.Event | None = None) -> int:
    """Route until ``stop`` is set (SIGINT/SIGTERM in the CLI)."""
    stop = stop or threading.Event()
    with zenoh.open(config) as session:
        # Its token tells the fleets' coordinators which tokens go with it when it goes.
        token = session.liveliness().declare_token(keys.router_alive(str(session.zid())))
        # In slices: a stop signal that reached another thread (numpy's, started before
        # the CLI blocked the signals) is forwarded by a handler that runs only when this
        # thread runs Python (services.cli._stop_signals).
        while not stop.wait(0.1):
            pass
        token.undeclare()
    return 0
