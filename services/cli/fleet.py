"""Commands that talk to a running fleet: read and change the graph, the clock, stats, watch."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from formation_lib.commands import MOTIONS
from formation_lib.shapes import SHAPES
from services import keys
from services.client import queryable_for

from .common import (
    _count,
    _degrees,
    _floats,
    _positive,
    _robot_id,
    _stop_signals,
    examples,
)
from .show import reply_text, stats_text


def _cmd_watch(args: argparse.Namespace) -> int:
    import zenoh

    from services.client import watch
    from services.zconf import COMMAND_CONNECT_WAIT, from_args

    topics = [t for t in args.what.split(",") if t]

    def show(m: dict[str, Any]) -> None:
        print(json.dumps(m, default=str), flush=True)  # one JSON object a line (for jq)

    if sys.stderr.isatty():
        print(f"formation watch: {', '.join(topics)} of fleet {args.fleet!r}, one JSON "
              "object a line (Ctrl-C stops)"
              + ("; events are sparse: nothing shows while the formation holds (--what "
                 "telemetry for its errors)" if topics == ["events"] else ""),
              file=sys.stderr)
    with _stop_signals() as stop, zenoh.open(from_args(args, COMMAND_CONNECT_WAIT)) as session:
        try:
            watch(session, args.fleet, topics, show, stop=stop, count=args.count,
                  duration=args.duration)
        except ValueError as exc:
            print(f"formation watch: {exc}", file=sys.stderr)
            return 2
        except BrokenPipeError:  # `formation watch | head`: the reader has gone
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


def _cmd_stats(args: argparse.Namespace) -> int:
    import zenoh

    from services.client import alive_robots, robot_stats
    from services.zconf import COMMAND_CONNECT_WAIT, from_args

    with zenoh.open(from_args(args, COMMAND_CONNECT_WAIT)) as session:
        alive = alive_robots(session, args.fleet, timeout=args.timeout)
        # A named robot with no liveliness token has no process to answer: say so at
        # once instead of waiting out the timeout for its stats queryable. Only a client
        # sees every token at once (its router answers for them); a peer that has just
        # opened may not have met them all yet, so it asks anyway.
        exact = args.mode == "client"
        gone = [rid for rid in args.ids if rid not in alive] if exact else []
        ids = [rid for rid in args.ids if rid not in gone] if args.ids else alive
        out: dict[str, Any] = {rid: None for rid in args.ids}
        out.update({rid: robot_stats(session, args.fleet, rid, timeout=args.timeout)
                    for rid in ids})
    print(json.dumps(out, indent=2, default=str) if args.json else stats_text(out))
    if not out:
        print(f"formation stats: no robot is alive in fleet {args.fleet!r} (no liveliness "
              f"token): {_reach_hint(args)}", file=sys.stderr)
    if gone:
        print(f"formation stats: not alive in fleet {args.fleet!r} (no liveliness token): "
              f"{gone}", file=sys.stderr)
    silent = [rid for rid in ids if out[rid] is None]
    if silent:
        print(f"formation stats: no answer from {silent} within {args.timeout} s",
              file=sys.stderr)
    return 1 if gone or silent or not out else 0


def query_payload(args: argparse.Namespace) -> dict[str, Any] | None:
    """What a client command sends: ``None`` reads, a map changes. A change is decoded
    into its typed record here (:func:`services.queries.decode_request`), so that a bad
    id or number is refused before any session opens, as the coordinator would."""
    from services.queries import CHANGES, decode_request

    payload = args.build(args) if args.build is not None else None
    if payload is not None and getattr(args, "expect_version", None) is not None:
        payload["expect_version"] = args.expect_version
    name = "graph/set" if args.queryable == "graph" else args.queryable
    if payload is not None and name in CHANGES:
        change, expect = decode_request(name, payload)
        payload = change.args()
        if expect is not None:
            payload["expect_version"] = expect
    return payload


def _cmd_query(args: argparse.Namespace) -> int:
    import zenoh

    from services.client import QueryError, ask
    from services.zconf import COMMAND_CONNECT_WAIT, from_args

    try:
        payload = query_payload(args)
    except (OSError, ValueError) as exc:  # a graph file that cannot be read
        print(f"formation {args.command}: {exc}", file=sys.stderr)
        return 2
    with zenoh.open(from_args(args, COMMAND_CONNECT_WAIT)) as session:
        try:
            reply = ask(session, args.fleet, args.queryable, payload, timeout=args.timeout)
        except QueryError as exc:
            hint = ""
            if not exc.reply:  # (no answer at all, not a refusal)
                hint = "\n  " + _reach_hint(args)
                if queryable_for(args.queryable, payload) in keys.COMMANDS:
                    hint += ("\n  under access control only an operator's commands reach "
                             "the coordinator (ZENOH_USER)")
            print(f"formation {args.command}: {exc}{hint}", file=sys.stderr)
            return 1
    print(json.dumps(reply, indent=2, default=str) if args.json
          else reply_text(args.queryable, reply))
    return 0


def _reach_hint(args: argparse.Namespace) -> str:
    """What to check when no one answered: a fleet running, and a session that reaches it."""
    connect = ",".join(args.connect or []) or "no --connect"
    return (f"is a fleet {args.fleet!r} running (formation coordinator --fleet "
            f"{args.fleet} ...), and does this session reach its router (here --mode "
            f"{args.mode}, {connect})? A run that has ended answers no more.")


def _waypoints(text: str) -> list[list[float]]:
    """``"X,Y X,Y ..."`` (m) -> ``[[x, y], ...]``."""
    try:
        return [_floats(w, 2) for w in text.replace(";", " ").split()]
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"waypoints are X,Y pairs separated by spaces: "
                                         f"{exc}") from None


def _split_payload(a: argparse.Namespace) -> dict[str, Any]:
    if a.motion is None:
        if (a.speed, a.heading, a.radius, a.waypoints) != (None, None, None, None) or a.loop:
            raise SystemExit("formation split: --speed, --heading, --radius, --waypoints "
                             "and --loop need --motion")
        return {"at": a.at}
    if (a.waypoints is not None or a.loop) and a.motion != "waypoints":
        raise SystemExit("formation split: --waypoints and --loop go with --motion waypoints")
    if a.motion == "waypoints" and not a.waypoints:
        raise SystemExit("formation split: --motion waypoints needs --waypoints 'X,Y X,Y ...'")
    motion: dict[str, Any] = {"motion": a.motion}
    if a.speed is not None:
        motion["speed"] = a.speed
    if a.heading is not None:
        motion["heading"] = a.heading
    if a.radius is not None:
        motion["radius"] = a.radius
    if a.waypoints is not None:
        motion["waypoints"] = a.waypoints
    if a.loop:
        motion["loop"] = True
    return {"at": a.at, "motion": motion}


def _graph_payload(a: argparse.Namespace) -> dict[str, Any] | None:
    """``formation graph --set FILE``: the file is what ``formation graph`` prints (JSON,
    angles in radians), edited. Its ``version`` makes the change conditional on the graph
    not having changed since it was read; ``roots`` follows from ``A`` and is dropped."""
    if a.set is None:
        return None
    text = sys.stdin.read() if a.set == "-" else Path(a.set).read_text()
    try:
        g = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{a.set}: not JSON ({exc})") from None
    if not isinstance(g, dict):
        raise ValueError(f"{a.set}: a graph is a JSON object with ids, A, D and Gamma, "
                         f"got {type(g).__name__}")
    g.pop("roots", None)
    version = g.pop("version", None)
    if version is not None and not a.force:  # (query_payload puts --expect-version over it)
        g["expect_version"] = version
    return g


def _sim_payload(a: argparse.Namespace) -> dict[str, Any] | None:
    if a.action is None:
        if a.steps is not None:
            raise SystemExit("formation sim: --steps goes with step")
        return None  # a read
    return {"action": a.action, **({"steps": a.steps} if a.steps is not None else {})}


def _shape_payload(a: argparse.Namespace) -> dict[str, Any]:
    out: dict[str, Any] = {"shape": a.shape, "spacing": a.spacing}
    if a.architecture:
        out["architecture"] = a.architecture
    if a.order is not None:
        out["order"] = [r.strip() for r in a.order.split(",") if r.strip()]
    for name in ("sides", "cols"):
        if getattr(a, name) is not None:
            out[name] = getattr(a, name)
    for name in ("orientation", "span", "angle"):
        if getattr(a, name) is not None:
            out[name] = getattr(a, name)
    return out


_CONNECT = "--mode client --connect tcp/127.0.0.1:7447"


def _add_client_commands(sub: Any, add_zenoh_args: Any) -> None:
    def cmd(name: str, queryable: str, help_: str, build: Any = None,
            eg: Sequence[str] = ()) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_, epilog=examples(
            *(f"formation {name} {e} {_CONNECT}".replace("  ", " ") for e in eg)))
        add_zenoh_args(p)
        p.add_argument("--timeout", type=_positive, default=5.0,
                       help="how long to wait for the coordinator's answer, s")
        p.add_argument("--json", action="store_true",
                       help="print the reply as JSON (for scripts and jq), not as a table")
        if build is not None and name != "sim":
            p.add_argument("--expect-version", type=int,
                           help="change only if the graph is still at this version "
                                "(otherwise the coordinator answers conflict)")
        p.set_defaults(func=_cmd_query, queryable=queryable, build=build)
        return p

    p = cmd("graph", "graph", "print the formation graph, or replace it (--set)",
            _graph_payload, ["", "--json > graph.json", "--set graph.json"])
    p.add_argument("--set", metavar="FILE",
                   help="replace the graph with the one in FILE (- for stdin): JSON as "
                        "graph --json prints it, with ids, A, D and Gamma (rad); its "
                        "version, if any, is the one the change expects")
    p.add_argument("--force", action="store_true",
                   help="with --set: replace it whatever version it is at now")
    cmd("robots", "robots", "print every robot's liveness, leader and last pose", eg=[""])
    p = cmd("shape", "shape", "reshape the formation to a named shape", _shape_payload,
            ["wedge --spacing 2 --angle 60", "polygon --sides 5 --architecture global"])
    p.add_argument("shape", choices=sorted(SHAPES), help="the new shape")
    p.add_argument("--spacing", type=float, default=2.0, help="neighbour spacing, m")
    p.add_argument("--architecture", choices=["global", "local"],
                   help="follow the first robot (global) or a neighbour (local); default: "
                        "the formation's current one")
    p.add_argument("--orientation", type=_degrees, help="rotation of the layout, degrees")
    p.add_argument("--order", help="robot ids, comma-separated, the new leader first "
                                   "(default: the first root, then the graph's order)")
    # The shapes' own options (shapes.SHAPE_OPTIONS); the coordinator says which shape
    # takes which, so a wrong one is refused there, by name.
    p.add_argument("--sides", type=int, help="polygon: number of sides")
    p.add_argument("--cols", type=int, help="grid: number of columns")
    p.add_argument("--span", type=_degrees, help="arc: angle it spans, degrees")
    p.add_argument("--angle", type=_degrees, help="wedge, echelon: sweep of the arms, degrees")
    p = cmd("split", "split", "split the subtree under a robot off", _split_payload,
            ["R3", "R3 --motion circle --speed 0.3 --radius 5"])
    p.add_argument("at", help="the robot whose subtree leaves (it becomes a root)")
    p.add_argument("--motion", choices=list(MOTIONS),
                   help="the new root's own motion (default: it goes on as the formation did)")
    p.add_argument("--waypoints", type=_waypoints,
                   help="m, 'X,Y X,Y ...' (with --motion waypoints)")
    p.add_argument("--loop", action="store_true",
                   help="go round the waypoints again (with --motion waypoints)")
    p.add_argument("--speed", type=float, help="m/s (with --motion)")
    p.add_argument("--heading", type=_degrees, help="degrees (with --motion; default: its own)")
    p.add_argument("--radius", type=float, help="m, > 0 turns left (with --motion circle)")
    p = cmd("remove", "remove", "remove a robot (followers re-attached, slots kept)",
            lambda a: {"id": a.id}, ["R4"])
    p.add_argument("id", help="the robot to take out (it stops where it is)")
    for name, queryable, fields, what, eg in (
            ("rejoin", "rejoin", ("sub_leader", "leader"),
             {"sub_leader": "the root of the subtree to bring back",
              "leader": "the robot it follows again"}, "R3 R1 --range 2 --angle -60"),
            ("leader", "leader", ("follower", "leader"),
             {"follower": "the robot that changes leader", "leader": "its new leader"},
             "R4 R2 --range 2 --angle 180"),
            ("add", "add", ("id", "leader"),
             {"id": "a robot alive outside the graph", "leader": "the robot it follows"},
             "R5 R1 --range 3 --angle 90")):
        p = cmd(name, queryable, f"{name} " + " ".join(f.upper() for f in fields)
                + " [--range M] [--angle DEG]",
                lambda a, f=fields: {**{k: getattr(a, k) for k in f}, "range": a.range,
                                     "angle": a.angle}, [eg])
        for f in fields:
            p.add_argument(f, help=what[f])
        p.add_argument("--range", type=float, default=2.0, help="desired range, m")
        p.add_argument("--angle", type=_degrees, default=0.0,
                       help="visibility angle in the leader's frame, degrees (180: behind)")
    p = cmd("sim", "sim", "read the clock, or start, pause or step a lockstep run",
            _sim_payload, ["", "pause", "step --steps 10", "start"])
    p.add_argument("action", nargs="?", choices=["start", "pause", "step"],
                   help="none: print the step, time and whether it runs")
    p.add_argument("--steps", type=int, help="with step: how many (default 1)")


def add_parsers(sub: Any) -> None:
    from services.zconf import add_zenoh_args

    p = sub.add_parser(
        "watch", help="print a fleet's events, telemetry, ticks, poses or commands as they "
                      "happen, one JSON object a line",
        epilog=examples(f"formation watch {_CONNECT}",
                        f"formation watch --what events,telemetry --for 10 {_CONNECT}",
                        f"formation watch --what poses --count 5 {_CONNECT}"))
    add_zenoh_args(p)
    p.add_argument("--what", default="events",
                   help="comma-separated: events, telemetry, clock, poses, commands "
                        "(default: events, which are sparse: nothing shows while the "
                        "formation holds)")
    p.add_argument("--count", type=_count, help="stop after this many messages")
    p.add_argument("--for", dest="duration", type=_positive, metavar="SECONDS",
                   help="stop after this long")
    p.set_defaults(func=_cmd_watch)

    p = sub.add_parser(
        "stats", help="each robot's own count of what it dropped (by reason), its step, "
                      "command and late steps",
        epilog=examples(f"formation stats {_CONNECT}", f"formation stats R1 R2 --json {_CONNECT}"))
    add_zenoh_args(p)
    p.add_argument("ids", nargs="*", type=_robot_id,
                   help="robot ids (default: every robot whose liveliness token this "
                        "session sees: all of them through a router as a client, and "
                        "then an id with no token is reported at once)")
    p.add_argument("--timeout", type=_positive, default=5.0,
                   help="how long to wait for each robot's answer, s")
    p.add_argument("--json", action="store_true", help="print the replies as JSON")
    p.set_defaults(func=_cmd_stats)

    _add_client_commands(sub, add_zenoh_args)
