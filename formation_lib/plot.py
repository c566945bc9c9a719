"""Trajectory figures in the manner of the paper's (an edge module: matplotlib is
imported only here, and only when a figure is drawn)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["plot_trajectories"]


def plot_trajectories(t: NDArray[np.float64], ids: list[str], poses: NDArray[np.float64],
                      path: str | Path, *, title: str = "",
                      edges: list[tuple[str, str]] | None = None,
                      radii: NDArray[np.float64] | None = None,
                      circles: NDArray[np.float64] | None = None,
                      segments: NDArray[np.float64] | None = None,
                      arrows: int = 8) -> Path:
    """Draw trajectories with start (o) and end (square) markers, heading arrows at
    ``arrows`` evenly spaced times, obstacles, and the final formation edges.

    Parameters
    ----------
    t : (K,)
    ids : list of str
    poses : (K, N, 3)
        NaN where a robot is absent.
    path : str or Path
        PNG to write.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    fig, ax = plt.subplots(figsize=(7.5, 6.5), dpi=120)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    n = poses.shape[1]
    span = np.nanmax(poses[..., :2]) - np.nanmin(poses[..., :2]) if np.isfinite(poses).any() else 1
    alen = max(float(span) / 30.0, 0.1)
    for j in range(n):
        P = poses[:, j]
        ok = np.isfinite(P[:, 0])
        if not ok.any():
            continue
        c = colors[j % len(colors)]
        ax.plot(P[ok, 0], P[ok, 1], "-", color=c, lw=1.3, label=ids[j])
        first, last = np.flatnonzero(ok)[[0, -1]]
        ax.plot(*P[first, :2], "o", color=c, ms=6, mfc="white")
        ax.plot(*P[last, :2], "s", color=c, ms=6)
        ks = np.linspace(first, last, arrows).astype(int)
        ax.quiver(P[ks, 0], P[ks, 1], np.cos(P[ks, 2]) * alen, np.sin(P[ks, 2]) * alen,
                  color=c, angles="xy", scale_units="xy", scale=1, width=0.004)
        if radii is not None:
            ax.add_patch(Circle((float(P[last, 0]), float(P[last, 1])), float(radii[j]),
                                fill=False, color=c, lw=0.8))
    for cx, cy, r in (circles if circles is not None else []):
        ax.add_patch(Circle((cx, cy), r, color="0.55", alpha=0.6))
    for x1, y1, x2, y2, r in (segments if segments is not None else []):
        ax.plot([x1, x2], [y1, y2], "-", color="0.4", lw=max(1.0, 2 * r * 20))
    idx = {r: k for k, r in enumerate(ids)}
    for u, v in edges or []:
        a, b = poses[-1, idx[u], :2], poses[-1, idx[v], :2]
        if np.isfinite(a).all() and np.isfinite(b).all():
            ax.plot([a[0], b[0]], [a[1], b[1]], "--", color="0.3", lw=0.8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, lw=0.3)
    ax.set_title(title or f"{n} robots, {t[-1]:.0f} s")
    if n <= 12:
        ax.legend(loc="best", fontsize=8)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def describe(summary: dict[str, Any]) -> str:
    """One line: the headline numbers of a run's summary."""
    c = summary.get("min_clearance")
    clear = "n/a" if c is None else f"{c:.3f} m"
    line = (f"max slot error {summary['max_slot_error']:.4f} m, max heading error "
            f"{summary['max_heading_error_deg']:.3f} deg, max range error "
            f"{summary['max_range_error']:.4f} m, max angle error "
            f"{summary['max_angle_error_deg']:.3f} deg, min clearance {clear}, "
            f"contacts {summary['contacts']}")
    if "settled_at" in summary:
        at = summary["settled_at"]
        line += (", never within its range and angle criteria" if at is None
                 else f", within its range and angle criteria from {at:.2f} s")
    return line


