"""A robot's part of the formation: the command a coordinator gives each robot.

A :class:`Command` is what a robot needs to act on its own: its law, its leader
and the desired range and angle to it (D and Gamma), law parameters, and a
target pose for static initialization. :func:`commands_for` derives every
robot's command from a :class:`~formation_lib.graph.FormationGraph` and a
:class:`LawConfig`, so the in-process engines and the Zenoh coordinator issue
the same commands.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import ParameterError, finite_number
from .ids import id_problem
from .limits import MAX_COORD, MAX_SPEED

if TYPE_CHECKING:  # the graph module pulls in networkx; commands are needed without it
    from .graph import FormationGraph

__all__ = ["LAWS", "INIT_LAWS", "KEEP_LAWS", "MOTIONS", "MOTION_FIELDS", "Command", "links_ok",
           "LawConfig", "commands_for",
           "gain_problem", "params_problems"]

#: Laws a robot can run.
LAWS = ("idle", "hold", "goto", "path", "follow")
#: How a follower reaches its slot ("direct" and "relative" are the same law
#: here: the direct approach to the slot, see formation_lib.approach).
INIT_LAWS = ("direct", "relative", "relative_printed", "none")
#: How a follower keeps its slot: the paper's deviated pursuit and proportional angle,
#: or "direct" - the direct approach to the slot, kept on (it holds any slot, a line
#: abreast included, which deviated pursuit cannot).
KEEP_LAWS = ("pursuit", "proportional", "direct")
#: Motion programs of a root.
MOTIONS = ("stationary", "straight", "circle", "waypoints")
#: The fields a motion program may have (``[leader]`` of a scenario, a split's ``motion``).
MOTION_FIELDS = ("motion", "speed", "heading", "radius", "waypoints", "loop")

# Law parameters: (lowest, highest, whether the lowest itself is allowed, what it is).
_GAINS: dict[str, tuple[float, float, bool, str]] = {
    "k_s": (0.0, math.inf, True, "the range gain (1/s): below 0 it drives the range away "
                                 "from D"),
    "K": (1.0, 2.0, True, "the proportional-angle gain, in [1, 2] (eq. 24)"),
    "handover": (0.0, math.inf, False, "the slot error of the switch to keeping (m)"),
    "printed_m": (0.0, math.inf, False, "m of the printed relative approach (1/s)"),
    "printed_a": (0.0, math.inf, False, "a of the printed relative approach (1/s)"),
}


def gain_problem(name: str, value: object) -> str | None:
    """What is wrong with law parameter ``name`` set to ``value`` (None: nothing).

    Examples
    --------
    >>> gain_problem("K", 1.5) is None
    True
    >>> gain_problem("K", 5.0)
    'K must be the proportional-angle gain, in [1, 2] (eq. 24), got 5.0'
    >>> gain_problem("k_s", -1)
    'k_s must be >= 0, the range gain (1/s): below 0 it drives the range away from D, got -1'
    """
    if not finite_number(value):
        return f"{name} must be a finite number, got {value!r:.64}"
    lo, hi, closed, what = _GAINS[name]
    v = float(value)  # type: ignore[arg-type]
    if lo <= v <= hi and (closed or v > lo):
        return None
    if hi < math.inf:
        return f"{name} must be {what}, got {value!r}"
    return f"{name} must be {'>=' if closed else '>'} {lo:g}, {what}, got {value!r}"


@dataclass(frozen=True, kw_only=True)
class Command:
    """One robot's command.

    Attributes
    ----------
    version : int
        Graph version it was derived from.
    law : str
        One of :data:`LAWS`.
    leader : str or None
        Leader id (``follow``).
    range, angle : float
        Desired range (m) and visibility angle (rad, leader frame) to the leader.
    target : tuple of float or None
        ``(x, y, theta)`` for ``goto``.
    params : mapping
        Law parameters (see :class:`LawConfig`).
    """

    version: int = 0
    law: str = "idle"
    leader: str | None = None
    range: float = 0.0
    angle: float = 0.0
    target: tuple[float, float, float] | None = None
    params: Mapping[str, Any] = field(default_factory=dict)

    def problems(self) -> list[str]:
        """Every problem with this command (empty when valid)."""
        return self._link_problems() + params_problems(self.law, self.params)

    def _link_problems(self) -> list[str]:
        # What is this robot's own: its version, law, leader, range, angle and target.
        out: list[str] = []
        if not isinstance(self.version, int) or isinstance(self.version, bool) or self.version < 0:
            out.append(f"version must be an integer >= 0, got {self.version!r}")
        if self.law not in LAWS:
            out.append(f"law must be one of {LAWS}, got {self.law!r}")
        if self.law == "follow":
            if self.leader is None:
                out.append("law 'follow' needs a leader")
            elif (p := id_problem(self.leader)) is not None:
                out.append(f"leader: {p}")
            if not (finite_number(self.range) and self.range > 0):
                out.append(f"range must be finite and > 0, got {self.range!r}")
            if not (finite_number(self.angle) and -math.pi < self.angle <= math.pi):
                out.append(f"angle must be in (-pi, pi], got {self.angle!r}")
            if (self.params.get("keep", "pursuit") == "pursuit" and finite_number(self.angle)
                    and abs(self.angle) >= math.pi / 2):
                out.append(f"deviated pursuit needs |angle| < pi/2 (c0 = -angle, eq. 23), "
                           f"got {self.angle!r}: use keep = 'proportional' or another shape")
        if self.law == "goto":
            t = self.target
            if t is None or len(t) != 3 or not all(finite_number(v) for v in t):
                out.append(f"law 'goto' needs a finite target (x, y, theta), got {t!r}")
            elif any(abs(v) > MAX_COORD for v in t[:2]):
                out.append(f"law 'goto' needs a target within {MAX_COORD:g} m of the origin, "
                           f"got {t!r}")
        return out

    def check(self, known: list[str] | None = None) -> Command:
        """Return self, or raise :class:`ParameterError` listing every problem
        (``known``: the :func:`params_problems` of its law and params, found beforehand)."""
        probs = self.problems() if known is None else self._link_problems() + known
        if probs:
            raise ParameterError("invalid command: " + "; ".join(probs))
        return self

    def to_dict(self) -> dict[str, Any]:
        return {"version": self.version, "law": self.law, "leader": self.leader,
                "range": self.range, "angle": self.angle,
                "target": None if self.target is None else list(self.target),
                "params": dict(self.params)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Command:
        """Build and check a command from plain types (wire messages)."""
        if not isinstance(d, Mapping):
            raise ParameterError(f"a command is a map, got {type(d).__name__}")
        known = {"version", "law", "leader", "range", "angle", "target", "params"}
        extra = set(d) - known
        if extra:
            raise ParameterError(f"unknown command fields {sorted(extra)}")
        target = d.get("target")
        params = d.get("params") or {}
        if not isinstance(params, Mapping):
            raise ParameterError("params must be a map")
        try:
            cmd = cls(version=d.get("version", 0), law=d.get("law", "idle"),
                      leader=d.get("leader"), range=d.get("range", 0.0),
                      angle=d.get("angle", 0.0),
                      target=None if target is None else tuple(target),  # type: ignore[arg-type]
                      params=dict(params))
        except TypeError as exc:
            raise ParameterError(f"invalid command: {exc}") from None
        return cmd.check()


def links_ok(cmds: Sequence[Command]) -> bool:
    """Whether every one of ``cmds`` passes its own checks (:meth:`Command.problems`
    less the params'): the verdict for a fleet at once, the ``follow`` commands in a few
    passes over plain values. False says only that some command fails:
    :meth:`Command.check` of each says which and why.

    >>> ok = Command(version=1, law="follow", leader="a", range=2.0, angle=0.3)
    >>> links_ok([ok, ok]), links_ok([ok, Command(law="follow", leader="a", range=-1.0)])
    (True, False)
    """
    follow = []
    for c in cmds:
        v = c.version
        if type(v) is not int or v < 0:
            return False
        if c.law == "follow":
            follow.append(c)
        elif c._link_problems():
            return False
    if not follow:
        return True
    leaders = {c.leader for c in follow}
    if any(r is None or id_problem(r) is not None for r in leaders):
        return False
    if not all(_number(c.range) and _number(c.angle) for c in follow):
        return False
    rng = np.array([c.range for c in follow], dtype=float)
    ang = np.array([c.angle for c in follow], dtype=float)
    if not (np.isfinite(rng).all() and (rng > 0).all() and np.isfinite(ang).all()
            and (ang > -math.pi).all() and (ang <= math.pi).all()):
        return False
    pursuit = np.array([c.params.get("keep", "pursuit") == "pursuit" for c in follow])
    return not (pursuit & (np.abs(ang) >= math.pi / 2)).any()


def _number(x: object) -> bool:
    # (finite_number's type test, the finiteness left to the arrays)
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def params_problems(law: str, params: Mapping[str, Any]) -> list[str]:
    """Every problem with a command's law parameters (see :meth:`Command.problems`).

    Examples
    --------
    >>> params_problems("follow", {"keep": "pursuit", "K": 1.5})
    []
    >>> params_problems("path", {"motion": "circle"})
    ["motion 'circle' needs a non-zero radius (m, > 0 turns left)"]
    """
    out: list[str] = []
    if law == "follow":
        init = params.get("init", "relative")
        keep = params.get("keep", "pursuit")
        if init not in INIT_LAWS:
            out.append(f"params.init must be one of {INIT_LAWS}, got {init!r}")
        if keep not in KEEP_LAWS:
            out.append(f"params.keep must be one of {KEEP_LAWS}, got {keep!r}")
        if not isinstance(params.get("chain", False), bool):
            out.append(f"params.chain must be true or false, got {params['chain']!r:.64}")
    if law == "path":
        motion = params.get("motion", "stationary")
        if motion not in MOTIONS:
            out.append(f"params.motion must be one of {MOTIONS}, got {motion!r}")
        for k in ("heading", "radius"):  # (the rest: below, for every law)
            if k in params and not finite_number(params[k]):
                out.append(f"params.{k} must be a finite number, got {params[k]!r}")
        if motion == "circle" and not (finite_number(params.get("radius", 0.0))
                                       and params.get("radius", 0.0) != 0):
            out.append("motion 'circle' needs a non-zero radius (m, > 0 turns left)")
        if motion == "waypoints" or "waypoints" in params:
            wps = params.get("waypoints")
            if not (isinstance(wps, (list, tuple)) and wps
                    and all(isinstance(w, (list, tuple)) and len(w) == 2
                            and all(finite_number(c) and abs(c) <= MAX_COORD for c in w)
                            for w in wps)):
                out.append("motion 'waypoints' needs a list of finite [x, y] points within "
                           f"{MAX_COORD:g} m of the origin, got {wps!r:.64}")
        if not isinstance(params.get("loop", False), bool):
            out.append(f"params.loop must be true or false, got {params['loop']!r:.64}")
    for k in ("k_s", "K", "handover", "printed_m", "printed_a"):
        # A gain out of its range would pass here and fail the law at every step.
        if k in params and (p := gain_problem(k, params[k])) is not None:
            out.append(f"params.{p}")
    if "speed" in params and not finite_number(params["speed"]):
        out.append(f"params.speed must be a finite number, got {params['speed']!r}")
    if finite_number(speed := params.get("speed", 0.0)) and speed < 0:
        # The tracker would clip it to 0: the robot would stand still, not reverse.
        out.append(f"params.speed must be >= 0 (m/s; a unicycle drives forward), "
                   f"got {speed!r}")
    elif finite_number(speed) and speed > MAX_SPEED:
        out.append(f"params.speed must be at most {MAX_SPEED:g} m/s, got {speed!r}")
    return out


@dataclass(frozen=True, kw_only=True)
class LawConfig:
    """Which laws a formation runs, and their parameters.

    Attributes
    ----------
    static : bool
        Static initialization: every robot drives to its slot (``goto``, LNF)
        and holds. Otherwise roots run ``motion`` and followers ``follow``.
    anchor : tuple of float or None
        Static: the root's slot ``(x, y, theta)``.
    motion : mapping
        A root's motion program: ``motion`` (one of :data:`MOTIONS`), ``speed``
        (m/s), ``heading`` (rad), ``radius`` (m), ``waypoints``, ``loop``.
    init : str
        One of :data:`INIT_LAWS`.
    keep : str
        One of :data:`KEEP_LAWS`.
    k_s : float
        Range gain of the keeping laws, 1/s.
    K : float
        Proportional-angle gain (1 <= K <= 2).
    handover : float
        Slot error below which a follower switches from init to keep, m.
    printed : mapping
        ``m``, ``a`` of the printed relative approach (1/s).
    """

    static: bool = False
    anchor: tuple[float, float, float] | None = None
    motion: Mapping[str, Any] = field(default_factory=lambda: {"motion": "stationary"})
    init: str = "relative"
    keep: str = "pursuit"
    k_s: float = 0.5
    K: float = 1.5
    handover: float = 0.05
    printed: Mapping[str, float] = field(default_factory=lambda: {"m": 0.3, "a": 1.0})

    def __post_init__(self) -> None:
        probs = [p for k, v in self.follow_params().items()
                 if k in _GAINS and (p := gain_problem(k, v)) is not None]
        for k, v in (("init", self.init), ("keep", self.keep)):
            allowed = INIT_LAWS if k == "init" else KEEP_LAWS
            if v not in allowed:
                probs.append(f"{k} must be one of {allowed}, got {v!r:.64}")
        if probs:
            raise ParameterError("invalid law config: " + "; ".join(probs))

    def follow_params(self) -> dict[str, Any]:
        return {"init": self.init, "keep": self.keep, "k_s": self.k_s, "K": self.K,
                "handover": self.handover, "printed_m": self.printed.get("m", 0.3),
                "printed_a": self.printed.get("a", 1.0)}


def commands_for(graph: FormationGraph, config: LawConfig,
                 root_poses: Mapping[str, tuple[float, float, float]] | None = None,
                 motions: Mapping[str, Mapping[str, Any]] | None = None,
                 ) -> dict[str, Command]:
    """Every robot's command for ``graph`` under ``config``.

    Static formations need ``config.anchor`` (the first root's slot) and, for
    further roots, their poses in ``root_poses``. In a mobile formation every
    root runs ``config.motion`` unless ``motions`` names its own.
    """
    out: dict[str, Command] = {}
    if config.static:
        poses = dict(root_poses or {})
        if config.anchor is not None and graph.roots:
            poses[graph.roots[0]] = config.anchor
        slots = graph.slots(poses)
        for rid in graph.ids:
            out[rid] = Command(version=graph.version, law="goto", target=slots[rid])
        return out
    follow = config.follow_params()
    # Every follower's params are these: their problems are found once, not per robot.
    follow_problems = params_problems("follow", follow)
    # A follower whose leader follows too (a local chain) is told so: it feeds its
    # leader's turns forward only as far as a circle it can hold (docs/laws.md).
    chained = {**follow, "chain": True}
    made: dict[str, Command] = {}
    for rid, lead, rng, ang in graph.links():
        if lead is None:
            motion = (motions or {}).get(rid, config.motion)
            made[rid] = Command(version=graph.version, law="path", params=dict(motion))
        else:
            # (One map for every follower, read only: checked once here and once by a
            # controller that takes them all, and one map in memory, not one a robot.)
            made[rid] = Command(version=graph.version, law="follow", leader=lead, range=rng,
                                angle=ang, params=chained if graph.leader_of(lead) is not None
                                else follow)
    out = {rid: made[rid] for rid in graph.ids}  # in id order, as they always came
    if follow_problems or not links_ok(list(out.values())):
        for c in out.values():  # (one by one: the first bad one says why)
            c.check(follow_problems if c.law == "follow" else None)
    else:
        for c in out.values():
            if c.law != "follow":
                c.check()  # (a root's motion: its own params)
    return out


def column_problems(graph: FormationGraph, config: LawConfig,
                    radius: float | Mapping[str, float] = 0.0) -> list[str]:
    """Robots that would overlap where proportional angle takes them (m, by id).

    The law holds the ranges and not the angles (``docs/laws.md``): behind a leader
    driving straight every link ends on one line, so each tree ends in a column
    (:meth:`FormationGraph.too_close` with ``column``). Empty for any other law.
    """
    if config.static or config.keep != "proportional":
        return []
    column = graph.slot_problems(radius, column=True)
    if not column:
        return []
    return ["keep = 'proportional' holds the ranges, not the angles: behind a leader driving "
            "straight each formation ends in one column, every robot as far behind its root "
            "as the ranges on its way there add up to; give robots of one formation "
            "different such depths (a local architecture chains them), or keep = 'direct'",
            *column]


def speed_problems(graph: FormationGraph, config: LawConfig, v_max: Mapping[str, float],
                   motions: Mapping[str, Mapping[str, Any]] | None = None) -> list[str]:
    """Robots whose slot moves faster than they can drive (m/s, by id; robots the mapping
    does not name are not tested).

    A slot at ``(x, y)`` in the frame of a root driving at ``v`` on a circle of radius
    ``R`` (turn rate ``w = v / R``; 0 on a line) moves at ``|(v - w y, w x)|``; a robot
    whose ``v_max`` is less cannot keep it, ever. (A root on waypoints drives straight
    between them; what its corners ask is not tested.) Static formations drive to
    their slots and are not tested.
    """
    if config.static or not v_max:
        return []
    ids = graph.ids
    P, top = graph.frame_offsets()
    # Each root's speed and turn rate, then every robot's slot speed at once.
    v_root, w_root = np.zeros(len(ids)), np.zeros(len(ids))
    say: dict[int, str] = {}
    index = {r: k for k, r in enumerate(ids)}
    for root in graph.roots:
        k = index[root]
        motion = (motions or {}).get(root, config.motion)
        kind, v = motion.get("motion"), motion.get("speed", 0.0)
        R: Any = motion.get("radius") if kind == "circle" else math.inf
        if kind == "stationary" or not (finite_number(v) and v >= 0 and (
                kind != "circle" or finite_number(R) and R != 0)):
            continue  # (still, or a motion its own check refuses)
        v_root[k], w_root[k] = float(v), float(v) / float(R)
        say[k] = (f"on a circle of radius {abs(float(R)):g} m at {float(v):g} m/s"
                  if kind == "circle" else f"driving at {float(v):g} m/s")
    v, w = v_root[top], w_root[top]
    need = np.hypot(v - w * P[:, 1], w * P[:, 0])
    cap = np.array([float(v_max.get(r, math.inf)) for r in ids])
    out: list[str] = []
    for k in np.flatnonzero(need > cap * (1 + 1e-9)).tolist():
        rid, root = ids[k], ids[top[k]]
        if rid == root:
            out.append(f"{rid!r} is to drive at {v[k]:g} m/s, more than its v_max "
                       f"{cap[k]:g} m/s")
        else:
            out.append(f"{rid!r} would need {need[k]:.3g} m/s to keep its slot behind "
                       f"{root!r} ({say[top[k]]}), more than its v_max {cap[k]:g} m/s")
    return out


def feasibility_problems(graph: FormationGraph, config: LawConfig,
                         specs: Mapping[str, Any],
                         motions: Mapping[str, Mapping[str, Any]] | None = None) -> list[str]:
    """Why the robots of ``graph`` could not all be in place under ``config``: slots
    closer than their bodies (:meth:`FormationGraph.too_close`), :func:`column_problems`
    and :func:`speed_problems`, for the robots ``specs`` (id -> RobotSpec) names (the
    others are held to slots of their own)."""
    radii = {r: float(s.radius) for r, s in specs.items()}
    return (graph.slot_problems(radii) + column_problems(graph, config, radii)
            + speed_problems(graph, config, {r: float(s.tracker.v_max) for r, s in specs.items()},
                             motions))


def goto_targets(commands: Mapping[str, Command]) -> list[tuple[str, Sequence[float]]]:
    """``(id, target)`` of each command that sends its robot to a point (``goto``)."""
    return [(rid, c.target) for rid, c in commands.items() if c.target is not None]


def obstacle_problems(targets: Iterable[tuple[str, Sequence[float]]],
                      radius: float | Mapping[str, float], circles: Any, segments: Any
                      ) -> list[str]:
    """Robots sent to a point (a static slot, a plan's step) where they would stand on
    an obstacle.

    Parameters
    ----------
    targets : iterable of (id, (x, y, theta))
    radius : float or mapping of id -> float
        m (0 for robots a mapping does not name: their target itself on an obstacle).
    circles, segments : array_like (K, 3), (K, 5)
        The setup's obstacles, m.

    Examples
    --------
    >>> obstacle_problems([("R1", (4.0, 0.0, 0.0)), ("R2", (0.0, 0.0, 0.0))], 0.25,
    ...                   [[4.0, 0.2, 0.6]], [])
    ["'R1' would stand on circle0 at its target (4, 0), radius 0.25 m"]
    """
    from .proximity import obstacle_overlaps

    goto = list(dict.fromkeys((rid, tuple(t)) for rid, t in targets))
    if not goto or (len(circles) == 0 and len(segments) == 0):
        return []
    rr = [float(radius.get(rid, 0.0)) if isinstance(radius, Mapping) else float(radius)
          for rid, _ in goto]
    hits = obstacle_overlaps([t[:2] for _, t in goto], rr, circles, segments)
    return [f"{goto[i][0]!r} would stand on {name} at its target ({goto[i][1][0]:.3g}, "
            f"{goto[i][1][1]:.3g}), radius {rr[i]:g} m" for i, name in hits]


#: A command's fields but its version: what it asks a robot to do.
_TASK = tuple(f.name for f in fields(Command) if f.name != "version")


def same_task(a: Command | None, b: Command) -> bool:
    """True when ``b`` asks for what ``a`` already does (only the version differs)."""
    return a is not None and all(getattr(a, f) == getattr(b, f) for f in _TASK)
