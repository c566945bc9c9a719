"""The formation command line: one module per command group.

- :mod:`.offline`: plan, run, compare, plot, recover, bench (no fleet needed);
- :mod:`.serve`: router, robot, coordinator, logger, demo (the processes of a fleet);
- :mod:`.fleet`: graph, robots, shape, split, rejoin, leader, add, remove, sim, stats,
  watch (talk to a running fleet);
- :mod:`.access`: acl (a router config with access control).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

import formation_lib as fl

from . import access, fleet, offline, serve
from .common import STOP_SIGNALS, _Parser
from .common import _stop_signals as _stop_signals  # (tests and scripts import it here)
from .fleet import query_payload

__all__ = ["STOP_SIGNALS", "build_parser", "main", "query_payload"]

_DESCRIPTION = """\
Co-simulation of mobile-robot formations over Eclipse Zenoh: run a scenario in-process,
or a fleet of robot processes with a coordinator, and steer it while it runs."""


def build_parser() -> _Parser:
    parser = _Parser(prog="formation", description=_DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"formation {fl.__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for group in (offline, serve, access, fleet):
        group.add_parsers(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    import logging

    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:
        if args.command != "bench":
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        args.rest = [*extra, *args.rest]  # (the suite's own flags: argparse left them)
    # A service says what it is doing (INFO); a command for one answer, only what goes
    # wrong. -q / -v, or FORMATION_LOG, say otherwise.
    service = hasattr(args, "log_level")
    level = (getattr(args, "log_level", None) or os.environ.get("FORMATION_LOG")
             or ("INFO" if service else "WARNING"))
    # (On a terminal each line first clears a status line being drawn there.)
    clear = "\r\x1b[K" if service and sys.stderr.isatty() else ""
    logging.basicConfig(level=level.upper(), datefmt="%H:%M:%S",
                        format=clear + "%(asctime)s %(name)s %(levelname)s: %(message)s")
    if service:
        logging.getLogger("formation.cli").info(
            "formation %s: %s", args.command, _endpoints(args))
    try:
        return int(args.func(args))
    except Exception as exc:
        z = sys.modules.get("zenoh")
        if z is None or not isinstance(exc, z.ZError):
            raise
        # A config it cannot take (--config, --connect, ZENOH_MODE) or an endpoint it
        # cannot listen on: said plainly, as a bad flag is.
        hint = ""
        if "Unable to connect" in str(exc):
            # (Zenoh says a refused login no differently from no router at all.)
            login = (f"as user {os.environ['ZENOH_USER']!r}" if os.environ.get("ZENOH_USER")
                     else "without a login (ZENOH_USER is not set)")
            hint = (f"\n  is a router listening there? This session tried {login}: a "
                    "router with access control refuses a wrong or missing login this "
                    "way (check ZENOH_USER and ZENOH_PASSWORD against its credentials "
                    "file)")
        print(f"formation {args.command}: zenoh: {exc}{hint}", file=sys.stderr)
        return 2


def _endpoints(args: object) -> str:
    """Where a service's session goes, in a line: fleet, mode, endpoints."""
    if getattr(args, "command", None) == "router":
        listen = getattr(args, "listen", None) or (
            [] if getattr(args, "config", None) else ["tcp/127.0.0.1:7447"])
        where = ",".join(listen) or f"the endpoints of {args.config}"  # type: ignore[attr-defined]
        return f"a router listening on {where}"
    parts = []
    for name in ("fleet", "mode"):
        if getattr(args, name, None):
            parts.append(f"{name} {getattr(args, name)}")
    for name in ("connect", "listen"):
        if getattr(args, name, None):
            parts.append(f"{name} {','.join(getattr(args, name))}")
    if getattr(args, "config", None):
        parts.append(f"config {args.config}")  # type: ignore[attr-defined]
    return ", ".join(parts) or "defaults"

