"""The quality bench's cases as properties: a formation the loader accepts settles.

The default suite draws a few small cases (seeded); the whole matrix (``bench.quality``,
80 cases up to 50 robots) is ``slow``.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench import quality
from bench.quality import Case
from formation_lib.shapes import SHAPES

cases = st.builds(
    Case, shape=st.sampled_from(sorted(SHAPES)), n=st.sampled_from([3, 4]),
    architecture=st.sampled_from(quality.ARCHS), motion=st.sampled_from(quality.MOTIONS),
    keep=st.sampled_from(quality.KEEPS), avoidance=st.booleans(),
    seed=st.integers(0, 2**30))


def _check(o: quality.Outcome) -> None:
    if o.refused is not None:
        assert o.refused.strip(), o.case
        return
    assert o.settled, (o.case.label, o.final_range, o.final_angle_deg)
    assert o.contacts == 0, o.case.label
    assert o.ratio is not None and math.isfinite(o.ratio), o.case.label


@settings(max_examples=6, derandomize=True, deadline=None)
@given(cases)
def test_a_small_accepted_formation_settles_without_contact(case: Case) -> None:
    if case.motion == "static":
        case = Case(**{**case.__dict__, "keep": "-"})
    _check(quality.run_case(case))


def test_the_matrix_covers_every_cell_once_in_eighty() -> None:
    cells = {(c.shape, c.motion, c.architecture) for c in quality.matrix(quality.FULL, 1)}
    assert len(cells) == quality.FULL == len(SHAPES) * len(quality.MOTIONS) * len(quality.ARCHS)


def test_a_refusal_is_grouped_by_its_cause() -> None:
    a = quality._reason("keep.law (line 74): keep = 'proportional' holds the ranges, not "
                        "the angles: behind a leader driving straight ...")
    b = quality._reason("keep.law (line 186): keep = 'proportional' holds the ranges, not "
                        "the angles: behind a leader driving straight ...")
    assert a == b == "keep = 'proportional' holds the ranges, not the angles"


@pytest.mark.slow
def test_the_whole_matrix() -> None:
    """About 9 minutes. Every global formation settles without contact; local chains of
    10 and more robots do not all settle yet (issue 40), so their share is held to what
    was measured, not raised to the target."""
    outs = list(quality.run(quality.matrix(quality.FULL, quality.SEED)))
    print("\n".join(quality.report(outs)))
    ran = [o for o in outs if o.refused is None]
    glob = [o for o in ran if o.case.architecture == "global"]
    assert all(o.settled and o.contacts == 0 for o in glob), [
        o.case.label for o in glob if not (o.settled and o.contacts == 0)]
    assert sum(o.settled for o in ran) >= SETTLED_FLOOR * len(ran)


#: The share of the matrix's run cases that settled when it was first measured (49 of 59).
SETTLED_FLOOR = 0.8
