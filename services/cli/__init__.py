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
from .common import STOP_SIGNALS, _Parser, _stop_signals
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

    logging.basicConfig(level=os.environ.get("FORMATION_LOG", "WARNING").upper(),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except Exception as exc:
        z = sys.modules.get("zenoh")
        if z is None or not isinstance(exc, z.ZError):
            raise
        # A config it cannot take (--config, --connect, ZENOH_MODE) or an endpoint it
        # cannot listen on: said plainly, as a bad flag is.
        print(f"formation {args.command}: zenoh: {exc}", file=sys.stderr)
        return 2


# (tests and scripts import these from services.cli)
_ = _stop_signals
