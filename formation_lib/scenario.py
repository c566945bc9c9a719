"""Scenario files (TOML): robots, formation, laws, obstacles, events, expectations.

The format is documented in ``docs/scenarios.md``. :func:`load_scenario` reads and
checks a file in full - every problem is reported at once, naming the field and,
where it can be found, the line - and returns a :class:`Scenario`, whose
``setup`` runs on either engine. Nothing runs on an invalid scenario: the timed
events are replayed on the graph at load time, so a split at a root or a
removal that would stack two slots is caught before the first step.
"""

from __future__ import annotations

import copy
import math
import re
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .avoidance import AvoidanceParams
from .changes import BY_KIND
from .commands import (
    INIT_LAWS,
    KEEP_LAWS,
    MOTION_FIELDS,
    MOTIONS,
    LawConfig,
    column_problems,
    commands_for,
    feasibility_problems,
    gain_problem,
    goto_targets,
    obstacle_problems,
    speed_problems,
)
from .errors import FormationError, ParameterError, ScenarioError, finite_number
from .ids import id_problem
from .limits import MAX_COORD, MAX_RANGE, MAX_SIM_STEPS, MAX_SPEED, MAX_TURN_RATE
from .shapes import SHAPES, is_shape
from .spec import DT, EVENT_KINDS, SUBSTEPS, BodyMode, Event, RobotSpec, added_spec
from .tracking import TrackerParams

if TYPE_CHECKING:
    from .engine import Result, Setup
    from .graph import FormationGraph

__all__ = ["Scenario", "RobotSetup", "load_scenario", "load_robot", "open_formation",
           "parse_scenario", "EXPECT_KEYS"]

#: Success criteria an ``[expect]`` table may set (angles in the file's unit).
EXPECT_KEYS = {
    "max_slot_error": "m", "max_heading_error": "angle", "max_range_error": "m",
    "max_angle_error": "angle", "min_clearance": "m", "max_contacts": "count",
}
_TOP = {"name", "description", "dt", "duration", "angles", "engine", "mode", "substeps",
        "defaults", "robots", "formation", "leader", "init", "keep", "avoidance", "obstacles",
        "events", "expect", "fleet", "ros2"}
#: A ``[ros2]`` table's keys and the types they take (checked by the services on use:
#: services.config.Ros2Config holds the defaults and the ranges).
_ROS2_KEYS = {"enabled": bool, "domain": int, "namespace": str, "distro": str, "keys": str,
              "frame": str}
