"""Who is in the fleet, and where each robot stands on its way into the formation.

Sans-I/O: a :class:`Roster` takes what the coordinator learns (a token came or went, a
pose was heard, a robot's stats came in, a slot was or was not found) and says what to
do next; it sends nothing and reads no clock. The coordinator's loop moves the bytes and
makes the Director changes the roster asks for.

One :class:`Entry` per robot id holds all it takes. A robot that wants a slot goes
through the :class:`Wait` stages in order: a pose heard (a token alone says nothing of
where a robot is, and anyone can hold one), its stats in (its clock, and the body a slot
must fit), then the end of the inbox's drain (robots that join together take one change
between them, not one each).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

__all__ = ["Entry", "Roster", "Slot", "Wait"]


class Slot(enum.Enum):
    """Which free slot a robot joining the formation takes."""

    #: The shape's next free slot.
    TAIL = "tail"
    #: The free slot nearest to where it is (a robot coming back after a hang).
    NEAREST = "nearest"


class Wait(enum.Enum):
    """What a robot that wants a slot waits for."""

    POSE = "pose"  # a pose from it
    STATS = "stats"  # its stats (clock, body), or their timeout
    DRAIN = "drain"  # the end of the inbox's drain: attached then, with the others
    ROOM = "room"  # a change of the graph: no slot fitted it when last tried


@dataclass
class Entry:
    """One robot as the coordinator knows it.

    ``alive``: its liveliness token is up. ``posed``: a valid pose came from it since.
    ``said``: its stats came in (or did not answer); ``clock``: the clock they named
    (None: did not say). ``wait``/``slot``: on its way to a slot. ``why``: why no slot
    fitted it when last tried. ``hung``: alive but silent past the deadline, so removed;
    it comes back as a new member when it speaks. ``joined_at``: the step it was
    attached at (it owes poses from the next one). ``removed``: taken out of the graph
    (lost, or asked). ``asked_out``: removed on request: it stays out, across restarts,
    until it is added.
    """

    alive: bool = False
    posed: bool = False
    said: bool = False
    clock: str | None = None
    wait: Wait | None = None
    slot: Slot = Slot.TAIL
    why: str = ""
    hung: bool = False
    joined_at: int = -1
    removed: bool = False
    asked_out: bool = False

    @property
    def left_out(self) -> bool:
        """Alive, outside the graph: no slot fitted it when last tried."""
        return bool(self.why) and self.wait in (Wait.ROOM, Wait.DRAIN)


class Roster:
    """Membership of one fleet (see the module's docstring).

    Parameters
    ----------
    clock : str
        The coordinator's clock, ``"lockstep"`` or ``"realtime"``: a robot whose stats
        name the other one never steps with it, and is not attached.

    Examples
    --------
    >>> r = Roster("lockstep")
    >>> r.token_up("a")
    >>> r.want("a", Slot.TAIL, step=0)  # no pose from it yet
    <Wait.POSE: 'pose'>
    >>> r.posed("a")  # its first pose: on to its stats
    <Slot.TAIL: 'tail'>
    >>> r.want("a", Slot.TAIL, step=0), r.stats("a", "lockstep")
    (<Wait.STATS: 'stats'>, <Slot.TAIL: 'tail'>)
    >>> r.want("a", Slot.TAIL, step=3), r.due()
    (<Wait.DRAIN: 'drain'>, {<Slot.NEAREST: 'nearest'>: [], <Slot.TAIL: 'tail'>: ['a']})
    """

    def __init__(self, clock: str) -> None:
        self.clock = clock
        self.entries: dict[str, Entry] = {}
        self._version_tried = -1
        # (Asked on every drain of the inbox: kept apart, not found by a scan.)
        self._queued: dict[str, None] = {}  # at DRAIN, in the order they came
        self._room: set[str] = set()  # at ROOM

    def __getitem__(self, rid: str) -> Entry:
        e = self.entries.get(rid)
        if e is None:
            e = self.entries[rid] = Entry()
        return e

    def get(self, rid: str) -> Entry | None:
        return self.entries.get(rid)

    # ----------------------------------------------------------------- views
    def alive(self) -> set[str]:
        return {r for r, e in self.entries.items() if e.alive}

    def is_alive(self, rid: str) -> bool:
        e = self.entries.get(rid)
        return e is not None and e.alive

    def is_removed(self, rid: str) -> bool:
        e = self.entries.get(rid)
        return e is not None and e.removed

    def hung(self) -> set[str]:
        return {r for r, e in self.entries.items() if e.hung}

    def removed(self) -> list[str]:
        return sorted(r for r, e in self.entries.items() if e.removed)

    def asked_out(self) -> list[str]:
        return sorted(r for r, e in self.entries.items() if e.asked_out)

    def said(self, rid: str) -> bool:
        """Its stats came in (or did not answer) in this life."""
        e = self.entries.get(rid)
        return e is not None and e.said

    def clock_of(self, rid: str) -> str | None:
        e = self.entries.get(rid)
        return None if e is None else e.clock

    def on_other_clock(self, rid: str) -> bool:
        """Its stats named the other clock (one that did not say, or has not yet, is
        taken to run on ours)."""
        return self.clock_of(rid) not in (None, self.clock)

    def left_out(self) -> list[str]:
        """Robots alive outside the graph because no slot fitted them when last tried."""
        return sorted(r for r, e in self.entries.items() if e.left_out)

    def left_out_why(self, rid: str) -> str | None:
        e = self.entries.get(rid)
        return e.why if e is not None and e.left_out else None

    def joined_before(self, rid: str, seq: int) -> bool:
        """Whether robot ``rid`` owes a pose of step ``seq`` (it was attached before)."""
        e = self.entries.get(rid)
        return e is None or e.joined_at < seq

    # ----------------------------------------------------------------- transitions
    def token_up(self, rid: str) -> None:
        """Its liveliness token came (its stats are asked again)."""
        self[rid].alive = True

    def _set_wait(self, rid: str, e: Entry, wait: Wait | None) -> None:
        e.wait = wait
        if wait is Wait.DRAIN:
            self._queued[rid] = None
        else:
            self._queued.pop(rid, None)
        if wait is Wait.ROOM:
            self._room.add(rid)
        else:
            self._room.discard(rid)

    def token_lost(self, rid: str) -> None:
        """Its token went (and not with a link): everything of this life goes."""
        e = self[rid]
        e.alive = e.posed = e.said = e.hung = False
        e.clock, e.why = None, ""
        self._set_wait(rid, e, None)

    def posed(self, rid: str) -> Slot | None:
        """A valid pose came from ``rid``. Returns the slot to ask for now: the one it
        waited for its first pose, or ``NEAREST`` after a hang (it speaks again: a new
        member, see :meth:`unhang`); None: nothing to do."""
        e = self[rid]
        e.posed = True
        if not e.alive:
            return None
        if e.wait is Wait.POSE:
            self._set_wait(rid, e, None)
            return e.slot
        if e.hung:
            e.hung = False
            return Slot.NEAREST
        return None

    def stats(self, rid: str, clock: str | None) -> Slot | None:
        """Its stats came in (``clock``: what they named; None: no answer, or none
        said). Returns the slot it waited for them, if it did."""
        e = self[rid]
        e.said, e.clock = True, clock
        if e.wait is Wait.STATS:
            self._set_wait(rid, e, None)
            return e.slot
        return None

    def want(self, rid: str, slot: Slot, step: int) -> Wait | None:
        """Robot ``rid``, outside the graph, asks for a slot: the stage it waits at now
        (None: it is on the other clock, and refused). At ``DRAIN`` it is taken back in
        (no longer removed nor asked out) and owes poses from step ``step + 1``."""
        if self.on_other_clock(rid):
            return None
        e = self[rid]
        e.slot = slot
        if not e.posed:
            self._set_wait(rid, e, Wait.POSE)
        elif not e.said:
            self._set_wait(rid, e, Wait.STATS)
        else:
            self._set_wait(rid, e, Wait.DRAIN)
            e.removed = e.asked_out = False
            e.joined_at = step
        return e.wait

    def due(self) -> dict[Slot, list[str]]:
        """The robots to attach now, by slot kind (``NEAREST`` first), in the order
        they came; they wait no longer (see :meth:`placed`, :meth:`unplaced`)."""
        out: dict[Slot, list[str]] = {Slot.NEAREST: [], Slot.TAIL: []}
        queued, self._queued = self._queued, {}
        for rid in queued:
            e = self.entries[rid]
            self._set_wait(rid, e, Wait.ROOM if e.why else None)
            out[e.slot].append(rid)
        return out

    def placed(self, rid: str) -> None:
        """It got a slot (or it is no longer tried)."""
        e = self[rid]
        e.why = ""
        if e.wait is Wait.ROOM:
            self._set_wait(rid, e, None)

    def unplaced(self, rid: str, why: str) -> bool:
        """No slot fitted it: tried again after the next change of the graph. True when
        ``why`` is news (worth an error event)."""
        e = self[rid]
        news = e.why != why
        e.why = why
        self._set_wait(rid, e, Wait.ROOM)
        return news

    def retry(self, version: int, step: int) -> None:
        """The graph is at ``version``: the robots left out are tried again, once per
        version."""
        if version == self._version_tried:
            return
        self._version_tried = version
        for rid in sorted(self._room):
            self.want(rid, self.entries[rid].slot, step)

    def any_left_out(self) -> bool:
        return bool(self._room)

    def drop_wait(self, rid: str) -> None:
        """It is no longer on its way into the formation (lost, or refused)."""
        e = self.entries.get(rid)
        if e is not None and e.wait is Wait.DRAIN:
            self._set_wait(rid, e, Wait.ROOM if e.why else None)

    def hang(self, rid: str) -> None:
        """Alive, but silent past the deadline: removed until it speaks again."""
        self[rid].hung = True

    def mark_removed(self, rid: str) -> None:
        """The Director took it out of the graph."""
        self[rid].removed = True

    def ask_out(self, rid: str) -> None:
        """Removed on request: it stays out until added."""
        e = self[rid]
        e.asked_out = True
        e.why = ""
        if e.wait is Wait.ROOM:
            self._set_wait(rid, e, None)

    def readmit(self, rid: str) -> None:
        """Added on request: no longer out."""
        e = self[rid]
        e.asked_out = e.removed = False

    def restore(self, removed: list[str], asked_out: list[str]) -> None:
        """Take back what a snapshot held (:meth:`removed`, :meth:`asked_out`)."""
        for rid in removed:
            self[rid].removed = True
        for rid in asked_out:
            self[rid].asked_out = True
