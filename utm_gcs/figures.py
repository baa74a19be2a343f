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

__all__ = ["ZONE_CMAP", "STATUS_COLORS", "plot_zone_paths", "plot_congestion_curves", "plot_schedule_error",
           "plot_conformance", "conformance_bars", "draw_zones"]

ZONE_CMAP = ListedColormap(["#b7e4a7", "#ffe680", "#e8686a"])  # green, yellow, red
_ZONE_LEGEND = [
    Patch(color="#b7e4a7", label="green (permissible)"),
    Patch(color="#ffe680", label="yellow (restricted)"),
    Patch(color="#e8686a", label="red (prohibited)"),
]


def draw_zones(ax, zones2d: np.ndarray, cell_m: float) -> None:
    """Draw an (nx, ny) zone map on ``ax`` with east to the right, north up, axes in metres."""
    nx, ny = zones2d.shape
    ax.imshow(zones2d.T, origin="lower", cmap=ZONE_CMAP, vmin=0, vmax=2, interpolation="nearest",
              extent=(0, nx * cell_m, 0, ny * cell_m))
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal")


def plot_zone_paths(path: Path, zones2d: np.ndarray, cell_m: float, panels: Mapping[str, Sequence[np.ndarray]], *,
                    title: str, flown: Mapping[str, Sequence[np.ndarray | None]] | None = None,
                    labels: Sequence[str] | None = None) -> Path:
    """Fig. 1 / Fig. 4 style: one panel per entry of ``panels`` (title → list of plans' ``[step, i, j]`` arrays).

    ``flown`` optionally gives, per panel, one (n, 2) ENU metre track per plan (same order; None or
    empty for a plan not flown), drawn thin and dashed over its plan (black, or in the plan's colour
    beyond 12 plans), with an × where it ends short of the goal cell. ``labels`` names the plans
    (one legend entry each, when there are at most 12).
    """
    n = len(panels)
    few = max((len(p) for p in panels.values()), default=0) <= 12
    side = n == 1  # one panel: the legends go in a column to its right
    fig, axes = plt.subplots(1, n, figsize=(10.0, 7.2) if side else (5.2 * n, 5.6), squeeze=False)
    colors = plt.get_cmap("tab10")
    lw, ms, alpha = (1.8, 5, 0.9) if few else (0.7, 2, 0.55)
    short = False  # some flight ended short of its goal: the × gets a legend entry
    for ax, (name, plans) in zip(axes[0], panels.items()):
        draw_zones(ax, zones2d, cell_m)
        tracks = list(flown.get(name, ())) if flown else []
        for k, cells in enumerate(plans):
            xy = (np.asarray(cells)[:, 1:] + 0.5) * cell_m
            c = colors(k % 10)
            ax.plot(xy[:, 0], xy[:, 1], "-", color=c, lw=lw, alpha=alpha)
            ax.plot(xy[0, 0], xy[0, 1], "o", color=c, ms=ms, mec="k", mew=0.5)
            ax.plot(xy[-1, 0], xy[-1, 1], "s", color=c, ms=ms, mec="k", mew=0.5)
            track = tracks[k] if k < len(tracks) else None
            if track is None or len(track) == 0:
                continue
            t = np.asarray(track)
            # few: thin black over the coloured plan; many: the plan's colour, or black would hide the plans
            ax.plot(t[:, 0], t[:, 1], color="k" if few else c, lw=max(lw * 0.55, 0.5), alpha=0.85, dashes=(2.5, 1.5))
            if np.any(np.floor(t[-1] / cell_m) != np.asarray(cells)[-1, 1:]):
                short = True
                ax.plot(t[-1, 0], t[-1, 1], "x", color="k", ms=ms + 4, mew=2.2)
        ax.set_title(name)
    handles = _ZONE_LEGEND + [
        plt.Line2D([], [], color="0.3", marker="o", ls="-", label="planned path (o start, □ goal)")
    ]
    if flown:
        handles += [plt.Line2D([], [], color="k" if few else "0.5", dashes=(2.5, 1.5),
                               label="flown track" if few else "flown track (its plan's colour)")]
    if short:
        handles.append(plt.Line2D([], [], color="k", marker="x", ls="", mew=2, label="flight ended short (abort)"))
    if labels and few:
        handles += [plt.Line2D([], [], color=colors(k % 10), lw=2.5, label=f"operation {lab}")
                    for k, lab in enumerate(labels)]
    if side:
        axes[0, 0].legend(handles=handles, loc="upper left", bbox_to_anchor=(1.03, 1.0), fontsize=9, frameon=False)
        fig.suptitle(textwrap.fill(title, 100), fontsize=10)
        fig.tight_layout(rect=(0, 0, 1, 0.96))
    else:
        fig.suptitle(textwrap.fill(title, 40 * n), fontsize=10)
        rows = 1 + (len(handles) - 1) // 6  # legend rows of about 0.22 in each, below the panels' x labels
        fig.tight_layout(rect=(0, (0.22 * rows + 0.25) / fig.get_figheight(), 1, 0.95))
        fig.canvas.draw()
        below = min(ax.xaxis.label.get_window_extent().y0 for ax in axes[0]) / fig.bbox.height
        fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, below - 0.01),
                   ncol=min(len(handles), 6), fontsize=8, frameon=False)
    fig.savefig(path, dpi=110, bbox_inches="tight", pad_inches=0.15)  # the page grows to hold the legend
    plt.close(fig)
    return path


