"""Access control for a formation router: who may publish, serve, read and command where.

Every service logs in with Zenoh's user/password authentication (``ZENOH_USER``,
``ZENOH_PASSWORD``) and the router enforces, by user name (a role each):

- everyone logged in may subscribe and watch liveliness under ``formation/**`` and is
  delivered what is published there, and may *read*: query the robots' keys and the
  coordinator's read queryables (``graph``, ``robots``, ``sim``); nothing outside
  ``formation/**`` passes;
- an operator alone may also *command* the fleet: query the coordinator's command
  queryables (``shape``, ``split``, ``rejoin``, ``add``, ``remove``, ``leader``,
  ``graph/set``, ``sim/control``; keys.COMMANDS) - a robot or the logger cannot;
- a robot ``<id>`` may publish, serve queries, reply and hold a liveliness token only
  under ``formation/*/robots/<id>/**`` (a robot cannot speak for another);
- the coordinator alone may serve and reply on ``formation/*/coordinator/**``, hold
  its liveliness token there, and publish the clock, events, telemetry and the robots'
  commands.

``formation acl`` writes the router config (``zenoh/router.json5`` is its output for the
compose robots); the rules are per robot id because Zenoh ACL has no per-user templates.
Zenoh's ACL sees a query's key, not its payload: that is why a read and a command never
share a key (docs/protocol.md).
"""

from __future__ import annotations

import json
import secrets
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from formation_lib.ids import validate_id

from . import keys

__all__ = ["access_control", "router_config", "render", "users", "credentials_problems",
           "new_credentials", "read_credentials"]

_WATCH = ["declare_subscriber", "liveliness_query", "declare_liveliness_subscriber"]
_ALL = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
        "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]


def users(robots: Sequence[str], *, coordinator: str = "coordinator",
          observers: Sequence[str] = ("logger",),
          operators: Sequence[str] = ("operator",),
          routers: Sequence[str] = ("router",)) -> dict[str, str]:
    """Every user name the router expects, and its role (``robot``, ``coordinator``,
    ``observer``, ``operator``, ``router``: another router linked to this one); a name
    given two roles is refused."""
    out: dict[str, str] = {}
    for role, names in (("robot", robots), ("coordinator", [coordinator]),
                        ("observer", observers), ("operator", operators),
                        ("router", routers)):
        for name in names:
            validate_id(name)
            if name in out:
                raise ValueError(f"user {name!r} is given two roles: {out[name]} and {role}")
            out[name] = role
    return out


