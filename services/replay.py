"""Reading a logger MCAP back: trajectories, events, the final graph, a figure."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader

from formation_lib.graph import FormationGraph

__all__ = ["Recording", "read_recording"]


@dataclass
class Recording:
    """Poses by robot and step, the events, and the last graph announced."""

    ids: list[str]
    t: np.ndarray
    poses: np.ndarray  # (K, N, 3), NaN where a robot published nothing
    events: list[dict[str, Any]]
    graph: FormationGraph | None
    counts: dict[str, int]


def read_recording(path: str | Path, validate_crcs: bool = True) -> Recording:
    """Read a logger MCAP (CRCs checked); poses are indexed by their ``seq``."""
    by_robot: dict[str, dict[int, tuple[float, float, float, float]]] = {}
    events: list[dict[str, Any]] = []
    counts: dict[str, int] = {}
    graph = None
    with open(path, "rb") as fh:
        reader = make_reader(fh, validate_crcs=validate_crcs)
        for _schema, channel, message in reader.iter_messages():
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            msg = json.loads(message.data)
            if topic.endswith("/pose") and "seq" in msg:
                by_robot.setdefault(msg["id"], {})[int(msg["seq"])] = (
                    msg["t"], msg["x"], msg["y"], msg["theta"])
            elif topic.endswith("/events"):
                events.append(msg)
                g = msg.get("detail", {}).get("graph")
                if g is not None:
                    graph = FormationGraph.from_dict(g)
    ids = sorted(by_robot)
    steps = max((max(d) for d in by_robot.values()), default=-1) + 1
    poses = np.full((steps, len(ids), 3), np.nan)
    t = np.full(steps, np.nan)
    for j, rid in enumerate(ids):
        for seq, (tt, x, y, th) in by_robot[rid].items():
            poses[seq, j] = (x, y, th)
            t[seq] = tt
    return Recording(ids=ids, t=t, poses=poses, events=events, graph=graph, counts=counts)
