"""The benchmarks run (no timing is asserted: numbers live in docs/performance.md).

Marker ``slow``: about 70 s, so out of the default suite; ``.ci/run`` runs it.
"""

import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow


def test_engine_benchmark_runs_quick() -> None:
    out = subprocess.run([sys.executable, "-m", "bench.engines", "--quick", "--repeats", "1",
                          "--no-write"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert " 100 pymunk:" in out.stdout and "steps/s" in out.stdout
    assert "N=    30 vector, avoidance" in out.stdout


def test_whole_suite_runs_at_tiny_sizes() -> None:
    out = subprocess.run([sys.executable, "-m", "bench", "--quick", "--repeats", "1",
                          "--only", "runtime", "--only", "robot", "--only", "coordinator"],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    for what in ("Pose latency", "Lockstep", "the leaders' poses relayed in the ticks",
                 "Real time at scale", "Footprint",
                 "robot step (codec + law + physics)", "graph reads q/s",
                 "n joining together ms"):
        assert what in out.stdout, what


def test_hosts_benchmark_runs_quick() -> None:
    out = subprocess.run([sys.executable, "-m", "bench.hosts", "--quick", "--repeats", "1"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "skeleton steps/s (floor)" in out.stdout and "| 40 | 2 |" in out.stdout


def test_string_stability_benchmark_runs_small() -> None:
    out = subprocess.run([sys.executable, "-m", "bench.strings", "--sizes", "6"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "| column/6/corner/pursuit | 5 |" in out.stdout
    assert "| line/6/weave/direct |" in out.stdout
