"""``python -m bench`` (or ``formation bench``): the whole benchmark suite.

Each figure is printed beside a floor measured in the same run, and the tables are
written to docs/performance.md (medians of ``--repeats``, default 3). ``--quick``
runs tiny sizes only (the smoke test uses it) and writes nothing.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any

from . import coord, dubins, engines, hosts, quality, robotstep, runtime, strings
from .common import DOC, machine, table, write_section

ONLY = ("runtime", "robot", "coordinator", "engines", "quality", "hosts")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="tiny sizes; writes nothing")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", action="append", choices=ONLY, help="(repeatable)")
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    only = set(a.only or ONLY)
    write = not (a.quick or a.no_write)
    head = f"Measured {machine()}; medians of {a.repeats} repeats."
    if "runtime" in only:
        res = runtime.run(a.quick, a.repeats)
        lines = [head, "", *runtime_tables(res)]
        print("\n".join(lines), flush=True)
        if write:
            write_section("Runtime against bare Zenoh (`python -m bench`)", lines)
    if "hosts" in only:
        hres = hosts.run(a.quick, a.repeats)
        lines = [head, "", "The demo's story with N robots in H host processes (each robot "
                 "its own component on the wire), lockstep, timed on the clock ticks; the "
                 "floor: the same processes doing no work (a coordinator that ticks once it "
                 "holds the step's N poses, hosts putting their poses on each tick). With 2 "
                 "routers the second is linked to the first (two sites), host k behind "
                 "router k mod 2, the coordinator behind the first. Below: half a round trip "
                 "of a 90-byte put between a session behind the first router and one behind "
                 "the last.", "",
                 *hosts.tables(hres)]
        print("\n".join(lines), flush=True)
        if write:
            write_section("Many robots in host processes (`python -m bench --only hosts`)",
                          lines)
    if "robot" in only:
        res = robotstep.run(a.quick, a.repeats)
        lines = [head, "", *table(["per step", "µs"], list(res.items()))]
        print("\n".join(lines), flush=True)
        if write:
            write_section("Inside a robot (`python -m bench --only robot`)", lines)
    if "coordinator" in only:
        with tempfile.TemporaryDirectory() as d:
            site = runtime.Site(Path(d))
            try:
                cres = coord.run(site, a.quick, a.repeats)
            finally:
                site.close()
        ch = cres["change"]
        rows = [(n, cres[n]["bare"], cres[n]["graph"], cres[n]["graph"] / cres[n]["bare"],
                 cres[n]["shape"], cres[n]["shape"] / cres[n]["bare"], 1e3 / cres[n]["shape"])
                for n in cres if isinstance(n, int)]
        lines = [head, "", *table(["robots", "bare queryable q/s (floor)", "graph reads q/s",
                                   "× floor", "shape changes q/s", "× floor",
                                   "ms a shape change"], rows), "",
                 f"A shape change -> every robot it changes running its new command: "
                 f"{ch['running']:.1f} ms (the querier has the reply after {ch['reply']:.1f} "
                 f"ms, the last robot its command after {ch['received']:.1f} ms; a robot "
                 "takes a command at its next step, up to a period later; "
                 f"{4 if a.quick else 10} robot processes, real time 20 Hz, from the robots' "
                 f"traces; medians of {max(3, 2 * a.repeats + 1)} changes).", "",
                 "Robots joining an open formation (a global column; the coordinator's "
                 "director, in-process; robots that join within one pass of its inbox are "
                 "attached together) against building and checking the graph they end up "
                 "in:", "",
                 *table(["robots", "graph built and checked ms (floor)",
                         "n joining together ms", "× floor", "one more joining ms",
                         "× floor", "n joining one by one s"],
                        [(n, j["floor"] * 1e3, j["together"] * 1e3,
                          j["together"] / j["floor"], j["one_more"] * 1e3,
                          j["one_more"] / j["floor"], j.get("one_by_one", "-"))
                         for n, j in cres["joins"].items()])]
        print("\n".join(lines), flush=True)
        if write:
            write_section("Coordinator (`python -m bench --only coordinator`)", lines)
    if "engines" in only:
        erows = engines.run(a.quick, a.repeats)
        arows = engines.run_avoidance(a.quick, a.repeats)
        if write:
            engines.write(erows, a.repeats, arows)
    if "quality" in only:
        cases = quality.matrix(*((6, 1, (4,)) if a.quick else (quality.FULL, quality.SEED)))
        outs = list(quality.run(cases))
        chains = [strings.run_chain(c) for c in strings.chains((6,) if a.quick else (20, 50))]
        lines = [f"Measured {machine()}; one run of each case (the engines are "
                 "deterministic).", "", quality.ABOUT, "", *quality.report(outs), "",
                 "String stability (`python -m bench.strings`). " + strings.ABOUT, "",
                 *strings.report(chains), "",
                 dubins.report(dubins.lnf_against_dubins(100 if a.quick else 1000))]
        print("\n".join(lines), flush=True)
        if write:
            write_section("Formation quality (`python -m bench --only quality`)", lines)
    if write:
        print(f"wrote {DOC}")
    return 0


def runtime_tables(r: dict[str, Any]) -> list[str]:
    lat = r["latency"]
    out = ["**Pose latency leader → follower** (publish → the follower's control step uses "
           "it; two robot processes, real time 20 Hz) against a bare put → callback between "
           "two processes with the same payload size:", "",
           *table(["", "p50 µs", "p99 µs"],
                  [("bare Zenoh (floor)", lat["floor_p50"], lat["floor_p99"]),
                   ("robot → robot", lat["p50"], lat["p99"]),
                   ("  of it: publish → the follower's callback", lat["wire_p50"],
                    lat["wire_p99"]),
                   ("  of it: callback → the follower's step uses it", lat["robot_p50"],
                    lat["robot_p99"]),
                   ("× floor (median of the ratios within each repeat)", lat["p50_ratio"],
                    lat["p99_ratio"]),
                   ("bare Zenoh, a second process subscribed to the key (as the coordinator "
                    "is to every pose)", lat["floor2_p50"], lat["floor2_p99"]),
                   ("× that floor", lat["p50_ratio2"], lat["p99_ratio2"])]),
           "", "(The parts are medians of their own and need not add up. Publish → "
           "callback is the floor's path plus the router's copy to the coordinator, which "
           "subscribes to every pose; callback → use is one hand-off to the robot's loop, "
           "the decoding and the start of the step.)",
           "", "**Lockstep co-simulation** (coordinator + N robot processes, a column kept "
           "behind a moving leader) against two floors: a skeleton (a driver and N processes "
           "that only answer each tick with one message) and the follower pattern (the same, "
           "but every process except the first also waits for the first's answer to the "
           "previous tick: a robot's messages in the global architecture, two in and one "
           "out a step, "
           "answered in the callback, with no work). Ratios are medians of the ratios "
           "within each repeat:", "",
           *table(["N", "skeleton steps/s (floor)", "follower pattern steps/s",
                   "× skeleton", "runtime steps/s", "× skeleton", "× pattern",
                   "2 host processes steps/s", "× skeleton"],
                  [(x["n"], x["skeleton"], x["pattern"], x["pattern/skeleton"], x["runtime"],
                    x["runtime/skeleton"], x["runtime/pattern"], x["hosted"],
                    x["hosted/skeleton"]) for x in r["lockstep"]]),
           "", "(\"2 host processes\": `formation robot --id r0,r2,...` - the same robots, "
           "each its own component on the wire, shared out over two processes that "
           "each step their robots together.)",
           "", "**Lockstep, the leaders' poses relayed in the ticks** (`formation coordinator "
           "--relay`: each tick carries the leaders' poses of the step before - here the "
           "root's, which every robot follows - and a robot drops "
           "its subscription to its leader's key: one message in and one out a step, as "
           "in the skeleton), against the skeleton and the relay pattern (the skeleton's "
           "processes, each tick carrying the first's answer to the one before - the "
           "root's pose, in the global architecture - and every other process decoding it "
           "from there):", "",
           *table(["N", "relay pattern steps/s", "× skeleton", "runtime relayed steps/s",
                   "× skeleton", "× relay pattern", "× runtime not relayed",
                   "2 host processes relayed steps/s", "× skeleton"],
                  [(x["n"], x["relay_pattern"], x["relay_pattern/skeleton"], x["relayed"],
                    x["relayed/skeleton"], x["relayed/relay_pattern"], x["relayed/runtime"],
                    x["hosted_relayed"], x["hosted_relayed/skeleton"])
                   for x in r["lockstep"]]),
           "", "**Lockstep with a live view attached** (`formation view` serving the fleet "
           "to a Foxglove WebSocket client subscribed to every channel), against the same "
           "run without one:", "",
           *table(["N", "runtime steps/s", "viewed steps/s", "× runtime"],
                  [(x["n"], x["runtime"], x["viewed"], x["viewed/runtime"])
                   for x in r["lockstep"] if "viewed" in x])]
    rt, rh = r["realtime"], r["realtime_hosted"]
    out += ["", f"**Real time at scale**: {rt['n']} robots at 20 Hz, measured window after a "
            "5 s settle (misses: steps taken more than one period after they were due):", "",
            *table(["robots in", "steps", "late", "misses %", "rate per robot Hz",
                    "CPU per process %", "worst range error m (end)",
                    "worst range error m (window)", "deadline removals (all false)"],
                   [(label, x["steps"], x["late"], x["miss_pct"], x["rate_hz"], x["cpu_pct"],
                     x["range_error"], x["range_error_window"], x["deadline_removals"])
                    for label, x in ((f"{rt['n']} processes", rt),
                                     ("2 host processes", rh),
                                     *((("1 000 robots, 4 host processes", r["realtime_1000"]),)
                                       if "realtime_1000" in r else ()))])]
    f = r["footprint"]
    out += ["", "**Footprint** (after 2 s) and spawn → first pose, against a process that "
            "imports zenoh, numpy, pymunk and msgpack, opens a session and publishes:", "",
            *table(["process", "spawn → first pose s", "RSS MB", "USS MB"],
                   [("floor", f["floor_first_s"], f["floor_rss_mb"], f["floor_uss_mb"]),
                    ("robot", f["robot_first_s"], f["robot_rss_mb"], f["robot_uss_mb"])]),
            "", f"Heavy libraries a robot process imports: {f['heavy_imports']}."]
    return out


if __name__ == "__main__":
    raise SystemExit(main())
