"""Join and leave storm: 20 robot processes start and stop at random for 30 s."""

from __future__ import annotations

import random
import signal
import threading
import time
from pathlib import Path

import pytest

from formation_lib.graph import FormationGraph

from .cluster import cluster

MAX_ROBOTS, STORM_S = 20, 30.0


@pytest.mark.parametrize("architecture", ["local", "global"])
def test_join_and_leave_storm(tmp_path: Path, report: dict, architecture: str) -> None:
    """``local`` (the open formation's default): each robot follows a neighbour, chains
    up to 6 deep, every slot in its leader's frame; ``global``: all follow the first."""
    rng = random.Random(7)
    pause = threading.Event()  # never set
    with cluster(tmp_path) as c:
        c.spawn("coordinator", "coordinator", "--clock", "realtime", "--shape", "grid",
                "--spacing", "1.5", "--architecture", architecture, "--steps", "100000",
                "--deadline", "3.0")
        c.ask("graph", timeout=20)  # up and answering
        running: dict[str, float] = {}
        n = stops = kills = checks = 0
        versions: list[int] = []
        end = time.monotonic() + STORM_S
        seen = 0
        while time.monotonic() < end:
            if len(running) < MAX_ROBOTS and (len(running) < 5 or rng.random() < 0.6):
                rid = f"s{n}"
                n += 1
                pose = f"{rng.uniform(-8, 8):.2f},{rng.uniform(-8, 8):.2f},{rng.uniform(-3, 3):.2f}"
                c.spawn(rid, "robot", "--id", rid, "--clock", "realtime", f"--pose={pose}")
                running[rid] = time.monotonic()
            else:
                rid = rng.choice(sorted(running))
                if rng.random() < 0.5:
                    c.signal(rid, signal.SIGKILL)
                    kills += 1
                else:
                    c.signal(rid, signal.SIGTERM)
                    stops += 1
                del running[rid]
            # The storm's own random schedule: the next start or stop is due then.
            pause.wait(rng.uniform(0.3, 1.2))
            # After each change the coordinator announced, its graph must be valid.
            if len(c.events) > seen:
                seen = len(c.events)
                g = c.ask("graph", timeout=10)
                FormationGraph.from_dict(g)  # raises on any invalid graph
                versions.append(g["version"])
                checks += 1
        # Settle: every robot still running ends in its slot, and only those are in the graph.
        alive = set(running)
        try:
            c.wait_for(lambda: set(c.ask("graph")["ids"]) == alive, 30,
                       "graph = running robots")
        except AssertionError:
            ids = set(c.ask("graph")["ids"])
            raise AssertionError(f"in the graph, not running: {sorted(ids - alive)}; "
                                 f"running, not in it: {sorted(alive - ids)}; "
                                 f"errors: {[e for _, e in c.events if e['kind'] == 'error']}"
                                 ) from None

        def settled() -> bool:
            # In its slot: at its range and bearing from its leader (edges of A/D/Gamma).
            tel = c.telemetry
            if not tel or {r["id"] for r in tel["robots"]} != alive:
                return False
            return all(abs(e["range_error"]) < 0.05 and abs(e["angle_error"]) < 0.05
                       for e in tel["edges"])
        t_end = time.monotonic()
        try:
            # Local chains settle layer by layer (each waits for its leader to hold): 63 s
            # in the run recorded in docs/reliability.md, against 13 s for the global one.
            c.wait_for(settled, 180 if architecture == "local" else 120,
                       "every running robot in its slot")
        except AssertionError:
            rob = c.ask("robots")
            tel = c.telemetry or {"edges": []}
            errs = {e["follower"]: (round(e["range_error"], 3), round(e["angle_error"], 3))
                    for e in tel["edges"]}
            modes = {k: (v["mode"], v["leader"]) for k, v in rob.items()}
            raise AssertionError(f"edge errors: {errs}; robots: {modes}") from None
        settle_s = time.monotonic() - t_end
        assert c.telemetry is not None
        worst = max(abs(e["range_error"]) for e in c.telemetry["edges"])
        for rid, p in list(c.procs.items()) + [(f"dead{i}", p) for i, p in enumerate(c.dead)]:
            code = p.poll()
            if rid in alive or rid in ("router", "coordinator"):
                assert code is None, f"{rid} ended with {code}: {c.log(rid)[-2000:]}"
        for rid in c.procs:
            if rid not in alive and rid not in ("router", "coordinator"):
                code = c.wait_exit(rid, 20)
                assert code in (0, -signal.SIGKILL), f"{rid}: {code}: {c.log(rid)[-2000:]}"
    assert versions == sorted(versions) and checks >= 10
    report[f"join_leave_storm_{architecture}"] = {
        "started": n, "sigterm": stops, "sigkill": kills, "graph_checks": checks,
        "final_robots": len(alive), "final_version": versions[-1],
        "settled_s": round(settle_s, 1), "worst_range_error_m": worst}
