"""Key expressions declared to a session, so that Zenoh routes their samples from a cache.

A session that subscribes with a wildcard (the coordinator to every pose, the logger to
all of a fleet's traffic) and also watches the robots' liveliness tokens knows N keys
under ``robots/``. Zenoh matches every sample that comes in on a key it was not told of
against all of them: its receive threads then cost O(N) a sample. A key declared with
``Session.declare_keyexpr`` gets a route worked out once. Measured with bare sessions
through a router, 100 publishers and 100 tokens: 34-37 -> 6 us of receive-thread CPU a
sample, for a ``robots/*/pose`` and a ``**`` subscriber alike; the coordinator of 100
robots in lockstep went from 7.7 to 3.5 ms of CPU a step.

The declarations are local: the wire contract (the keys, the messages) is unchanged.
"""

from __future__ import annotations

import logging

import zenoh

from . import keys

__all__ = ["DeclaredKeys"]

log = logging.getLogger(__name__)


class DeclaredKeys:
    """The keys a session has declared, by key; declared and undeclared as robots come
    and go (so an open fleet's churn does not pile declarations up)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._declared: dict[str, zenoh.KeyExpr] = {}

    def __contains__(self, key: str) -> bool:
        return key in self._declared

    def __len__(self) -> int:
        return len(self._declared)

    def declare(self, key: str) -> None:
        """Declare ``key`` (once; again after :meth:`undeclare`). A failure only costs
        the cache: it is logged, not raised."""
        if key in self._declared:
            return
        try:
            self._declared[key] = self.session.declare_keyexpr(key)
        except (ValueError, zenoh.ZError) as exc:
            log.debug("could not declare %r: %s", key, exc)

    def undeclare(self, key: str) -> None:
        ke = self._declared.pop(key, None)
        if ke is None:
            return
        try:
            self.session.undeclare(ke)
        except zenoh.ZError as exc:  # (a session closing under us)
            log.debug("could not undeclare %r: %s", key, exc)

    def robot(self, fleet: str, rid: str, alive: bool) -> None:
        """A robot's pose key: declared while its liveliness token is up (its poses
        come after it: a robot declares its token last)."""
        key = keys.pose(fleet, rid)
        if alive:
            self.declare(key)
        else:
            self.undeclare(key)

    def close(self) -> None:
        for key in list(self._declared):
            self.undeclare(key)
