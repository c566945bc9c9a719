"""Kill the logger with SIGKILL: the file is readable to its last complete chunk and
``formation recover`` indexes it; with SIGTERM the file is finished and indexed."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from services.replay import read_recording

from .cluster import cluster, seq_gaps
from .test_kill import ROBOTS, SCENARIO


def _steps(rec, rid: str) -> list[int]:
    j = rec.ids.index(rid)
    return [k for k in range(len(rec.t)) if np.isfinite(rec.poses[k, j, 0])]


def test_logger_sigkill_and_sigterm(tmp_path: Path, report: dict) -> None:
    killed_mcap, kept_mcap = tmp_path / "killed.mcap", tmp_path / "kept.mcap"
    with cluster(tmp_path) as c:
        c.spawn("killed", "logger", "--out", str(killed_mcap))
        c.spawn("kept", "logger", "--out", str(kept_mcap))
        c.spawn_robots(ROBOTS, SCENARIO)
        c.spawn("coordinator", "coordinator", "--scenario", SCENARIO, "--steps", "800",
                "--rtf", "8")
        c.wait_for(lambda: min(c.seq.get(r, 0) for r in ROBOTS) >= 400, 60, "step 400")
        c.signal("killed", signal.SIGKILL)
        at_kill = min(c.seq.values())
        assert c.wait_exit("killed", 10) == -signal.SIGKILL
        assert c.wait_exit("coordinator", 120) == 0
        c.signal("kept", signal.SIGTERM)
        assert c.wait_exit("kept", 20) == 0
    # SIGTERM: finished, with a summary and indexes.
    with open(kept_mcap, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.chunk_indexes
    kept = read_recording(kept_mcap)
    assert kept.complete
    for r in ROBOTS:  # (step 0 may precede the logger's subscription reaching the robot)
        assert seq_gaps(_steps(kept, r)) == 0 and _steps(kept, r)[-1] == 800
    # SIGKILL: no summary; streaming reads every whole chunk, poses without holes.
    part = read_recording(killed_mcap)
    assert not part.complete
    last = {r: max(_steps(part, r)) for r in ROBOTS}
    for r in ROBOTS:
        assert seq_gaps(_steps(part, r)) == 0 and _steps(part, r)[0] <= 1
    # Lost: at most the chunk being filled (64 KiB, about 100 steps of 4 robots here).
    assert min(last.values()) >= at_kill - 150, (last, at_kill)
    fixed = tmp_path / "fixed.mcap"
    out = subprocess.run([sys.executable, "-m", "services.cli", "recover", str(killed_mcap),
                          "-o", str(fixed)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    with open(fixed, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        n = sum(1 for _ in reader.iter_messages())
    assert summary is not None and summary.chunk_indexes
    assert n == sum(part.counts.values())
    report["logger_sigkill"] = {"killed_at_step": at_kill, "last_step_recovered": last,
                                "messages_recovered": n,
                                "messages_in_finished_log": sum(kept.counts.values())}
