"""A partitioned site: two network namespaces, a router in each, linked across a veth
pair, robots on both sides; the link cut for 5 s and restored, then throttled to a radio
link's rate with ``tc ... tbf``.

Design (docs/reliability.md): the coordinator sees the far router's token go with its
robots' tokens, so it *holds* those robots (in the graph, in their slots) while their
router is away, up to 30 s; when the link is back their tokens come back and they go on
in their slots. No graph change, no loss.

Everything the test makes (namespaces, the veth pair, its addresses, every process) is
inside namespaces it created, and removed at its end, also when it fails.
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from services.procs import stop
from services.replay import read_recording

from .test_kill import ROBOTS, SCENARIO, _final_errors

pytestmark = pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("ip") is None or shutil.which("tc") is None,
    reason="needs root and iproute2 (ip, tc) to make network namespaces")

ADDR_A, ADDR_B = "10.213.0.1", "10.213.0.2"  # (inside the namespaces only)


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


@contextmanager
def _sites() -> Iterator[tuple[str, str, str]]:
    """Two namespaces joined by a veth pair; (namespace A, namespace B, A's end)."""
    tag = f"{os.getpid() % 100000}"
    a, b, va, vb = f"fm-a{tag}", f"fm-b{tag}", f"fa{tag}", f"fb{tag}"
    made: list[str] = []
    try:
        for ns in (a, b):
            _ip("netns", "add", ns)
            made.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        _ip("link", "add", va, "netns", a, "type", "veth", "peer", "name", vb, "netns", b)
        _ip("-n", a, "addr", "add", f"{ADDR_A}/30", "dev", va)
        _ip("-n", b, "addr", "add", f"{ADDR_B}/30", "dev", vb)
        _ip("-n", a, "link", "set", va, "up")
        _ip("-n", b, "link", "set", vb, "up")
        yield a, b, va
    finally:
        for ns in made:  # (its end of the veth pair goes with it)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


class Site:
    """Processes in a namespace, and what a ``formation watch`` there saw."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: list[subprocess.Popen[bytes]] = []
        self.seen: queue.SimpleQueue[dict[str, Any]] = queue.SimpleQueue()
        self.events: list[dict[str, Any]] = []
        self.seq: dict[str, int] = {}
        self.telemetry: list[dict[str, Any]] = []

    def spawn(self, ns: str, name: str, *args: str, watch: bool = False) -> Any:
        cmd = ["ip", "netns", "exec", ns, sys.executable, "-m", "services.cli", *args]
        if watch:
            p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                 cwd=Path(__file__).resolve().parents[2])
            threading.Thread(target=self._read, args=(p,), daemon=True).start()
        else:
            with (self.tmp / f"{name}.log").open("ab") as log:
                p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                     cwd=Path(__file__).resolve().parents[2])
        self.procs.append(p)
        return p

    def _read(self, p: subprocess.Popen[bytes]) -> None:
        assert p.stdout is not None
        for line in p.stdout:
            try:
                self.seen.put(json.loads(line))
            except ValueError:
                continue

    def _take(self, m: dict[str, Any]) -> None:
        msg = m.get("message", {})
        if m.get("topic") == "events":
            self.events.append(msg)
        elif m.get("topic") == "poses" and isinstance(msg.get("seq"), int):
            self.seq[msg["id"]] = max(msg["seq"], self.seq.get(msg["id"], -1))
        elif m.get("topic") == "telemetry":
            self.telemetry.append(msg)

    def wait_for(self, pred: Callable[[], Any], timeout: float, what: str) -> Any:
        """Take in what the watch saw until ``pred()`` (woken by each message)."""
        end = time.monotonic() + timeout
        while not (got := pred()):
            assert time.monotonic() < end, f"timed out after {timeout} s waiting for {what}"
            try:
                self._take(self.seen.get(timeout=0.1))
            except queue.Empty:
                pass
        return got

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text(errors="replace")

    def close(self) -> None:
        stop(self.procs)


def _worst(telemetry: list[dict[str, Any]]) -> float:
    return max((abs(e["range_error"]) for t in telemetry for e in t.get("edges", [])
                if isinstance(e.get("range_error"), float)), default=float("nan"))


def test_a_site_cut_off_for_5_s_is_held_and_goes_on(tmp_path: Path, report: dict) -> None:
    mcap = tmp_path / "run.mcap"
    with _sites() as (a, b, link):
        site = Site(tmp_path)
        try:
            here = ["--mode", "client", "--connect", "tcp/127.0.0.1:7447", "--fleet", "part"]
            site.spawn(a, "routerA", "router", "--listen", "tcp/127.0.0.1:7447",
                       "--listen", f"tcp/{ADDR_A}:7447")
            site.spawn(b, "routerB", "router", "--listen", "tcp/127.0.0.1:7447",
                       "--connect", f"tcp/{ADDR_A}:7447")
            site.spawn(a, "watch", "watch", "--what", "events,poses,telemetry", *here,
                       watch=True)
            site.spawn(a, "logger", "logger", "--out", str(mcap), *here)
            for r, ns in zip(ROBOTS, (a, a, b, b), strict=True):
                site.spawn(ns, r, "robot", "--id", r, "--scenario", SCENARIO, "--clock",
                           "realtime", *here)
            coord = site.spawn(a, "coordinator", "coordinator", "--scenario", SCENARIO,
                               "--clock", "realtime", "--steps", "1400", *here)
            site.wait_for(lambda: min(site.seq.get(r, 0) for r in ROBOTS) >= 200, 90,
                          "every robot at step 200, on both sides")
            # The cut: 5 s with the link down.
            _ip("-n", a, "link", "set", link, "down")
            cut, at_cut = time.monotonic(), len(site.events)
            site.wait_for(lambda: time.monotonic() - cut >= 5.0, 10, "5 s of the cut")
            _ip("-n", a, "link", "set", link, "up")
            healed = time.monotonic()
            site.wait_for(lambda: {e["detail"].get("robot") for e in site.events
                                   if e["kind"] == "back"} >= {"r3", "r4"}, 30,
                          "r3 and r4 back")
            back_after = time.monotonic() - healed
            seq0 = dict(site.seq)
            site.wait_for(lambda: all(site.seq.get(r, 0) >= seq0[r] + 100 for r in ROBOTS),
                          60, "the fleet going on")
            n_before = len(site.telemetry)
            # A radio link's rate: 1 Mbit/s, both ways, for 10 s.
            for ns, dev in ((a, link), (b, link.replace("fa", "fb", 1))):
                _ip("netns", "exec", ns, "tc", "qdisc", "add", "dev", dev, "root", "tbf",
                    "rate", "1mbit", "burst", "32kbit", "latency", "400ms")
            slow = time.monotonic()
            seq1 = dict(site.seq)
            site.wait_for(lambda: time.monotonic() - slow >= 10.0, 20, "10 s throttled")
            rate = min(site.seq[r] - seq1[r] for r in ROBOTS) / (time.monotonic() - slow)
            throttled = _worst(site.telemetry[n_before:])
            for ns, dev in ((a, link), (b, link.replace("fa", "fb", 1))):
                _ip("netns", "exec", ns, "tc", "qdisc", "del", "dev", dev, "root")
            assert coord.wait(120) == 0, site.log("coordinator")[-3000:]
        finally:
            site.close()
        kinds = [(e["kind"], e["detail"].get("robot")) for e in site.events[at_cut:]]
        assert ("held", "r3") in kinds and ("held", "r4") in kinds, kinds
        assert not [k for k in kinds if k[0] in ("lost", "joined") and k[1] in ROBOTS]
    rec = read_recording(mcap)
    assert rec.graph is not None and rec.graph.version == 0  # (never changed)
    rng, ang = _final_errors(rec, ROBOTS, "realtime")
    assert rng < 0.075, (rng, ang)
    report["partition 5 s"] = {"held": ["r3", "r4"], "back_after_heal_s": round(back_after, 3),
                               "graph_changes": 0, "final_range_error_m": round(rng, 4)}
    report["link 1 Mbit/s (tbf)"] = {"steps_per_s_per_robot": round(rate, 1),
                                     "worst_range_error_m": round(throttled, 4)}
