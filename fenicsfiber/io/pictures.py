"""PNG pictures made off-screen (no X server): pyvista for fields, matplotlib for curves."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def _pyvista():
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista

    pyvista.OFF_SCREEN = True
    return pyvista


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def displacement_picture(u, path: Path, title: str, bounds=None) -> None:
    """|u| (µm) on the deformed gel, seen along z: the paper's gel from the front (Fig. 4
    analogue), a whole cell's block from above.  ``bounds`` (x0, x1, y0, y1, z0, z1, µm)
    crops the picture to that box of the undeformed gel.

    Collective: every rank takes part in gathering the mesh; rank 0 draws."""
    from dolfinx import plot

    comm = u.function_space.mesh.comm
    cells, types, x = plot.vtk_mesh(u.function_space)
    owned_cells = u.function_space.mesh.topology.index_map(3).size_local
    n_dofs = u.function_space.dofmap.index_map.size_local + u.function_space.dofmap.index_map.num_ghosts
    values = u.x.array.reshape(-1, 3)[:n_dofs]
    cells = cells.reshape(-1, 9)[:owned_cells]
    pieces = comm.gather((cells, x, values), root=0)
    if comm.rank != 0:
        return
    pv = _pyvista()
    grids = []
    for c, xx, vv in pieces:
        grid = pv.UnstructuredGrid(c.ravel(), np.full(len(c), types[0]), xx)
        grid.point_data["u"] = vv
        grids.append(grid)
    grid = grids[0].merge(grids[1:]) if len(grids) > 1 else grids[0]
    grid.point_data["displacement magnitude (µm)"] = np.linalg.norm(grid.point_data["u"], axis=1)
    if bounds is not None:
        grid = grid.clip_box(list(bounds), invert=False)
    warped = grid.warp_by_vector("u", factor=1.0)
    plotter = pv.Plotter(off_screen=True, window_size=(1400, 700))
    bar = {"title": "displacement magnitude (µm)"}
    if bounds is not None:  # a square crop: the bar beside it, not across the cell at its edge
        bar.update({"vertical": True, "position_x": 0.82, "position_y": 0.1})
    plotter.add_mesh(warped, scalars="displacement magnitude (µm)", cmap="viridis", show_edges=True, edge_color="gray",
                     line_width=0.3, scalar_bar_args=bar)
    plotter.add_text(title, font_size=12)
    plotter.view_xy()
    plotter.camera.zoom(1.4)
    path.parent.mkdir(parents=True, exist_ok=True)
    plotter.screenshot(str(path))
    plotter.close()


def profile_picture(curves: dict, fa_band: tuple[float, float], path: Path, title: str) -> None:
    """Top-surface |u| along x (paper Fig. 5 analogue); ``curves`` label -> (x, |u|)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.axvspan(*fa_band, color="0.85", label="focal adhesion")
    for label, (x, umag) in curves.items():
        ax.plot(x, umag, marker=".", label=label)
    _finish(fig, ax, path, "x (µm)", "|u| on top surface (µm)", title)


def curve_picture(series: dict, path: Path, xlabel: str, ylabel: str, title: str, markers=None) -> None:
    """Line plot of ``series`` label -> (x, y); ``markers`` label -> (x, y) drawn as points."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, (x, y) in series.items():
        ax.plot(x, y, label=label)
    for label, (x, y) in (markers or {}).items():
        ax.plot(x, y, "ko", label=label)
    _finish(fig, ax, path, xlabel, ylabel, title)


def stiffness_picture(curves: dict, paper_ratios: dict, path: Path) -> None:
    """Paper Fig. 6 analogue: K_eff (kPa) and K_eff/K_eff(first h) against thickness for
    ``curves`` label -> (h, K), with ``paper_ratios`` label -> (h, ratio) or None as
    open squares in the curve's colour."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for label, (h, k) in curves.items():
        k = np.asarray(k, float)
        line, = axes[0].plot(h, k, "o-", label=label)
        axes[1].plot(h, k / k[0], "o-", color=line.get_color(), label=label)
        if paper_ratios.get(label):
            axes[1].plot(*paper_ratios[label], "s", mfc="none", color=line.get_color(), label=f"{label}: paper")
    for ax, ylabel in zip(axes, ("K_eff (kPa)", "K_eff / K_eff(first h)")):
        ax.set_xscale("log")
        ax.set_xlabel("gel thickness h (µm)")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=8)
    fig.suptitle("effective stiffness against gel thickness (paper Fig. 6 analogue)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def section_picture(quads: np.ndarray, panels: dict, path: Path, title: str, window) -> None:
    """Maps on a vertical section, one panel per ``panels`` label -> (values per quad,
    colour map, centred on zero?): ``quads`` (n, 4, 2) of (x, z) µm, drawn within
    ``window`` (x0, x1, z0, z1); each panel's scale spans its 1st–99th percentile (the
    point loads' few elements would set it otherwise)."""
    plt = _pyplot()
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import Normalize

    x0, x1, z0, z1 = window
    inside = (quads[:, :, 0].max(axis=1) > x0) & (quads[:, :, 0].min(axis=1) < x1) & (quads[:, :, 1].max(axis=1) > z0)
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 1.2 + 2.4 * len(panels)), squeeze=False,
                             constrained_layout=True)
    for ax, (label, (values, cmap, centred)) in zip(axes[:, 0], panels.items()):
        lo, hi = np.percentile(values[inside], [1, 99]) if inside.any() else (0.0, 1.0)
        if centred:
            lo, hi = -max(abs(lo), abs(hi)), max(abs(lo), abs(hi))
        norm = Normalize(vmin=lo, vmax=hi if hi > lo else lo + 1e-12)
        ax.add_collection(PolyCollection(quads[inside], array=values[inside], cmap=cmap, norm=norm,
                                         edgecolors="none"))
        ax.set_xlim(x0, x1)
        ax.set_ylim(z0, z1)
        ax.set_aspect("equal")
        ax.set_xlabel("x (µm)")
        ax.set_ylabel("z (µm)")
        fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, shrink=0.9, label=label)
    fig.suptitle(title, fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _finish(fig, ax, path: Path, xlabel: str, ylabel: str, title: str) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    _pyplot().close(fig)
