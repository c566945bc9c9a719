"""The Dubins reference of the quality bench: every word it offers is a path that ends at
the goal, and the shortest is no shorter than the straight line."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from bench.dubins import endpoint, lnf_against_dubins, normalise, report, shortest, words

coord = st.floats(-20, 20)
heading = st.floats(-4, 4)


@settings(max_examples=200, deadline=None)
@given(coord, coord, heading, coord, coord, heading, st.floats(0.1, 5.0))
def test_every_word_drives_to_the_goal(x0: float, y0: float, h0: float, x1: float, y1: float,
                                       h1: float, radius: float) -> None:
    start, goal = (x0, y0, h0), (x1, y1, h1)
    found = words(*normalise(start, goal, radius)[:3])
    assert found  # some word always exists
    for word, seg in found.items():
        x, y, h = endpoint(start, word, seg, radius)
        assert math.hypot(x - x1, y - y1) <= 1e-7 * (1 + radius), word
        assert abs(math.remainder(h - h1, 2 * math.pi)) <= 1e-9, word
    length, _ = shortest(start, goal, radius)
    assert length >= math.hypot(x1 - x0, y1 - y0) - 1e-7 * (1 + radius)  # (as the ends)


def test_known_paths() -> None:
    # A quarter turn left onto the heading the circle ends on: one arc, pi/2 r.
    length, word = shortest((0.0, 0.0, 0.0), (2.0, 2.0, math.pi / 2), 2.0)
    assert math.isclose(length, math.pi, rel_tol=1e-12) and word[0] == "L"
    # Facing away from a goal straight behind: a turn round, then straight back.
    length, _ = shortest((0.0, 0.0, 0.0), (-10.0, 0.0, math.pi), 1.0)
    assert length > 10.0


def test_the_planner_against_dubins_is_measured_as_planned_and_as_run() -> None:
    # Nothing arrives sooner than the shortest Dubins path, planned or run (the run
    # stops within 1e-3 s0, a hair short of the goal: a per cent allowed), and every
    # run arrives in its window.
    r = lnf_against_dubins(40, seed=3)
    assert len(r.predicted) == len(r.tracked) == 40
    assert min(r.predicted) >= 0.99 and min(r.tracked) >= 0.99
    assert all(math.isfinite(x) for x in r.tracked)
    assert "run by the tracker" in report(r)
