"""The largest numbers a formation takes, in one place (docs/scenarios.md, docs/protocol.md).

A value past one of these is refused where it comes in, with the limit in the message:
none of them is a physical limit, each is far past any real formation, and each keeps
the arithmetic exact enough (slot sums keep their centimetres) and the loops finite.
"""

from __future__ import annotations

__all__ = ["MAX_COORD", "MAX_RANGE", "MAX_SIM_STEPS", "MAX_SPEED", "MAX_TURN_RATE"]

#: Longest desired range (D) an edge may have, and widest spacing a shape may have, m.
MAX_RANGE = 10_000.0
#: Most steps one ``sim step`` request, or one scenario's run, may ask for (about 58 days
#: of simulated time at dt = 0.05 s).
MAX_SIM_STEPS = 100_000_000
#: Farthest a coordinate (a pose, a target, a waypoint, an obstacle) may be from the
#: origin along either axis, m: poses there still resolve nanometres.
MAX_COORD = 1e7
#: Fastest a robot or a root's path may be told to drive, m/s.
MAX_SPEED = 1e3
#: Fastest a robot may be told it can turn, rad/s.
MAX_TURN_RATE = 1e3
