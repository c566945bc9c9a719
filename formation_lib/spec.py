"""What a robot is and what a timed change is: light types with no heavy imports.

A robot process needs :class:`RobotSpec` and nothing of the graph or the planner
(networkx, scipy); :mod:`formation_lib.engine` re-exports both.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any

from .errors import ParameterError, finite_number
from .ids import id_problem
from .tracking import TrackerParams

if TYPE_CHECKING:
    from .changes import Change

__all__ = ["DT", "EVENT_KINDS", "SUBSTEPS", "BodyMode", "Event", "RobotSpec", "added_spec"]

#: A run's step when nothing says otherwise, s.
DT = 0.05
#: pymunk substeps per step when nothing says otherwise.
SUBSTEPS = 4


class BodyMode(enum.StrEnum):
    """How bodies move (:mod:`formation_lib.body`)."""

    KINEMATIC = "kinematic"  # where the unicycle takes them; overlaps only counted
    DYNAMIC = "dynamic"  # driven by forces: contacts push


EVENT_KINDS = ("reshape", "split", "rejoin", "add", "remove", "set_leader", "move")


@dataclass(frozen=True, kw_only=True)
class RobotSpec:
    """A robot: id, initial pose, size and limits.

    Attributes
    ----------
    id : str
    pose : tuple of float
        ``(x, y, theta)``, m, m, rad.
    radius : float
        m.
    mass : float
        kg (pymunk dynamic mode).
    tracker : TrackerParams
        Speed and turn limits.
    """

    id: str
    pose: tuple[float, float, float]
    radius: float = 0.25
    mass: float = 10.0
    tracker: TrackerParams = field(default_factory=TrackerParams)

    def __post_init__(self) -> None:
        problems = []
        why = id_problem(self.id)
        if why is not None:
            problems.append(why)
        pose = self.pose
        if (isinstance(pose, (str, bytes)) or not hasattr(pose, "__len__") or len(pose) != 3
                or not all(finite_number(v) for v in pose)):
            problems.append(f"pose must be 3 finite numbers (x, y, theta), got {pose!r:.80}")
        for name in ("radius", "mass"):
            v = getattr(self, name)
            if not (finite_number(v) and v > 0):
                problems.append(f"{name} must be a finite number > 0, got {v!r:.40}")
        if problems:
            raise ParameterError(f"bad robot {self.id!r:.70}: " + "; ".join(problems))


@dataclass(frozen=True, kw_only=True)
class Event:
    """A timed formation change: ``kind`` in :data:`EVENT_KINDS`, at ``t`` seconds."""

    t: float
    kind: str
    args: Mapping[str, Any] = field(default_factory=dict)

    @cached_property
    def change(self) -> Change:
        """The change as its typed record (:func:`~formation_lib.changes.decode_change`;
        raises :class:`~formation_lib.errors.FormationError` when the args are not one)."""
        from .changes import decode_change

        return decode_change(self.kind, self.args)


def added_spec(args: Mapping[str, Any], robots: Sequence[RobotSpec]) -> RobotSpec | None:
    """The robot an ``add`` change brings into a simulation: at its ``pose``, with its own
    ``radius`` or the first robot's, and the first robot's limits; None when it brings
    none (no ``pose``: a robot simulated elsewhere, whose size and limits the change does
    not say).

    >>> first = [RobotSpec(id="L", pose=(0.0, 0.0, 0.0), radius=0.3)]
    >>> added_spec({"id": "n", "pose": [1, 0, 0]}, first).radius, added_spec({"id": "n"}, first)
    (0.3, None)
    """
    if "pose" not in args or not robots:
        return None
    return RobotSpec(id=args["id"], pose=tuple(args["pose"]),  # type: ignore[arg-type]
                     radius=float(args.get("radius", robots[0].radius)),
                     tracker=robots[0].tracker)
