"""Every Zenoh key expression of the wire contract (``docs/protocol.md``).

Keys are built only here, and only from validated ids: a robot id or fleet
name such as ``*``, ``**`` or ``a/b`` is a valid key *expression* and would
subscribe to, or publish on, far more than one robot's key.
"""

from __future__ import annotations

import functools

from formation_lib.errors import FormationError
from formation_lib.ids import id_problem, validate_id

__all__ = ["PREFIX", "READS", "COMMANDS", "QUERYABLES", "fleet_root", "pose", "cmd", "alive",
           "clock", "events", "telemetry",
           "stats", "coordinator", "coordinator_alive", "all_poses", "all_cmds", "all_alive",
           "everything", "robot_of", "router_alive", "all_routers"]

PREFIX = "formation"
#: The coordinator's queryables that only read (open to every user under access control).
READS = ("graph", "robots", "sim")
#: Those that command the fleet (an operator's, under access control): a read and a
#: command never share a key, so that the router's ACL can tell them apart by key alone.
COMMANDS = ("shape", "split", "rejoin", "add", "remove", "leader", "graph/set", "sim/control")
QUERYABLES = READS + COMMANDS


def fleet_root(fleet: str) -> str:
    """``formation/<fleet>`` (fleet names follow the robot ids' allowlist)."""
    problem = id_problem(fleet, what="fleet name")
    if problem is not None:
        raise FormationError("invalid fleet name", [problem])
    return f"{PREFIX}/{fleet}"


def pose(fleet: str, rid: str) -> str:
    """Robot -> all: its pose each step."""
    return f"{fleet_root(fleet)}/robots/{validate_id(rid)}/pose"


def cmd(fleet: str, rid: str) -> str:
    """Coordinator -> robot: its part of the graph."""
    return f"{fleet_root(fleet)}/robots/{validate_id(rid)}/cmd"


def alive(fleet: str, rid: str) -> str:
    """The liveliness token a robot process holds."""
    return f"{fleet_root(fleet)}/robots/{validate_id(rid)}/alive"


def stats(fleet: str, rid: str) -> str:
    """A robot's queryable: what it dropped, by reason, and how far it got."""
    return f"{fleet_root(fleet)}/robots/{validate_id(rid)}/stats"


def clock(fleet: str) -> str:
    """Coordinator -> robots: lockstep ticks."""
    return f"{fleet_root(fleet)}/clock"


def events(fleet: str) -> str:
    """Coordinator: graph changes, robots joined and lost, errors."""
    return f"{fleet_root(fleet)}/events"


def telemetry(fleet: str) -> str:
    """Coordinator: formation errors."""
    return f"{fleet_root(fleet)}/telemetry"


def coordinator_alive(fleet: str) -> str:
    """The liveliness token the fleet's coordinator process holds (one per fleet)."""
    return f"{fleet_root(fleet)}/coordinator/alive"


def coordinator(fleet: str, name: str) -> str:
    """A REST-like queryable of the coordinator (one of :data:`QUERYABLES`)."""
    if name not in QUERYABLES:
        raise ValueError(f"unknown coordinator queryable {name!r}; known: {QUERYABLES}")
    return f"{fleet_root(fleet)}/coordinator/{name}"


def all_poses(fleet: str) -> str:
    """Every robot's pose key."""
    return f"{fleet_root(fleet)}/robots/*/pose"


def all_cmds(fleet: str) -> str:
    """Every robot's command key."""
    return f"{fleet_root(fleet)}/robots/*/cmd"


def all_alive(fleet: str) -> str:
    """Every robot's liveliness token."""
    return f"{fleet_root(fleet)}/robots/*/alive"


def router_alive(zid: str) -> str:
    """The liveliness token a ``formation router`` holds (by its Zenoh id; a router
    carries every fleet): who sees it go knows the tokens that went with it went with a
    link, not with their robots."""
    if not zid.isalnum():
        raise ValueError(f"a Zenoh id is hexadecimal, got {zid!r:.40}")
    return f"{PREFIX}/routers/{zid}"


def all_routers() -> str:
    """Every ``formation router``'s token."""
    return f"{PREFIX}/routers/*"


def everything(fleet: str) -> str:
    """All of a fleet's traffic."""
    return f"{fleet_root(fleet)}/**"


@functools.lru_cache(maxsize=4096)
def _robot_of(key: str) -> str | None:
    parts = key.split("/")
    try:
        i = parts.index("robots")
        rid = parts[i + 1]
        validate_id(rid)
    except (ValueError, IndexError):
        return None
    return rid


def robot_of(key: str) -> str | None:
    """The robot id in a ``.../robots/<id>/...`` key, if it is a valid id.

    (Cached: the coordinator and every robot with neighbours ask it of each pose they
    receive, from a few hundred keys.)
    """
    return _robot_of(str(key))
