"""The report's figures (matplotlib, PNG), in the paper's numbering: shear fits (Fig. 2),
stress and displacement maps (Figs 3–4), top-surface profiles (Fig. 5), α and Δα maps
(Fig. 7), the networks at locations A and B (Figs 8–9) and, on request, their movies.

Maps are drawn on the undeformed x–y section of the gel (the model has one element
through its width), one colour scale per figure, the FA marked on the top surface.
Inputs are what the runs saved (``fenicsfiber.analysis.maps``); nothing is recomputed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fenicsfiber.analysis.maps import face_quads
from fenicsfiber.io.pictures import _pyplot

#: The part of the gel the maps show: x from 0 to 30 µm, the top 15 µm at most.
MAP_X, MAP_DEPTH = 30.0, 15.0


def map_values(maps: dict, field: str) -> np.ndarray:
    """A cell field of a saved map: ``u`` (cell mean of the corners' |u|, µm) or a saved key."""
    if field == "u":
        return np.linalg.norm(maps["corner_u"], axis=2).mean(axis=1)
    return maps[field]


def map_grid(panels: dict, field: str, label: str, path: Path, fa_band: tuple[float, float],
             cmap: str = "viridis", symmetric: bool = False) -> None:
    """Rows × columns of maps: ``panels`` maps (row label, thickness) → saved maps."""
    plt = _pyplot()
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import Normalize

    rows = list(dict.fromkeys(r for r, _ in panels))
    cols = sorted({h for _, h in panels})
    values = {key: map_values(m, field) for key, m in panels.items()}
    every = np.concatenate(list(values.values()))
    lo, hi = np.percentile(every, [1, 99])  # point loads: a few cells would set the scale
    if symmetric:  # centred on zero (Δα)
        hi = max(abs(lo), abs(hi))
    norm = Normalize(vmin=-hi if symmetric else min(lo, 0.0), vmax=hi)
    fig, axes = plt.subplots(len(rows), len(cols), figsize=(4.2 * len(cols), 2.2 * len(rows) + 0.6),
                             squeeze=False, constrained_layout=True)
    for i, row in enumerate(rows):
        for j, h in enumerate(cols):
            ax = axes[i][j]
            ax.set_xlim(0, MAP_X)
            ax.set_ylim(h - min(h, MAP_DEPTH), h)
            ax.set_aspect("equal")
            if (row, h) not in panels:
                ax.set_axis_off()
                continue
            # the x–y face of each hexahedron: the mesh has one element through the width
            quads = face_quads(panels[row, h]["corners"], (0, 1))
            ax.add_collection(PolyCollection(quads, array=values[row, h], cmap=cmap, norm=norm, edgecolors="none"))
            ax.plot(fa_band, [h, h], color="tab:orange", lw=5, solid_capstyle="butt", clip_on=False)
            ax.set_title(f"{row}, h = {h:g} µm", fontsize=9)
            ax.tick_params(labelsize=7)
    mappable = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(mappable, ax=axes, shrink=0.8, label=label)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def profiles_figure(profiles: dict, fa_band: tuple[float, float], path: Path) -> None:
    """Fig. 5: per thickness, the top-surface |u| of every model. ``profiles`` maps
    thickness → {model: (x, |u|)}."""
    plt = _pyplot()
    hs = sorted(profiles)
    fig, axes = plt.subplots(1, len(hs), figsize=(4 * len(hs), 3.2), squeeze=False, constrained_layout=True)
    for ax, h in zip(axes[0], hs):
        for model, (x, u) in profiles[h].items():
            ax.plot(x, u, label=model)
        ax.axvspan(*fa_band, color="tab:orange", alpha=0.15, label="FA")
        ax.set_xlim(0, 75)
        ax.set_title(f"h = {h:g} µm", fontsize=9)
        ax.set_xlabel("x (µm)")
        ax.set_ylabel("top-surface |u| (µm)")
        ax.legend(fontsize=7)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fiber_segments(nodes: np.ndarray, fibers: np.ndarray) -> np.ndarray:
    return np.stack([nodes[fibers[:, 0], :2], nodes[fibers[:, 1], :2]], axis=1)


def network_figure(views: dict, path: Path, title: str) -> None:
    """Figs 8–9: each location's network undeformed and at the last step, projected on
    x–y, fibers coloured by force (nN). ``views`` maps location → (reference, final,
    fibers, forces)."""
    plt = _pyplot()
    from matplotlib.collections import LineCollection
    from matplotlib.colors import TwoSlopeNorm

    peak = max(float(np.abs(v[3]).max()) for v in views.values()) or 1.0
    norm = TwoSlopeNorm(vcenter=0.0, vmin=-peak, vmax=peak)
    extent = 1.05 * max(float(np.abs(v[i][:, :2]).max()) for v in views.values() for i in (0, 1))
    fig, axes = plt.subplots(len(views), 2, figsize=(7, 3.4 * len(views)), squeeze=False, constrained_layout=True)
    for row, (name, (reference, final, fibers, forces)) in zip(axes, views.items()):
        for ax, nodes, colour, stage in ((row[0], reference, None, "undeformed"), (row[1], final, forces, "last step")):
            segments = fiber_segments(nodes, fibers)
            lines = LineCollection(segments, linewidths=0.8, cmap="coolwarm", norm=norm) if colour is not None \
                else LineCollection(segments, linewidths=0.8, colors="0.4")
            if colour is not None:
                lines.set_array(colour)
            ax.add_collection(lines)
            ax.set_xlim(-extent, extent)
            ax.set_ylim(-extent, extent)
            ax.set_aspect("equal")
            ax.set_title(f"network {name}, {stage}", fontsize=9)
            ax.tick_params(labelsize=7)
    fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap="coolwarm"), ax=axes, shrink=0.7, label="fiber force (nN)")
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def network_movie(frames: np.ndarray, loads: np.ndarray, fibers: np.ndarray, forces: list[np.ndarray],
                  path: Path, title: str) -> None:
    """An animated GIF of one network over the load steps (the paper's movies S7–S10)."""
    plt = _pyplot()
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.collections import LineCollection
    from matplotlib.colors import TwoSlopeNorm

    peak = max(float(np.abs(f).max()) for f in forces) or 1.0
    extent = 1.05 * float(np.abs(frames[:, :, :2]).max())
    fig, ax = plt.subplots(figsize=(4, 4))
    lines = LineCollection(fiber_segments(frames[0], fibers), linewidths=0.8, cmap="coolwarm",
                           norm=TwoSlopeNorm(vcenter=0.0, vmin=-peak, vmax=peak))
    ax.add_collection(lines)
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_aspect("equal")

    def draw(i):
        lines.set_segments(fiber_segments(frames[i], fibers))
        lines.set_array(forces[i])
        ax.set_title(f"{title}: load {loads[i]:.2f}", fontsize=9)
        return (lines,)

    FuncAnimation(fig, draw, frames=len(frames), blit=False).save(path, writer=PillowWriter(fps=8))
    plt.close(fig)
