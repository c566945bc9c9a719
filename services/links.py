"""Which robots went with a link, and which are lost: a pure state machine (no Zenoh).

A robot's liveliness token goes when its process dies - and also when a link between it
and the coordinator goes: the coordinator's own (a router restarted, a client failing
over to a second router), or the far router's (a partitioned site). A robot that went
with a link is *held*: it keeps its slot, and its token (or its next pose) coming back
releases it. One that went on its own, with every link up, is lost as it always was.

:class:`LinkHold` takes what the coordinator hears (tokens, router tokens, its own link
events, robots falling silent) with the time, and answers with decisions: ``("held",
robot, why)``, ``("lost", robot)``, ``("hung", robot, age)``. The coordinator makes them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Container, Mapping
from dataclasses import dataclass

__all__ = ["Decision", "LinkHold", "SILENT", "Timing"]

#: Why a robot held for falling silent with others is held (no token went: a cut
#: shorter than Zenoh's lease); released by its next pose.
SILENT = "(silent)"

#: ("held", robot, why), ("lost", robot, None) or ("hung", robot, age s)
Decision = tuple[str, str, object]


@dataclass(frozen=True, kw_only=True)
class Timing:
    """How long the network's faults are given, s.

    Attributes
    ----------
    settle : float
        A member's token that goes is decided this long after: Zenoh drops the tokens
        it learnt through a link before it drops the link, so the link's loss (which
        holds them) is seen only after them.
    grace : float
        After a link comes back, the robots held for it have this long for their
        tokens to come back.
    held_max : float
        Longest a robot is held for a router (or a silence) that does not end.
    together : float
        Robots past the deadline whose last poses came within this of each other fell
        silent together.
    near : float
        A token that goes within this of a link's (or a router's) loss went with it.
    """

    settle: float = 0.3
    grace: float = 3.0
    held_max: float = 30.0
    together: float = 0.5
    near: float = 1.0


class LinkHold:
    """The robots held for a link, and the links' state.

    Examples
    --------
    >>> h = LinkHold()
    >>> h.token_down("r1", 10.0)
    >>> h.settle(10.1, lambda r: True, {"r1"})   # (too soon: what came with it may follow)
    []
    >>> h.router("z9", up=False, at=10.15)          # r1's router went with it
    >>> h.settle(10.4, lambda r: True, {"r1"})
    [('held', 'r1', 'router z9 went')]
    >>> h.token_up("r1", 11.0)                      # back: it keeps its slot
    True
    """

    def __init__(self, timing: Timing | None = None) -> None:
        self.timing = timing or Timing()
        self.connected = True
        self.disconnected_at: float | None = None
        self.relinked_at = -math.inf
        self.link_lost_at = -math.inf
        #: robot -> (since, why): None for our own link, a router's id, or SILENT
        self.held: dict[str, tuple[float, str | None]] = {}
        self.routers_gone: dict[str, float] = {}
        self.routers_back: dict[str, float] = {}
        self.downs: list[tuple[str, float]] = []

    # ------------------------------------------------------------------ inputs
    def token_down(self, rid: str, at: float) -> None:
        """Robot ``rid``'s token went (decided by :meth:`settle`)."""
        if rid not in self.held:
            self.downs.append((rid, at))

    def token_up(self, rid: str, at: float) -> bool:
        """Its token came (back); True when it was held (it keeps its slot)."""
        self.downs = [d for d in self.downs if d[0] != rid]
        return self.held.pop(rid, None) is not None

    def spoke(self, rid: str) -> bool:
        """A pose of ``rid`` came; True when that releases a hold for its silence."""
        held = self.held.get(rid)  # (every pose asks: one lookup)
        if held is not None and held[1] == SILENT:
            del self.held[rid]
            return True
        return False

    def router(self, zid: str, *, up: bool, at: float) -> None:
        """A formation router's token came or went."""
        if up:
            if self.routers_gone.pop(zid, None) is not None:
                self.routers_back[zid] = at
        else:
            self.routers_gone[zid] = at

    def link_event(self, *, went: bool, at: float) -> None:
        """One of our own links went or came (a session's transport event)."""
        if went:
            self.link_lost_at = at
        else:
            self.relinked_at = at

    def set_connected(self, up: bool, at: float) -> float | None:
        """Our session has a link (a router or a peer) or none; the gap when it has one
        again after none, else None."""
        if up == self.connected:
            return None
        self.connected = up
        if not up:
            self.disconnected_at = at
            return None
        self.relinked_at = at
        return at - (self.disconnected_at if self.disconnected_at is not None else at)

    def silent(self, late: Mapping[str, float], speaking: int, at: float) -> list[str]:
        """Robots past the deadline (``late``: robot -> when its last pose came) while
        ``speaking`` others are not: when several fell silent together, a cut - they
        are held and returned; else [] (each is hung, as one alone is)."""
        if (len(late) >= 2 and speaking > 0
                and max(late.values()) - min(late.values()) <= self.timing.together):
            for rid in late:
                self.held[rid] = (at, SILENT)
            return sorted(late)
        return []

    def alone(self, late: Mapping[str, float], now: float, deadline: float) -> list[str]:
        """Of the robots past the deadline that :meth:`silent` did not hold (``late``:
        robot -> when its last pose came), those silent ``together`` longer than the
        deadline: by then any other robot cut off with one of them is late too, and the
        next check holds them all (judged at the deadline, the first of a site cut off
        was hung alone when its pose happened to be a step older than the rest's)."""
        return sorted(r for r, seen in late.items()
                      if now - seen > deadline + self.timing.together)

    # ------------------------------------------------------------------ decisions
    def pending(self) -> bool:
        return bool(self.downs or self.held)

    def settle(self, at: float, is_member: Callable[[str], bool],
               alive: Container[str]) -> list[Decision]:
        """What the tokens gone and the holds come to by ``at``."""
        t = self.timing
        out: list[Decision] = []
        downs, self.downs = self.downs, []
        for rid, when in downs:
            if rid not in alive or rid in self.held:
                continue
            if is_member(rid) and at - when < t.settle and self.connected:
                self.downs.append((rid, when))  # (not yet: what came with it may follow)
                continue
            router = next((z for z, g in self.routers_gone.items() if abs(g - when) < t.near),
                          None)
            ours = not self.connected or abs(self.link_lost_at - when) < t.near
            if ours or router is not None:
                self.held[rid] = (when, None if ours else router)
                out.append(("held", rid, "a link of ours went" if ours
                            else f"router {router} went"))
            else:
                out.append(("lost", rid, None))
        if not self.connected:
            return out
        for rid, (since, why) in list(self.held.items()):
            if why == SILENT:
                if at - since > t.held_max:  # (silent that long: hung, as one alone is)
                    del self.held[rid]
                    out.append(("hung", rid, round(at - since, 3)))
                continue
            if why is not None and why in self.routers_gone:  # (its router is still away)
                if at - since > t.held_max:
                    del self.held[rid]
                    out.append(("lost", rid, None))
                continue
            # Back (our link, or its router): its token has the grace to come back too.
            back = max(since, self.relinked_at,
                       self.routers_back.get(why, -math.inf) if why else -math.inf)
            if at - back > t.grace:
                del self.held[rid]
                out.append(("lost", rid, None))
        return out
