"""The scene reference, generated from the schema: every key a scene may hold, with its
type, default, allowed range and meaning (the documentation's scene reference page).

The keys, types and defaults are read off the schema's own sources (the section
dataclasses, the generator defaults, the preset table, the allowed-key tuples): a key
added there is listed here without anyone writing it.  The meanings and ranges are
``KEY_DOCS``, beside; tests/test_docs.py holds the two to each other.
"""

from __future__ import annotations

import dataclasses

from fenicsfiber.materials.continuum import CONTINUUM_MATERIALS
from fenicsfiber.mesh.cell_gel import CellGelGeometry
from fenicsfiber.mesh.gel import GelGeometry
from fenicsfiber.networks.fiber_law import FiberParameters
from fenicsfiber.networks.generators import DELAUNAY_DEFAULTS, GROWTH_DEFAULTS
from fenicsfiber.networks.model import SolverOptions
from fenicsfiber.scenes import schema
from fenicsfiber.scenes.cell_scene import CellLayout
from fenicsfiber.scenes.fiber_model import NetworkSpec
from fenicsfiber.scenes.loadings import CellLoading
from fenicsfiber.scenes.microscale_model import SECTION_KEYS as MICROSCALE_KEYS

REQUIRED = "required"

#: dotted key -> (meaning, allowed values); units µm, nN, kPa
KEY_DOCS = {
    "name": ("The scene's name: its result folders are <name>/, <name>_h<thickness>/ under output.directory",
             "a folder name: letters, digits, _ . -, not starting with . or -"),
    "model": ("What supplies the stress", "continuum, growth, delaunay, microscale (a plug-in)"),
    "preset": ("Where a traction scene's unset numerics come from (load steps, tolerances, mesh layout, "
               "network starts, the boundary term)", "default, paper"),
    "geometry.length": ("Gel length along x, from the cell's symmetry plane x = 0 (µm)", "> 0, ≥ refined_length"),
    "geometry.width": ("Gel width along z, one element through it (µm)", "> 0"),
    "geometry.thickness": ("Gel thickness h (µm): along y on the paper's gel, along z under a whole cell", "> 0"),
    "geometry.lateral_size": ("Whole cell: side of the square block (µm); 0 is 8 × the adhesions' reach, at least "
                              "6 cell radii on each side", "≥ 0, beyond every adhesion"),
    "geometry.lateral": ("Whole cell: the block's four side faces, fixed or traction-free", "fixed, free"),
    "geometry.symmetry": ("Whole cell: keep only the half or quarter the layout's mirror symmetry allows, or "
                          "model the whole block", "auto, none"),
    "geometry.fa_start": ("Start of the focal adhesion on the top surface (x, µm)", "≥ 0, < fa_end"),
    "geometry.fa_end": ("End of the focal adhesion (x, µm)", "> fa_start, ≤ refined_length"),
    "geometry.refined_length": ("Length of the refined region under the top surface (µm)", "≥ fa_end, ≤ length"),
    "geometry.refined_depth": ("Depth of the refined region (µm)", "> 0"),
    "geometry.fine_size": ("Element size in the refined region (µm); 0.6 gives the paper's 11 × 2 FA nodes",
                           "> 0, ≤ coarse_size"),
    "geometry.coarse_size": ("Largest element size away from the refined region (µm)", "≥ fine_size"),
    "geometry.growth_rate": ("Ratio of neighbouring element sizes outside the refined region", "[1, 2]"),
    "geometry.layout": ("Mesh layout: node lines through the whole block, or structured only in the refined "
                        "region with graded unstructured quadrilaterals around it", "tensor, local"),
    "geometry.size": ("Side of the sheared cube (µm)", "> 0"),
    "geometry.cells": ("Hexahedra per edge of the sheared cube", "integer ≥ 1"),
    "material.type": ("The continuum energy: the model's material, or a fiber model's (or plug-in's) matrix "
                      "term", "yeoh (continuum), neo_hookean"),
    "material.C10": ("Yeoh coefficient C10 (kPa)", "> 0"),
    "material.C20": ("Yeoh coefficient C20 (kPa)", "≥ 0"),
    "material.C30": ("Yeoh coefficient C30 (kPa)", "≥ 0"),
    "material.nu": ("Poisson's ratio (sets the bulk term)", "(−1, 0.5)"),
    "material.G": ("Shear modulus (kPa)", "> 0"),
    "loading.type": ("The load: the cell's focal adhesion on a gel (a given force, the force that holds a set "
                     "point, or a force the cell adjusts over time), or simple shear of a cube",
                     "focal_adhesion, set_point, feedback, simple_shear"),
    "loading.set_point": ("What the cell holds: the mean FA displacement ū_FA (µm), the work of its force "
                          "(nN·µm) or the FA's mean largest principal stress (Pa). A whole cell: the mean |u| over "
                          "its adhesions' nodes, or the work of all its adhesions; \"\" for the forces of [cell]",
                          "fa_displacement, work, fa_stress; a cell: \"\", fa_displacement, work"),
    "loading.target": ("The set point's value, in its unit; an FA displacement below geometry.fa_start",
                       "> 0"),
    "loading.rate": ("The cell's force rate far from its set point: df/dt = rate·(1 − g/target) (nN/s)", "> 0"),
    "loading.time_step": ("Time between the cell's force updates, one quasi-static solve each (s)",
                          "> 0, ≤ duration"),
    "loading.duration": ("Time the feedback runs at most (s)", "> 0"),
    "loading.tolerance": ("The feedback counts as met at abs(1 − g/target) ≤ tolerance", "(0, 1)"),
    "loading.total_force": ("Total cell force on the FA, shared by its nodes, towards the cell (nN)", "> 0"),
    "loading.max_shear_strain": ("Shear strain γ reached at the last step", "> 0"),
    "loading.steps": ("Equal load steps to the full load (a failed step is cut back)", "integer ≥ 1"),
    "loading.max_cutbacks": ("Halvings of a failed load step, in a row, before the run stops", "integer ≥ 0"),
    "solver.volumetric_integration": ("Rule for the continuum energy's volumetric part: one Gauss point "
                                      "(Abaqus C3D8-style) or all 2×2×2", "reduced, full (refused for ν ≥ 0.499)"),
    "solver.reject_saddles": ("Refuse a converged state whose tangent is indefinite (the step is cut back)",
                              "true, false"),
    "solver.petsc_options": ("PETSc options of the macro solve (SNES, KSP, PC), e.g. snes_rtol",
                             "a table of option names to values"),
    "output.directory": ("Where result folders go (relative to the working directory)", "a non-empty path"),
    "output.metrics": ("Write metrics.json / metrics.csv (and the sweep tables)", "true, false"),
    "output.stress": ("Compute the stress fields and stress metrics", "true, false"),
    "output.xdmf": ("Write fields.xdmf (+ .h5) for ParaView", "true, false"),
    "output.pictures": ("Write the PNG pictures", "true, false"),
    "output.checkpoint_every": ("Load steps between checkpoints of a traction run (0: none)", "integer ≥ 0"),
    "sweep.thickness": ("Thicknesses that sweep and compare run (µm)", "a list of numbers > 0"),
    "fibers.EfAf": ("Fiber stiffness Ef·Af (nN), fitted to the shear curve by `fenicsfiber fit`", "> 0"),
    "fibers.B": ("Fiber nonlinearity B of F = (Ef·Af/B)(exp(B E) − 1)", "> 0"),
    "fibers.volume_fraction": ("Fiber volume fraction φ (sets the RVE side)", "(0, 1)"),
    "fibers.fiber_radius": ("Fiber radius r (µm; sets the RVE side a = sqrt(L̂ π r²/φ))", "> 0"),
    "network.count": ("Networks in the library the Gauss points draw from", "integer ≥ 1"),
    "network.seed": ("Seed of the library's generation", "integer ≥ 0"),
    "network.placement_seed": ("Seed of which network sits at which Gauss point", "integer ≥ 0"),
    "network.placement": ("Networks assigned per cell (original cell number) or per position", "cell, position"),
    "network.parallel": ("How networks and the macro problem share the MPI ranks: the macro problem on rank 0 "
                         "with the networks dealt round-robin (the same numbers on any rank count), or the mesh "
                         "partitioned (a cell scene's default and only layout)", "round_robin, partition"),
    "network.boundary_term": ("Solve div σ = Q, the balance with the boundary term of volume averaging "
                              "(the paper's equation (5)); false: div σ = 0", "true, false"),
    "network.solver.rtol": ("Network equilibrium: force tolerance × the largest fiber force", "> 0"),
    "network.solver.atol": ("Network equilibrium: force tolerance × Ef·Af × the strain", "> 0"),
    "network.solver.stress_rtol": ("Also converged where a full Newton step would move the network stress by "
                                   "less than this (floppy growth networks; 0: off)", "[0, 1)"),
    "network.solver.tether": ("Springs (× Ef·Af) from the interior nodes to F X in every solve (0: none)",
                              "[0, 1)"),
    "network.solver.fallback_tether": ("Tether of a failed network's last retries, reported as regularised "
                                       "(0: none)", "[0, 1)"),
    "network.solver.max_iterations": ("Newton iterations per network solve", "integer ≥ 1"),
    "network.solver.predictor": ("Warm-start each solve along dx/dF", "true, false"),
    "network.solver.skip_tol": ("Linearise, during a Newton solve, the networks whose F moved by at most this; "
                                "the converged state is checked with all solved (0: off)", "[0, 0.1)"),
    "network.solver.start": ("Where a load step's network solves start", "committed, first_iterate, "
                             "second_iterate"),
    "network.solver.secant": ("Start a step's first solve along the network's own last step (needs predictor "
                              "= false)", "true, false"),
    "network.generator.seeds": ("Growth: nucleation points per network", "integer in [1, 5000]"),
    "network.generator.capture_radius": ("Growth: a tip this close to a fiber joins it (nondimensional)",
                                         "[1e-6, 0.5]"),
    "network.generator.step": ("Growth: tip advance per round (nondimensional)", "[1e-4, 0.5]"),
    "network.generator.min_fiber_length": ("Growth: shorter fibers are merged away (nondimensional)",
                                           "[0, 0.5]"),
    "network.generator.points": ("Delaunay: seeds inside the unit cube (and as many per volume in the shell)",
                                 "[4, 1000]"),
    "network.generator.margin": ("Delaunay: width of the seed shell around the cube (nondimensional)", "[0, 2]"),
    "network.generator.spacing": ("Delaunay: least distance between seeds (0: uniform)", "[0, 0.5]"),
    "network.generator.boundary": ("Delaunay: whole edges of the inside seeds (their outside ends the boundary "
                                   "nodes) or edges clipped at the faces", "seed, clip"),
    "cell.radius": ("The cell's radius, or its ellipse's semi-axis along x (µm)", "> 0"),
    "cell.radius_y": ("The ellipse's semi-axis along y (µm); 0 for a disc", "≥ 0"),
    "cell.adhesions": ("Focal adhesions on the rim, evenly spaced in angle, the first on the x axis", "integer ≥ 1"),
    "cell.adhesion_size": ("Side of each adhesion's square patch on the top surface (µm)", "> 0, ≥ fine_size"),
    "cell.adhesion_force": ("Force of each adhesion towards the cell's centre (nN)", "> 0"),
    "cell.adhesions_file": ("CSV of adhesion positions (x_um, y_um, optionally force_nN) relative to the centre, "
                            "in place of the rim; relative to the scene file. The fingerprint holds its bytes' sha256, and a "
                            "run refuses a file changed since the scene was read", "a path; forces in balance"),
    "cell.second_cell_distance": ("A second, identical cell this far along x, centre to centre (µm); 0 for none",
                                  "0, or ≥ the two cells' size"),
    "cell.profile_angle": ("Direction of radial_profile.csv from the cell's centre (degrees from x)", "any"),
    "cell.sensing_threshold": ("The sensing depth is how deep |u| ≥ this reaches under the cell (µm)", "> 0"),
    "microscale.model": ("The plug-in: a Python file (relative to the scene file) and the callable in it that "
                         "builds the model", "\"file.py:callable\""),
    "microscale.boundary_term": ("Solve div σ = Q with the Q the model's reports carry (none: Q = 0)",
                                 "true, false"),
    "microscale.parameters": ("Keyword arguments of the callable", "a table of numbers, strings, booleans, "
                              "arrays"),
}


