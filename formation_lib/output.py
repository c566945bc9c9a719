"""Writing a run to disk: trajectories (.npz and CSV), summary (JSON), figure (PNG)."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from .controller import MODES
from .engine import Result

__all__ = ["write_run"]


def write_run(result: Result, summary: dict[str, Any], out: str | Path, name: str, *,
              figure: bool = True, title: str = "") -> dict[str, Path]:
    """Write ``NAME.npz``, ``NAME.csv``, ``NAME.summary.json`` and ``NAME.png`` in ``out``.

    The CSV has one row per robot per step: ``t, id, x, y, theta, v, omega, mode``.
    """
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    paths = {"npz": d / f"{name}.npz", "csv": d / f"{name}.csv",
             "summary": d / f"{name}.summary.json"}
    np.savez_compressed(paths["npz"], t=result.t, ids=np.array(result.ids), poses=result.poses,
                        v=result.v, omega=result.omega, modes=result.modes)
    with paths["csv"].open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "id", "x", "y", "theta", "v", "omega", "mode"])
        for k, t in enumerate(result.t):
            for j, rid in enumerate(result.ids):
                x, y, th = result.poses[k, j]
                if not np.isfinite(x):
                    continue
                w.writerow([f"{t:.6f}", rid, f"{x:.9f}", f"{y:.9f}", f"{th:.9f}",
                            f"{result.v[k, j]:.9f}", f"{result.omega[k, j]:.9f}",
                            MODES[int(result.modes[k, j])]])
    paths["summary"].write_text(json.dumps(summary, indent=2))
    if figure:
        from .plot import plot_trajectories

        paths["png"] = plot_trajectories(result.t, result.ids, result.poses, d / f"{name}.png",
                                         title=title or name, edges=list(result.graph.edges),
                                         radii=result.radii, circles=result.circles,
                                         segments=result.segments)
    return paths
