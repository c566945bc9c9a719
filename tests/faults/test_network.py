"""The network fails too: the router killed and started again, redundant routers, TLS.

A lost router is not a lost robot: the robots' tokens go with the link and come back
with it, and the formation must not change for it (it used to be rebuilt by the attach
policy: the scenario's leader became a follower).
"""

from __future__ import annotations

import datetime
import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from formation_lib.graph import FormationGraph
from services.procs import free_port, stop
from services.replay import read_recording
from services.zconf import zenoh_config

from .cluster import cluster
from .test_kill import ROBOTS, ROOT, SCENARIO, _final_errors


def _restart_router(c: Any, down: float) -> tuple[float, float]:
    """SIGKILL the router, start it again on its port ``down`` s later; (killed, started)."""
    killed = c.signal("router", signal.SIGKILL)
    c.procs["router"].wait(10)
    time.sleep(down)  # (the outage itself: what is measured is what it does)
    c.spawn("router", "router", "--listen", c.endpoint, zenoh=False)
    return killed, time.monotonic()


@pytest.mark.parametrize("clock", ["realtime", "lockstep"])
def test_a_router_restart_changes_nothing(tmp_path: Path, clock: str, report: dict) -> None:
    mcap = tmp_path / "run.mcap"
    steps = "700" if clock == "lockstep" else "500"
    with cluster(tmp_path) as c:
        c.spawn("logger", "logger", "--out", str(mcap))
        c.spawn_robots(ROBOTS, SCENARIO, "--clock", clock)
        c.spawn("coordinator", "coordinator", "--scenario", SCENARIO, "--clock", clock,
                "--steps", steps, *(["--rtf", "4"] if clock == "lockstep" else []))
        c.wait_for(lambda: c.seq.get("r4", 0) >= 100, 60, "r4 at step 100")
        g0 = FormationGraph.from_dict(c.ask("graph"))
        seq0 = dict(c.seq)
        killed, started = _restart_router(c, 2.0)
        back = c.wait_for(lambda: c.event("reconnected", after=killed), 30,
                          "the coordinator's reconnected event, a second after its link")
        c.wait_for(lambda: all(c.seq.get(r, 0) >= seq0[r] + 40 for r in ROBOTS), 30,
                   "every robot stepping again")
        g1 = FormationGraph.from_dict(c.ask("graph", timeout=10))
        assert (g1.version, g1.edges) == (g0.version, g0.edges), (g0.to_dict(), g1.to_dict())
        lost = [e for t, e in c.events if t >= killed and e["kind"] in ("lost", "joined")]
        assert not lost, lost
        assert c.wait_exit("coordinator", 120) == 0, c.log("coordinator")[-3000:]
        c.signal("logger", signal.SIGTERM)
        assert c.wait_exit("logger", 20) == 0
        recovery = back[0] - started
    rec = read_recording(mcap)
    kinds = [e["kind"] for e in rec.events]
    assert "disconnected" in kinds and "reconnected" in kinds
    assert rec.graph is not None and rec.graph.version == g0.version
    rng, ang = _final_errors(rec, ROBOTS, clock)
    tol = 0.05 if clock == "lockstep" else 0.075
    assert rng < tol, (rng, ang)
    if clock == "lockstep":  # the same step numbering: every step of the run is there
        assert len(rec.t) == int(steps) + 1
    report[f"router restart ({clock})"] = {
        "outage_s": 2.0, "reconnected_after_restart_s": round(recovery, 3),
        "graph_changes": g1.version - g0.version, "final_range_error_m": round(rng, 4)}


