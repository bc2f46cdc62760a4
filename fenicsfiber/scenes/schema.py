"""Scene files (TOML) and their validation.  Units: µm, nN, kPa.

A scene is rejected, before anything is built or written, for unknown keys,
missing fields or out-of-range values; the message names the field and the range.
The physics has no silent defaults: ``REQUIRED`` lists the fields a scene must give
(every material parameter besides); the numerics and outputs have defaults.
"""

from __future__ import annotations

import copy
import dataclasses
import re
import tomllib
from pathlib import Path

from fenicsfiber import provenance
from fenicsfiber.errors import SceneError
from fenicsfiber.materials.continuum import continuum_material
from fenicsfiber.mesh.cell_gel import CellGelGeometry
from fenicsfiber.mesh.gel import GelGeometry
from fenicsfiber.problem.hyperelastic import check_locking, default_parameters
from fenicsfiber.scenes.cell_scene import CellLayout, adhesions_digest, resolved_geometry
from fenicsfiber.scenes.fiber_model import FIBER_MODELS, parse_fiber_sections
from fenicsfiber.scenes.loadings import (  # noqa: F401 - the loading classes, re-exported
    LOADINGS,
    TRACTION_LOADINGS,
    FeedbackLoading,
    FocalAdhesionLoading,
    SetPointLoading,
    SimpleShearLoading,
    check_against_geometry,
)
from fenicsfiber.scenes.microscale_model import parse_microscale_section
from fenicsfiber.validation import (
    require_bool,
    require_choice,
    require_int,
    require_positive,
)

MODELS = {"continuum", "growth", "delaunay", "microscale"}

#: Numerical settings a focal-adhesion (traction) scene may leave to a named preset, as
#: dotted path -> model -> value (a value the scene gives wins; a model a path does not
#: name keeps its component's own default): ``loading.steps``, the macro ``snes_rtol``
#: (× the load scale; where a preset gives none, the problem's own 1e-10), for growth,
#: the network ``stress_rtol`` (the paper names none: the paper preset keeps 1e-6, the
#: setting all earlier growth runs used), and the mesh's ``geometry.layout`` (the paper
#: preset keeps the tensor layout every earlier run used).  Shear scenes take none: their steps are the
#: curve's points, and the fits were made at the problem's tolerance (growth_shear.toml
#: gives its own stress_rtol).
#: "default" sits on the knee of benchmarks/fiber_error_vs_time.py; what it costs against
#: "paper" (the paper's 55 equal load steps, the tight macro tolerance; ``--set
#: preset=paper``) was measured for the continuum and Delaunay at the paper's thicknesses:
#: at most 3e-4 in ū_FA and σ1_FA (docs/studies/error_vs_run_time.md).
PRESETS = {
    # Each number is on the knee of its error against run time; the measurements behind
    # each (load steps, growth's stress_rtol and snes_rtol, the local layout, the network
    # starts) are in docs/studies/error_vs_run_time.md, "Why the presets hold these numbers".
    # A plug-in gets the continuum's numbers (a model with stress noise may need a looser
    # snes_rtol: its scene gives it). The boundary term: docs/studies/boundary_term.md.
    "default": {"loading.steps": {"continuum": 5, "delaunay": 5, "growth": 5, "microscale": 5},
                "solver.petsc_options.snes_rtol": {"continuum": 1e-4, "delaunay": 1e-4, "growth": 3e-3,
                                                   "microscale": 1e-4},
                "network.solver.stress_rtol": {"growth": 1e-4},
                "geometry.layout": {"continuum": "local", "delaunay": "local", "growth": "local",
                                    "microscale": "local"},
                "network.solver.start": {"delaunay": "second_iterate", "growth": "second_iterate"},
                # the paper's balance, div σ = Q: it moves ū_FA by up to 0.8 % (growth, 200 µm),
                # more than the rest of this preset's error, for 5-10 % more time
                "network.boundary_term": {"delaunay": True, "growth": True},
                "microscale.boundary_term": {"microscale": True}},
    # the paper's 55 equal steps and the problem's own 1e-10 (growth 1e-4, far above its
    # networks' stress noise), the tensor layout and committed starts of every earlier run
    "paper": {"loading.steps": {"continuum": 55, "delaunay": 55, "growth": 55, "microscale": 55},
              "solver.petsc_options.snes_rtol": {"growth": 1e-4},
              "network.solver.stress_rtol": {"growth": 1e-6},
              "geometry.layout": {"continuum": "tensor", "delaunay": "tensor", "growth": "tensor",
                                  "microscale": "tensor"},
              "network.solver.start": {"delaunay": "committed", "growth": "committed"},
              # the paper's system: its equation (5) with the boundary term (docs/model.md §3)
              "network.boundary_term": {"delaunay": True, "growth": True},
              "microscale.boundary_term": {"microscale": True}},
}
#: Where a preset's numbers land in a resolved scene (dotted paths): what two runs of one
#: scene under two presets may differ in (benchmarks/preset_comparison.py checks it).
PRESET_FIELDS = tuple(dict.fromkeys(field for numbers in PRESETS.values() for field in numbers))
#: Fields without a default, per section (with every parameter of the material type).
REQUIRED = {"geometry": {"focal_adhesion": ("thickness",), "set_point": ("thickness",), "feedback": ("thickness",),
                         "cell": ("thickness",), "simple_shear": ()},
            "loading": {"focal_adhesion": ("total_force",), "set_point": ("set_point", "target"),
                        "feedback": ("set_point", "target", "rate", "time_step", "duration"), "cell": (),
                        "simple_shear": ("max_shear_strain",)}}
