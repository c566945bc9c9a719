"""Replies as people read them: compact tables (``--json`` prints the replies as they are)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

__all__ = ["table", "graph_text", "robots_text", "sim_text", "stats_text", "reply_text"]


def table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """Left-aligned columns, two spaces apart, a header line first.

    >>> print(table(["a", "bb"], [[1, "x"], [22, "y"]]))
    a   bb
    1   x
    22  y
    """
    cells = [[str(h) for h in headers]] + [["" if c is None else str(c) for c in r]
                                           for r in rows]
    widths = [max(len(r[k]) for r in cells) for k in range(len(headers))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
                     for r in cells)


def _deg(rad: Any) -> str:
    return f"{math.degrees(rad):.1f}" if isinstance(rad, int | float) else "-"


def graph_text(g: dict[str, Any]) -> str:
    """``formation graph``: the version, the roots, then each edge (leader -> follower,
    range in m, angle in degrees in the leader's frame)."""
    ids = list(g.get("ids", []))
    A, D, G = g.get("A", []), g.get("D", []), g.get("Gamma", [])
    rows = [[ids[i], ids[j], f"{D[i][j]:.3f}", _deg(G[i][j])]
            for i in range(len(ids)) for j in range(len(ids)) if A[i][j] == 1]
    head = (f"graph version {g.get('version')}: {len(ids)} robots, "
            f"roots {', '.join(g.get('roots', [])) or '-'}")
    if not rows:
        return head + "\n(no edges)"
    return head + "\n" + table(["leader", "follower", "range m", "angle deg"], rows)


def robots_text(robots: dict[str, Any]) -> str:
    """``formation robots``: one line a robot."""
    rows = []
    for rid, r in robots.items():
        p = r.get("pose")
        rows.append([rid, "yes" if r.get("alive") else "no",
                     "yes" if r.get("in_graph") else "no", r.get("leader") or "-",
                     "-" if p is None else f"{p[0]:.2f}", "-" if p is None else f"{p[1]:.2f}",
                     "-" if p is None else _deg(p[2]), r.get("seq"), r.get("mode"),
                     r.get("clock"), r.get("left_out") or ""])
    if not rows:
        return "no robots known to the coordinator"
    return table(["robot", "alive", "in graph", "leader", "x m", "y m", "theta deg", "seq",
                  "mode", "clock", "left out"], rows)


def sim_text(st: dict[str, Any]) -> str:
    """``formation sim``: the clock in one line, and what the coordinator dropped."""
    state = "running" if st.get("running") else "paused"
    if st.get("clock") != "lockstep":
        state = "running on the robots' own clocks"
    line = (f"step {st.get('step')}, t = {st.get('t', 0.0):.2f} s, {st.get('clock')} clock, "
            f"{state}, graph version {st.get('version')}")
    dropped = st.get("dropped") or {}
    if dropped:
        line += "\ndropped: " + ", ".join(f"{k} {v}" for k, v in sorted(dropped.items()))
    return line


def stats_text(out: dict[str, Any]) -> str:
    """``formation stats``: one line a robot (a robot that did not answer: ``-``)."""
    rows = []
    for rid, s in out.items():
        if s is None:
            rows.append([rid, "-", "-", "-", "-", "-", "-", "-", "no answer"])
            continue
        dropped = s.get("dropped") or {}
        rows.append([rid, s.get("clock"), s.get("seq"), s.get("mode"), s.get("version"),
                     s.get("leader") or "-", s.get("leader_via") or "-", s.get("late"),
                     ", ".join(f"{k} {v}" for k, v in sorted(dropped.items())) or "none"])
    if not rows:
        return "no robots"
    return table(["robot", "clock", "seq", "mode", "cmd version", "leader", "via", "late",
                  "dropped"], rows)


def reply_text(queryable: str, reply: Any) -> str:
    """A coordinator's reply to ``queryable`` for people: a change answers the new graph."""
    if queryable == "robots":
        return robots_text(reply)
    if queryable.startswith("sim"):
        return sim_text(reply)
    if isinstance(reply, dict) and "ids" in reply and "A" in reply:
        return graph_text(reply)
    import json

    return json.dumps(reply, indent=2, default=str)
