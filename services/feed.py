"""What a robot process hears of other robots: its leaders' poses and its neighbours'.

Sans-I/O: :class:`LeaderFeed` takes one remote leader's decoded poses with their
arrival times and keeps what a step needs (ordering, duplicates, history that fills
a gap, a new life of the leader); :class:`NeighbourFeed` keeps the robots outside the
host that a collision cone must see. Neither reads a clock or a socket: the host's
loop passes the times and does the I/O.
"""

from __future__ import annotations

import enum
from typing import Any

import numpy as np

from formation_lib.kinematics import unicycle_step1
from formation_lib.stepper import LeaderState, Outside

from .intake import new_life

__all__ = ["NEW_LIFE_GAP", "Heard", "LeaderFeed", "NeighbourFeed"]

#: Real time: a pose whose seq goes back starts a new life of its robot (a process
#: started again under the id counts its steps from 0) when the robot's newest pose
#: came more than this long before it, s. Within one life a publisher's poses come in
#: order; a process takes longer than this to start. A robot does not watch the
#: fleet's tokens, which would tell it (that costs every sample its wildcard
#: subscription takes: docs/performance.md).
NEW_LIFE_GAP = 0.25
#: Steps of a leader's poses kept behind its newest (lockstep waits on one of them).
KEEP = 50


def gone(realtime: bool, newest: float, seen: float | None) -> bool:
    """Whether a robot we listen to was gone before a pose of it that arrived at
    ``seen`` (``newest``: when its newest pose came), as a robot process can tell
    without watching tokens: silent for longer than :data:`NEW_LIFE_GAP`. Only in real
    time: in lockstep a robot started again takes the fleet's step, and history we
    asked for (``seen`` None) is never one.

    >>> gone(True, 1.0, 1.3), gone(True, 1.0, 1.1), gone(False, 1.0, 9.0)
    (True, False, False)
    """
    return realtime and seen is not None and seen - newest > NEW_LIFE_GAP


class Heard(enum.Enum):
    """What a leader's pose was to its feed."""

    NEWEST = "newest"  # its newest (perhaps the first of a new life)
    FILLED = "filled"  # older than the newest, kept: history that fills a gap
    DUPLICATE = "duplicate"  # had it already (history we also got live)
    OUT_OF_ORDER = "out_of_order"  # too old to be needed: dropped, to be counted


class LeaderFeed:
    """One remote leader's poses, shared by every hosted robot that follows it.

    Parameters
    ----------
    rid : str
        The leader's id.
    realtime : bool
        The host's clock (see :func:`gone`).

    Attributes
    ----------
    followers : set of int
        The hosted robots (indices) that follow it.
    poses : dict
        Its poses by seq, the last :data:`KEEP` steps.
    latest : (pose, seen) or None
        Its newest pose and when it came (monotonic s).
    """

    def __init__(self, rid: str, *, realtime: bool) -> None:
        self.id = rid
        self.realtime = realtime
        self.followers: set[int] = set()
        self.poses: dict[int, dict[str, Any]] = {}
        self.latest: tuple[dict[str, Any], float] | None = None

    def take(self, msg: dict[str, Any], seen: float | None, now: float, step: int) -> Heard:
        """File a decoded pose that came at ``seen`` (None: history we asked for), at
        time ``now``, while the host is at step ``step``."""
        latest = self.latest
        seq = msg["seq"]
        if latest is not None and new_life(gone(self.realtime, latest[1], seen),
                                           latest[0]["seq"], seq):
            self.poses.clear()  # the steps of the life before are not this one's
        elif seq in self.poses:
            return Heard.DUPLICATE
        elif latest is not None and seq < latest[0]["seq"]:
            # Older than the newest: history that fills a gap is kept, a pose too old
            # to be needed is not.
            if seq >= step - 1:
                self.poses[seq] = msg
                return Heard.FILLED
            return Heard.OUT_OF_ORDER
        self.poses[seq] = msg
        self.latest = (msg, now if seen is None else seen)
        if len(self.poses) > KEEP + 14:  # (trimmed once in a while: a scan)
            for s in [s for s in self.poses if s < seq - KEEP]:
                del self.poses[s]
        return Heard.NEWEST

    def at(self, step: int) -> LeaderState | None:
        """Lockstep: its state of step ``step``, if it came."""
        msg = self.poses.get(step)
        if msg is None:
            return None
        return msg["x"], msg["y"], msg["theta"], msg["v"], msg["omega"]

    def now(self, now: float, timeout: float) -> tuple[LeaderState, int] | None:
        """Real time: its newest state extrapolated to ``now`` (its own motion carried
        on for the pose's age), and that pose's seq; None if it has none younger than
        ``timeout`` (s)."""
        if self.latest is None:
            return None
        msg, seen = self.latest
        age = now - seen
        if age > timeout:
            return None
        return ((*unicycle_step1(msg["x"], msg["y"], msg["theta"], msg["v"], msg["omega"],
                                 age), msg["v"], msg["omega"]), msg["seq"])


