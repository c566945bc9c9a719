"""Declared keys (services/routes.py): bookkeeping, and samples still reach every
subscriber while a key is declared, after it is undeclared and declared again."""

from __future__ import annotations

import logging
import threading
from typing import Any

import pytest

from services import keys
from services.routes import DeclaredKeys

from .zfix import hub


class _Inbox:
    def __init__(self) -> None:
        self.got: list[tuple[str, bytes]] = []
        self.cond = threading.Condition()

    def __call__(self, s: object) -> None:
        with self.cond:
            self.got.append((str(s.key_expr), s.payload.to_bytes()))  # type: ignore[attr-defined]
            self.cond.notify_all()

    def wait_for(self, n: int, timeout: float = 5.0) -> list[tuple[str, bytes]]:
        with self.cond:
            assert self.cond.wait_for(lambda: len(self.got) >= n, timeout), self.got
            return list(self.got)


def test_declared_keys_bookkeeping_and_a_bad_key_is_logged_not_raised(
        caplog: pytest.LogCaptureFixture) -> None:
    with hub() as h:
        dk = DeclaredKeys(h.open())
        a, b = keys.pose("rt", "a"), keys.pose("rt", "b")
        dk.declare(a)
        dk.declare(a)  # once
        dk.declare(b)
        assert len(dk) == 2 and a in dk and b in dk
        dk.undeclare(a)
        dk.undeclare(a)  # a key not declared: nothing to do
        dk.undeclare("never/declared")
        assert a not in dk and len(dk) == 1
        dk.robot("rt", "c", alive=True)  # a robot's pose key follows its token
        assert keys.pose("rt", "c") in dk
        dk.robot("rt", "c", alive=False)
        assert keys.pose("rt", "c") not in dk and len(dk) == 1
        with caplog.at_level(logging.DEBUG, logger="services.routes"):
            dk.declare("bad//key")  # not a key expression: the cache is all it costs
        assert "bad//key" not in dk and "could not declare 'bad//key'" in caplog.text
        dk.close()
        assert len(dk) == 0


def test_samples_reach_wildcard_and_exact_subscribers_however_keys_are_declared() -> None:
    fleet = "rt2"
    with hub() as h:
        sub_s, pub_s = h.open(), h.open()
        wild, exact = _Inbox(), _Inbox()
        subs = [sub_s.declare_subscriber(keys.all_poses(fleet), wild),
                sub_s.declare_subscriber(keys.pose(fleet, "r1"), exact)]
        # The case the declarations are for: tokens under robots/ known to the session.
        tokens = [pub_s.liveliness().declare_token(keys.alive(fleet, f"r{k}"))
                  for k in range(5)]
        seen = _Inbox()
        lsub = sub_s.liveliness().declare_subscriber(keys.all_alive(fleet), seen,
                                                     history=True)
        seen.wait_for(5)
        dk = DeclaredKeys(sub_s)
        pubs = {r: pub_s.declare_publisher(keys.pose(fleet, r)) for r in ("r0", "r1", "r2")}
        sent: list[tuple[str, bytes]] = []

        def round_(tag: str) -> None:
            for r, p in pubs.items():
                data = f"{tag}-{r}".encode()
                p.put(data)
                sent.append((keys.pose(fleet, r), data))

        dk.declare(keys.pose(fleet, "r1"))
        dk.declare(keys.pose(fleet, "r2"))
        round_("declared")
        wild.wait_for(3)
        dk.undeclare(keys.pose(fleet, "r1"))
        round_("undeclared")
        wild.wait_for(6)
        dk.declare(keys.pose(fleet, "r1"))
        round_("again")
        got = wild.wait_for(9)
        assert sorted(got) == sorted(sent)  # each once, none lost, none twice
        assert exact.wait_for(3) == [(k, d) for k, d in sent if k.endswith("/r1/pose")]
        dk.close()
        declared: list[Any] = [*subs, lsub, *pubs.values(), *tokens]
        for s in declared:
            s.undeclare()
