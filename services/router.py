"""``formation router``: a Zenoh router in a tiny process of our own (an eclipse-zenoh
session in router mode), so one machine needs no zenohd. It stays separate from
the coordinator: a coordinator crash does not cut the robots off each other."""

from __future__ import annotations

import threading

import zenoh

__all__ = ["main"]


def main(config: zenoh.Config, *, stop: threading.Event | None = None) -> int:
    """Route until ``stop`` is set (SIGINT/SIGTERM in the CLI)."""
    stop = stop or threading.Event()
    with zenoh.open(config):
        stop.wait()
    return 0
