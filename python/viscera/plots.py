# SPDX-License-Identifier: GPL-3.0-or-later
"""Figures of the studies (matplotlib with the Agg backend: PNG files, no display needed).

- ``plot_trace_panels``: panels of traces z(t), laid out like the paper's Figs. 2 and 3;
- ``plot_block_panels``: 3-d views of a body's boundary at rest and deformed, like its Fig. 1.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


@dataclass
class Trace:
    """One curve: ``values`` (#K,) against ``times`` (#K,) [s], with its legend label."""

    label: str
    times: np.ndarray
    values: np.ndarray


@dataclass
class TracePanel:
    """One panel of traces, titled."""

    title: str
    traces: list[Trace]


@dataclass
class BlockView:
    """One 3-d view of a body: ``positions`` (#V,3) [m] drawn over ``faces`` (#F,3), coloured by
    ``colour`` (#V,) per vertex (averaged per face), or plain grey when ``colour`` is None."""

    title: str
    positions: np.ndarray
    faces: np.ndarray
    colour: np.ndarray | None = None


def plot_trace_panels(path: str | Path, panels: list[TracePanel], *, ylabel: str, suptitle: str,
                      columns: int = 3, yscale: float = 1.0) -> Path:
    """Writes a PNG of ``panels`` in a grid of ``columns``, one shared y axis; values are multiplied
    by ``yscale`` for display (for instance 1e3 to draw metres as millimetres). Returns the path."""
    path = Path(path)
    rows = -(-len(panels) // columns)
    columns = min(columns, len(panels))
    fig, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 3.3 * rows), sharex=True,
                             sharey=True, squeeze=False)
    for index, ax in enumerate(axes.flat):
        if index >= len(panels):
            ax.set_visible(False)
            continue
        panel = panels[index]
        for trace in panel.traces:
            ax.plot(trace.times, np.asarray(trace.values) * yscale, label=trace.label, linewidth=1.0)
        ax.set_title(f"({chr(ord('a') + index)}) {panel.title}", fontsize=10)
        ax.grid(True, linewidth=0.3)
        if index % columns == 0:
            ax.set_ylabel(ylabel)
        if index // columns == rows - 1 or index + columns >= len(panels):
            ax.set_xlabel("time [s]")
            ax.xaxis.set_tick_params(labelbottom=True)
    # one legend for all panels: the labels (meshes) are the same in each
    handles, labels = axes.flat[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 7), fontsize=8,
                   frameon=False)
    fig.suptitle(suptitle, fontsize=11)
    fig.tight_layout(rect=(0, 0.07, 1, 0.95))
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_block_panels(path: str | Path, views: list[BlockView], *, suptitle: str,
                      colour_label: str = "", colour_scale: float = 1.0) -> Path:
    """Writes a PNG of 3-d surface views side by side, one shared colour scale (``colour`` values
    times ``colour_scale``, labelled ``colour_label``). Returns the path."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    path = Path(path)
    coloured = [v.colour for v in views if v.colour is not None]
    vmax = max((float(np.max(c)) * colour_scale for c in coloured), default=1.0) or 1.0
    norm = matplotlib.colors.Normalize(vmin=0.0, vmax=vmax)
    cmap = matplotlib.colormaps["viridis"]
    lo = np.min([v.positions.min(axis=0) for v in views], axis=0)
    hi = np.max([v.positions.max(axis=0) for v in views], axis=0)

    fig = plt.figure(figsize=(3.2 * len(views) + 1.0, 3.4))
    for index, view in enumerate(views):
        ax = fig.add_subplot(1, len(views), index + 1, projection="3d")
        ax.set_position((index / len(views) * 0.9, 0.0, 0.9 / len(views), 0.85))
        triangles = np.asarray(view.positions)[np.asarray(view.faces)]
        if view.colour is None:
            facecolors = (0.8, 0.8, 0.8, 1.0)
        else:
            facecolors = cmap(norm(np.asarray(view.colour)[np.asarray(view.faces)].mean(axis=1) * colour_scale))
        ax.add_collection3d(Poly3DCollection(triangles, facecolors=facecolors, edgecolors="k",
                                             linewidths=0.15))
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect(hi - lo)
        ax.view_init(elev=18, azim=-60)
        ax.set_axis_off()
        ax.set_title(f"({chr(ord('a') + index)}) {view.title}", fontsize=9)
    if coloured:
        mappable = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
        fig.colorbar(mappable, cax=fig.add_axes((0.92, 0.15, 0.015, 0.6)), label=colour_label)
    fig.suptitle(suptitle, fontsize=10)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path
