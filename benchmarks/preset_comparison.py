"""The default preset against the paper's: the same comparison run under both, side by side.

Pairs the finished traction runs of two result folders by run folder (``<scene>_h<h>``),
checks that each pair differs only in what a preset sets (``loading.steps``, the macro
``snes_rtol``, growth's network ``stress_rtol`` and the mesh's ``geometry.layout``:
schema.PRESET_FIELDS; same physics, element sizes, library, otherwise the same network
solver), and prints per model
and thickness the FA displacement ū_FA, the FA σ1 (nodal mean), Δα over the top block
and the |u| ≥ 0.9 µm depth under both presets with the default's relative error, and
the wall times; writes the table as JSON.  The runs themselves come from ``compare``:

    NUMBA_NUM_THREADS=1 .venv/bin/mpirun -n 2 .venv/bin/fenicsfiber compare \\
        demos/continuum_sweep.toml demos/delaunay_traction.toml demos/growth_traction.toml \\
        --set preset=paper --set output.directory=results/paper          # hours
    NUMBA_NUM_THREADS=1 .venv/bin/mpirun -n 2 .venv/bin/fenicsfiber compare \\
        demos/continuum_sweep.toml demos/delaunay_traction.toml demos/growth_traction.toml \\
        --set output.directory=results/default
    .venv/bin/python benchmarks/preset_comparison.py results/paper results/default

A run present under one preset only is listed with its numbers and no error.
"""

from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path

from fenicsfiber.io.tables import format_table
from fenicsfiber.scenes.schema import PRESET_FIELDS
from traction_metrics import METRICS, relative_difference

REPO = Path(__file__).resolve().parents[1]


def finished_runs(folder: Path) -> dict[str, dict]:
    """run folder name -> metrics.json of every finished traction run under ``folder``."""
    runs = {}
    for path in sorted(folder.glob("*_h*/metrics.json")):
        metrics = json.loads(path.read_text())
        if metrics.get("converged"):
            runs[path.parent.name] = metrics
    return runs


def preset_free(metrics: dict) -> dict:
    """The resolved scene without what a preset decides."""
    scene = copy.deepcopy(metrics["scene_resolved"])
    for path in PRESET_FIELDS:
        *parents, leaf = path.split(".")
        table = scene
        for key in parents:  # a continuum scene's network section is None
            table = table.get(key) or {}
        table.pop(leaf, None)
    scene.pop("name", None)
    return scene


def pair(paper: dict | None, default: dict | None) -> dict:
    either = paper or default
    row = {"scene": either["scene"], "model": either["model"],
           "thickness_um": either["scene_resolved"]["geometry"]["thickness"]}
    for label, run in (("paper", paper), ("default", default)):
        row[f"steps_{label}"] = None if run is None else run["scene_resolved"]["loading"]["steps"]
        row[f"wall_s_{label}"] = None if run is None else run["wall_time_s"]
        for short, key in METRICS.items():
            row[f"{short}_{label}"] = None if run is None else run.get(key)
    for short in METRICS:
        row[f"{short}_error"] = relative_difference(row[f"{short}_default"], row[f"{short}_paper"])
    return row


def compare(paper_folder: Path, default_folder: Path) -> list[dict]:
    paper, default = finished_runs(paper_folder), finished_runs(default_folder)
    rows = []
    for name in sorted(set(paper) | set(default), key=lambda n: (n.rsplit("_h", 1)[0], float(n.rsplit("_h", 1)[1]))):
        a, b = paper.get(name), default.get(name)
        if a is not None and b is not None and preset_free(a) != preset_free(b):
            raise SystemExit(f"{name}: the two runs differ in more than the preset's numbers "
                             f"(physics, mesh, library or network solver): not comparable")
        rows.append(pair(a, b))
    return rows


def show(value, form):
    return "-" if value is None else format(value, form)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paper", type=Path, help="output.directory of the paper-preset comparison")
    parser.add_argument("default", type=Path, help="output.directory of the default-preset comparison")
    parser.add_argument("--output", type=Path, default=REPO / "benchmarks" / "preset_comparison.json")
    args = parser.parse_args()
    rows = compare(args.paper, args.default)
    table = [[r["scene"], f"{r['thickness_um']:g}", f"{show(r['steps_paper'], 'g')} / {show(r['steps_default'], 'g')}",
              show(r["u_FA_paper"], ".4f"), show(r["u_FA_default"], ".4f"), show(r["u_FA_error"], ".1e"),
              show(r["s1_FA_paper"], ".1f"), show(r["s1_FA_default"], ".1f"), show(r["s1_FA_error"], ".1e"),
              show(r["d_alpha_error"], ".1e"), show(r["depth_error"], ".1e"),
              show(r["wall_s_paper"], ".0f"), show(r["wall_s_default"], ".0f")] for r in rows]
    print(format_table(["scene", "h um", "steps", "u_FA paper", "u_FA default", "err", "s1_FA paper Pa",
                        "s1_FA default Pa", "err", "err d_alpha", "err depth", "wall s paper", "wall s default"],
                       table))
    both = [r for r in rows if r["wall_s_paper"] is not None and r["wall_s_default"] is not None]
    totals = {label: sum(r[f"wall_s_{label}"] for r in rows if r[f"wall_s_{label}"] is not None)
              for label in ("paper", "default")}
    print(f"solve wall time, all runs: paper {totals['paper'] / 60:.1f} min, default {totals['default'] / 60:.1f} min; "
          f"runs under both: {sum(r['wall_s_paper'] for r in both) / 60:.1f} → "
          f"{sum(r['wall_s_default'] for r in both) / 60:.1f} min")
    args.output.write_text(json.dumps({"rows": rows, "wall_s_total": totals}, indent=1) + "\n")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