class NeighbourFeed:
    """The robots outside a host, for its collision cones.

    In real time: each one's newest pose (a seq going back only with a new life), and
    a robot not heard from within the timeout is not known to be anywhere (its process
    ended, or hung) until it speaks again. In lockstep: each one's last poses by seq,
    because its pose of step k-1, not its newest, is its place in step k (as in the
    engine): a neighbour's pose of k-1 can come after tick k, and one of step k before
    we take it.
    """

    def __init__(self, *, realtime: bool) -> None:
        self.realtime = realtime
        self.latest: dict[str, dict[str, Any]] = {}  # what a step sees
        self.seen: dict[str, float] = {}  # (real time) when each came, monotonic s
        self.steps: dict[str, dict[int, dict[str, Any]]] = {}  # (lockstep)

    def take(self, rid: str, msg: dict[str, Any], seen: float | None, now: float) -> None:
        """File robot ``rid``'s decoded pose that came at ``seen`` (None: history)."""
        if not self.realtime:
            steps = self.steps.setdefault(rid, {})
            steps[msg["seq"]] = msg
            if len(steps) > 8:
                top = max(steps)
                for q in [q for q in steps if q < top - 4]:
                    del steps[q]
            return
        old = self.latest.get(rid)
        if (old is None or msg["seq"] >= old["seq"]
                or new_life(gone(True, self.seen[rid], seen), old["seq"], msg["seq"])):
            self.latest[rid] = msg
            self.seen[rid] = now if seen is None else seen

    def forget_stale(self, now: float, timeout: float) -> None:
        """Real time: forget the robots silent for longer than ``timeout`` (s)."""
        for rid in [r for r, t in self.seen.items() if now - t > timeout]:
            del self.latest[rid], self.seen[rid]

    def due(self, want: int) -> list[str]:
        """Lockstep: the robots heard at step ``want - 1`` but not yet at ``want`` (they
        published it: the tick came after the coordinator had it)."""
        return [r for r, st in self.steps.items() if want - 1 in st and want not in st]

    def has(self, rid: str, want: int) -> bool:
        return want in self.steps.get(rid, {})

    def leave(self, rid: str) -> None:
        """Lockstep: forget a robot that did not publish a step it owed (it has left)."""
        self.steps.pop(rid, None)

    def frame(self, want: int) -> None:
        """Lockstep: each robot as of step ``want`` (its newest pose up to it) is what
        the next step sees."""
        frame = {}
        for rid, st in self.steps.items():
            at = [q for q in st if q <= want]
            if at:
                frame[rid] = st[max(at)]
        self.latest = frame

    def visible(self) -> list[dict[str, Any]]:
        """The poses a step sees: every robot's, except those that say ``lost``."""
        return [m for m in self.latest.values() if m["mode"] != "lost"]

    @staticmethod
    def outside(poses: list[dict[str, Any]]) -> Outside:
        """:meth:`visible` poses as a stepper takes them."""
        return Outside(np.array([[m["x"], m["y"], m["theta"]] for m in poses],
                                dtype=float).reshape(-1, 3),
                       np.array([m["v"] for m in poses], dtype=float))
