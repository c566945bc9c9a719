"""formation acl: a router config with access control by role."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from .common import examples


def _cmd_acl(args: argparse.Namespace) -> int:
    from services.acl import (
        credentials_problems,
        new_credentials,
        read_credentials,
        render,
        router_config,
        users,
    )

    robots = [r for r in args.robots.split(",") if r]
    names = lambda text: [u for u in text.split(",") if u]  # noqa: E731
    roles_kw = {"coordinator": args.coordinator, "observers": names(args.observers),
                "operators": names(args.operators), "routers": [args.router_user]}
    try:
        roles = users(robots, **roles_kw)
    except ValueError as exc:
        print(f"formation acl: {exc}", file=sys.stderr)
        return 2
    expected = list(roles)
    creds = Path(args.credentials)
    if args.new_credentials:
        if creds.exists():
            print(f"formation acl: {creds} exists; not overwritten (drop --new-credentials "
                  "to check it)", file=sys.stderr)
            return 2
        try:
            creds.parent.mkdir(parents=True, exist_ok=True)
            creds.touch(mode=0o600)
            creds.write_text(new_credentials(expected))
        except OSError as exc:
            print(f"formation acl: cannot write {creds}: {exc.strerror or exc}", file=sys.stderr)
            return 2
        print(f"formation acl: wrote {creds} with a random password for each user",
              file=sys.stderr)
    password = args.router_password
    if creds.exists():
        problems = credentials_problems(creds, list(roles))
        if problems:
            print("formation acl: " + "; ".join(problems) + " (every user below must have "
                  "one)", file=sys.stderr)
            return 2
        if password is None:
            password = read_credentials(creds).get(args.router_user)
    else:
        print(f"formation acl: {creds} is not on this machine: it must be where the router "
              "runs (or create it here with --new-credentials)", file=sys.stderr)
    if password is None:
        password = "change-me-router"
        print("formation acl: the router's own password is change-me-router: give "
              "--router-password (it logs in with it to routers it links to)", file=sys.stderr)
    print("formation acl: users expected: " + ", ".join(
        f"{u} ({r})" for u, r in roles.items()), file=sys.stderr)
    try:
        text = render(router_config(robots, args.credentials, listen=args.listen,
                                    user=args.router_user, password=password, **roles_kw),
                      robots)
    except ValueError as exc:
        print(f"formation acl: {exc}", file=sys.stderr)
        return 2
    if args.output == "-":
        print(text, end="")
        return 0
    try:
        Path(args.output).write_text(text)
    except OSError as exc:
        print(f"formation acl: cannot write {args.output}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
    return 0


def add_parsers(sub: Any) -> None:

    p = sub.add_parser(
        "acl", help="write a router config with access control by role (robots, "
                    "coordinator, observers, operators)",
        description="Write a Zenoh router config where every service logs in: a robot may "
                    "publish only under its own keys, only the coordinator serves the "
                    "coordinator's queryables and ticks the clock, everyone may read, and "
                    "only an operator may command the fleet. It says which users it "
                    "expects, checks the credentials file, or creates one.",
        epilog=examples("formation acl --robots r1,r2,r3,r4 --credentials "
                        "site/credentials.txt --new-credentials -o site/router.json5",
                        "formation acl --robots r1,r2 --credentials "
                        "/app/zenoh/credentials.txt --router-password s3cret"))
    p.add_argument("--robots", required=True, help="robot ids, comma-separated: each may "
                   "publish only under its own keys")
    p.add_argument("--credentials", required=True,
                   help="the router's user:password file (checked when it exists here)")
    p.add_argument("--new-credentials", action="store_true",
                   help="create --credentials with a random password for every user")
    p.add_argument("--coordinator", default="coordinator",
                   help="the coordinator's user name (default: %(default)s)")
    p.add_argument("--observers", default="logger",
                   help="users that may only watch and read, comma-separated "
                        "(default: %(default)s)")
    p.add_argument("--operators", default="operator",
                   help="users that may also command the fleet (shape, split, sim, ...), "
                        "comma-separated (default: %(default)s)")
    p.add_argument("--router-user", default="router",
                   help="the router's own login, to routers it links to (default: "
                        "%(default)s)")
    p.add_argument("--router-password",
                   help="its password (default: the credentials file's entry for it)")
    p.add_argument("--listen", default="tcp/0.0.0.0:7447",
                   help="the router's endpoint (default: %(default)s)")
    p.add_argument("-o", "--output", default="-",
                   help="where to write the config (default: - for stdout)")
    p.set_defaults(func=_cmd_acl)
