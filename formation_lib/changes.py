"""Formation changes as typed records: one schema for every edge that asks for one.

A timed event in a scenario file, a query to the coordinator, a flag of the command line
and a change replayed from a recording all become one of these records, decoded once by
:func:`decode_change`; the :class:`~formation_lib.director.Director` takes only records.

They are ``msgspec`` Structs (frozen, keyword-only): the project already decodes its
messages with msgspec, a Struct refuses unknown fields and converts from plain dicts in
one call, and ``msgspec.UNSET`` tells "not given" from any value, so :meth:`Change.args`
gives back exactly the fields that were asked (what a ``change`` event records, and what
a replay sends again).

Fields whose values a later check knows better (a shape's options, a graph's matrices, a
motion) are typed loosely here and checked where they are used, with messages that name
the option.

Examples
--------
>>> ch = decode_change("set_leader", {"follower": "c", "leader": "a", "range": 2,
...                                   "angle": 0.5})
>>> ch
SetLeader(follower='c', leader='a', range=2.0, angle=0.5)
>>> ch.kind, ch.args()
('set_leader', {'follower': 'c', 'leader': 'a', 'range': 2.0, 'angle': 0.5})
>>> try:
...     decode_change("remove", {"id": "a/*"})
... except FormationError as exc:
...     print(exc.problems)
["id: bad id 'a/*': ids match ^[A-Za-z0-9_-]{1,64}$"]
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import msgspec
from msgspec import UNSET, UnsetType

from .errors import FormationError, finite_number
from .ids import id_problem

__all__ = ["BY_KIND", "UNSET", "Add", "Attach", "Change", "Move", "Rejoin", "Remove",
           "ReplaceGraph", "Reshape", "SetLeader", "Split", "decode_change"]


class Change(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A formation change. ``kind`` names it as timed events and ``change`` events do."""

    kind: ClassVar[str] = ""
    #: Fields that must be given.
    required: ClassVar[tuple[str, ...]] = ()
    #: Fields that hold robot ids (checked as ids before anything else looks at them).
    id_fields: ClassVar[tuple[str, ...]] = ()
    #: Fields that must be finite numbers.
    number_fields: ClassVar[tuple[str, ...]] = ()

    def args(self) -> dict[str, Any]:
        """The fields given, as a plain dict (a timed event's or a request's arguments)."""
        out: dict[str, Any] = msgspec.to_builtins(self)
        return out

    @classmethod
    def fields(cls) -> tuple[str, ...]:
        return cls.__struct_fields__


