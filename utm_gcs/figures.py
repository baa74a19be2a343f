"""Figures people would rather look at than read: zone maps with paths, congestion curves.

Matplotlib with the Agg backend only (no display needed); every function writes one PNG and
returns its path.
"""

from __future__ import annotations

import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

__all__ = ["ZONE_CMAP", "plot_zone_paths", "plot_congestion_curves", "draw_zones"]

ZONE_CMAP = ListedColormap(["#b7e4a7", "#ffe680", "#e8686a"])  # green, yellow, red
_ZONE_LEGEND = [Patch(color="#b7e4a7", label="green (permissible)"), Patch(color="#ffe680", label="yellow (restricted)"),
                Patch(color="#e8686a", label="red (prohibited)")]


def draw_zones(ax, zones2d: np.ndarray, cell_m: float) -> None:
    """Draw an (nx, ny) zone map on ``ax`` with east to the right, north up, axes in metres."""
    nx, ny = zones2d.shape
    ax.imshow(zones2d.T, origin="lower", cmap=ZONE_CMAP, vmin=0, vmax=2, interpolation="nearest",
              extent=(0, nx * cell_m, 0, ny * cell_m))
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal")


def plot_zone_paths(path: Path, zones2d: np.ndarray, cell_m: float, panels: Mapping[str, Sequence[np.ndarray]], *,
                    title: str, flown: Mapping[str, Sequence[np.ndarray]] | None = None) -> Path:
    """Fig. 1 style: one panel per entry of ``panels`` (title → list of plans' ``[step, i, j]`` arrays).

    ``flown`` optionally gives, per panel, (n, 2) ENU metre tracks drawn dashed over the plans.
    """
    n = len(panels)
    fig, axes = plt.subplots(1, n, figsize=(5.2 * n, 5.4), squeeze=False)
    colors = plt.get_cmap("tab10")
    for ax, (name, plans) in zip(axes[0], panels.items()):
        draw_zones(ax, zones2d, cell_m)
        for k, cells in enumerate(plans):
            xy = (np.asarray(cells)[:, 1:] + 0.5) * cell_m
            c = colors(k % 10)
            lw = 1.8 if len(plans) <= 10 else 0.7
            ax.plot(xy[:, 0], xy[:, 1], "-", color=c, lw=lw, alpha=0.9 if len(plans) <= 10 else 0.55)
            ax.plot(xy[0, 0], xy[0, 1], "o", color=c, ms=4 if len(plans) <= 10 else 2)
            ax.plot(xy[-1, 0], xy[-1, 1], "s", color=c, ms=4 if len(plans) <= 10 else 2)
        if flown and name in flown:
            for k, track in enumerate(flown[name]):
                t = np.asarray(track)
                ax.plot(t[:, 0], t[:, 1], "--", color="k", lw=0.8, alpha=0.7)
        ax.set_title(name)
    handles = _ZONE_LEGEND + [plt.Line2D([], [], color="k", marker="o", ls="-", label="planned path (o start, □ goal)")]
    if flown:
        handles.append(plt.Line2D([], [], color="k", ls="--", label="flown track"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    fig.suptitle(textwrap.fill(title, 40 * n), fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 0.95))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_congestion_curves(path: Path, dt_s: float, curves: Mapping[str, Mapping[str, np.ndarray]], *,
                           title: str, last_step: int | None = None) -> Path:
    """Fig. 2 style: per-step cumulative and maximum congestion, one line per entry of ``curves``.

    ``curves[name]`` holds ``"cumulative"`` and ``"maximum"`` (n_steps,) arrays (means over seeds).
    """
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8.5, 6.4), sharex=True)
    styles = {"rftt": ("C0", "-"), "zones-only": ("C3", "--"), "time-collapsed": ("C1", "-.")}
    n = max(len(c["cumulative"]) for c in curves.values())
    if last_step is None:
        nz = [np.flatnonzero(c["cumulative"] > 1e-12) for c in curves.values()]
        last_step = int(max((z[-1] for z in nz if z.size), default=n - 1)) + 5
    t = np.arange(n) * dt_s
    for name, c in curves.items():
        color, ls = styles.get(name.split()[0], (None, "-"))
        a1.plot(t[:last_step], c["cumulative"][:last_step], ls, color=color, label=name)
        a2.plot(t[:last_step], c["maximum"][:last_step], ls, color=color, label=name)
    a1.set_ylabel("Σ κ(d,q) − κ(0,q) per step")
    a1.set_title("cumulative congestion (non-red cells)")
    a2.set_ylabel("max κ per step")
    a2.set_title("maximum congestion (non-red cells)")
    a2.set_xlabel("plan time (s)")
    a2.set_ylim(0, 1.02)
    for a in (a1, a2):
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle(textwrap.fill(title, 90), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
