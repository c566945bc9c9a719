"""Which poses the coordinator takes, and when a silent robot counts as hung.

Sans-I/O: :class:`PoseIntake` takes decoded poses with their arrival times and says
what each one is (the robot's newest, history for the lockstep barrier, or dropped and
why); :class:`Deadline` says, from the arrival times, who has been silent too long and
how much of a stall of the coordinator's own not to count against them. Neither sends
anything nor reads a clock: the caller passes the times.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

__all__ = ["SEQ_SLACK", "SEQ_STREAK", "Deadline", "PoseIntake", "Took", "Verdict", "new_life"]

#: Real time: how far a robot's pose seq may run ahead of its last one, beyond twice
#: the steps the time between them allows at the fleet's rate. A pose further ahead is
#: dropped (one forged or corrupt seq must not become the robot's newest for good).
SEQ_SLACK = 50
#: Poses in a row, each going on from the one before, that make a stream the robot's
#: own when they disagree with the seq it had (a stray far-ahead pose taken before them,
#: or a process that counts anew): the intake re-bases on them.
SEQ_STREAK = 3


def new_life(gone: bool, last_seq: int | None, seq: int) -> bool:
    """The one rule for a robot's new life: a pose is the first of a new life of its
    robot when its seq goes back from the newest one taken (``last_seq``) and the robot
    was gone since that one (``gone``).

    "Gone" is what the listener can see: its liveliness token went (the coordinator, a
    recording's reader), or, for a robot process that does not watch its leaders'
    tokens, its poses stopped for longer than a lease. Neither the token nor the first
    pose alone marks the new life: Zenoh can deliver the old life's last poses after the
    token's delete, and the new life's first pose ahead of its token. A pose going on
    from the last is taken as always; the first going back after the robot was gone is
    the new life's (a robot cut off by its lease and back goes on counting: at worst one
    stale pose is taken later).

    >>> new_life(True, 500, 0), new_life(False, 500, 0), new_life(True, 500, 501)
    (True, False, False)
    """
    return gone and last_seq is not None and seq < last_seq


class Verdict(enum.Enum):
    """What a pose is to the coordinator."""

    NEWEST = "newest"  # the robot's newest pose (and, lockstep, in the roll call)
    HISTORY = "history"  # lockstep: an older pose of a step the barrier still counts
    DROPPED = "dropped"


@dataclass(frozen=True)
class Took:
    """:meth:`PoseIntake.take`'s answer. ``reason``: why dropped (a counter's name), or
    ``"seq_rebased"`` for a newest pose that re-based its robot's seq. ``roll_call``:
    lockstep, a pose of the step the barrier counts or the next (kept there)."""

    verdict: Verdict
    reason: str | None = None
    roll_call: bool = False
    new_life: bool = False


class PoseIntake:
    """Each robot's newest pose, when it came, and the rules that keep a forged or stale
    seq from becoming a robot's newest.

    Parameters
    ----------
    lockstep : bool
        Lockstep: a robot steps only on ticks, so no pose may be more than a step ahead
        of the clock; real time: each robot counts on its own timer.
    rate : float
        Real time: the fleet's step rate, Hz (how far ahead a seq may run).
    """

    def __init__(self, *, lockstep: bool, rate: float) -> None:
        self.lockstep = lockstep
        self.rate = rate
        self.poses: dict[str, dict[str, Any]] = {}
        # robot -> arrival time (monotonic s) of its newest pose: when it arrived, not
        # when the loop got to it (a loop behind its inbox must not see robots as silent)
        self.seen: dict[str, float] = {}
        self.heard = 0.0  # arrival time of the newest pose taken
        # Robots whose token went, until their new life's first pose (see new_life)
        self.gone: set[str] = set()
        # Real time, robot -> (last seq, arrival, count) of poses that disagree with its
        # newest but go on from each other (see SEQ_STREAK)
        self.streak: dict[str, tuple[int, float, int]] = {}

    def take(self, msg: dict[str, Any], heard: float, *, step: int, strict: bool) -> Took:
        """Judge a decoded pose ``msg`` that arrived at ``heard``; a ``NEWEST`` one is
        kept. ``step``: lockstep, the step the barrier waits for; ``strict``: whether
        a seq ahead of the clock is impossible (not so after a restart of ours, until
        the run has relearnt where it is)."""
        rid, seq = msg["id"], msg["seq"]
        if self.lockstep and seq > step + 1 and strict:
            return Took(Verdict.DROPPED, "seq_ahead")
        # The barrier's roll call, emptied step by step. Only lockstep has one: in real
        # time every pose kept there is kept for good; nor is a step already past kept.
        roll_call = self.lockstep and seq >= step - 1
        old = self.poses.get(rid)
        last = None if old is None else old["seq"]
        back = last is not None and seq < last
        born = new_life(rid in self.gone, last, seq)
        rebased = False
        if not self.lockstep and last is not None and rid not in self.gone and (
                back or self._too_far_ahead(last, self.seen.get(rid, heard), seq, heard)):
            if not self._rebases(rid, seq, heard):
                return Took(Verdict.DROPPED, "out_of_order" if back else "seq_ahead")
            rebased = True  # (its own stream: taken as the robot's newest)
        elif back and not born:
            # History asked for fills the barrier; anything else going back is stale.
            if not roll_call:
                return Took(Verdict.DROPPED, "out_of_order")
            return Took(Verdict.HISTORY, roll_call=True)
        self.streak.pop(rid, None)
        self.poses[rid] = msg
        if born:
            self.gone.discard(rid)
        self.seen[rid] = heard
        self.heard = max(self.heard, heard)
        return Took(Verdict.NEWEST, "seq_rebased" if rebased else None, roll_call, born)

    def went(self, rid: str) -> None:
        """Its token went: its next pose going back is a new life's."""
        self.gone.add(rid)

    def lost(self, rid: str) -> None:
        self.gone.add(rid)
        self.streak.pop(rid, None)

    def touch(self, rid: str, now: float) -> None:
        """Count its silence from ``now`` (it was just attached)."""
        self.seen[rid] = now

    def forgive(self, seconds: float) -> None:
        """Robots' silence does not count ``seconds`` of it against the deadline."""
        for rid in self.seen:
            self.seen[rid] += seconds

    def forget_ahead(self, step: int) -> None:
        """After a restart: no robot can be two steps past the slowest (at ``step``); a
        pose that is came from no robot's clock (forged, or corrupt) and is forgotten."""
        for r in [r for r, p in self.poses.items() if p["seq"] > step + 1]:
            del self.poses[r]

    def late(self, rids: Iterable[str], now: float, deadline: float) -> dict[str, float]:
        """Of ``rids``, those whose newest pose arrived more than ``deadline`` s before
        ``now``: robot -> that arrival time."""
        return {r: self.seen[r] for r in rids
                if r in self.seen and now - self.seen[r] > deadline}

    def _too_far_ahead(self, last: int, then: float, seq: int, heard: float) -> bool:
        """Real time: ``seq`` (heard at ``heard``) runs further ahead of ``last`` (heard at
        ``then``) than twice the fleet's rate allows, plus :data:`SEQ_SLACK`."""
        return seq - last > SEQ_SLACK + 2.0 * self.rate * max(0.0, heard - then)

    def _rebases(self, rid: str, seq: int, heard: float) -> bool:
        """Real time: a pose that disagrees with the robot's newest seq (behind it, or too
        far ahead) counts towards a streak of poses going on from each other; True once
        :data:`SEQ_STREAK` of them came: that stream is the robot's own (one stray pose
        cannot make one, and is then what is left behind)."""
        last = self.streak.get(rid)
        if last is not None and last[0] < seq and not self._too_far_ahead(
                last[0], last[1], seq, heard):
            n = last[2] + 1
        else:
            n = 1
        if n < SEQ_STREAK:
            self.streak[rid] = (seq, heard, n)
            return False
        self.streak.pop(rid, None)
        return True


