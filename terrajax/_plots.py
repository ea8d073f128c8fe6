"""Figures for the command-line application (matplotlib, headless)."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["fig5", "traversability_map"]


def fig5(result, path: Path, *, title: str = "", data=None) -> None:
    """Paper Fig. 5: drawbar pull, side force, resistance torque vs slip per slip angle.

    Args:
        result: a `terrajax.Sweep` with a single load (and no slope axis).
        path: PNG path.
        title: figure title.
        data: optional measured points, a dict with slip, slip_angle (rad),
            drawbar_pull, side_force arrays; drawn as markers per angle.
    """
    slips = result.coords["slip"]
    angles = result.coords["slip_angle"]
    panels = [("drawbar_pull", "(a) drawbar pull $F_x$ [N]"),
              ("side_force", "(b) side force $F_y$ [N]"),
              ("torque", "(c) resistance torque $T_R$ [N m]")]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6), constrained_layout=True)
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(angles)))
    for ax, (name, label) in zip(axes, panels):
        values = np.asarray(getattr(result, name))[0]
        for k, (beta, col) in enumerate(zip(angles, colors)):
            ax.plot(slips, values[:, k], color=col, label=f"{math.degrees(beta):.0f}°")
            if data is not None and name in data:
                sel = np.abs(data["slip_angle"] - beta) < math.radians(2.5)
                ax.plot(data["slip"][sel], data[name][sel], "o", color=col, ms=4, mfc="none")
        ax.set_xlabel("slip ratio s [-]")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    axes[0].legend(title="slip angle β", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def traversability_map(result, path: Path, *, title: str = "") -> None:
    """Binding criterion per (slope, heading) cell of a `terrajax.TraversabilityMap`.

    Args:
        result: `TraversabilityMap` (slopes x headings, rad).
        path: PNG path.
        title: figure title.
    """
    from matplotlib.colors import BoundaryNorm, ListedColormap

    from ._limits import LIMITS

    code = np.asarray(result.limit_code)
    # Colour order follows LIMITS: mobility, trafficability, tipover, none.
    cmap = ListedColormap(["tab:orange", "tab:red", "tab:purple", "tab:green"])
    norm = BoundaryNorm(np.arange(-0.5, len(LIMITS)), cmap.N)
    fig, ax = plt.subplots(figsize=(8, 5), constrained_layout=True)
    heads = np.degrees(result.headings)
    slopes = np.degrees(result.slopes)
    mesh = ax.pcolormesh(heads, slopes, code, cmap=cmap, norm=norm, shading="nearest")
    cbar = fig.colorbar(mesh, ax=ax, ticks=range(len(LIMITS)))
    cbar.ax.set_yticklabels(["mobility", "trafficability", "tip-over", "traversable"])
    ax.plot(heads, np.degrees(result.max_slope_per_heading()), "k-", lw=1, label="max slope")
    ax.set_xlabel("heading from uphill ψ [deg]")
    ax.set_ylabel("slope α [deg]")
    ax.legend(loc="upper right", fontsize=8)
    if title:
        ax.set_title(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