_ROBOT_KEYS = {"radius", "mass", "v_max", "omega_max", "k_theta", "a_max", "v_reverse"}
#: The robot keys with a largest value (limits.py), and its unit.
_ROBOT_LIMITS: dict[str, tuple[float | None, str]] = {
    "radius": (MAX_RANGE, " m"), "v_max": (MAX_SPEED, " m/s"), "v_reverse": (MAX_SPEED, " m/s"),
    "omega_max": (MAX_TURN_RATE, " rad/s")}


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """A checked scenario.

    Attributes
    ----------
    name : str
    setup : Setup
        What the engines run.
    engine : str
        The file's preferred engine.
    expect : dict
        Success criteria, angles in radians.
    anchor : tuple or None
        Static formations: the leader's slot.
    source : str
        Where it came from.
    """

    name: str
    setup: Setup
    engine: str = "pymunk"
    expect: Mapping[str, float] = field(default_factory=dict)
    anchor: tuple[float, float, float] | None = None
    description: str = ""
    source: str = "<string>"
    ros2: Mapping[str, Any] = field(default_factory=dict)

    def run(self, engine: str | None = None, *, duration: float | None = None,
            progress: Callable[[int, int], None] | None = None,
            record_every: int = 1) -> Result:
        """Run it to the end in-process on ``engine`` (default: the file's ``engine``), or
        for ``duration`` s instead of the file's, keeping every ``record_every``-th step
        (and the last).

        ``progress(k, total)`` is called after each step.
        """
        from .engine import Simulation

        setup = self.setup if duration is None else replace(self.setup, duration=duration)
        return Simulation(setup, engine or self.engine,
                          record_every=record_every).run(progress=progress)

    def summary(self, result: Result) -> dict[str, Any]:
        """:func:`~formation_lib.metrics.summary` of a run of it: slot errors of a static
        formation are measured against its anchor. :meth:`check` takes it.

        With a ``max_range_error`` criterion it also says when the formation met its
        criteria for good: ``settled_at`` (s, or None) is
        :func:`~formation_lib.metrics.settle_time` with ``max_range_error`` (and
        ``max_angle_error``, if set) as the tolerances.
        """
        from .metrics import settle_time, summary

        out = summary(result, self.anchor)
        if "max_range_error" in self.expect:
            out["settled_at"] = settle_time(result, range_tol=self.expect["max_range_error"],
                                            angle_tol=self.expect.get("max_angle_error"))
        return out

    def with_laws(self, **changes: Any) -> Scenario:
        """A copy whose laws have ``changes`` - ``init``, ``keep``, ``k_s``, ``K``,
        ``handover``, ``motion`` (the roots' motion program) - checked as
        :class:`~formation_lib.commands.LawConfig` checks them: one line of a parameter
        sweep. Everything else (robots, graph, plan, criteria) stays as it is.

        Examples
        --------
        >>> sc = load_scenario("examples/ex3_mobile_line_dp.toml")
        >>> sc.with_laws(keep="proportional", K=1.2).setup.laws.K
        1.2
        >>> sc.with_laws(K=3.0)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        formation_lib.errors.ParameterError: invalid law config: K must be ... [1, 2] ...
        """
        fixed = {"static", "anchor"} & set(changes)
        if fixed:
            # They decide the plan and the slots, made when the file was read.
            raise ParameterError(f"with_laws cannot change {sorted(fixed)}: they come with "
                                 "the scenario's initialization (edit the file)")
        known = {f.name for f in fields(LawConfig)} - {"static", "anchor"}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise ParameterError(f"with_laws: unknown law fields {unknown}; known: "
                                 f"{sorted(known)}")
        laws = replace(self.setup.laws, **changes)
        if not laws.static:
            commands_for(self.setup.graph, laws)  # every command checked, as at load
        return replace(self, setup=replace(self.setup, laws=laws))

    def check(self, summ: Mapping[str, Any]) -> list[str]:
        """Which ``[expect]`` criteria a run's summary fails (empty: success)."""
        out = []
        e = self.expect
        deg = math.degrees

        def over(key: str, value: float | None, limit: float, text: str) -> None:
            if value is None or value > limit:
                out.append(f"{key}: {text} (limit {limit:g})")

        if "max_slot_error" in e:
            over("max_slot_error", summ["max_slot_error"], e["max_slot_error"],
                 f"{summ['max_slot_error']:.4g} m")
        if "max_range_error" in e:
            over("max_range_error", summ["max_range_error"], e["max_range_error"],
                 f"{summ['max_range_error']:.4g} m")
        if "max_heading_error" in e:
            over("max_heading_error", summ["max_heading_error_deg"], deg(e["max_heading_error"]),
                 f"{summ['max_heading_error_deg']:.4g} deg")
        if "max_angle_error" in e:
            over("max_angle_error", summ["max_angle_error_deg"], deg(e["max_angle_error"]),
                 f"{summ['max_angle_error_deg']:.4g} deg")
        if "min_clearance" in e:
            c = summ["min_clearance"]
            if c is not None and c < e["min_clearance"]:
                out.append(f"min_clearance: {c:.4g} m (limit {e['min_clearance']:g})")
        if "max_contacts" in e and summ["contacts"] > e["max_contacts"]:
            out.append(f"max_contacts: {summ['contacts']} (limit {e['max_contacts']:g})")
        if summ.get("errors"):
            out.append(f"{len(summ['errors'])} event(s) failed: "
                       + "; ".join(x["detail"]["message"].splitlines()[0]
                                   for x in summ["errors"]))
        return out


