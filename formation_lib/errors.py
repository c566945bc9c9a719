"""Domain exceptions.

Every error the library raises on bad input subclasses a built-in, so callers
that only know ``ValueError`` still catch it.
"""

from __future__ import annotations

import math
from typing import TypeGuard

__all__ = ["FormationError", "ParameterError", "ScenarioError", "finite_number"]


def finite_number(x: object) -> TypeGuard[int | float]:
    """True for a finite int or float that is not a bool (the test every numeric input
    from outside passes: wire messages and files give ``True`` or ``"1"`` too).

    An int too large for a float (JSON carries any number of digits) is not finite.

    >>> finite_number(2), finite_number(True), finite_number(float("nan")), finite_number("1")
    (True, False, False, False)
    >>> finite_number(10**400)
    False
    """
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    try:
        return math.isfinite(x)
    except OverflowError:
        return False


class FormationError(ValueError):
    """A formation graph, a robot id or a formation change is invalid.

    Parameters
    ----------
    message
        A one-line summary.
    problems
        Every problem found, each naming what and where (all of them in ``problems``;
        the message lists the first :data:`SHOWN` and counts the rest).

    Examples
    --------
    >>> err = FormationError("bad", [f"edge {k}" for k in range(30)])
    >>> len(err.problems), str(err).splitlines()[-1]
    (30, '  ... and 10 more')
    """

    #: Problems the message lists: a fleet of 10 000 with one mistake repeated reads
    #: better as its first few and a count.
    SHOWN = 20

    def __init__(self, message: str, problems: list[str] | None = None) -> None:
        self.problems: list[str] = list(problems or [])
        full = message
        if self.problems:
            shown = self.problems[:self.SHOWN]
            more = len(self.problems) - len(shown)
            full = message + ":\n" + "\n".join(f"  - {p}" for p in shown)
            if more:
                full += f"\n  ... and {more} more"
        super().__init__(full)
        self.summary = message


class ParameterError(ValueError):
    """A control-law or engine parameter is outside its valid range."""


class ScenarioError(FormationError):
    """A scenario file is invalid; ``problems`` name each field (and line where known)."""
