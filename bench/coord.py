"""The coordinator: queries/s for ``graph`` reads and ``shape`` changes at 10, 100 and
1 000 robots, against a bare queryable's round trip in the same setup (router star, one
querier, sequential queries); and the time from a change to every affected robot
running its new command (10 robot processes, real time); and what robots joining an open
formation cost the coordinator's director (in-process), against building and checking
the graph they end up in."""

from __future__ import annotations

import statistics
import threading
import time
from collections.abc import Sequence
from functools import partial
from typing import Any

import zenoh

from formation_lib.director import Director
from formation_lib.graph import FormationGraph
from formation_lib.scenario import load_scenario
from services import keys
from services.client import ask
from services.coordinator import Coordinator, open_formation
from services.messages import pack
from services.zconf import zenoh_config

from .common import median_of, wait_until
from .runtime import Site, _stats, read_trace, scenario


def _qps(session: zenoh.Session, key: str, payloads: Sequence[bytes | None], seconds: float
         ) -> float:
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        p = payloads[n % len(payloads)]
        replies = list(session.get(key, payload=p, timeout=10.0) if p is not None
                       else session.get(key, timeout=10.0))
        if not replies or replies[0].ok is None:
            err = replies[0].err if replies else None
            why = err.payload.to_bytes() if err is not None else "no reply"
            raise RuntimeError(f"{key}: {why!r}")
        n += 1
    return n / (time.perf_counter() - t0)


def queries(site: Site, n: int, seconds: float, repeats: int) -> dict[str, float]:
    fleet = f"q{n}"
    sc = load_scenario(scenario(n, 1e6, site.tmp / f"q{n}.toml"))
    s = zenoh.open(zenoh_config("client", connect=[site.endpoint]))
    coord = Coordinator(s, fleet, sc)
    stop = threading.Event()

    def loop() -> None:  # the coordinator's own loop, answering queries between steps
        while not stop.is_set():
            coord.drain(0.05)
    th = threading.Thread(target=loop, daemon=True)
    th.start()
    # The floor: a queryable in the coordinator's session that answers at once, on a key
    # nobody else serves (so its replies are not waited for behind the coordinator's).
    bare_key = keys.stats(fleet, "floor")
    bare = s.declare_queryable(bare_key, lambda q: q.reply(q.key_expr, b"\x80"))
    try:
        q = site.session
        key_g = keys.coordinator(fleet, "graph")
        key_s = keys.coordinator(fleet, "shape")
        # Wait for the routes (a query before them gets no reply).
        while not list(q.get(key_g, timeout=1.0)):
            pass
        shapes = [pack({"shape": "column", "spacing": sp}) for sp in (1.0, 1.5)]
        out = {"bare": median_of(lambda: _qps(q, bare_key, [None], seconds), repeats)[0],
               "graph": median_of(lambda: _qps(q, key_g, [None], seconds), repeats)[0],
               "shape": median_of(lambda: _qps(q, key_s, shapes, seconds), repeats)[0]}
    finally:
        stop.set()
        th.join(5)
        bare.undeclare()
        coord.close()
        s.close()
    return out