class _Reader:
    """Collects problems while reading nested TOML values, with field paths."""

    def __init__(self, text: str, angles: str) -> None:
        self.text = text
        self.lines = text.splitlines()
        self.problems: list[str] = []
        self.k = math.pi / 180 if angles == "degrees" else 1.0

    def where(self, path: tuple[Any, ...]) -> str:
        line = self._locate(path)
        name = "".join(f"[{p}]" if isinstance(p, int) else (f".{p}" if i else str(p))
                       for i, p in enumerate(path))
        return f"{name} (line {line})" if line else name

    def _locate(self, path: tuple[Any, ...]) -> int | None:
        # Best effort: the table header, then the key after it.
        start = 0
        keys = list(path)
        if len(keys) >= 2 and isinstance(keys[1], int):
            hdr = re.compile(rf"^\s*\[\[\s*{re.escape(str(keys[0]))}\s*\]\]")
            hits = [i for i, ln in enumerate(self.lines) if hdr.match(ln)]
            if keys[1] < len(hits):
                start = hits[keys[1]]
            keys = keys[2:]
        elif len(keys) >= 2:
            hdr = re.compile(rf"^\s*\[\s*{re.escape(str(keys[0]))}\s*\]")
            hits = [i for i, ln in enumerate(self.lines) if hdr.match(ln)]
            if hits:
                start = hits[0]
                keys = keys[1:]
        if not keys:
            return start + 1
        key = re.compile(rf"^\s*{re.escape(str(keys[0]))}\s*=")
        for i in range(start, len(self.lines)):
            if key.match(self.lines[i]):
                return i + 1
        return None

    def bad(self, path: tuple[Any, ...], msg: str) -> None:
        self.problems.append(f"{self.where(path)}: {msg}")

    def num(self, tbl: Mapping[str, Any], key: str, path: tuple[Any, ...], default: Any = None,
            *, positive: bool = False, angle: bool = False, required: bool = False,
            at_most: float | None = None, unit: str = "") -> float | None:
        if key not in tbl:
            if required:
                self.bad((*path, key), "is required")
            return default
        v = tbl[key]
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            self.bad((*path, key), f"must be a finite number, got {v!r}")
            return default
        if positive and not v > 0:
            self.bad((*path, key), f"must be > 0, got {v!r}")
            return default
        if at_most is not None and abs(v) > at_most:
            self.bad((*path, key), f"must be at most {at_most:g}{unit} in size, got {v!r}")
            return default
        return float(v) * (self.k if angle else 1.0)

    def vec(self, tbl: Mapping[str, Any], key: str, path: tuple[Any, ...], n: int,
            angle_last: bool = False, required: bool = True) -> tuple[float, ...] | None:
        """``n`` finite numbers, each but a last angle a length (a coordinate, a
        radius) of at most ``MAX_COORD``."""
        if key not in tbl:
            if required:
                self.bad((*path, key), "is required")
            return None
        v = tbl[key]
        if (not isinstance(v, list) or len(v) != n
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                           and math.isfinite(x) for x in v)):
            self.bad((*path, key), f"must be a list of {n} finite numbers, got {v!r}")
            return None
        if any(abs(x) > MAX_COORD for x in (v[:-1] if angle_last else v)):
            self.bad((*path, key), f"must lie within {MAX_COORD:g} m of the origin along "
                                   f"each axis, got {v!r}")
            return None
        out = [float(x) for x in v]
        if angle_last:
            out[-1] *= self.k
        return tuple(out)

    def pose(self, tbl: Mapping[str, Any], key: str, path: tuple[Any, ...],
             required: bool = True) -> tuple[float, float, float] | None:
        """``[x, y, heading]`` with the heading in the document's angle unit."""
        v = self.vec(tbl, key, path, 3, angle_last=True, required=required)
        if v is None:
            return None
        x, y, th = v
        return x, y, th

    def flag(self, tbl: Mapping[str, Any], key: str, path: tuple[Any, ...],
             default: bool) -> bool:
        v = tbl.get(key, default)
        if not isinstance(v, bool):
            self.bad((*path, key), f"must be true or false, got {v!r}")
            return default
        return v

    def choice(self, tbl: Mapping[str, Any], key: str, path: tuple[Any, ...],
               options: tuple[str, ...], default: str) -> str:
        v = tbl.get(key, default)
        if v not in options:
            self.bad((*path, key), f"must be one of {list(options)}, got {v!r}")
            return default
        return str(v)

    def table(self, tbl: Mapping[str, Any], key: str, allowed: set[str] | None = None
              ) -> dict[str, Any]:
        v = tbl.get(key, {})
        if not isinstance(v, dict):
            self.bad((key,), f"must be a table, got {type(v).__name__}")
            return {}
        if allowed is not None:
            for k in sorted(set(v) - allowed):
                self.bad((key, k), f"unknown key (known: {sorted(allowed)})")
        return v

def open_formation(shape: str = "column", spacing: float = 2.0, dt: float = 0.05,
                   architecture: str = "local") -> Scenario:
    """A scenario with no robots yet: robots that join are attached to the next free slot
    of ``shape`` (``spacing`` m apart, steps of ``dt`` s), the first one leading and
    holding still. ``architecture``: ``local`` (each follows a neighbour) or ``global``
    (all follow the first).

    >>> sc = open_formation("wedge", 1.5)
    >>> len(sc.setup.robots), sc.setup.shape["shape"]
    (0, 'wedge')
    """
    from .engine import Setup
    from .graph import FormationGraph
    from .shapes import make_shape

    make_shape(shape, 2, spacing=spacing, architecture=architecture)  # a bad one: refused now
    setup = Setup(robots=(), graph=FormationGraph([], {}),
                  laws=LawConfig(motion={"motion": "stationary"}, init="relative",
                                 keep="direct"),
                  dt=dt, duration=1e9, name="open",
                  shape={"shape": shape, "spacing": spacing, "architecture": architecture})
    return Scenario(name="open", setup=setup, engine="pymunk")



def load_scenario(path: str | Path) -> Scenario:
    """Read and check a scenario file.

    Raises
    ------
    ScenarioError
        Listing every problem, each with its field and line.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario {str(p)!r}", [str(exc)]) from None
    return parse_scenario(text, source=str(p))


def _physics(rd: _Reader, doc: Mapping[str, Any]) -> tuple[float, BodyMode, int]:
    dt = rd.num(doc, "dt", (), DT, positive=True) or DT
    mode = BodyMode(rd.choice(doc, "mode", (), tuple(m.value for m in BodyMode), "kinematic"))
    substeps = doc.get("substeps", SUBSTEPS)
    if not isinstance(substeps, int) or isinstance(substeps, bool) or substeps < 1:
        rd.bad(("substeps",), f"must be an integer >= 1, got {substeps!r}")
        substeps = SUBSTEPS
    return dt, mode, substeps


@dataclass(frozen=True, kw_only=True)
class RobotSetup:
    """What a robot process takes from a scenario: the robots it lists, the step, the
    body mode, avoidance and the obstacles."""

    robots: tuple[RobotSpec, ...]
    dt: float
    mode: BodyMode
    substeps: int
    avoidance: AvoidanceParams | None
    circles: np.ndarray
    segments: np.ndarray
    ros2: Mapping[str, Any] = field(default_factory=dict)

    def spec(self, rid: str) -> RobotSpec | None:
        """The robot ``rid`` as the file lists it (None if it does not)."""
        return next((r for r in self.robots if r.id == rid), None)


def load_robot(path: str | Path) -> RobotSetup:
    """Read only the robots' part of a scenario file (the coordinator checks the rest):
    no graph, no plan, so a robot process does not load networkx or scipy.

    Raises :class:`ScenarioError` for problems in the parts read.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
        doc = tomllib.loads(text)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(f"cannot read scenario {str(p)!r}", [str(exc)]) from None
    angles = doc.get("angles", "radians")
    rd = _Reader(text, angles if angles in ("radians", "degrees") else "radians")
    dt, mode, substeps = _physics(rd, doc)
    robots = _robots(rd, doc)
    avoidance = _avoidance(rd, doc)
    circles, segments = _obstacles(rd, doc)
    ros2 = _ros2(rd, doc)
    if rd.problems:
        raise ScenarioError(f"{p}: invalid scenario", rd.problems)
    return RobotSetup(robots=tuple(robots), dt=dt, mode=mode, substeps=substeps,
                      avoidance=avoidance, circles=circles, segments=segments, ros2=ros2)