def access_control(robots: Sequence[str], *, coordinator: str = "coordinator",
                   observers: Sequence[str] = ("logger",),
                   operators: Sequence[str] = ("operator",),
                   routers: Sequence[str] = ("router",)) -> dict[str, Any]:
    """The ``access_control`` block for these robot ids and user names. A linked router
    carries its own clients' messages, which its own access control has checked: it may
    pass anything under ``formation/**``."""
    roles = users(robots, coordinator=coordinator, observers=observers, operators=operators,
                  routers=routers)
    robots = list(robots)
    root = f"{keys.PREFIX}/*"
    reads = [f"{root}/robots/**", *(f"{root}/coordinator/{q}" for q in keys.READS)]
    rules: list[dict[str, Any]] = [
        {"id": "watch", "permission": "allow", "flows": ["ingress"], "messages": _WATCH,
         "key_exprs": [f"{keys.PREFIX}/**"]},
        {"id": "read", "permission": "allow", "flows": ["ingress"], "messages": ["query"],
         "key_exprs": reads},
        {"id": "command", "permission": "allow", "flows": ["ingress"], "messages": ["query"],
         "key_exprs": [f"{root}/coordinator/{q}" for q in keys.COMMANDS]},
        {"id": "deliver", "permission": "allow", "flows": ["egress"], "messages": _ALL,
         "key_exprs": [f"{keys.PREFIX}/**"]},
        {"id": "coordinator", "permission": "allow", "flows": ["ingress"],
         "messages": ["put", "declare_queryable", "reply", "liveliness_token"],
         "key_exprs": [f"{root}/clock", f"{root}/events", f"{root}/telemetry",
                       f"{root}/robots/*/cmd", f"{root}/coordinator/**"]},
    ]
    subjects: list[dict[str, Any]] = [{"id": "users", "usernames": list(roles)},
                                      {"id": "coordinator", "usernames": [coordinator]},
                                      {"id": "operators", "usernames": list(operators)}]
    policies: list[dict[str, Any]] = [
        {"rules": ["watch", "read", "deliver"], "subjects": ["users"]},
        {"rules": ["coordinator"], "subjects": ["coordinator"]},
        {"rules": ["command"], "subjects": ["operators"]}]
    if not operators:  # (Zenoh refuses a subject with no user names)
        subjects.pop()
        policies.pop()
    if routers:
        rules.append({"id": "router-link", "permission": "allow", "flows": ["ingress"],
                      "messages": _ALL, "key_exprs": [f"{keys.PREFIX}/**"]})
        subjects.append({"id": "routers", "usernames": list(routers)})
        policies.append({"rules": ["router-link"], "subjects": ["routers"]})
    for r in robots:
        rules.append({"id": f"robot-{r}", "permission": "allow", "flows": ["ingress"],
                      "messages": ["put", "delete", "declare_queryable", "reply",
                                   "liveliness_token"],
                      "key_exprs": [f"{root}/robots/{r}/**"]})
        subjects.append({"id": f"robot-{r}", "usernames": [r]})
        policies.append({"rules": [f"robot-{r}"], "subjects": [f"robot-{r}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def router_config(robots: Sequence[str], credentials: str, *,
                  listen: str = "tcp/0.0.0.0:7447", user: str = "router",
                  password: str = "change-me-router", **kw: Any) -> dict[str, Any]:
    """A whole router config: listen, no multicast, user/password logins checked against
    the ``credentials`` file (``user:password`` lines), and :func:`access_control`.
    ``user``/``password``: the router's own login, for a link to another router."""
    kw.setdefault("routers", (user,))
    return {"mode": "router", "listen": {"endpoints": [listen]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"auth": {"usrpwd": {"user": user, "password": password,
                                              "dictionary_file": credentials}}},
            "access_control": access_control(robots, **kw)}


def read_credentials(path: str | Path) -> dict[str, str]:
    """``user:password`` lines (blank lines and ``#`` comments skipped)."""
    out: dict[str, str] = {}
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        user, sep, pw = line.partition(":")
        if not sep or not user or not pw:
            raise ValueError(f"{path}:{n}: expected user:password, got {line[:40]!r}")
        out[user] = pw
    return out


def credentials_problems(path: str | Path, expected: Sequence[str]) -> list[str]:
    """What is wrong with a credentials file for these users: unreadable, malformed, a
    user missing (it could not log in). Users it has beyond them are allowed."""
    try:
        have = read_credentials(path)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        return [str(exc)]
    return [f"{path} has no password for user {u!r}" for u in expected if u not in have]


def new_credentials(expected: Sequence[str]) -> str:
    """A credentials file with a random password for each user (``user:password`` lines)."""
    return "".join(f"{u}:{secrets.token_urlsafe(18)}\n" for u in expected)


def render(config: dict[str, Any], robots: Sequence[str]) -> str:
    """The config as a commented JSON5 file (plain JSON inside)."""
    head = ("// Zenoh router of a formation site, with access control (services/acl.py).\n"
            f"// Generated by: formation acl --robots {','.join(robots)} "
            f"--credentials {config['transport']['auth']['usrpwd']['dictionary_file']}\n"
            "// Each service logs in (ZENOH_USER / ZENOH_PASSWORD, users in the credentials\n"
            "// file); a robot may publish only under its own robots/<id>/ keys, the\n"
            "// coordinator alone serves coordinator/**, only an operator may send the\n"
            "// coordinator a command, nothing outside formation/** passes.\n"
            "// Change every password in the credentials file and here before real use.\n")
    return head + json.dumps(config, indent=2) + "\n"