def test_two_routers_either_can_go(tmp_path: Path, report: dict) -> None:
    """Two routers linked to each other, every service given both: kill the one they
    hold on to, and the fleet goes on through the other with the same graph."""
    with cluster(tmp_path) as c:
        second = f"tcp/127.0.0.1:{free_port()}"
        c.spawn("router2", "router", "--listen", second, "--connect", c.endpoint, zenoh=False)
        both = ["--mode", "client", "--connect", c.endpoint, "--connect", second,
                "--fleet", c.fleet]

        def svc(name: str, *args: str) -> None:
            c.spawn(name, *args, zenoh=False)
            # (spawn with zenoh=False leaves the flags to us: both endpoints)
        for r in ROBOTS:
            svc(r, "robot", "--id", r, "--scenario", SCENARIO, "--clock", "realtime", *both)
        svc("coordinator", "coordinator", "--scenario", SCENARIO, "--clock", "realtime",
            "--steps", "600", *both)
        c.wait_for(lambda: c.seq.get("r4", 0) >= 80, 60, "r4 at step 80")
        g0 = FormationGraph.from_dict(c.ask("graph"))
        seq0 = dict(c.seq)
        killed = c.signal("router", signal.SIGKILL)  # the first: every service's own
        c.procs["router"].wait(10)
        # The observer held on to the first router too: it needs a way in again.
        c.session.close()
        c.session = zenoh.open(zenoh_config("client", connect=[second]))
        c._subs = [c.session.declare_subscriber(k, f) for k, f in (
            (f"formation/{c.fleet}/robots/*/pose", c._on_pose),
            (f"formation/{c.fleet}/events", c._on_event))]
        c.wait_for(lambda: all(c.seq.get(r, 0) >= seq0[r] + 40 for r in ROBOTS), 30,
                   "every robot stepping through the second router")
        g1 = FormationGraph.from_dict(c.ask("graph", timeout=10))
        assert (g1.version, g1.edges) == (g0.version, g0.edges)
        assert c.wait_exit("coordinator", 120) == 0, c.log("coordinator")[-3000:]
        coord_log = c.log("coordinator")
        assert " lost " not in coord_log and " joined " not in coord_log.split(
            "the run starts")[-1], coord_log[-3000:]
        report["router failover"] = {"graph_changes": g1.version - g0.version,
                                     "killed_at": round(killed, 3)}


def _certs(d: Path) -> tuple[Path, Path, Path]:
    """A CA, and a certificate for 127.0.0.1/localhost signed by it; (ca, cert, key)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "formation test CA")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(now - datetime.timedelta(minutes=5))
          .not_valid_after(now + datetime.timedelta(days=1))
          .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
          .sign(ca_key, hashes.SHA256()))
    key = ec.generate_private_key(ec.SECP256R1())
    import ipaddress

    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "localhost")]))
            .issuer_name(ca_name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.SubjectAlternativeName([
                x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                critical=False)
            .sign(ca_key, hashes.SHA256()))
    paths = d / "ca.pem", d / "router.pem", d / "router.key"
    paths[0].write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    paths[1].write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    paths[2].write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                           serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
    return paths


def test_a_fleet_over_tls_and_a_client_without_the_ca_refused(tmp_path: Path,
                                                                report: dict) -> None:
    _certs(tmp_path)  # (ca.pem, router.pem, router.key: the names the examples use)
    port = free_port()
    ep = f"tls/localhost:{port}"
    # The repository's example configs, with the certificates made here and a free port.
    router_cfg, client_cfg = tmp_path / "router.json5", tmp_path / "client.json5"
    for src, dst in (("tls-router.json5", router_cfg), ("tls-client.json5", client_cfg)):
        text = (ROOT / "zenoh" / src).read_text().replace("/certs/", f"{tmp_path}/")
        dst.write_text(text.replace(":7447", f":{port}"))
    cli = [sys.executable, "-m", "services.cli"]
    logs = {n: (tmp_path / f"{n}.log").open("wb") for n in ("router", "coordinator",
                                                             *ROBOTS)}
    procs = [subprocess.Popen([*cli, "router", "--config", str(router_cfg)],
                              stdout=logs["router"], stderr=subprocess.STDOUT)]
    try:
        deadline = time.monotonic() + 30
        while True:  # until the router takes TLS clients that trust the CA
            try:
                zenoh.open(zenoh.Config.from_file(str(client_cfg))).close()
                break
            except zenoh.ZError:
                assert time.monotonic() < deadline, (tmp_path / "router.log").read_text()
        z = ["--config", str(client_cfg), "--mode", "client", "--fleet", "tls"]
        procs += [subprocess.Popen([*cli, "robot", "--id", r, "--scenario", SCENARIO, *z],
                                   stdout=logs[r], stderr=subprocess.STDOUT) for r in ROBOTS]
        coord = subprocess.Popen([*cli, "coordinator", "--scenario", SCENARIO, "--steps",
                                  "200", *z], stdout=logs["coordinator"],
                                 stderr=subprocess.STDOUT)
        procs.append(coord)
        assert coord.wait(120) == 0, (tmp_path / "coordinator.log").read_text()[-3000:]
        done = (tmp_path / "coordinator.log").read_text()
        assert "every robot joined" in done
        # Without the CA the router's certificate is not trusted: no session.
        bare = zenoh_config("client", connect=[ep])
        bare.insert_json5("connect/timeout_ms", json.dumps({"client": 2000}))
        with pytest.raises(zenoh.ZError):
            zenoh.open(bare).close()
    finally:
        stop(procs)
        for fh in logs.values():
            fh.close()
    report["tls"] = {"robots": len(ROBOTS), "steps": 200, "client_without_ca": "refused"}
