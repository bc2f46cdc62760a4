"""The manual (docs/, built by `make docs`): the scene reference is the schema's, the
README stays a README, and every page or file the code and the pages name exists."""

import dataclasses
import re

from conftest import RANK_FREE, REPO

from fenicsfiber.scenes import load_scene, reference

pytestmark = RANK_FREE


def _schema_keys(scene_file, **overrides) -> set[str]:
    """The dotted keys of a resolved scene's sections, read off the scene object itself
    (not the reference's sources): what the parser actually builds."""
    scene = load_scene(REPO / "demos" / scene_file, overrides)
    keys = {"name", "model", "preset"}
    for section, value in (("geometry", scene.geometry), ("loading", scene.loading), ("output", scene.outputs),
                           ("fibers", scene.fibers), ("material", scene.material), ("cell", scene.cell)):
        if value is not None:
            # a field the scene records itself (an input file's digest) is no key to write
            keys |= {f"{section}.{f.name}" for f in dataclasses.fields(value) if not f.metadata.get("recorded")}
    keys |= {f"solver.{name}" for name in scene.solver}
    if scene.network is not None:
        spec = scene.network
        keys |= {f"network.{f.name}" for f in dataclasses.fields(spec) if f.name not in ("solver", "generator")}
        keys |= {f"network.solver.{name}" for name in spec.solver} | {f"network.generator.{n}" for n in spec.generator}
    if scene.microscale is not None:
        keys |= {"microscale.model", "microscale.parameters", "microscale.boundary_term"}
    return keys


def test_the_scene_reference_lists_every_key_the_schema_takes_once_and_documents_it():
    listed = reference.scene_keys()
    pairs = [(k.key, k.where) for k in listed]
    assert len(pairs) == len(set(pairs))  # each key once per model or loading it applies to
    names = {k.key for k in listed}
    built = set()
    for scene in ("continuum_sweep.toml", "yeoh_shear.toml", "delaunay_traction.toml", "growth_traction.toml",
                  "plugin_traction.toml", "delaunay_shear.toml", "set_point_sweep.toml", "cell_continuum.toml"):
        built |= _schema_keys(scene)
    built |= {"sweep.thickness", "material.type", "loading.type"}
    assert built <= names, built - names
    # every key has its meaning and range, and no entry documents a key that is gone
    assert [k.key for k in listed if k.meaning == "(undocumented)"] == []
    assert set(reference.KEY_DOCS) == names


def test_the_scene_reference_shows_the_presets_and_the_requirements():
    keys = {(k.key, k.where): k for k in reference.scene_keys()}
    steps = keys["loading.steps", "focal_adhesion"].default
    assert "default preset: continuum 5" in steps and "paper preset: continuum 55" in steps
    assert keys["loading.steps", "simple_shear"].default == "10"  # no preset for shear scenes
    assert keys["fibers.EfAf", "growth, delaunay"].default == reference.REQUIRED
    assert keys["material.C10", "yeoh"].default.startswith(reference.REQUIRED)
    assert "paper preset: delaunay true" in keys["network.boundary_term", "growth, delaunay"].default


def test_the_readme_is_a_readme():
    text = (REPO / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    assert not re.search(r"\b[0-9a-f]{7,40}\b", text)  # no commit hashes
    assert not re.search(r"issue \d+|#\d+\b|traced 20\d\d", text, re.IGNORECASE)


def test_every_docs_file_named_exists():
    sources = [*(REPO / "fenicsfiber").rglob("*.py"), *(REPO / "benchmarks").glob("*.py"), *(REPO / "tests").glob("*.py"),
               *(p for p in (REPO / "docs").rglob("*.md") if "_build" not in p.parts), REPO / "README.md"]
    named = set()
    for path in sources:
        named |= set(re.findall(r"docs/[\w/.-]+\.md", path.read_text(errors="ignore")))
    missing = sorted(n for n in named if not (REPO / n).is_file())
    assert named and missing == []
