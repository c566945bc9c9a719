"""Robot ids: the allowlist every id passes before it names a node or a key.

Ids become Zenoh key chunks later, so the allowlist is strict: ASCII letters,
digits, ``_`` and ``-``, 1 to 64 characters (no ``*``, ``/``, ``$``, ``?``, ``#``).
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from .errors import FormationError

__all__ = ["ID_PATTERN", "id_problem", "some_ids", "validate_id"]

ID_PATTERN = re.compile(r"[A-Za-z0-9_-]{1,64}")


def id_problem(value: object, *, what: str = "id") -> str | None:
    """Why ``value`` is not a valid robot id, or ``None`` if it is (``what`` names it in
    the message: fleet names follow the same allowlist).

    Examples
    --------
    >>> id_problem("r1") is None
    True
    >>> id_problem("a/b")
    "bad id 'a/b': ids match ^[A-Za-z0-9_-]{1,64}$"
    """
    if not isinstance(value, str):
        return f"bad {what} {value!r}: {what}s are strings, got {type(value).__name__}"
    if ID_PATTERN.fullmatch(value) is None:
        shown = value if len(value) <= 40 else value[:37] + "..."
        return f"bad {what} {shown!r}: {what}s match ^[A-Za-z0-9_-]{{1,64}}$"
    return None


def validate_id(value: object) -> str:
    """Return ``value`` if it is a valid robot id, else raise :class:`FormationError`.

    Examples
    --------
    >>> validate_id("leader_1")
    'leader_1'
    """
    problem = id_problem(value)
    if problem is not None:
        raise FormationError("invalid robot id", [problem])
    assert isinstance(value, str)
    return value


def some_ids(ids: Sequence[str], shown: int = 10) -> str:
    """The first ``shown`` ids and a count of the rest: what a log line or a message
    says of a fleet of thousands.

    >>> some_ids([f"r{k}" for k in range(12)], 3)
    'r0, r1, r2 and 9 more'
    """
    head = ", ".join(ids[:shown])
    return head + (f" and {len(ids) - shown} more" if len(ids) > shown else "")
