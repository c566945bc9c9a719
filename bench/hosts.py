"""Lockstep with many robots in a few host processes, against a skeleton of the same
processes that does no work (``python -m bench --only hosts``).

Runtime: a router, ``H`` host processes (``formation robot --id ...``) and the
coordinator, on the demo's story with ``N`` robots (``services/demo.toml``); its rate is
timed on the clock ticks, from the 20th to the last. Floor: the same processes' bare
pattern - a coordinator that ticks once it holds the step's ``N`` poses, hosts that put
their share of ``N`` poses (90 bytes, batched, blocking) on each tick.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from functools import partial
from pathlib import Path
from typing import Any

import zenoh

from services import keys
from services.demo import demo_scenario, host_groups
from services.procs import free_port, stop
from services.zconf import zenoh_config

from .common import median_of, py, table

#: Ticks before the rate is timed (the start, the first commands).
WARM = 20


def _open(endpoint: str) -> zenoh.Session:
    return zenoh.open(zenoh_config("client", connect=[endpoint]))


def _skeleton_host(endpoint: str, h: int, hosts: int, n: int) -> None:
    with _open(endpoint) as s:
        pubs = [s.declare_publisher(f"skel/robots/r{i}/pose", express=False,
                                    congestion_control=zenoh.CongestionControl.BLOCK)
                for i in range(h, n, hosts)]
        ticks: list[bytes] = []
        cond = threading.Condition()

        def on_tick(sample: zenoh.Sample) -> None:
            with cond:
                ticks.append(sample.payload.to_bytes())
                cond.notify()
        sub = s.declare_subscriber("skel/clock", on_tick)
        token = s.liveliness().declare_token(f"skel/alive/{h}")
        payload = bytes(90)
        while True:
            with cond:
                cond.wait_for(lambda: bool(ticks), timeout=30.0)
                if not ticks:
                    break
                tick = ticks.pop(0)
            if tick == b"stop":
                break
            for p in pubs:
                p.put(payload)
        token.undeclare()
        sub.undeclare()


def skeleton(n: int, hosts: int, steps: int) -> float:
    """Steps/s of the no-work pattern."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs = [py("-m", "services.cli", "router", "--listen", endpoint)]
    try:
        procs += [py("-m", "bench.hosts", "--skeleton-host", endpoint, str(h), str(hosts),
                     str(n)) for h in range(hosts)]
        with _open(endpoint) as s:
            got = [0]
            full = threading.Event()

            def on_pose(sample: zenoh.Sample) -> None:
                got[0] += 1
                if got[0] >= n:
                    full.set()
            sub = s.declare_subscriber("skel/robots/*/pose", on_pose)
            clock = s.declare_publisher("skel/clock", express=True)
            end = time.monotonic() + 60.0
            while sum(r.ok is not None for r in s.liveliness().get("skel/alive/*")) < hosts:
                if time.monotonic() > end:
                    raise TimeoutError("skeleton hosts did not start")
                time.sleep(0.1)
            t0 = time.monotonic()
            for k in range(steps + WARM):
                if k == WARM:
                    t0 = time.monotonic()
                got[0] = 0
                full.clear()
                clock.put(b"tick")
                if not full.wait(30.0):
                    raise TimeoutError(f"skeleton step {k}: {got[0]} of {n} poses")
            rate = steps / (time.monotonic() - t0)
            clock.put(b"stop")
            sub.undeclare()
        return rate
    finally:
        stop(procs)


def runtime(n: int, hosts: int, steps: int, tmp: Path, extra: tuple[str, ...] = ()) -> float:
    """Steps/s of the runtime on the demo story with ``n`` robots in ``hosts`` hosts."""
    scen = demo_scenario(n, None, tmp / f"story{n}.toml")
    from formation_lib.scenario import load_robot

    ids = [r.id for r in load_robot(scen).robots]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    fleet = "benchhosts"
    client = ["--mode", "client", "--connect", endpoint, "--fleet", fleet]
    procs = [py("-m", "services.cli", "router", "--listen", endpoint)]
    try:
        with _open(endpoint) as s:
            stamps: list[float] = []
            done = threading.Event()

            def on_tick(_: zenoh.Sample) -> None:
                stamps.append(time.monotonic())
                if len(stamps) >= WARM + steps:
                    done.set()
            sub = s.declare_subscriber(keys.clock(fleet), on_tick)
            for k, group in enumerate(host_groups(ids, ids[-1], hosts)):
                procs.append(py("-m", "services.cli", "robot", "--id", ",".join(group),
                                "--scenario", str(scen), "--clock", "lockstep", *client,
                                log=tmp / f"host{k}.log"))
            procs.append(py("-m", "services.cli", "coordinator", "--scenario", str(scen),
                            "--clock", "lockstep", "--steps", str(WARM + steps + 5), *client,
                            *extra, log=tmp / "coordinator.log"))
            if not done.wait(120.0 + steps):
                raise TimeoutError(f"{len(stamps)} of {WARM + steps} ticks: see "
                                   f"{tmp / 'coordinator.log'}")
            sub.undeclare()
        return steps / (stamps[WARM + steps - 1] - stamps[WARM - 1])
    finally:
        stop(procs)


def run(quick: bool, repeats: int) -> dict[str, Any]:
    sizes = [(40, 2)] if quick else [(100, 2), (1000, 4)]
    steps = 30 if quick else 300
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as d:
        for n, hosts in sizes:
            floor, _ = median_of(partial(skeleton, n, hosts, steps), repeats)
            rate, _ = median_of(partial(runtime, n, hosts, steps, Path(d)), repeats)
            out[f"{n}/{hosts}"] = {"robots": n, "hosts": hosts, "floor": floor, "rate": rate}
            print(f"N={n} in {hosts} hosts: skeleton {floor:.1f}, runtime {rate:.1f} steps/s",
                  flush=True)
    return out


def tables(res: dict[str, Any]) -> list[str]:
    rows = [(r["robots"], r["hosts"], r["floor"], r["rate"], r["rate"] / r["floor"])
            for r in res.values()]
    return table(["robots", "host processes", "skeleton steps/s (floor)", "runtime steps/s",
                  "× floor"], rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.hosts", description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skeleton-host", nargs=4, metavar=("ENDPOINT", "H", "HOSTS", "N"),
                    help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.skeleton_host:
        endpoint, h, hosts, n = a.skeleton_host
        _skeleton_host(endpoint, int(h), int(hosts), int(n))
        return 0
    print("\n".join(tables(run(a.quick, a.repeats))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