def plot_congestion_curves(path: Path, dt_s: float, curves: Mapping[str, Mapping[str, np.ndarray]], *,
                           title: str, last_step: int | None = None) -> Path:
    """Fig. 2 style: per-step cumulative and maximum congestion, one line per entry of ``curves``.

    ``curves[name]`` holds ``"cumulative"`` and ``"maximum"`` (n_steps,) arrays (means over seeds).
    """
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8.5, 6.4), sharex=True)
    styles = {"rftt": ("C0", "-"), "zones-only": ("C3", "--"), "time-collapsed": ("C1", "-."), "flown": ("k", ":")}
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
    # one legend under both panels: inside either it hides the curves
    handles, names = a1.get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=min(len(names), 2), fontsize=8, frameon=False)
    fig.suptitle(textwrap.fill(title, 90), fontsize=10)
    fig.tight_layout(rect=(0, 0.025 * (1 + (len(names) + 1) // 2), 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# "planned": accepted but never flown (no trajectory for the vehicle, or the demo stopped first)
STATUS_COLORS = {"completed": "#2e8b57", "aborted": "#d62728", "planned": "#4a78b5", "rejected": "#8c8c8c"}


def plot_schedule_error(path: Path, series: Mapping[str, np.ndarray], *, title: str,
                        aborted: Sequence[str] = (), theta_s: float | None = None) -> Path:
    """ζ − t of each operation over plan time: ``series[op id]`` is an (n, 2) array of (t s, ζ s).

    The last sample of an operation named in ``aborted`` is marked with an ×; ``theta_s``, the
    abort threshold θ of (9), is drawn at ±θ when given and reached by half.
    """
    fig, ax = plt.subplots(figsize=(8.5, 4.6))
    colors = plt.get_cmap("tab10")
    few = len(series) <= 12
    for k, (op_id, z) in enumerate(series.items()):
        z = np.asarray(z, dtype=np.float64).reshape(-1, 2)
        if not len(z):
            continue
        c = colors(k % 10)
        ax.plot(z[:, 0], z[:, 1] - z[:, 0], "-", color=c, lw=1.4 if few else 0.6, label=op_id if few else None)
        if op_id in aborted:
            ax.plot(z[-1, 0], z[-1, 1] - z[-1, 0], "x", color="k", ms=9, mew=2)
    ax.axhline(0.0, color="0.4", lw=0.8)
    peak = max((float(np.max(np.abs(z[:, 1] - z[:, 0]))) for z in map(np.asarray, series.values()) if len(z)),
               default=0.0)
    if theta_s is not None and peak >= theta_s / 2:
        for sign in (1, -1):
            ax.axhline(sign * theta_s, color="C3", lw=0.8, ls="--", label="±θ (abort threshold)" if sign > 0 else None)
    elif theta_s is not None:  # far below θ: drawing ±θ would flatten every line
        ax.plot([], [], " ", label=f"θ = {theta_s:g} s (off the scale)")
    ax.set_xlabel("plan time t (s)")
    ax.set_ylabel("ζ − t (s)")
    ax.set_title("schedule error of the virtual time ζ (0 = on schedule)", fontsize=9)
    ax.grid(alpha=0.3)
    handles, _ = ax.get_legend_handles_labels()
    if aborted:
        handles.append(plt.Line2D([], [], color="k", marker="x", ls="", mew=2, label="abort"))
    if not few:
        handles.insert(0, plt.Line2D([], [], color="0.5", label=f"{len(series)} operations, one line each"))
    ax.legend(handles=handles, fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    fig.suptitle(textwrap.fill(title, 90), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def conformance_bars(conformance: Sequence[float], statuses: Sequence[str], counts: Sequence[tuple[int, int]],
                     planned_steps: Sequence[int] | None) -> tuple[np.ndarray, list[str]]:
    """Bar heights (%) and labels of :func:`plot_conformance`.

    A completed flight's bar is its steps in cell over the steps checked. An aborted one was checked
    only until the abort, so 1/1 would read as a perfect flight: its bar is the steps in cell over
    the steps of its whole plan (when ``planned_steps`` are given), labelled so.

    >>> h, labels = conformance_bars([1.0, 1.0], ["completed", "aborted"], [(9, 9), (1, 1)], [9, 20])
    >>> h.tolist(), labels
    ([100.0, 5.0], ['9/9\\nsteps', '1/20\\nof plan'])
    """
    heights, labels = [], []
    for k, (share, status, (inside, total)) in enumerate(zip(conformance, statuses, counts)):
        whole = planned_steps[k] if planned_steps is not None else 0
        if status == "aborted" and whole:
            heights.append(100.0 * inside / whole)
            labels.append(f"{inside}/{whole}\nof plan")
        else:
            heights.append(100.0 * share)
            labels.append(f"{inside}/{total}\nsteps")
    return np.asarray(heights, dtype=np.float64), labels


def plot_conformance(path: Path, op_ids: Sequence[str], conformance: Sequence[float], statuses: Sequence[str], *,
                     title: str, counts: Sequence[tuple[int, int]] | None = None,
                     planned_steps: Sequence[int] | None = None) -> Path:
    """Per-operation conformance (share of plan steps in the reserved cell), bars coloured by status.

    ``counts`` optionally gives each bar's (steps in cell, steps checked), written on it (up to 20
    bars); with ``planned_steps`` (each plan's length) an aborted operation's bar is the share of its
    whole plan flown in its cells (:func:`conformance_bars`).
    """
    n = len(op_ids)
    fig, ax = plt.subplots(figsize=(min(max(6.0, 0.35 * n + 2.0), 16.0), 4.2))
    x = np.arange(n)
    counts = list(counts) if counts is not None else [(0, 0)] * n
    heights, labels = conformance_bars(conformance, statuses, counts, planned_steps)
    ax.bar(x, heights, color=[STATUS_COLORS.get(s, "C0") for s in statuses], width=0.8)
    if any(c != (0, 0) for c in counts) and n <= 20:
        for k, (label, height) in enumerate(zip(labels, heights)):
            ax.text(k, 2.0, label, ha="center", va="bottom", fontsize=7,
                    color="w" if height >= 15.0 else "k")  # white on the bar, black on an empty one
    step = max(1, int(np.ceil(n / 40)))
    ax.set_xticks(x[::step], [op_ids[k] for k in range(0, n, step)], rotation=90 if n > 12 else 0, fontsize=7)
    ax.set_xlim(-0.6, n - 0.4)
    ax.set_ylim(0, 118)  # head-room for the legend above the 100 % bars
    ax.set_xlabel("operation")
    ax.set_ylabel("steps in reserved cell (%)")
    ax.grid(axis="y", alpha=0.3)
    present = [s for s in STATUS_COLORS if s in statuses]
    names = {"aborted": "aborted (share of the whole plan)"} if planned_steps is not None else {}
    ax.legend(handles=[Patch(color=STATUS_COLORS[s], label=names.get(s, s)) for s in present], fontsize=8,
              loc="upper right", ncol=len(present))
    fig.suptitle(textwrap.fill(title, int(12 * fig.get_figwidth())), fontsize=10)  # ~12 chars/inch
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
