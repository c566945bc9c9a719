"""``formation plot RUN.mcap --animate run.gif``: a recording as an animated GIF.

The robots, the formation's edges and each robot's recent path, frame by frame, with the
clock and what last happened to the formation in the title. Drawn with matplotlib's
animation and written by its Pillow writer (no ffmpeg needed); the edges come from the
robots' commands, as the recording's scene draws them (:class:`services.scene.Scene`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .replay import iter_mcap
from .scene import MODE_COLORS, Scene

__all__ = ["Frame", "frames_of", "animate"]


@dataclass(frozen=True)
class Frame:
    """The fleet at one moment: each robot's ``(x, y, theta, mode)``, the edges, and
    what last happened (an event, in a few words)."""

    t: float
    poses: dict[str, tuple[float, float, float, str]]
    edges: list[tuple[str, str]]
    caption: str


def _caption(msg: dict[str, Any]) -> str | None:
    kind, detail = msg.get("kind"), msg.get("detail") or {}
    if not isinstance(detail, dict):
        return None
    if kind == "change":
        return f"{detail.get('change')} asked"
    if kind == "graph":
        return str(detail.get("why") or "graph changed")
    if kind in ("lost", "rejoined") and detail.get("robot"):
        return f"{detail['robot']} {kind}"
    return None


def frames_of(path: str | Path, count: int = 150) -> list[Frame]:
    """About ``count`` frames of a logger MCAP, evenly spaced in simulated time."""
    scene = Scene(trail_len=1)
    poses: list[tuple[float, dict[str, Any], Any]] = []  # (t, message, kind)
    for channel, message in iter_mcap(path):
        if channel.message_encoding != "json":
            continue
        topic = channel.topic
        kind = ("pose" if topic.endswith("/pose") else "cmd" if topic.endswith("/cmd")
                else "event" if topic.endswith("/events") else None)
        if kind is None:
            continue
        try:
            msg = json.loads(message.data)
        except ValueError:
            continue
        if isinstance(msg, dict):
            t = msg.get("t") if kind != "cmd" else None
            poses.append((t if isinstance(t, int | float) else math.nan, msg,
                          (kind, topic)))
    times = [t for t, _, (k, _) in poses if k == "pose" and math.isfinite(t)]
    if not times:
        return []
    t0, t1 = min(times), max(times)
    every = max((t1 - t0) / max(count - 1, 1), 1e-9)
    out: list[Frame] = []
    due, caption = t0, "forming"
    for t, msg, (kind, topic) in poses:
        if kind == "cmd":
            rid = topic.rsplit("/", 2)[-2]
            scene.command(rid, msg)
            continue
        if kind == "event":
            caption = _caption(msg) or caption
            continue
        if math.isfinite(t) and t >= due and scene.poses:
            out.append(Frame(t, dict(scene.poses), scene.edges(), caption))
            while due <= t:
                due += every
        scene.pose(msg, 0)
    out.append(Frame(t1, dict(scene.poses), scene.edges(), caption))
    return out


def animate(path: str | Path, out: str | Path, *, count: int = 120, fps: int = 12,
            size: float = 4.5, dpi: int = 64, trail: int = 25) -> Path:
    """Write the recording at ``path`` as an animated GIF at ``out``; returns ``out``.

    ``count`` frames at ``fps``; ``size`` inches square at ``dpi``; each robot's last
    ``trail`` frames drawn behind it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    frames = frames_of(path, count)
    if not frames:
        raise ValueError(f"{path}: no robot poses to animate")
    # The view follows the fleet (its centre each frame), zoomed to its spread; it
    # zooms in slowly (a jumpy scale is hard to watch) and out at once.
    centres = [(sum(p[0] for p in f.poses.values()) / len(f.poses),
                sum(p[1] for p in f.poses.values()) / len(f.poses)) for f in frames]
    halves: list[float] = []
    for f, (cx, cy) in zip(frames, centres, strict=True):
        spread = max(max(abs(p[0] - cx), abs(p[1] - cy)) for p in f.poses.values())
        halves.append(max(4.0, spread + 2.0, 0.97 * halves[-1] if halves else 0.0))
    fig, ax = plt.subplots(figsize=(size, size), dpi=dpi)
    ax.set_aspect("equal")
    ax.set_axis_off()
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    artists: list[Any] = []

    def draw(k: int) -> list[Any]:
        for a in artists:
            a.remove()
        artists.clear()
        f = frames[k]
        (cx, cy), half = centres[k], halves[k]
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half, cy + half)
        for rid in f.poses:
            past = [fr.poses[rid][:2] for fr in frames[max(0, k - trail):k + 1]
                    if rid in fr.poses]
            if len(past) > 1:
                (ln,) = ax.plot(*zip(*past, strict=True), lw=0.8, alpha=0.35, color="0.4")
                artists.append(ln)
        for lead, fol in f.edges:
            (a, b) = f.poses[lead], f.poses[fol]
            (ln,) = ax.plot([a[0], b[0]], [a[1], b[1]], lw=0.8, color="0.6", ls="--")
            artists.append(ln)
        for rid, (x, y, th, mode) in f.poses.items():
            c = MODE_COLORS.get(mode, MODE_COLORS["idle"])
            r = max(0.25, half / 40)  # (at least a dot that shows)
            artists.append(ax.add_patch(plt.Circle((x, y), r, color=c, zorder=3)))
            (hd,) = ax.plot([x, x + 1.8 * r * math.cos(th)], [y, y + 1.8 * r * math.sin(th)],
                            color="k", lw=1.0, zorder=4)
            artists.append(hd)
            artists.append(ax.text(x + 1.2 * r, y + 1.2 * r, rid, fontsize=6, zorder=5))
        artists.append(fig.suptitle(f"t = {f.t:6.1f} s  -  {f.caption}  ({2 * half:.0f} m "
                                    "across)", fontsize=9))
        return artists

    anim = FuncAnimation(fig, draw, frames=len(frames), blit=False)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    anim.save(out, writer=PillowWriter(fps=fps))
    plt.close(fig)
    return out
