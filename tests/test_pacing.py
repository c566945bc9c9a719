"""Lockstep pacing to a real-time factor (services/pacing.py): anchored where the run is."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from services.pacing import Pacer


def test_a_run_from_step_0_is_due_at_rtf_times_the_wall_clock() -> None:
    p = Pacer(0.05, 2.0)
    p.anchor(0, now=10.0)
    assert p.due(0) == 10.0 and p.due(40) == pytest.approx(11.0)


def test_a_restored_run_ticks_at_once_not_after_its_steps_of_wall_time() -> None:
    """Restored at step 226 (rtf 1): the first tick is due at the restart, not 11.3 s on
    (the coordinator froze that long: due was counted from step 0)."""
    p = Pacer(0.05, 1.0)
    p.anchor(226, now=500.0)
    assert p.due(226) == 500.0 and p.due(227) == pytest.approx(500.05)


def test_a_resumed_run_goes_on_at_its_pace_without_a_burst() -> None:
    """Paused at step 100 for 60 s, resumed: step 110 is due 0.5 s after the resume (it
    was due 59.5 s before it, and the run burst to catch up)."""
    p = Pacer(0.05, 1.0)
    p.anchor(0, now=0.0)
    assert p.due(100) == pytest.approx(5.0)
    p.anchor(100, now=65.0)  # resumed
    assert p.due(110) == pytest.approx(65.5)


@given(step0=st.integers(0, 10**9), k=st.integers(0, 10**6),
       rtf=st.floats(0.01, 1000.0), now=st.floats(0.0, 1e6))
def test_due_is_the_anchor_plus_the_steps_since_over_rtf(step0: int, k: int, rtf: float,
                                                        now: float) -> None:
    p = Pacer(0.05, rtf)
    p.anchor(step0, now)
    assert p.due(step0 + k) == pytest.approx(now + k * 0.05 / rtf, rel=1e-12, abs=1e-9)


def test_unpaced_is_always_due_and_bad_factors_are_refused() -> None:
    assert Pacer(0.05, None).due(10**9) == -math.inf
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="rtf"):
            Pacer(0.05, bad)
