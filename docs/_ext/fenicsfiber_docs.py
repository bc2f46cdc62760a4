"""The manual's own directives.

- ``scene-reference``: the table of every scene key, from ``fenicsfiber.scenes.reference``
  (the schema itself), one table per TOML section.
- ``demo-run``: runs a demo scene with the project's CLI when the manual is built and
  shows its numbers, so a demo page cannot go stale.  Runs go to ``_build/demo-runs``;
  a rebuild reuses a finished run only where its fingerprint (physics and code) still
  matches, as ``sweep`` and ``run --resume`` do.  A run that fails fails the build.

    ```{demo-run} demos/continuum_sweep.toml
    :command: sweep
    :columns: thickness_um fa_displacement_mean_um effective_stiffness_kPa
    :set: loading.steps=5
    ```
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from docutils import nodes
from docutils.parsers.rst import directives
from sphinx.errors import ExtensionError
from sphinx.util.docutils import SphinxDirective

REPO = Path(__file__).resolve().parents[2]


def _table(headers: list[str], rows: list[list[str]]) -> nodes.table:
    table = nodes.table()
    group = nodes.tgroup(cols=len(headers))
    table += group
    group.extend(nodes.colspec(colwidth=1) for _ in headers)
    head, body = nodes.thead(), nodes.tbody()
    for parent, cells in [(head, headers)] + [(body, r) for r in rows]:
        row = nodes.row()
        for text in cells:
            entry = nodes.entry()
            entry += nodes.paragraph(text=text)
            row += entry
        parent += row
    group += head
    group += body
    return table


def _number(value) -> str:
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


class SceneReference(SphinxDirective):
    """Every scene key, one table per section."""

    def run(self):
        from fenicsfiber.scenes.reference import scene_keys, section_of

        out, sections = [], {}
        for key in scene_keys():
            sections.setdefault(section_of(key.key), []).append(key)
        for section, keys in sections.items():
            title = f"[{section}]" if section else "top level"
            out.append(nodes.rubric(text=title))
            out.append(_table(["key", "type", "default", "allowed", "applies to", "meaning"],
                              [[k.key, k.type, k.default, k.allowed, k.where, k.meaning] for k in keys]))
        return out


class DemoRun(SphinxDirective):
    """Run a demo scene and show the numbers it gives."""

    required_arguments = 1
    option_spec = {"command": directives.unchanged, "columns": directives.unchanged,
                   "set": directives.unchanged, "ranks": directives.positive_int}

    def run(self):
        from fenicsfiber.cli import parse_overrides

        demo_pages(self.env).add(self.env.docname)
        from fenicsfiber.io.run_folder import folder_name
        from fenicsfiber.scenes import load_scene

        scene_path = REPO / self.arguments[0]
        command = self.options.get("command", "run")
        outdir = Path(self.env.app.outdir).parent / "demo-runs"
        shown_dir = os.path.relpath(outdir, REPO)  # the runs go there from the repository's root
        overrides = ["output.pictures=false", "output.xdmf=false", f"output.directory='{shown_dir}'",
                     *self.options.get("set", "").split()]
        argv = [sys.executable, "-m", "fenicsfiber", command, self.arguments[0], "--quiet"]
        if command == "run":
            argv.append("--resume")  # a finished run of this physics and code is reused
        for item in overrides:
            argv += ["--set", item]
        ranks = self.options.get("ranks", 1)
        if ranks > 1:
            argv = [str(Path(sys.executable).parent / "mpirun"), "-n", str(ranks), *argv]
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        done = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, env=env)
        if done.returncode != 0:
            raise ExtensionError(f"demo-run {self.arguments[0]} ({command}) failed with exit {done.returncode}:\n"
                                 f"{done.stderr[-3000:]}")
        scene = load_scene(scene_path, {**parse_overrides(overrides), "output.directory": str(outdir)})
        columns = self.options.get("columns", "").split()
        shown = " ".join(argv[argv.index("-m") + 2:])
        prefix = f"mpirun -n {ranks} " if ranks > 1 else ""
        intro = nodes.paragraph()
        intro += nodes.Text("Made by running ")
        intro += nodes.literal(text=f"{prefix}fenicsfiber {shown}")
        intro += nodes.Text(" from the repository's root when this page was built:")
        if command == "sweep":
            rows = json.loads((outdir / f"{scene.name}_sweep" / "sweep.json").read_text())["runs"]
        elif hasattr(scene.loading, "max_shear_strain"):
            curve = json.loads((outdir / folder_name(scene.name) / "shear_curve.json").read_text())
            rows = [{"shear_strain": g, "shear_stress_Pa": t} for g, t in zip(curve["shear_strain"],
                                                                                curve["shear_stress_Pa"])]
        else:
            rows = [json.loads((outdir / folder_name(scene.name, scene.geometry.thickness) / "metrics.json")
                               .read_text())]
        missing = [c for c in columns if c not in rows[0]]
        if missing:
            raise ExtensionError(f"demo-run {self.arguments[0]}: no column(s) {missing} in its results")
        return [intro, _table(columns, [[_number(r[c]) for c in columns] for r in rows])]


def demo_pages(env) -> set:
    """The pages that run demos (read again at every build: the code may have changed)."""
    if not hasattr(env, "fenicsfiber_demo_pages"):
        env.fenicsfiber_demo_pages = set()
    return env.fenicsfiber_demo_pages


def _outdated(app, env, added, changed, removed):
    return sorted(demo_pages(env) | {"reference/scene"})


def setup(app):
    app.add_directive("scene-reference", SceneReference)
    app.add_directive("demo-run", DemoRun)
    app.connect("env-get-outdated", _outdated)
    return {"parallel_read_safe": False, "version": "1"}