def parse_scenario(text: str, source: str = "<string>") -> Scenario:
    """Check a scenario given as TOML text (see :func:`load_scenario`)."""
    from .engine import Setup
    from .plans import plan_initialization
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML", [str(exc)]) from None
    angles = doc.get("angles", "radians")
    rd = _Reader(text, angles if angles in ("radians", "degrees") else "radians")
    if angles not in ("radians", "degrees"):
        rd.bad(("angles",), f"must be 'radians' or 'degrees', got {angles!r}")
    for k in sorted(set(doc) - _TOP):
        rd.bad((k,), f"unknown key (known: {sorted(_TOP)})")
    name = str(doc.get("name", Path(source).stem))
    dt, mode, substeps = _physics(rd, doc)
    duration = rd.num(doc, "duration", (), None, positive=True, required=True) or 1.0
    if duration / dt > MAX_SIM_STEPS:
        rd.bad(("duration",), f"{duration:g} s at dt = {dt:g} s is {duration / dt:.3g} steps: "
                              f"at most {MAX_SIM_STEPS:g} are run (a longer dt or a shorter "
                              "duration)")
    engine = rd.choice(doc, "engine", (), ("pymunk", "vector"), "pymunk")

    robots = _robots(rd, doc)
    ids = [r.id for r in robots]
    init = rd.table(doc, "init", {"law", "sequential", "via_line", "handover", "m", "a"})
    keep = rd.table(doc, "keep", {"law", "k_s", "K"})
    init_law = rd.choice(init, "law", ("init",), ("lnf", *INIT_LAWS), "lnf")
    static = init_law == "lnf"
    keep_law = rd.choice(keep, "law", ("keep",), KEEP_LAWS, "pursuit")
    leader = rd.table(doc, "leader", set(MOTION_FIELDS))
    motion = _motion(rd, leader)
    if static and motion["motion"] != "stationary":
        rd.bad(("init", "law"), "'lnf' is static initialization: the leader must be "
                                "stationary (set [init].law to a mobile law)")
    K = rd.num(keep, "K", ("keep",), 1.5)
    k_s = rd.num(keep, "k_s", ("keep",), 0.5)
    # The gains in range; one out of range is reported, and its default stands in.
    gains: dict[str, float] = {}
    for gain, v in (("K", K), ("k_s", k_s)):
        if v is not None and (p := gain_problem(gain, v)) is not None:
            rd.bad(("keep", gain), p.removeprefix(f"{gain} "))
        elif v is not None:
            gains[gain] = v
    form = rd.table(doc, "formation")
    anchor = rd.pose(form, "anchor", ("formation",), required=static)
    options = _shape_options(rd, form) if "A" not in form else {}
    graph, order_given = _formation(rd, form, ids, options)
    laws = LawConfig(static=static, anchor=anchor, motion=motion,
                     init="none" if static else init_law, keep=keep_law,
                     k_s=gains.get("k_s", 0.5), K=gains.get("K", 1.5),
                     handover=rd.num(init, "handover", ("init",), 0.05, positive=True) or 0.05,
                     printed={"m": rd.num(init, "m", ("init",), 0.3, positive=True) or 0.3,
                              "a": rd.num(init, "a", ("init",), 1.0, positive=True) or 1.0})
    avoidance = _avoidance(rd, doc)
    circles, segments = _obstacles(rd, doc)
    events = _events(rd, doc)
    expect = _expect(rd, doc)
    ros2 = _ros2(rd, doc)
    if rd.problems:
        raise ScenarioError(f"{source}: invalid scenario", rd.problems)
    assert graph is not None

    plan = None
    sequential = rd.flag(init, "sequential", ("init",), False)
    # Straight to the slots by default: through a line abreast (the paper's section 4)
    # the worst robot drives several times as far (docs/scenarios.md).
    via_line = rd.flag(init, "via_line", ("init",), False)
    if static and anchor is not None and (not order_given or sequential or via_line):
        members = set(graph.ids)
        poses = {r.id: r.pose for r in robots if r.id in members}
        shape = form.get("shape")
        if shape is None:
            rd.bad(("init", "sequential"), "needs a named [formation].shape")
        else:
            try:
                plan = plan_initialization(
                    poses, shape, anchor=anchor, spacing=float(form.get("spacing", 1.0)),
                    architecture=form.get("architecture", "global"), sequential=sequential,
                    via_line=via_line, orientation=float(form.get("orientation", 0)) * rd.k,
                    order=list(graph.ids) if order_given else None, **options)
                graph = plan.graph
            except FormationError as exc:
                rd.bad(("formation",), str(exc))
    first = None
    try:
        first = commands_for(graph, laws)
    except (FormationError, ParameterError) as exc:
        rd.bad(("formation",), f"{exc} (with [keep].law = {keep_law!r})")
    radii = {r.id: r.radius for r in robots}
    if first is not None:
        steps = [(s.robot, s.target) for s in plan.steps] if plan is not None else []
        for problem in obstacle_problems([*steps, *goto_targets(first)], radii, circles,
                                         segments):
            rd.bad(("obstacles",), problem)
    # (Named at the spacing or the ranges given, which is what would be changed.)
    where = next((("formation", k) for k in ("spacing", "D") if k in form), ("formation",))
    for problem in graph.slot_problems(radii):
        rd.bad(where, problem)
    for problem in column_problems(graph, laws, radii):
        rd.bad(("keep", "law"), problem)
    for problem in speed_problems(graph, laws, {r.id: r.tracker.v_max for r in robots}):
        rd.bad(("leader", "speed"), problem)
    _replay_events(rd, graph, events, laws, robots, circles, segments)
    if rd.problems:
        raise ScenarioError(f"{source}: invalid scenario", rd.problems)
    shape_spec = None
    if "shape" in form and "A" not in form:
        shape_spec = {"shape": form["shape"], "spacing": float(form.get("spacing", 1.0)),
                      "architecture": form.get("architecture", "global"),
                      "orientation": float(form.get("orientation", 0.0)) * rd.k, **options}
    setup = Setup(robots=tuple(robots), graph=graph, laws=laws, dt=dt, duration=duration,
                  shape=shape_spec,
                  plan=plan,
                  circles=circles, segments=segments, avoidance=avoidance,
                  events=tuple(events), mode=mode, substeps=substeps, name=name)
    return Scenario(name=name, setup=setup, engine=engine, expect=expect, anchor=anchor,
                    description=str(doc.get("description", "")), source=source, ros2=ros2)