@dataclasses.dataclass(frozen=True)
class Key:
    """One scene key: dotted ``key``, ``type``, ``default`` (text), ``meaning``, ``allowed``
    and ``where`` it applies (a model or loading, or "all")."""

    key: str
    type: str
    default: str
    meaning: str
    allowed: str
    where: str


def _default(value) -> str:
    if value is dataclasses.MISSING or value is None:
        return REQUIRED
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    return repr(value)


def _preset_default(dotted: str, plain: str) -> str:
    """The default text, with the presets' values where they fill this key in."""
    if dotted not in schema.PRESET_FIELDS:
        return plain
    parts = []
    for preset, table in schema.PRESETS.items():
        values = table.get(dotted, {})
        if values:
            shown = ", ".join(f"{model} {_default(value)}" for model, value in values.items())
            parts.append(f"{preset} preset: {shown}")
    return f"{plain}; traction scenes: " + "; ".join(parts)


def _type_name(annotation) -> str:
    return str(annotation).replace("typing.", "").replace("'", "")


def _dataclass_keys(prefix: str, cls, where: str, skip=()) -> list[tuple[str, str, str, str]]:
    return [(f"{prefix}.{f.name}", _type_name(f.type), _default(f.default), where)
            for f in dataclasses.fields(cls) if f.name not in skip and not f.metadata.get("recorded")]


