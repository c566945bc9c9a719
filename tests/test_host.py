"""Several robots hosted in one process (one session): each is still its own component on
the wire, and a lockstep run equals the in-process engine."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import zenoh

from formation_lib.engine import simulate
from formation_lib.scenario import load_scenario
from services import keys
from services.messages import decode_pose
from services.procs import free_port, stop
from services.zconf import zenoh_config

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "examples" / "compose.toml"


def test_four_robots_in_one_process_equal_the_engine(tmp_path: Path) -> None:
    steps = 200
    ref = simulate(load_scenario(SCENARIO).setup, "pymunk")
    ep = f"tcp/127.0.0.1:{free_port()}"
    z = ["--mode", "client", "--connect", ep, "--fleet", "host"]
    cli = [sys.executable, "-m", "services.cli"]
    logs = {n: (tmp_path / f"{n}.log").open("wb") for n in ("router", "host", "coord")}
    procs = [subprocess.Popen([*cli, "router", "--listen", ep], stdout=logs["router"],
                              stderr=subprocess.STDOUT)]
    last: dict[str, dict] = {}
    cond = threading.Condition()

    def on(s: zenoh.Sample) -> None:
        m = decode_pose(s.payload.to_bytes(), expect_id=keys.robot_of(str(s.key_expr)))
        with cond:
            if m["seq"] >= last.get(m["id"], {"seq": -1})["seq"]:
                last[m["id"]] = m
            cond.notify_all()
    try:
        with zenoh.open(zenoh_config("client", connect=[ep])) as obs:
            sub = obs.declare_subscriber(keys.all_poses("host"), on)
            procs.append(subprocess.Popen([*cli, "robot", *z, "--id", "r1,r2,r3,r4",
                                           "--scenario", str(SCENARIO)], stdout=logs["host"],
                                          stderr=subprocess.STDOUT))
            coord = subprocess.Popen([*cli, "coordinator", *z, "--scenario", str(SCENARIO),
                                      "--steps", str(steps)], stdout=logs["coord"],
                                     stderr=subprocess.STDOUT)
            procs.append(coord)
            assert coord.wait(timeout=120) == 0, (tmp_path / "coord.log").read_text()[-2000:]
            assert procs[1].wait(timeout=30) == 0, (tmp_path / "host.log").read_text()[-2000:]
            with cond:
                assert cond.wait_for(lambda: all(last.get(r, {}).get("seq") == steps
                                                 for r in ref.ids), 10), last
            sub.undeclare()
    finally:
        stop(procs[1:])
        stop(procs[:1])
        for fh in logs.values():
            fh.close()
    for k, rid in enumerate(ref.ids):
        m = last[rid]
        got = np.array([m["x"], m["y"], m["theta"]])
        np.testing.assert_allclose(got[:2], ref.poses[steps, k, :2], atol=1e-9)


def test_the_robot_command_refuses_bad_id_lists_before_it_opens_a_session() -> None:
    # No --connect, no router: an answer with exit code 2 means it never needed one.
    for ids, why in (("r1,r1", "names a robot twice"), ("r1,*", "bad id '*'"),
                     (",", "give --id")):
        proc = subprocess.run([sys.executable, "-m", "services.cli", "robot", "--id", ids,
                               "--scenario", str(SCENARIO)], capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 2, (ids, proc.stderr)
        assert why in proc.stderr, proc.stderr
