"""A progress line for people: rewritten in place on a terminal, plain lines now and then
elsewhere (a log file, a pipe). Used by ``formation run``, ``formation demo`` and the
coordinator's status line."""

from __future__ import annotations

import math
import time
from typing import TextIO

__all__ = ["ProgressLine", "progress_text", "duration_text"]


def duration_text(seconds: float) -> str:
    """``75`` -> ``1m15s``; ``3700`` -> ``1h01m``.

    >>> duration_text(75), duration_text(3700), duration_text(9.4)
    ('1m15s', '1h01m', '9s')
    """
    s = int(round(max(0.0, seconds)))
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"


def progress_text(done: float, total: float | None, rate: float | None, unit: str,
                  extra: str = "", width: int = 24) -> str:
    """One progress line: a bar when the total is known, how far, the rate (``unit`` a
    second of wall time), the time left at that rate, and ``extra``.

    >>> progress_text(50, 200, 10.0, "steps")
    '[######..................]  50/200 steps | 10.0 steps/s | 15s left'
    >>> progress_text(7, None, None, "steps", "4 robots")
    '7 steps | 4 robots'
    """
    parts = []
    if total:
        frac = min(1.0, max(0.0, done / total))
        bar = "#" * int(width * frac)
        parts.append(f"[{bar}{'.' * (width - len(bar))}] {done:>{len(f'{total:g}')}g}/"
                     f"{total:g} {unit}")
    else:
        parts.append(f"{done:g} {unit}")
    if rate is not None and math.isfinite(rate):
        parts.append(f"{rate:.1f} {unit}/s")
        if total and rate > 0 and done < total:
            parts.append(f"{duration_text((total - done) / rate)} left")
    if extra:
        parts.append(extra)
    return " | ".join(parts)


class ProgressLine:
    """Progress of one long job on ``stream``.

    On a terminal the line is rewritten in place at most every ``refresh`` s; elsewhere a
    plain line is written every ``every`` s (so that a log file holds a few, not one a
    step). The rate is measured over the last ``window`` s of updates.
    """

    def __init__(self, stream: TextIO, total: float | None, unit: str, *, refresh: float = 0.2,
                 every: float = 10.0, window: float = 5.0) -> None:
        self.stream, self.total, self.unit = stream, total, unit
        self.tty = stream.isatty()
        self.period = refresh if self.tty else every
        self.window = window
        self._shown = -math.inf
        self._hist: list[tuple[float, float]] = []
        self._open = False

    def update(self, done: float, extra: str = "", now: float | None = None,
               force: bool = False) -> None:
        now = time.monotonic() if now is None else now
        self._hist.append((now, done))
        while len(self._hist) > 2 and now - self._hist[0][0] > self.window:
            self._hist.pop(0)
        if not force and now - self._shown < self.period:
            return
        self._shown = now
        (t0, d0), (t1, d1) = self._hist[0], self._hist[-1]
        rate = (d1 - d0) / (t1 - t0) if t1 > t0 else None
        text = progress_text(done, self.total, rate, self.unit, extra)
        if self.tty:
            self.stream.write("\r\x1b[K" + text)
            self._open = True
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End the line (a terminal's cursor goes to the next line)."""
        if self._open:
            self.stream.write("\n")
            self.stream.flush()
            self._open = False
