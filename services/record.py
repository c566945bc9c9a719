"""``formation run --mcap``: a run in-process as a recording, with its Foxglove scene.

The same file a fleet's logger writes (services/logger.py): each robot's pose every step
on ``formation/run/robots/<id>/pose`` (JSON, the logger's schema), and the scene drawn
from them (services/scene.py), the formation's edges as the scenario's events change it.
Times are the run's simulated time (from 0), so a player shows it at its own pace.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from formation_lib.controller import MODES

from . import keys
from .logger import McapLog
from .scene import Scene

__all__ = ["write_mcap"]

FLEET = "run"


def write_mcap(result: Any, setup: Any, path: str | Path) -> Path:
    """Write ``result`` (a :class:`formation_lib.engine.Result` of ``setup``) to ``path``."""
    from .demo import story_phases

    # The graph in force at each time: the setup's, then after each timed event.
    phases = story_phases(setup, None, None)
    scene = Scene(radii=dict(zip(result.ids, map(float, result.radii), strict=True)),
                  circles=[list(map(float, c)) for c in result.circles],
                  segments=[list(map(float, s)) for s in result.segments])
    log = McapLog(path)
    try:
        phase = -1
        for k, t in enumerate(result.t):
            nxt = next(i for i, (end, _, _) in enumerate(phases) if t <= end or
                       i == len(phases) - 1)
            if nxt != phase:
                phase = nxt
                scene.graph(phases[phase][2].edges.items())
            t_ns = int(round(float(t) * 1e9))
            for j, rid in enumerate(result.ids):
                mode = int(result.modes[k, j])
                if mode < 0:
                    continue  # (not yet added)
                x, y, th = (float(v) for v in result.poses[k, j])
                msg = {"id": rid, "seq": k, "t": float(t), "x": x, "y": y, "theta": th,
                       "v": float(result.v[k, j]), "omega": float(result.omega[k, j]),
                       "mode": MODES[mode]}
                log.write(keys.pose(FLEET, rid), msg, "pose", t_ns=t_ns)
                for topic, m in scene.pose(msg, t_ns):
                    log.write_proto(topic, m, t_ns)
        for e in result.events:
            if e.get("kind") in ("graph", "error"):
                t_ns = int(round(float(e.get("t", 0.0)) * 1e9))
                for topic, m in scene.event(e, t_ns):
                    log.write_proto(topic, m, t_ns)
    finally:
        log.close()
    return Path(path)
