"""What a robot is and what a timed change is: light types with no heavy imports.

A robot process needs :class:`RobotSpec` and nothing of the graph or the planner
(networkx, scipy); :mod:`formation_lib.engine` re-exports both.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from .tracking import TrackerParams

__all__ = ["EVENT_KINDS", "Event", "RobotSpec"]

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


@dataclass(frozen=True, kw_only=True)
class Event:
    """A timed formation change: ``kind`` in :data:`EVENT_KINDS`, at ``t`` seconds."""

    t: float
    kind: str
    args: Mapping[str, Any] = field(default_factory=dict)
