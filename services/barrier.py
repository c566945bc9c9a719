"""The lockstep barrier: tick k+1 goes out once every robot that owes a pose of step k
has sent it.

Sans-I/O: a :class:`LockstepBarrier` holds the poses of the steps it still counts (as
they came: what a relaying tick carries), says who is missing, when to ask for their
recent poses again and when to give up on them (hung), and holds the changes asked for
mid-step until the step's end. The caller passes the times and moves the bytes.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Generic, TypeVar

__all__ = ["HOLD_MAX", "LockstepBarrier", "Poll"]

#: Longest a change waits for its lockstep step's end, s: a step stuck on a robot that
#: does not answer must not hold the change past the querier's timeout (then it is made
#: at once, on poses of two steps).
HOLD_MAX = 1.0

T = TypeVar("T")


@dataclass(frozen=True)
class Poll:
    """What :meth:`LockstepBarrier.poll` asks for. ``done``: every pose is in.
    ``ask``: robots to ask for their recent poses (one may have been lost on the way).
    ``hung``: robots that did not answer within the timeout."""

    done: bool
    ask: list[str] = field(default_factory=list)
    hung: list[str] = field(default_factory=list)


class LockstepBarrier(Generic[T]):
    """Roll call of the lockstep steps, and the changes held for a step's end.

    Parameters
    ----------
    timeout : float
        A robot whose pose of the step has not come this long after the barrier began
        waiting (or after the last robot given up on) is hung, s.
    ask_every : float
        How often the missing are asked for their recent poses, s.
    hold_max : float
        Longest a change waits for the step's end, s (:data:`HOLD_MAX`).

    Examples
    --------
    >>> b = LockstepBarrier(timeout=10.0)
    >>> b.begin(now=0.0)
    >>> b.add(1, "a", b"pose of a")
    >>> b.poll(1, ["a", "b"], now=0.5)
    Poll(done=False, ask=[], hung=[])
    >>> b.poll(1, ["a", "b"], now=1.5).ask
    ['b']
    >>> b.add(1, "b", b"pose of b"); b.poll(1, ["a", "b"], now=1.6).done
    True
    """

    def __init__(self, timeout: float, *, ask_every: float = 1.0,
                 hold_max: float = HOLD_MAX) -> None:
        self.timeout = timeout
        self.ask_every = ask_every
        self.hold_max = hold_max
        #: seq -> robot -> its pose of that step, as it came, from the step before on
        self.by_seq: dict[int, dict[str, bytes]] = {}
        #: Between a tick and the last pose of its step the robots' poses are of two
        #: steps: a change asked for then waits for the step's end.
        self.boundary = True
        self.held: list[tuple[T, float]] = []
        self._end = 0.0
        self._ask_at = 0.0

    # ----------------------------------------------------------------- roll call
    def add(self, seq: int, rid: str, data: bytes) -> None:
        self.by_seq.setdefault(seq, {})[rid] = data

    def have(self, seq: int) -> dict[str, bytes]:
        return self.by_seq.get(seq, {})

    def ticked(self, step: int) -> None:
        """Tick ``step + 1`` went out: step ``step - 1``'s poses are no longer needed,
        and the poses that come are of two steps until the barrier is done."""
        self.by_seq.pop(step - 1, None)
        self.boundary = False

    def forget_after(self, step: int) -> None:
        """After a restart: no step past ``step + 1`` has been ticked."""
        for k in [k for k in self.by_seq if k > step + 1]:
            del self.by_seq[k]

    def begin(self, now: float) -> None:
        """The barrier starts waiting for a step."""
        self._end = now + self.timeout
        self._ask_at = now + self.ask_every

    def poll(self, seq: int, need: Iterable[str], now: float, *,
             excused: bool = False) -> Poll:
        """Who of ``need`` is still missing from step ``seq``, and what to do about it.
        ``excused``: the network is cut or some robots are held: silence is no hang, and
        the timeout starts over."""
        have = self.by_seq.get(seq, {})
        need = need if isinstance(need, list) else list(need)
        if len(have) >= len(need) and all(r in have for r in need):
            return Poll(True)
        # Who is missing only when it is asked or given up on: a barrier is polled on
        # every wake-up of its loop, many times a step.
        asking, ending = now > self._ask_at, now > self._end and not excused
        missing = [r for r in need if r not in have] if asking or ending else []
        ask: list[str] = []
        if asking:
            ask = missing
            self._ask_at = now + self.ask_every
        if excused:
            self._end = now + self.timeout
        if ending:
            self._end = now + self.timeout
            return Poll(False, ask, missing)
        return Poll(False, ask)

    # ----------------------------------------------------------------- held changes
    def hold(self, item: T, now: float) -> None:
        """A change asked for mid-step: answered at the step's end."""
        self.held.append((item, now))

    def release(self, now: float, older_than: float = 0.0) -> list[T]:
        """The changes to answer now: all of them; or, with ``older_than``, only if the
        oldest has waited that long (a stuck step must not hold a change past its
        querier's timeout)."""
        if not self.held or now - self.held[0][1] < older_than:
            return []
        held, self.held = self.held, []
        return [item for item, _ in held]

    def overdue(self, now: float) -> list[T]:
        """Mid-step: the held changes, once the oldest has waited :attr:`hold_max`."""
        return self.release(now, self.hold_max)
