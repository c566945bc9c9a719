"""Lockstep pacing to a real-time factor, without I/O: when step k may be ticked."""

from __future__ import annotations

import math

__all__ = ["Pacer"]


class Pacer:
    """When each lockstep step is due so that simulated time runs at ``rtf`` times the
    wall clock, counted from an anchor: the step a run starts, is restored or resumes
    at, and the wall time then.

    Anchored anew at each of those, a run restored at step 226 ticks at once (not after
    226 steps of wall time), and a run paused for a minute goes on at its pace (it does
    not burst to catch up on the pause).

    Parameters
    ----------
    dt : float
        Step, s of simulated time.
    rtf : float or None
        Real-time factor (2: twice as fast as real time); None: no pacing, every step
        is due at once.

    Examples
    --------
    >>> p = Pacer(0.05, 1.0)
    >>> p.anchor(226, now=100.0)
    >>> p.due(226), p.due(236)
    (100.0, 100.5)
    """

    def __init__(self, dt: float, rtf: float | None) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a finite number > 0 (s), got {dt!r}")
        if rtf is not None and not (math.isfinite(rtf) and rtf > 0):
            raise ValueError(f"rtf must be a finite number > 0, got {rtf!r}")
        self.dt, self.rtf = dt, rtf
        self._step0, self._wall0 = 0, -math.inf

    def anchor(self, step: int, now: float) -> None:
        """Step ``step`` is due at wall time ``now`` (s, a monotonic clock's)."""
        self._step0, self._wall0 = step, now

    def due(self, step: int) -> float:
        """The wall time at which ``step`` may be ticked (-inf: unpaced, at once)."""
        if self.rtf is None:
            return -math.inf
        return self._wall0 + (step - self._step0) * self.dt / self.rtf
