"""One function from ``--mode/--connect/--listen/--config`` (and environment) to a
``zenoh.Config``. Multicast scouting is off unless asked for: it is unreliable in
container networks and a test must never find another test's peers."""

from __future__ import annotations

import argparse
import json
import logging
import os

import zenoh

__all__ = ["add_zenoh_args", "from_args", "isolated", "zenoh_config"]

log = logging.getLogger(__name__)


def add_zenoh_args(p: argparse.ArgumentParser, fleet: bool = True) -> None:
    """The shared Zenoh flags (defaults from ZENOH_MODE, ZENOH_CONNECT, ZENOH_LISTEN,
    ZENOH_CONFIG, FORMATION_FLEET); ZENOH_USER and ZENOH_PASSWORD log in to a router
    with access control. ``fleet``: the command belongs to one fleet (a router does not)."""
    p.add_argument("--mode", choices=["peer", "client", "router"],
                   default=os.environ.get("ZENOH_MODE", "peer"),
                   help="client: connect to a router (as every service of a fleet should); "
                        "peer: connect to the endpoints given; router: be one (ZENOH_MODE)")
    p.add_argument("--connect", action="append",
                   default=_split(os.environ.get("ZENOH_CONNECT")),
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable; "
                        "ZENOH_CONNECT, comma-separated)")
    p.add_argument("--listen", action="append", default=_split(os.environ.get("ZENOH_LISTEN")),
                   help="endpoint to listen on (repeatable; ZENOH_LISTEN)")
    p.add_argument("--config", default=os.environ.get("ZENOH_CONFIG"),
                   help="a zenoh JSON5 config file (flags override it; ZENOH_CONFIG)")
    p.add_argument("--multicast", action="store_true",
                   default=os.environ.get("ZENOH_MULTICAST") == "1",
                   help="enable multicast scouting (off by default)")
    if fleet:
        p.add_argument("--fleet", type=_fleet,
                       default=os.environ.get("FORMATION_FLEET", "demo"),
                       help="the fleet's name: its keys are formation/FLEET/... "
                            "(letters, digits, _ and -; FORMATION_FLEET)")


def _fleet(text: str) -> str:
    from formation_lib.errors import FormationError

    from .keys import fleet_root

    try:
        fleet_root(text)
    except FormationError as exc:
        raise argparse.ArgumentTypeError("; ".join(exc.problems)) from None
    return text


def _split(value: str | None) -> list[str]:
    return [v for v in (value or "").split(",") if v]


#: How long a client retries a router that refuses it, s: a service started beside its
#: router (compose, the demo) waits for it to listen.
CONNECT_WAIT = 15.0
#: The same for a one-shot command (``formation graph``, ``stats``, ...): a user who typed
#: it with nothing running hears so in seconds.
COMMAND_CONNECT_WAIT = 3.0


def zenoh_config(mode: str = "peer", connect: list[str] | None = None,
                 listen: list[str] | None = None, config: str | None = None,
                 multicast: bool = False, connect_wait: float = CONNECT_WAIT) -> zenoh.Config:
    """A ``zenoh.Config``: the file (if any), then the flags on top. ``connect_wait``:
    how long a client retries its router, s (``ZENOH_CONNECT_TIMEOUT_MS`` wins)."""
    cfg = zenoh.Config.from_file(config) if config else zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast)))
    if mode == "router" and not multicast and cfg.get_json("scouting/delay") == "null":
        # A router's open sleeps scouting/delay (0.5 s by default) whatever it has to
        # scout, to let multicast find its peers first; with multicast off there is none
        # to find. (A peer's open waits on its start conditions, bounded by that delay -
        # the declarations of the nodes it connects to among them - so peers keep it.)
        cfg.insert_json5("scouting/delay", "0")
    if connect:
        cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if mode == "client":
            # A client started beside its router (compose, the demo) retries until the
            # router listens, instead of failing on the first refused connection.
            wait = int(os.environ.get("ZENOH_CONNECT_TIMEOUT_MS",
                                      str(round(connect_wait * 1000))))
            cfg.insert_json5("connect/timeout_ms", json.dumps({"client": wait}))
    if listen:
        cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    user = os.environ.get("ZENOH_USER")
    if user:
        # A router with access control knows services by their login (services/acl.py).
        cfg.insert_json5("transport/auth/usrpwd", json.dumps(
            {"user": user, "password": os.environ.get("ZENOH_PASSWORD", "")}))
    return cfg


def from_args(args: argparse.Namespace, connect_wait: float = CONNECT_WAIT) -> zenoh.Config:
    """:func:`zenoh_config` of the shared flags; warns (logger ``services.zconf``) when
    the session could reach no one."""
    why = isolated(args)
    if why is not None:
        log.warning("%s", why)
    return zenoh_config(args.mode, args.connect, args.listen, args.config, args.multicast,
                        connect_wait=connect_wait)


def isolated(args: argparse.Namespace) -> str | None:
    """Why a session of these flags reaches no one, or None: a peer (the default mode)
    with no endpoint to connect to, none to be connected on (a peer listens on a random
    port) and multicast off hears nothing, and a query just times out."""
    if (args.mode != "peer" or args.connect or args.listen or args.multicast
            or args.config):
        return None
    return ("this session reaches no one: peer mode (the default) with no --connect, no "
            "--listen and multicast off. Connect it to a router, e.g. --mode client "
            "--connect tcp/127.0.0.1:7447 (`formation router --listen tcp/127.0.0.1:7447`), "
            "or give --multicast")