class Deadline:
    """Real time: who is hung, judged by arrival times.

    Ages count to now when the inbox is empty, else to the arrival of the newest pose
    handled: a starved coordinator runs seconds behind its inbox, and judged by its own
    clock it would remove robots that never stopped.

    A coordinator that did not run for more than half the deadline between two checks
    (the machine stalled, or its process was stopped) does not count the excess against
    anyone: a stall of a few seconds stops the robots too.

    Parameters
    ----------
    deadline : float
        A pose older than this means hung, s.

    Examples
    --------
    >>> d = Deadline(2.0)
    >>> d.check(10.0), d.check(10.5), d.check(13.0)  # (a 2.5 s gap: 1.5 s forgiven)
    (None, None, 2.5)
    >>> d.excess(2.5), d.stalls
    (1.5, 1)
    """

    def __init__(self, deadline: float) -> None:
        self.deadline = deadline
        self.checked: float | None = None  # monotonic time of the last check
        self.stalls = 0  # checks that found the coordinator itself had not run

    def check(self, clock: float) -> float | None:
        """A check at ``clock``: the gap since the last one when it was a stall."""
        gap = None if self.checked is None else clock - self.checked
        self.checked = clock
        if gap is not None and gap > self.deadline / 2:
            self.stalls += 1
            return gap
        return None

    def excess(self, gap: float) -> float:
        """Of a stall of ``gap`` s, what is not counted against the robots."""
        return gap - self.deadline / 2

    def reference(self, clock: float, inbox_empty: bool, heard: float) -> float:
        """The "now" silence is judged against (see the class's docstring)."""
        return clock if inbox_empty else heard
