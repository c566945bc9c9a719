"""Domain exceptions.

Every error the library raises on bad input subclasses a built-in, so callers
that only know ``ValueError`` still catch it.
"""

from __future__ import annotations

__all__ = ["FormationError", "ParameterError", "ScenarioError"]


class FormationError(ValueError):
    """A formation graph, a robot id or a formation change is invalid.

    Parameters
    ----------
    message
        A one-line summary.
    problems
        Every problem found, each naming what and where.
    """

    def __init__(self, message: str, problems: list[str] | None = None) -> None:
        self.problems: list[str] = list(problems or [])
        full = message
        if self.problems:
            full = message + ":\n" + "\n".join(f"  - {p}" for p in self.problems)
        super().__init__(full)
        self.summary = message


class ParameterError(ValueError):
    """A control-law or engine parameter is outside its valid range."""


class ScenarioError(FormationError):
    """A scenario file is invalid; ``problems`` name each field (and line where known)."""