#: Sections a preset never creates: required where they apply (``[microscale]``).
SECTIONS_NEVER_MADE = ("microscale",)
#: A scene's top-level keys: its values and its sections (tables).
TOP_LEVEL = ("name", "model", "preset", "geometry", "material", "loading", "solver", "output", "sweep", "fibers",
             "network", "microscale", "cell")
#: The [solver] keys (``_solver``) and their defaults (None: per model, or a table).
SOLVER_KEYS = {"volumetric_integration": None, "reject_saddles": True, "petsc_options": None}
#: A scene name is a folder name under output.directory: no path separators, no "..".
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


@dataclasses.dataclass(frozen=True)
class BlockGeometry:
    """Cube of side ``size`` µm with ``cells`` hexahedra per edge (simple-shear tests)."""

    size: float = 1.0
    cells: int = 2

    def __post_init__(self):
        require_positive("geometry.size", self.size)
        require_int("geometry.cells", self.cells)


@dataclasses.dataclass(frozen=True)
class Outputs:
    directory: str = "results"
    metrics: bool = True
    stress: bool = True
    xdmf: bool = True
    pictures: bool = True
    checkpoint_every: int = 5  # load steps between checkpoints of a traction run (0: none)

    def __post_init__(self):
        if not isinstance(self.directory, str) or not self.directory:
            raise SceneError(f"output.directory must be a non-empty path string, got {self.directory!r}")
        for name in ("metrics", "stress", "xdmf", "pictures"):
            require_bool(f"output.{name}", getattr(self, name))
        require_int("output.checkpoint_every", self.checkpoint_every, minimum=0)