class Reshape(Change, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A named shape (``shape`` and its options; ``order[0]`` leads), or new ranges and
    angles on the same edges (``D``, ``Gamma``)."""

    kind: ClassVar[str] = "reshape"
    number_fields: ClassVar[tuple[str, ...]] = ("spacing",)
    shape: Any = UNSET
    spacing: float | UnsetType = UNSET
    architecture: Any = UNSET
    order: Any = UNSET
    orientation: Any = UNSET
    span: Any = UNSET
    angle: Any = UNSET
    sides: Any = UNSET
    cols: Any = UNSET
    D: Any = UNSET
    Gamma: Any = UNSET


class Split(Change, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The subtree under ``at`` leaves; ``at`` runs ``motion`` (a ``[leader]``-like map),
    or, without one, goes on as the formation did."""

    kind: ClassVar[str] = "split"
    required: ClassVar[tuple[str, ...]] = ("at",)
    id_fields: ClassVar[tuple[str, ...]] = ("at",)
    at: str
    motion: Any = UNSET


class Rejoin(Change, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The subtree under root ``sub_leader`` follows ``leader`` at ``range`` m and
    visibility angle ``angle`` rad."""

    kind: ClassVar[str] = "rejoin"
    required: ClassVar[tuple[str, ...]] = ("sub_leader", "leader", "range", "angle")
    id_fields: ClassVar[tuple[str, ...]] = ("sub_leader", "leader")
    number_fields: ClassVar[tuple[str, ...]] = ("range", "angle")
    sub_leader: str
    leader: str
    range: float
    angle: float


class Add(Change, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Robot ``id`` joins, following ``leader`` (None: a root) at ``range``/``angle``.
    ``pose`` (and ``radius``): a robot the simulation creates (timed events only)."""

    kind: ClassVar[str] = "add"
    required: ClassVar[tuple[str, ...]] = ("id",)
    id_fields: ClassVar[tuple[str, ...]] = ("id", "leader")
    number_fields: ClassVar[tuple[str, ...]] = ("range", "angle")
    id: str
    leader: str | None | UnsetType = UNSET
    range: float | UnsetType = UNSET
    angle: float | UnsetType = UNSET
    pose: Any = UNSET
    radius: Any = UNSET


class Remove(Change, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Robot ``id`` leaves; its followers follow its leader."""

    kind: ClassVar[str] = "remove"
    required: ClassVar[tuple[str, ...]] = ("id",)
    id_fields: ClassVar[tuple[str, ...]] = ("id",)
    id: str


class SetLeader(Change, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``follower`` follows ``leader`` at ``range`` m and visibility angle ``angle`` rad."""

    kind: ClassVar[str] = "set_leader"
    required: ClassVar[tuple[str, ...]] = ("follower", "leader", "range", "angle")
    id_fields: ClassVar[tuple[str, ...]] = ("follower", "leader")
    number_fields: ClassVar[tuple[str, ...]] = ("range", "angle")
    follower: str
    leader: str
    range: float
    angle: float


class ReplaceGraph(Change, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The whole graph in matrix form (the same robots): ``ids``, ``A``, ``D``, ``Gamma``
    (alias ``G``)."""

    kind: ClassVar[str] = "graph"
    required: ClassVar[tuple[str, ...]] = ("ids", "A", "D", "Gamma")
    ids: Any
    A: Any
    D: Any
    Gamma: Any
    G: Any = UNSET


class Move(Change, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A static formation moves off: its roots run ``motion``, with ``init``/``keep``."""

    kind: ClassVar[str] = "move"
    required: ClassVar[tuple[str, ...]] = ("motion",)
    motion: Any
    init: str = "relative"
    keep: str | UnsetType = UNSET


class Attach(Change, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Robots that joined take free slots: the next ones (``slot="tail"``), or those
    nearest to where they are (``"nearest"``). Made by the coordinator, not asked."""

    kind: ClassVar[str] = "attach"
    ids: Any
    slot: str = "tail"


#: Each change's record by its kind.
BY_KIND: dict[str, type[Change]] = {c.kind: c for c in (
    Reshape, Split, Rejoin, Add, Remove, SetLeader, ReplaceGraph, Move, Attach)}


def decode_change(kind: str, args: Mapping[str, Any], *, what: str | None = None,
                  without: tuple[str, ...] = ()) -> Change:
    """The record for a change of ``kind`` with ``args`` (a timed event's or a request's
    fields).

    ``what`` names the request in messages (default: ``kind``); ``without``: fields
    this edge does not take (a request cannot create a robot's body). Raises
    :class:`FormationError` naming every problem: an unknown kind or field, a missing
    field, a robot id that is not one, a number that is not finite.
    """
    name = what or kind
    cls = BY_KIND.get(kind)
    if cls is None:
        raise FormationError("unknown change", [f"kind {str(kind)[:64]!r}; known: "
                                                f"{sorted(BY_KIND)}"])
    if not isinstance(args, Mapping):
        raise FormationError(f"bad {name}", [f"a change is a map of its fields, got "
                                             f"{type(args).__name__}"])
    known = tuple(f for f in cls.fields() if f not in without)
    problems = []
    extra = sorted(str(k)[:64] for k in args if k not in known)
    if extra:
        problems.append(f"unknown fields {extra}; {name} takes {sorted(known)}")
    for k in cls.id_fields:
        if k in args and not (k == "leader" and cls is Add and args[k] is None):
            why = id_problem(args[k])
            if why is not None:
                problems.append(f"{k}: {why}")
    if problems:
        raise FormationError(f"bad {name}", problems)
    missing = [k for k in cls.required if k not in args]
    if missing:
        raise FormationError(f"{name} needs {list(cls.required)}",
                             [f"missing field {k!r}" for k in missing])
    for k in cls.number_fields:
        if k in args and not finite_number(args[k]):
            raise FormationError(f"bad {k}", [f"{k} must be a finite number, got "
                                              f"{args[k]!r:.64}"])
    try:
        return msgspec.convert(dict(args), cls)
    except msgspec.ValidationError as exc:
        raise FormationError(f"bad {name}", [str(exc)]) from None
