"""The benchmarks run (no timing is asserted: numbers live in docs/performance.md)."""

import subprocess
import sys


def test_engine_benchmark_runs_quick() -> None:
    out = subprocess.run([sys.executable, "-m", "bench.engines", "--quick", "--repeats", "1",
                          "--no-write"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "N=   100 pymunk" in out.stdout and "steps/s" in out.stdout