@dataclasses.dataclass(frozen=True)
class Scene:
    name: str
    model: str
    geometry: GelGeometry | BlockGeometry
    material: object  # a continuum energy; for "microscale" the matrix term, or None
    loading: FocalAdhesionLoading | SetPointLoading | FeedbackLoading | SimpleShearLoading
    solver: dict
    outputs: Outputs
    sweep_thickness: tuple[float, ...] = ()
    fibers: object = None  # FiberParameters for growth/delaunay models
    network: object = None  # NetworkSpec for growth/delaunay models
    microscale: object = None  # MicroscaleSpec (the plug-in) for model = "microscale"
    cell: object = None  # CellLayout for loading.type = "cell"
    preset: str = "default"  # the PRESETS entry that filled in the numerics the scene left out

    @property
    def traction(self) -> bool:
        """A gel loaded through the focal adhesion (a force, a set point or feedback)."""
        return isinstance(self.geometry, GelGeometry)

    def with_thickness(self, thickness: float) -> "Scene":
        require_positive("sweep.thickness", thickness)
        return dataclasses.replace(
            self, geometry=dataclasses.replace(self.geometry, thickness=float(thickness))
        )

    @property
    def output_dir(self) -> Path:
        return Path(self.outputs.directory)

    def physics(self) -> dict:
        """Everything that decides a run's results (not its outputs), resolved (defaults
        spelled out) and normalised (1 and 1.0 alike), with the material's type."""
        physics = provenance.normalised(dataclasses.replace(self, outputs=None, sweep_thickness=()))
        # the preset is resolved into loading.steps and solver.petsc_options already: the same
        # numbers reached by another preset (or written out) are the same run
        physics.pop("outputs"), physics.pop("sweep_thickness"), physics.pop("preset")
        if physics["microscale"] is not None:  # the plug-in's bytes decide, not where the file lies
            physics["microscale"].pop("path")
        if physics["cell"] is not None:  # as for the plug-in: the adhesions file's bytes decide
            physics["cell"].pop("adhesions_file")
        physics["material_type"] = None if self.material is None else type(self.material).__name__
        return physics

    @property
    def fingerprint(self) -> str:
        """A hash of the resolved physics and the code version (package sources): a saved
        run is reused by ``fenicsfiber compare`` only when this matches."""
        return provenance.fingerprint(self.physics())


def _table(raw: dict, key: str, required: bool = True) -> dict:
    if key not in raw:
        if required:
            raise SceneError(f"missing section [{key}]")
        return {}
    if not isinstance(raw[key], dict):
        raise SceneError(f"{key} must be a table")
    return dict(raw[key])


