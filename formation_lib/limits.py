"""The largest numbers a formation takes, in one place (docs/scenarios.md, docs/protocol.md).

A value past one of these is refused where it comes in, with the limit in the message:
none of them is a physical limit, each is far past any real formation, and each keeps
the arithmetic exact enough (slot sums keep their centimetres) and the loops finite.
"""

from __future__ import annotations

__all__ = ["MAX_RANGE", "MAX_SIM_STEPS"]

#: Longest desired range (D) an edge may have, and widest spacing a shape may have, m.
MAX_RANGE = 10_000.0
#: Most steps one ``sim step`` request may ask for (about 58 days of simulated time at
#: dt = 0.05 s).
MAX_SIM_STEPS = 100_000_000