def change_to_robots(site: Site, n: int, repeats: int) -> dict[str, float]:
    """A ``shape`` change -> every robot it changes running its new command, ms: the
    medians over ``repeats`` changes of ``reply`` (the querier has the coordinator's
    reply), ``received`` (the last of those robots' loops has its command) and
    ``running`` (the last of them has taken it at a step: a robot takes a command at its
    next step, up to a period later). From the robots' ``--trace``; one
    monotonic clock on one machine."""
    fleet = f"chg{n}"
    sc = scenario(n, 1e6, site.tmp / f"chg{n}.toml")
    robots = site.robots(fleet, sc, n, "--clock", "realtime", trace=True)
    coord = site.spawn("chg-coord", "-m", "services.cli", "coordinator", *site.zargs(fleet),
                       "--scenario", str(sc), "--clock", "realtime", "--steps", "100000")
    ask(site.session, fleet, "graph", timeout=60)

    def versions() -> dict[str, Any]:
        return {r: st["version"] for r, st in _stats(site, fleet, n).items()}

    def followers_at(version: int) -> bool:
        return all(v == version for r, v in versions().items() if r != "r0")
    wait_until(lambda: sum(v is not None for v in versions().values()) == n, 60,
               "every robot running a command")
    changes: list[tuple[int, int, int]] = []  # (version, asked ns, replied ns)
    for k in range(repeats):
        t0 = time.monotonic_ns()
        g = ask(site.session, fleet, "shape", {"shape": "column",
                                                "spacing": 1.6 if k % 2 == 0 else 1.0})
        changes.append((g["version"], t0, time.monotonic_ns()))
        # (the polls only say when to go on: the times are the robots' own)
        wait_until(partial(followers_at, g["version"]), 30, "every follower running the change",
                   poll=0.005)
    coord.terminate()  # it ticks stop: the robots end and write their traces
    coord.wait(30)
    for r in robots:
        r.wait(30)
    got = [read_trace(site.trace_of(fleet, f"r{k}"), "cmd") for k in range(n)]
    took = [read_trace(site.trace_of(fleet, f"r{k}"), "take") for k in range(n)]
    out: dict[str, list[float]] = {"reply": [], "received": [], "running": []}
    for version, t0, replied in changes:
        # (a root whose command was only re-versioned may not have stepped on it before
        # the run ended: it is not waited for, and not counted)
        changed = [k for k in range(n) if version in got[k] and version in took[k]]
        out["reply"].append((replied - t0) / 1e6)
        out["received"].append(max(got[k][version] - t0 for k in changed) / 1e6)
        out["running"].append(max(took[k][version] - t0 for k in changed) / 1e6)
    return {what: statistics.median(v) for what, v in out.items()}


def joins(n: int, repeats: int) -> dict[str, float]:
    """Robots joining an open global column (what the coordinator's director does; the
    wire adds one command per robot), s: ``together`` n robots in one attach,
    ``one_more`` the (n+1)-th alone, ``one_by_one`` n robots one attach each (only for
    n <= 300: it is O(n^2)); ``floor`` building and checking the (n+1)-robot graph."""
    ids = [f"r{k}" for k in range(n + 1)]

    def pose(rid: str) -> tuple[float, float, float]:
        return (-float(rid[1:]), 0.0, 0.0)

    def director() -> Director:
        return Director(open_formation("column", 1.0, architecture="global").setup)

    def timed(fn: Any) -> float:
        t0 = time.perf_counter()
        fn()
        return time.perf_counter() - t0
    out: dict[str, float] = {}
    ds = [director() for _ in range(repeats)]
    out["together"] = statistics.median(
        timed(lambda d=d: d.change("attach", {"ids": ids[:n]}, 0.0, pose)) for d in ds)
    out["one_more"] = statistics.median(
        timed(lambda d=d: d.change("attach", {"id": ids[n]}, 0.0, pose)) for d in ds)
    edges = ds[0].graph.edges
    out["floor"] = median_of(lambda: timed(lambda: FormationGraph(ids, edges, 1)), repeats)[0]
    if n <= 300:
        d = director()
        out["one_by_one"] = timed(lambda: [d.change("attach", {"id": r}, 0.0, pose)
                                           for r in ids[:n]])
    return out


def run(site: Site, quick: bool, repeats: int) -> dict[int | str, Any]:
    res: dict[int | str, Any] = {}
    for n in (10, 100) if quick else (10, 100, 1000):
        res[n] = queries(site, n, 0.5 if quick else 2.0, repeats)
    res["joins"] = {n: joins(n, repeats) for n in ((10, 100) if quick else (100, 300, 1000))}
    res["change"] = change_to_robots(site, 4 if quick else 10, max(3, 2 * repeats + 1))
    return res


__all__ = ["run"]