def _build(section: str, cls, values: dict, required=()):
    allowed = {f.name for f in dataclasses.fields(cls)}
    unknown = set(values) - allowed
    if unknown:
        raise SceneError(f"{section}: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    missing = [name for name in required if name not in values]
    if missing:
        raise SceneError(f"missing field(s) {', '.join(f'{section}.{m}' for m in missing)} (no default: "
                         "physics is never guessed)")
    for field in dataclasses.fields(cls):
        if field.name in values and field.type in ("float",) and isinstance(values[field.name], int) \
                and not isinstance(values[field.name], bool):
            values[field.name] = float(values[field.name])
    try:
        return cls(**values)
    except TypeError as err:  # a value of the wrong type reached a comparison
        raise SceneError(f"{section}: {err}") from None


#: The volumetric rule of each model when the scene names none: the continuum as Abaqus
#: C3D8 selectively reduced; the fiber models' neo-Hookean matrix at all 2×2×2 points,
#: where the networks sit (as in the paper's FE² elements), and a plug-in's matrix too.
DEFAULT_VOLUMETRIC_INTEGRATION = {"continuum": "reduced", "growth": "full", "delaunay": "full", "microscale": "full"}


def _solver(values: dict, model: str, material) -> dict:
    allowed = set(SOLVER_KEYS)
    unknown = set(values) - allowed
    if unknown:
        raise SceneError(f"solver: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    if material is None and "volumetric_integration" in values:
        raise SceneError("solver.volumetric_integration: this scene has no [material] (a continuum term) to "
                         "integrate; the microscale model is evaluated at the 2×2×2 Gauss points")
    solver = {"volumetric_integration": values.get("volumetric_integration", DEFAULT_VOLUMETRIC_INTEGRATION[model])}
    require_choice("solver.volumetric_integration", solver["volumetric_integration"], {"full", "reduced"})
    if material is not None:
        check_locking(solver["volumetric_integration"], material.nu)
    # a converged state with an indefinite tangent is refused (HyperelasticProblem): off only
    # to save the extra LDLᵀ factorisation per load step on large, iteratively solved gels
    solver["reject_saddles"] = require_bool("solver.reject_saddles",
                                            values.get("reject_saddles", default_parameters()["reject_saddles"]))
    options = values.get("petsc_options", {})
    if not isinstance(options, dict):
        raise SceneError("solver.petsc_options must be a table of PETSc option names to values")
    solver["petsc_options"] = dict(options)
    return solver


def parse_scene(raw: dict, overrides: dict | None = None, base: str | Path = ".") -> Scene:
    """Validate a scene given as a dict (as read from TOML); ``overrides`` maps dotted
    keys (``"geometry.fine_size"``) to values replacing the file's; ``base`` is the
    folder that file names (``microscale.model``) are relative to."""
    raw = copy.deepcopy(raw)
    for dotted, value in (overrides or {}).items():
        table, leaf, blocked = _holding_table(raw, dotted)
        if table is None:
            raise SceneError(f"cannot set {dotted!r}: {blocked} is a value, not a table")
        table[leaf] = value

    unknown = set(raw) - set(TOP_LEVEL)
    if unknown:
        raise SceneError(f"unknown top-level key(s) {sorted(unknown)}; allowed: {sorted(TOP_LEVEL)}")
    if not isinstance(raw.get("name"), str) or not NAME.fullmatch(raw["name"]):
        raise SceneError(f"name must be a folder name (letters, digits, '_', '.', '-', not starting with '.' "
                         f"or '-'; it names the result folder under output.directory), got {raw.get('name')!r}")
    model = require_choice("model", raw.get("model"), MODELS)
    preset = require_choice("preset", raw.get("preset", "default"), set(PRESETS))

    loading_type = require_choice("loading.type", _table(raw, "loading").get("type"), set(LOADINGS))
    traction = loading_type in TRACTION_LOADINGS
    whole_cell = loading_type == "cell"
    if traction or whole_cell:
        _fill_in_preset(raw, model, preset)
    loading_raw = _table(raw, "loading")  # copied again: the preset may have filled in its steps
    del loading_raw["type"]
    geometry_raw = _table(raw, "geometry")
    if not (traction or whole_cell) and {"set_point", "target"} & set(loading_raw):
        raise SceneError("loading.set_point and loading.target need a cell's force (loading.type = 'set_point', "
                         "'feedback' or 'cell'); a simple-shear scene prescribes its strain")
    loading = _build("loading", LOADINGS[loading_type], loading_raw, REQUIRED["loading"][loading_type])
    geometry_cls = GelGeometry if traction else CellGelGeometry if whole_cell else BlockGeometry
    geometry = _build("geometry", geometry_cls, geometry_raw, REQUIRED["geometry"][loading_type])
    if traction:
        check_against_geometry(loading, geometry)
    cell = None
    if whole_cell:
        cell = _build("cell", CellLayout, _cell_section(raw, Path(base)))
        geometry = resolved_geometry(geometry, cell)
    elif "cell" in raw:
        raise SceneError("[cell] is only for loading.type = 'cell' (a whole cell on a 3D gel)")

    # a plug-in may have no continuum term besides its own stress
    material = None if model == "microscale" and "material" not in raw else _material(_table(raw, "material"), model)
    if whole_cell and model in FIBER_MODELS:
        # a cell's 3D gel is where one rank's macro problem stops scaling: its mesh and
        # networks are always partitioned, with nothing on one rank alone
        network_raw = raw.setdefault("network", {})
        if network_raw.setdefault("parallel", "partition") != "partition":
            raise SceneError(f"network.parallel = {network_raw['parallel']!r}: a cell scene partitions its mesh and "
                             "networks over the ranks (\"partition\", its only layout)")
    fibers, network = parse_fiber_sections(model, raw)
    microscale = parse_microscale_section(model, raw, Path(base))

    outputs = _build("output", Outputs, _table(raw, "output", required=False))
    sweep_raw = _table(raw, "sweep", required=False)
    unknown = set(sweep_raw) - {"thickness"}
    if unknown:
        raise SceneError(f"sweep: unknown key(s) {sorted(unknown)}; allowed: ['thickness']")
    thickness = sweep_raw.get("thickness", [])
    if not isinstance(thickness, list):
        raise SceneError("sweep.thickness must be a list of thicknesses > 0 (µm)")
    sweep = tuple(require_positive("sweep.thickness", t) for t in thickness)
    if sweep and not traction:
        raise SceneError(f"sweep.thickness needs the paper's gel loaded through its FA (loading.type one of "
                         f"{list(TRACTION_LOADINGS)}); a whole-cell scene runs one thickness at a time")

    return Scene(
        name=raw["name"], model=model, geometry=geometry, material=material, loading=loading,
        solver=_solver(_table(raw, "solver", required=False), model, material), outputs=outputs,
        sweep_thickness=sweep, fibers=fibers, network=network, microscale=microscale, preset=preset, cell=cell,
    )


def _cell_section(raw: dict, base: Path) -> dict:
    """The [cell] table, its adhesions file (if any) relative to the scene file's folder."""
    section = _table(raw, "cell")
    if section.get("adhesions_file"):
        if not isinstance(section["adhesions_file"], str):
            raise SceneError(f"cell.adhesions_file must be a path string, got {section['adhesions_file']!r}")
        if "adhesions_digest" in section:
            raise SceneError("cell.adhesions_digest is not a scene field: the scene records the file's digest itself")
        path = (base / section["adhesions_file"]).resolve()
        section["adhesions_file"], section["adhesions_digest"] = str(path), adhesions_digest(path)
    return section


def _material(material_raw: dict, model: str):
    material_type = material_raw.pop("type", None)
    if material_type is None:
        raise SceneError("missing field material.type")
    if model in FIBER_MODELS and material_type != "neo_hookean":
        raise SceneError(f"material.type must be 'neo_hookean' (the matrix term) for model {model!r}")
    material = continuum_material(material_type, **material_raw)
    missing = [f.name for f in dataclasses.fields(material) if f.name not in material_raw]
    if missing:
        raise SceneError(f"missing field(s) {', '.join(f'material.{m}' for m in missing)} for type "
                         f"{material_type!r} (no default: physics is never guessed)")
    return material


def _fill_in_preset(raw: dict, model: str, preset: str) -> None:
    """Write the preset's number for ``model`` into ``raw`` at each of its dotted paths the
    scene leaves out (tables created as needed; where a path meets a value that is not a
    table, nothing is written and the section's own check reports it)."""
    for dotted, numbers in PRESETS[preset].items():
        if model not in numbers:
            continue
        if dotted == "loading.steps" and raw["loading"].get("type") == "feedback":
            continue  # its steps are its time steps
        if dotted.startswith("geometry.") and raw["loading"].get("type") == "cell":
            continue  # the block under a cell has one layout
        if dotted.partition(".")[0] not in raw and dotted.partition(".")[0] in SECTIONS_NEVER_MADE:
            continue  # a required section stays missing, for its parser to name
        table, leaf, _ = _holding_table(raw, dotted)
        if table is not None:
            table.setdefault(leaf, numbers[model])


def _holding_table(raw: dict, dotted: str) -> tuple[dict | None, str, str]:
    """(the table in ``raw`` that holds the dotted path's last key, that key, "") with the
    tables on the way created as needed; (None, key, the path's part that is a value) where
    a value, not a table, stands on the way."""
    *path, leaf = dotted.split(".")
    node = raw
    for depth, key in enumerate(path):
        node = node.setdefault(key, {})
        if not isinstance(node, dict):
            return None, leaf, ".".join(path[:depth + 1])
    return node, leaf, ""


def load_scene(path: str | Path, overrides: dict | None = None) -> Scene:
    """Read and validate a scene TOML file."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SceneError(f"scene file {path} does not exist") from None
    except IsADirectoryError:
        raise SceneError(f"scene file {path} is a directory, not a TOML file") from None
    except UnicodeDecodeError:
        raise SceneError(f"scene file {path} is not UTF-8 text (a TOML scene is)") from None
    except tomllib.TOMLDecodeError as err:
        raise SceneError(f"{path}: not valid TOML: {err}") from None
    return parse_scene(raw, overrides, base=path.parent)