def _ros2(rd: _Reader, doc: Mapping[str, Any]) -> dict[str, Any]:
    """The ``[ros2]`` table: the fleet's ROS 2 settings (docs/ros2.md), as given."""
    tbl = rd.table(doc, "ros2", set(_ROS2_KEYS))
    out: dict[str, Any] = {}
    for k, v in tbl.items():
        want = _ROS2_KEYS.get(k)
        if want is None:
            continue  # (reported by table())
        if type(v) is not want:
            rd.bad(("ros2", k), f"must be a {want.__name__}, got {v!r:.40}")
        else:
            out[k] = v
    return out


#: Robots a ``[fleet]`` rule may declare.
MAX_FLEET = 1_000_000
_FLEET_KEYS = {"count", "prefix", "layout", "area", "spacing", "seed", "heading"}
_LAYOUTS = ("scatter", "grid")


def _robots(rd: _Reader, doc: Mapping[str, Any]) -> list[RobotSpec]:
    defaults = rd.table(doc, "defaults", _ROBOT_KEYS)
    fleet = rd.table(doc, "fleet", _FLEET_KEYS)
    raw = doc.get("robots", [] if fleet else None)
    if not isinstance(raw, list) or not (raw or fleet):
        rd.bad(("robots",), "needs at least one [[robots]] entry (or a [fleet] rule)")
        return []
    ruled = _fleet(rd, fleet, defaults) if fleet else {}
    out = list(ruled.values())
    where = {sp.id: k for k, sp in enumerate(out)}
    seen: set[str] = set()
    for k, r in enumerate(raw):
        path = ("robots", k)
        if not isinstance(r, dict):
            rd.bad(path, "must be a table")
            continue
        for key in sorted(set(r) - _ROBOT_KEYS - {"id", "pose"}):
            rd.bad((*path, key), "unknown key")
        rid = r.get("id")
        if (p := id_problem(rid)) is not None:
            rd.bad((*path, "id"), p)
            continue
        if rid in seen:
            rd.bad((*path, "id"), f"duplicate id {rid!r}")
        seen.add(str(rid))
        base = ruled.get(str(rid))  # an entry naming a robot of the rule overrides it
        pose = rd.pose(r, "pose", path, required=base is None)
        if base is not None and pose is None:
            pose = base.pose
        vals = {**defaults, **{kk: r[kk] for kk in _ROBOT_KEYS if kk in r}}
        spec = _spec(rd, path, str(rid), pose, vals)
        if spec is None:
            continue
        if base is not None:
            out[where[spec.id]] = spec
        else:
            out.append(spec)
    return out