def _schema_keys() -> list[tuple[str, str, str, str]]:
    """(dotted key, type, default, where) of every key the schema takes, in page order."""
    keys = [("name", "str", REQUIRED, "all"), ("model", "str", REQUIRED, "all"),
            ("preset", "str", _default("default"), "traction scenes")]
    keys += _dataclass_keys("geometry", GelGeometry, "focal_adhesion, set_point, feedback")
    shared = ("thickness", "fine_size", "coarse_size", "growth_rate", "refined_depth")
    keys += _dataclass_keys("geometry", CellGelGeometry, "cell", skip=shared)
    keys += _dataclass_keys("geometry", schema.BlockGeometry, "simple_shear")
    keys.append(("material.type", "str", REQUIRED, "all but a plug-in without a matrix term"))
    for kind, cls in CONTINUUM_MATERIALS.items():
        # physics is never guessed: every parameter of the type is required (the paper's value shown)
        keys += [(k, t, f"{REQUIRED} (the paper's {d})", kind) for k, t, d, _ in _dataclass_keys("material", cls, kind)]
    keys.append(("loading.type", "str", REQUIRED, "all"))
    keys += _dataclass_keys("loading", schema.FocalAdhesionLoading, "focal_adhesion")
    keys += _dataclass_keys("loading", schema.SetPointLoading, "set_point")
    keys += _dataclass_keys("loading", schema.FeedbackLoading, "feedback")
    keys += _dataclass_keys("loading", CellLoading, "cell")
    keys += _dataclass_keys("loading", schema.SimpleShearLoading, "simple_shear")
    solver_types = {"volumetric_integration": "str", "reject_saddles": "bool", "petsc_options": "table"}
    for name, default in schema.SOLVER_KEYS.items():
        shown = {"volumetric_integration": "per model: " + ", ".join(
            f"{m} {_default(v)}" for m, v in schema.DEFAULT_VOLUMETRIC_INTEGRATION.items()),
            "petsc_options": "{} (the problem's own)"}.get(name, _default(default))
        keys.append((f"solver.{name}", solver_types[name], shown, "all"))
    keys += _dataclass_keys("output", schema.Outputs, "all")
    keys.append(("sweep.thickness", "list[float]", "[] (sweep: give --thickness)", "focal_adhesion, set_point"))
    keys += _dataclass_keys("cell", CellLayout, "cell")
    keys += _dataclass_keys("fibers", FiberParameters, "growth, delaunay")
    keys += _dataclass_keys("network", NetworkSpec, "growth, delaunay", skip=("solver", "generator"))
    keys += _dataclass_keys("network.solver", SolverOptions, "growth, delaunay")
    for model, defaults in (("growth", GROWTH_DEFAULTS), ("delaunay", DELAUNAY_DEFAULTS)):
        keys += [(f"network.generator.{name}", type(value).__name__, _default(value), model)
                 for name, value in defaults.items()]
    types = {"model": "str", "boundary_term": "bool", "parameters": "table"}
    keys += [(f"microscale.{name}", types[name], "{}" if name == "parameters" else _default(default), "microscale")
             for name, default in MICROSCALE_KEYS.items()]
    return keys


def scene_keys() -> list[Key]:
    """Every scene key, documented (``KEY_DOCS``; "(undocumented)" where it has no entry)."""
    out = []
    for dotted, kind, default, where in _schema_keys():
        meaning, allowed = KEY_DOCS.get(dotted, ("(undocumented)", "–"))
        shown = default if where == "simple_shear" else _preset_default(dotted, default)  # presets: traction only
        out.append(Key(dotted, kind, shown, meaning, allowed, where))
    return out


def section_of(key: str) -> str:
    """The TOML table a dotted key lives in ("" for the top level)."""
    return key.rpartition(".")[0]
