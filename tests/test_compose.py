"""The docker-compose file, proven without a Docker engine: parse it, check it, then run
each service's command as a local process (the router on a loopback port)."""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from formation_lib.metrics import edge_errors
from formation_lib.scenario import load_scenario
from services.procs import free_port, stop
from services.replay import read_recording

ROOT = Path(__file__).resolve().parent.parent
ROBOTS = ["r1", "r2", "r3", "r4"]


def _compose() -> dict:  # type: ignore[type-arg]
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_compose_file_declares_the_services() -> None:
    svc = _compose()["services"]
    assert set(svc) == {"router", "router2", "coordinator", "logger", *ROBOTS}
    for r in ("router", "router2"):
        assert svc[r]["command"][:3] == ["router", "--listen", "tcp/0.0.0.0:7447"]
        assert "/app/zenoh/router.json5" in svc[r]["command"]
    # The second router links to the first (redundant routers, docs/reliability.md).
    assert "tcp/router:7447" in svc["router2"]["command"]
    for name in ("coordinator", "logger", *ROBOTS):
        s = svc[name]
        assert s["image"] == "formation:latest" and s["build"] == "."
        assert s["depends_on"] == ["router"]
        env = s["environment"]
        assert env["ZENOH_MODE"] == "client"
        assert env["ZENOH_CONNECT"] == "tcp/router:7447,tcp/router2:7447"  # (either will do)
        assert env["FORMATION_FLEET"] == "demo"
        # Each logs in as itself to the router's access control (zenoh/credentials.txt).
        creds = dict(x.split(":", 1) for x in (ROOT / "zenoh" / "credentials.txt").read_text()
                     .split())
        assert env["ZENOH_USER"] == (env.get("FORMATION_ID") or name)
        assert creds[env["ZENOH_USER"]] == env["ZENOH_PASSWORD"]
    assert [svc[r]["environment"]["FORMATION_ID"] for r in ROBOTS] == ROBOTS
    assert svc["logger"]["volumes"] == ["./runs:/data"]
    assert "/data/" in " ".join(svc["logger"]["command"])
    docker = (ROOT / "Dockerfile").read_text()
    assert "pip install" in docker and 'ENTRYPOINT ["formation"]' in docker
    # The scenario the services share exists and lists exactly the robots.
    sc = load_scenario(ROOT / "examples" / "compose.toml")
    assert [r.id for r in sc.setup.robots] == ROBOTS


def _local(args: list[str], data: Path, port: int, port2: int | None = None) -> list[str]:
    """A service's command for this machine: its own port (``port2`` for the second
    router), the routers' host names as loopback endpoints."""
    out = []
    for a in args:
        a = a.replace("/app/", f"{ROOT}/").replace("/data/", f"{data}/")
        a = a.replace("tcp/0.0.0.0:7447", f"tcp/127.0.0.1:{port2 or port}")
        a = a.replace("tcp/router:7447", f"tcp/127.0.0.1:{port}")
        out.append(a)
    return [sys.executable, "-m", "services.cli", *out]


def test_compose_services_run_as_local_processes(tmp_path: Path) -> None:
    svc = _compose()["services"]
    port, port2 = free_port(), free_port()
    data = tmp_path / "data"
    data.mkdir()
    procs: dict[str, subprocess.Popen[bytes]] = {}
    logs = {}
    order = ["router", "router2", "logger", *ROBOTS, "coordinator"]  # the routers first
    try:
        for name in order:
            env = {**os.environ, "PYTHONUNBUFFERED": "1"}
            for k, v in (svc[name].get("environment") or {}).items():
                v = str(v).replace("tcp/router:7447", f"tcp/127.0.0.1:{port}").replace(
                    "tcp/router2:7447", f"tcp/127.0.0.1:{port2}")
                env[k] = v.replace("/app/", f"{ROOT}/")
            logs[name] = (tmp_path / f"{name}.log").open("wb")
            cmd = _local(svc[name]["command"], data, port, port2 if name == "router2" else None)
            if name.startswith("router"):  # its config names the credentials file at /app/
                cfg = tmp_path / "router.json5"
                cfg.write_text((ROOT / "zenoh" / "router.json5").read_text().replace(
                    "/app/", f"{ROOT}/"))
                cmd = [str(cfg) if a == f"{ROOT}/zenoh/router.json5" else a for a in cmd]
            procs[name] = subprocess.Popen(cmd, env=env,
                                           stdout=logs[name], stderr=subprocess.STDOUT,
                                           cwd=tmp_path)
        rc = procs["coordinator"].wait(timeout=240)
        assert rc == 0, (tmp_path / "coordinator.log").read_text()[-2000:]
        for r in ROBOTS:  # they stop on the coordinator's last tick
            assert procs[r].wait(timeout=30) == 0, (tmp_path / f"{r}.log").read_text()[-2000:]
        procs["logger"].send_signal(signal.SIGTERM)
        assert procs["logger"].wait(timeout=30) == 0
    finally:
        stop(procs.values(), timeout=15)
        for fh in logs.values():
            fh.close()
    mcap_path = data / "compose.mcap"
    with mcap_path.open("rb") as mf:
        summary = make_reader(mf, validate_crcs=True).get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count > 0
    rec = read_recording(mcap_path)
    assert rec.ids == ROBOTS
    done = [e for e in rec.events if e["kind"] == "done"]
    assert done and done[-1]["detail"]["ok"] is True
    sc = load_scenario(ROOT / "examples" / "compose.toml")
    steps = sc.setup.steps
    assert all(np.isfinite(rec.poses[steps, j, 0]) for j in range(len(ROBOTS)))
    assert rec.graph is not None
    errs = edge_errors(rec.graph, rec.ids, rec.poses[steps])
    assert max(abs(e[0]) for e in errs.values()) <= sc.expect["max_range_error"]
    assert max(abs(e[1]) for e in errs.values()) <= sc.expect["max_angle_error"] + 1e-12
    assert math.isfinite(rec.t[steps])


def test_docker_compose_config_if_available() -> None:
    docker = shutil.which("docker")
    if docker is None or subprocess.run([docker, "compose", "version"],
                                        capture_output=True).returncode != 0:
        pytest.skip("no `docker compose` here: the file is checked by the tests above")
    res = subprocess.run([docker, "compose", "-f", str(ROOT / "docker-compose.yml"), "config",
                          "-q"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