def _spec(rd: _Reader, path: tuple[Any, ...], rid: str,
          pose: tuple[float, float, float] | None, vals: Mapping[str, Any]) -> RobotSpec | None:
    num: dict[str, float | None] = {}
    for kk in _ROBOT_KEYS:
        limit, unit = _ROBOT_LIMITS.get(kk, (None, ""))
        num[kk] = rd.num(vals, kk, path, None, positive=True, at_most=limit, unit=unit)
    try:
        trk = TrackerParams(v_max=num["v_max"] or 1.0, omega_max=num["omega_max"] or 2.0,
                            k_theta=num["k_theta"] or 4.0, a_max=num["a_max"],
                            v_reverse=num["v_reverse"] or 0.0)
    except ParameterError as exc:
        rd.bad(path, str(exc))
        return None
    if pose is None:
        return None
    return RobotSpec(id=rid, pose=pose, radius=num["radius"] or 0.25, mass=num["mass"] or 10.0,
                     tracker=trk)


def _fleet(rd: _Reader, fleet: Mapping[str, Any], defaults: Mapping[str, Any]
           ) -> dict[str, RobotSpec]:
    """The robots a ``[fleet]`` rule declares: ``count`` robots ``<prefix>1`` ...,
    laid out in ``area`` (``[x0, y0, x1, y1]``, m) on a grid of ``spacing`` (m), or
    scattered over its cells at random (``seed``), facing ``heading`` (default: at
    random in a scatter, along +x on a grid)."""
    path = ("fleet",)
    count = fleet.get("count")
    if not (isinstance(count, int) and not isinstance(count, bool) and 1 <= count <= MAX_FLEET):
        rd.bad((*path, "count"), f"must be a whole number in [1, {MAX_FLEET}], got {count!r}")
        return {}
    prefix = fleet.get("prefix", "R")
    if not isinstance(prefix, str) or (p := id_problem(f"{prefix}{count}")) is not None:
        rd.bad((*path, "prefix"), f"{prefix!r} does not make valid ids "
                                  f"({p or 'must be a string'})")
        return {}
    layout = rd.choice(fleet, "layout", path, _LAYOUTS, "scatter")
    spacing = rd.num(fleet, "spacing", path, 2.0, positive=True) or 2.0
    seed = fleet.get("seed", 0)
    if not (isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0):
        rd.bad((*path, "seed"), f"must be a whole number >= 0, got {seed!r}")
        seed = 0
    side = spacing * math.ceil(math.sqrt(count))
    area = rd.vec(fleet, "area", path, 4, required=False) or (0.0, 0.0, side, side)
    x0, y0, x1, y1 = area
    cols, rows = math.floor((x1 - x0) / spacing) + 1, math.floor((y1 - y0) / spacing) + 1
    if not (x1 >= x0 and y1 >= y0) or cols * rows < count:
        rd.bad((*path, "area"), f"{list(area)} holds {max(0, cols) * max(0, rows)} robots "
                                f"{spacing:g} m apart, not {count}: make it larger or the "
                                "spacing smaller")
        return {}
    heading = rd.num(fleet, "heading", path, None, angle=True)
    rng = np.random.default_rng(seed)
    if layout == "grid":
        cells = np.arange(count)
        jitter = np.zeros((count, 2))
    else:
        cells = rng.choice(cols * rows, size=count, replace=False)
        # Within a third of the spacing of its cell's centre: neighbours stay a third
        # of the spacing apart.
        jitter = rng.uniform(-spacing / 3, spacing / 3, (count, 2))
    xy = np.column_stack([x0 + (cells % cols) * spacing, y0 + (cells // cols) * spacing])
    xy = np.clip(xy + jitter, [x0, y0], [x1, y1])
    if heading is not None or layout == "grid":
        th = np.full(count, 0.0 if heading is None else heading)
    else:
        th = rng.uniform(-math.pi, math.pi, count)
    probe = _spec(rd, path, f"{prefix}1", (0.0, 0.0, 0.0), defaults)
    if probe is None:
        return {}
    out = {}
    for k, (x, y, h) in enumerate(zip(xy[:, 0].tolist(), xy[:, 1].tolist(), th.tolist(),
                                      strict=True)):
        rid = f"{prefix}{k + 1}"
        # The probe's checks hold for each (finite poses made here, ids no longer than
        # the one checked): copies, not a dataclass replace re-checking 100 000 times.
        spec = copy.copy(probe)
        object.__setattr__(spec, "id", rid)
        object.__setattr__(spec, "pose", (x, y, h))
        out[rid] = spec
    return out


def _motion(rd: _Reader, leader: Mapping[str, Any],
            path: tuple[Any, ...] = ("leader",)) -> dict[str, Any]:
    m = rd.choice(leader, "motion", path, MOTIONS, "stationary")
    out: dict[str, Any] = {"motion": m}
    if m != "stationary":
        out["speed"] = rd.num(leader, "speed", path, 0.5, positive=True, at_most=MAX_SPEED,
                              unit=" m/s")
    if "heading" in leader:
        out["heading"] = rd.num(leader, "heading", path, 0.0, angle=True)
    if m == "circle":
        r = rd.num(leader, "radius", path, None, required=True, at_most=MAX_COORD, unit=" m")
        if r == 0:
            rd.bad((*path, "radius"), "must be non-zero (> 0 turns left)")
        out["radius"] = r
    if m == "waypoints":
        w = leader.get("waypoints")
        if (not isinstance(w, list) or not w or not all(
                isinstance(p, list) and len(p) == 2
                and all(finite_number(c) and abs(c) <= MAX_COORD for c in p) for p in w)):
            rd.bad((*path, "waypoints"), "must be a list of [x, y] points, each coordinate "
                                         f"finite and at most {MAX_COORD:g} m in size")
        else:
            out["waypoints"] = [[float(a), float(b)] for a, b in w]
        out["loop"] = rd.flag(leader, "loop", path, False)
    return out


def _shape_options(rd: _Reader, form: Mapping[str, Any]) -> dict[str, Any]:
    """``[formation].options``, its angles (``angle``, ``span``) in radians."""
    options = form.get("options", {})
    if not isinstance(options, Mapping):
        rd.bad(("formation", "options"), "must be a table of the shape's options "
                                         f"(span, sides, angle, cols), got {options!r:.64}")
        return {}
    options = dict(options)
    for k in ("angle", "span"):
        if k in options and isinstance(options[k], (int, float)):
            options[k] = float(options[k]) * rd.k
    return options


def _formation(rd: _Reader, form: Mapping[str, Any], ids: list[str],
               options: dict[str, Any]) -> tuple[FormationGraph | None, bool]:
    from .graph import FormationGraph
    allowed = {"shape", "spacing", "architecture", "orientation", "options", "order", "anchor",
               "ids", "A", "D", "Gamma"}
    for k in sorted(set(form) - allowed):
        rd.bad(("formation", k), f"unknown key (known: {sorted(allowed)})")
    if "A" in form:
        gid = form.get("ids", ids)
        G = form.get("Gamma")
        try:
            Gr = (np.asarray(G, dtype=float) * rd.k).tolist() if G is not None else G
        except (TypeError, ValueError, OverflowError):
            Gr = G
        try:
            return FormationGraph.from_dict({"ids": gid, "A": form.get("A"), "D": form.get("D"),
                                             "Gamma": Gr}), True
        except FormationError as exc:
            for p in exc.problems or [str(exc)]:
                rd.bad(("formation",), p)
            return None, True
    shape = form.get("shape")
    if not is_shape(shape):
        rd.bad(("formation", "shape"), f"must be one of {sorted(SHAPES)} (or give A, D, Gamma),"
                                       f" got {shape!r}")
        return None, False
    order = form.get("order")
    if order is not None and (not isinstance(order, list)
                              or sorted(map(str, order)) != sorted(ids)):
        rd.bad(("formation", "order"), f"must list every robot id once, got {order!r}")
        order = None
    arch = rd.choice(form, "architecture", ("formation",), ("global", "local"), "global")
    spacing = rd.num(form, "spacing", ("formation",), 1.0, positive=True) or 1.0
    orient = rd.num(form, "orientation", ("formation",), 0.0, angle=True) or 0.0
    try:
        g = FormationGraph.from_shape(order or ids, shape, spacing=spacing, architecture=arch,
                                      orientation=orient, **options)
    except FormationError as exc:
        for p in exc.problems or [str(exc)]:
            rd.bad(("formation",), p)
        return None, order is not None
    return g, order is not None


def _avoidance(rd: _Reader, doc: Mapping[str, Any]) -> AvoidanceParams | None:
    a = rd.table(doc, "avoidance", {"enabled", "horizon", "margin", "clearance"})
    if not rd.flag(a, "enabled", ("avoidance",), bool(a)):
        return None
    try:
        return AvoidanceParams(horizon=rd.num(a, "horizon", ("avoidance",), 4.0) or 4.0,
                               margin=rd.num(a, "margin", ("avoidance",), math.radians(5),
                                             angle=True) or 0.0,
                               clearance=rd.num(a, "clearance", ("avoidance",), 0.05) or 0.0)
    except ParameterError as exc:
        rd.bad(("avoidance",), str(exc))
        return None


def _obstacles(rd: _Reader, doc: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    circles, segments = [], []
    raw = doc.get("obstacles", [])
    if not isinstance(raw, list):
        rd.bad(("obstacles",), "must be an array of tables [[obstacles]]")
        raw = []
    for k, o in enumerate(raw):
        path = ("obstacles", k)
        if not isinstance(o, dict) or len(set(o) & {"circle", "segment"}) != 1:
            rd.bad(path, "needs exactly one of circle = [x, y, r] or "
                         "segment = [x1, y1, x2, y2, r]")
            continue
        if "circle" in o:
            c = rd.vec(o, "circle", path, 3)
            if c is not None and not c[2] > 0:
                rd.bad((*path, "circle"), "radius must be > 0")
            elif c is not None:
                circles.append(c)
        else:
            s = rd.vec(o, "segment", path, 5)
            if s is not None and not s[4] >= 0:
                rd.bad((*path, "segment"), "half-thickness must be >= 0")
            elif s is not None:
                segments.append(s)
    return (np.array(circles, dtype=float).reshape(-1, 3),
            np.array(segments, dtype=float).reshape(-1, 5))


def _events(rd: _Reader, doc: Mapping[str, Any]) -> list[Event]:
    raw = doc.get("events", [])
    out: list[Event] = []
    if not isinstance(raw, list):
        rd.bad(("events",), "must be an array of tables [[events]]")
        return out
    for k, e in enumerate(raw):
        path = ("events", k)
        if not isinstance(e, dict):
            rd.bad(path, "must be a table")
            continue
        t = rd.num(e, "t", path, None, required=True)
        kind = e.get("kind")
        if kind not in EVENT_KINDS:
            rd.bad((*path, "kind"), f"must be one of {list(EVENT_KINDS)}, got {kind!r}")
            continue
        args = {kk: v for kk, v in e.items() if kk not in ("t", "kind")}
        # The fields as the change's record names them (formation_lib.changes); angles
        # in the file's unit. A simulated run creates the robot an add brings: at a pose.
        schema = BY_KIND[kind]
        required = (*schema.required, "pose") if kind == "add" else schema.required
        for name in required:
            if name not in args:
                rd.bad((*path, name), f"is required for a {kind!r} event")
        for name in schema.id_fields:
            if (name in args and (p := id_problem(args[name])) is not None
                    and not (kind == "add" and args[name] is None)):
                rd.bad((*path, name), p)
        for name in schema.number_fields:
            if name in args and not (kind == "add" or kind == "reshape"):
                v = rd.num(args, name, path, None, angle=name == "angle")
                if v is not None:
                    args[name] = v
        if kind == "add" and "pose" in args:
            pv = rd.pose(args, "pose", path)
            if pv is not None:
                args["pose"] = list(pv)
        if kind == "add":
            for name in ("range", "angle"):
                if name in args:
                    args[name] = rd.num(args, name, path, 0.0, angle=name == "angle")
        if kind == "split" and "motion" in args:
            # The new root's own motion, its fields as in [leader] (angles in the file's
            # unit); without one it goes on as the formation does.
            args = {**{k: args[k] for k in ("at",) if k in args},
                    "motion": _motion(rd, args, path)}
        if kind == "move":
            args = {"motion": _motion(rd, {**args, "motion": args.get("motion", "straight")},
                                      path),
                    "init": rd.choice(args, "init", path, INIT_LAWS, "relative"),
                    "keep": rd.choice(args, "keep", path, KEEP_LAWS, "pursuit")}
        if kind == "reshape":
            if "shape" in args and not is_shape(args["shape"]):
                rd.bad((*path, "shape"), f"must be one of {sorted(SHAPES)}")
            for key in ("orientation", "angle", "span"):  # the angles among shape options
                if key in args:
                    args[key] = rd.num(args, key, path, 0.0, angle=True)
            if "Gamma" in args:
                try:
                    args["Gamma"] = (np.asarray(args["Gamma"], dtype=float) * rd.k).tolist()
                except (TypeError, ValueError, OverflowError):
                    rd.bad((*path, "Gamma"), "must be a square matrix of angles, got "
                                             f"{args['Gamma']!r:.64}")
        if t is not None and not rd.problems:
            ev = Event(t=t, kind=kind, args=args)
            try:
                ev.change  # noqa: B018 (decoded now: a bad one is named with its path)
            except FormationError as exc:
                for p in exc.problems or [exc.summary]:
                    rd.bad(path, p)
                continue
            out.append(ev)
    return out


def _replay_events(rd: _Reader, graph: FormationGraph, events: list[Event],
                   laws: LawConfig, robots: list[RobotSpec], circles: np.ndarray,
                   segments: np.ndarray) -> None:
    # (Here, not at the top: a robot process loads scenarios too, and the director's
    # planner is not for it.)
    from .director import apply_change

    g = graph
    specs = {r.id: r for r in robots}
    motions: dict[str, Any] = {}  # the roots' own, as the director keeps them
    # The director's own transitions (apply_change): what is checked here is what a
    # run will make of each event.
    for ev in sorted(events, key=lambda e: e.t):
        try:
            g, laws, motions = apply_change(g, laws, motions, ev.change)
            if ev.kind == "add" and (spec := added_spec(ev.args, robots)) is not None:
                specs[spec.id] = spec
            if problems := feasibility_problems(g, laws, specs, motions):
                raise FormationError(f"cannot {ev.kind}", problems)
            if laws.static and len(g.roots) == 1 and (len(circles) or len(segments)):
                # (Further roots of a static formation stand where they are at the time.)
                if problems := obstacle_problems(
                        goto_targets(commands_for(g, laws)),
                        {r: sp.radius for r, sp in specs.items()}, circles, segments):
                    raise FormationError("a slot on an obstacle", problems)
            if not laws.static:
                commands_for(g, laws, motions=motions)
        except (FormationError, ParameterError, TypeError) as exc:
            rd.bad(("events", events.index(ev)), f"{ev.kind} at t = {ev.t:g} s fails: {exc}")
            return


def _expect(rd: _Reader, doc: Mapping[str, Any]) -> dict[str, float]:
    e = rd.table(doc, "expect", set(EXPECT_KEYS))
    out = {}
    for k, unit in EXPECT_KEYS.items():
        if k in e:
            v = rd.num(e, k, ("expect",), None, angle=unit == "angle")
            if v is not None:
                out[k] = v
    return out
