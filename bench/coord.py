"""The coordinator: queries/s for ``graph`` reads and ``shape`` changes at 10 and 100
robots, against a bare queryable's round trip in the same setup (router star, one
querier, sequential queries); and the time from a change to every affected robot
running its new command (10 robot processes, real time)."""

from __future__ import annotations

import threading
import time
from typing import Any

import zenoh

from formation_lib.scenario import load_scenario
from services import keys
from services.coordinator import Coordinator
from services.messages import pack, unpack
from services.zconf import zenoh_config

from .common import median_of
from .runtime import Site, scenario


def _qps(session: zenoh.Session, key: str, payloads: list[bytes | None], seconds: float
         ) -> float:
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        p = payloads[n % len(payloads)]
        replies = list(session.get(key, payload=p, timeout=10.0) if p is not None
                       else session.get(key, timeout=10.0))
        if not replies or replies[0].ok is None:
            why = replies[0].err.payload.to_bytes() if replies else "no reply"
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


def change_to_robots(site: Site, n: int) -> float:
    """A ``shape`` change -> every robot has applied its new command (robot stats), s."""
    fleet = f"chg{n}"
    sc = scenario(n, 1e6, site.tmp / f"chg{n}.toml")
    for k in range(n):
        site.spawn(f"chg-r{k}", "-m", "services.cli", "robot", *site.zargs(fleet), "--id",
                   f"r{k}", "--scenario", str(sc), "--clock", "realtime")
    coord = site.spawn("chg-coord", "-m", "services.cli", "coordinator", *site.zargs(fleet),
                       "--scenario", str(sc), "--clock", "realtime", "--steps", "100000")
    from services.client import ask

    ask(site.session, fleet, "graph", timeout=60)

    def versions() -> dict[str, Any]:
        out = {}
        for k in range(n):
            for r in site.session.get(keys.stats(fleet, f"r{k}"), timeout=5.0):
                if r.ok is not None:
                    out[f"r{k}"] = unpack(r.ok.payload.to_bytes())["version"]
        return out
    while len([v for v in versions().values() if v is not None]) < n:
        time.sleep(0.05)
    t0 = time.monotonic()
    g = ask(site.session, fleet, "shape", {"shape": "column", "spacing": 1.6})
    while not all(v == g["version"] for k, v in versions().items() if k != "r0"):
        time.sleep(0.005)
    took = time.monotonic() - t0
    coord.terminate()
    return took


def run(site: Site, quick: bool, repeats: int) -> dict[str, Any]:
    res: dict[str, Any] = {}
    for n in (10, 100):
        res[n] = queries(site, n, 0.5 if quick else 2.0, repeats)
    res["change_s"] = change_to_robots(site, 4 if quick else 10)
    return res


__all__ = ["run"]
