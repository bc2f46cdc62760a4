"""A whole cell on a 3D gel (scenes.cell_scene, mesh.cell_gel, problem.cell_loads): the
surface displacement against Cerruti's half-space solution, the symmetric quarter
against the whole block, the balance of forces, ranks, and bad layouts."""

import tomllib

import numpy as np
import pytest
from mpi4py import MPI

from conftest import REPO
from fenicsfiber.errors import SceneError
from fenicsfiber.scenes.schema import parse_scene

CELL = REPO / "demos" / "cell_continuum.toml"
QUIET = {"output.xdmf": False, "output.pictures": False}
#: a coarse block for the checks that need no accuracy (6 nN per adhesion: nonlinear)
COARSE = {**QUIET, "geometry.thickness": 12.0, "geometry.fine_size": 1.0, "geometry.coarse_size": 20.0,
          "geometry.growth_rate": 1.6, "cell.radius": 6.0, "cell.adhesions": 4, "geometry.lateral_size": 40.0,
          "loading.steps": 2}


def cell_scene(directory, overrides=None, raw_update=None):
    raw = tomllib.loads(CELL.read_text())
    for section, values in (raw_update or {}).items():
        raw.setdefault(section, {}).update(values)
    return parse_scene(raw, {"output.directory": str(directory), **(overrides or {})}, base=REPO / "demos")


def serial_check():
    """A check of the discretisation, not of the partition: run by the serial suite (the
    ranks' agreement is test_one_and_two_ranks_agree's)."""
    if MPI.COMM_WORLD.size > 1:
        pytest.skip("a discretisation check, run by the serial suite")


def solved(scene, comm=MPI.COMM_WORLD):
    """The problem of ``scene`` at full load, with its mesh and kept adhesions."""
    from fenicsfiber.mesh.cell_gel import build_cell_gel
    from fenicsfiber.problem.cell_loads import cell_traction, kept
    from fenicsfiber.problem.hyperelastic import HyperelasticProblem
    from fenicsfiber.problem.load_stepping import solve_load_path
    from fenicsfiber.scenes.cell_scene import model_mirrors
    from fenicsfiber.scenes.runner import build_material

    mirrors = model_mirrors(scene)
    adhesions = kept(scene.cell.build(), mirrors, 1e-6)
    gel = build_cell_gel(scene.geometry, scene.cell.extent, mirrors, comm)
    dirichlet, loads, _ = cell_traction(gel, adhesions)
    problem = HyperelasticProblem(gel.mesh, build_material(scene, gel.mesh), dirichlet, loads, scene.solver)
    solve_load_path(problem, scene.loading.steps)
    return problem, gel, adhesions


def test_surface_displacement_matches_cerruti_in_the_linear_regime(tmp_path):
    """0.6 pN per adhesion (linear) on a block 100 µm deep and 142 µm wide: the surface
    |u| at ≥ 3 adhesion sizes from every adhesion is Cerruti's superposition to 5 %
    (relative L2; docs/studies/cell.md: 43 %, 6.1 %, 4.1 % at fine sizes 2, 1, 0.5 µm,
    4.5 % on this coarser grading)."""
    from fenicsfiber.analysis.cell import top_surface_nodes
    from fenicsfiber.analysis.cerruti import surface_displacement

    serial_check()
    scene = cell_scene(tmp_path, {**QUIET, "geometry.thickness": 100.0, "geometry.fine_size": 0.5,
                                  "geometry.coarse_size": 20.0, "geometry.growth_rate": 1.5,
                                  "geometry.refined_depth": 1.0, "cell.adhesion_force": 6e-4, "loading.steps": 1,
                                  "preset": "paper"})
    problem, gel, _ = solved(scene)
    surface = top_surface_nodes(gel, problem.u)
    if MPI.COMM_WORLD.rank == 0:
        layout, material = scene.cell, scene.material
        adhesions = layout.build()  # every one: the quarter's field is the whole block's
        sources, forces = np.array([a.centre for a in adhesions]), np.array([a.force for a in adhesions])
        xy, u = surface[:, :2], surface[:, 2:]
        apart = np.abs(xy[:, None, :] - sources[None]).max(axis=2).min(axis=1) >= 3 * layout.adhesion_size
        compared = apart & (np.linalg.norm(xy, axis=1) <= 0.25 * scene.geometry.lateral_size)
        reference = surface_displacement(xy[compared], sources, forces, material.initial_shear_modulus, material.nu)
        assert compared.sum() > 200
        assert np.linalg.norm(u[compared] - reference) / np.linalg.norm(reference) <= 0.05
    problem.destroy()


def test_the_quarter_model_equals_the_whole_block(tmp_path):
    """A symmetric cell at 6 nN per adhesion (nonlinear): the quarter the layout allows and
    the whole block give the same surface profile to 1e-8, and the whole block's support
    reactions sum to zero (the cell pulls with no net force)."""
    from fenicsfiber.analysis.cell import radial_profile

    from fenicsfiber.problem.cell_loads import net_reaction

    profiles = []
    for symmetry in ("auto", "none"):
        problem, gel, adhesions = solved(cell_scene(tmp_path, {**COARSE, "geometry.symmetry": symmetry}))
        assert gel.mirrors == ((True, True) if symmetry == "auto" else (False, False))
        assert len(adhesions) == (2 if symmetry == "auto" else 4)
        profile = radial_profile(gel, problem.u, (0.0, 0.0), 30.0)
        profiles.append(MPI.COMM_WORLD.bcast(profile, root=0))
        if symmetry == "none":  # the whole block's supports balance a contractile cell
            assert np.abs(net_reaction(problem)).max() <= 1e-9 * 4 * 6.0
        problem.destroy()
    quarter, whole = profiles
    assert np.abs(whole[:, 1]).max() > 0.1
    assert np.abs(quarter[:, 1] - whole[:, 1]).max() <= 1e-8 * np.abs(whole[:, 1]).max()


def test_every_force_enters_once(tmp_path):
    """On the whole block each adhesion's nodal loads sum to its force; on the quarter each
    kept adhesion's loads are its share on this side of the symmetry planes."""
    from dolfinx import fem

    from fenicsfiber.mesh.cell_gel import build_cell_gel
    from fenicsfiber.problem.cell_loads import cell_traction, kept

    for symmetry in ("none", "auto"):
        scene = cell_scene(tmp_path, {**COARSE, "geometry.symmetry": symmetry})
        from fenicsfiber.scenes.cell_scene import model_mirrors

        mirrors = model_mirrors(scene)
        adhesions = kept(scene.cell.build(), mirrors, 1e-6)
        gel = build_cell_gel(scene.geometry, scene.cell.extent, mirrors)
        _, loads, _ = cell_traction(gel, adhesions)
        V = fem.functionspace(gel.mesh, ("Lagrange", 1, (3,)))
        total = np.zeros((len(adhesions), 2))
        parts = loads(V)
        k = 0
        for a_index, a in enumerate(adhesions):
            for component in (0, 1):
                if a.force[component] != 0.0:
                    total[a_index, component] = MPI.COMM_WORLD.allreduce(float(parts[k][1].sum()), op=MPI.SUM)
                    k += 1
        for a, applied in zip(adhesions, total):
            # a patch cut by a symmetry plane keeps its share of the force on this side
            share = np.prod([0.5 if m and abs(a.centre[d]) < 1e-9 else 1.0 for d, m in enumerate(mirrors)])
            for component in (0, 1):
                assert applied[component] == pytest.approx(share * a.force[component], rel=1e-12, abs=1e-12)


def test_one_and_two_ranks_agree(tmp_path):
    """The world communicator and each rank alone: the same profile to 1e-10, for the
    continuum and the Delaunay networks (partitioned with the mesh)."""
    from fenicsfiber.analysis.cell import radial_profile
    from fenicsfiber.analysis.cell_section import cell_section

    if MPI.COMM_WORLD.size == 1:
        pytest.skip("compares a run on every rank with one on each alone: run under mpirun -n 2")

    delaunay = tomllib.loads((REPO / "demos" / "cell_delaunay.toml").read_text())
    fibers = parse_scene(delaunay, {"output.directory": str(tmp_path), **COARSE, "network.count": 6,
                                    "geometry.lateral_size": 24.0, "geometry.thickness": 4.0,
                                    "geometry.fine_size": 2.0, "geometry.refined_depth": 2.0, "loading.steps": 1})
    for scene in (cell_scene(tmp_path, {**COARSE, "preset": "paper"}), fibers):
        results, sections = [], []
        for comm in (MPI.COMM_WORLD, MPI.COMM_SELF):
            problem, gel, _ = solved(scene, comm)
            results.append(comm.bcast(radial_profile(gel, problem.u, (0.0, 0.0), 45.0), root=0))
            sections.append(comm.bcast(cell_section(gel, problem, scene.fibers is not None), root=0))
            problem.destroy()
        assert np.abs(results[0][:, 1] - results[1][:, 1]).max() <= 1e-10 * np.abs(results[1][:, 1]).max(), \
            scene.model
        # the vertical section's maps, gathered in the input order, agree element by element
        for key in ("s1_Pa", "delta_alpha") if scene.fibers is not None else ("s1_Pa",):
            assert np.abs(sections[0][key] - sections[1][key]).max() <= 1e-9 * np.abs(sections[1][key]).max(), key


def test_growth_on_one_and_two_ranks_agrees_to_its_tolerance(tmp_path):
    """Growth networks on the partitioned mesh: the world communicator and each rank
    alone give the same surface profile to 1e-2 of its largest |u| (measured: 2.4e-3 on
    the default preset, 6.7e-4 on the paper's, docs/studies/cell.md: floppy networks
    amplify the partition's round-off, where Delaunay's agree to 1e-10)."""
    from fenicsfiber.analysis.cell import radial_profile

    if MPI.COMM_WORLD.size == 1:
        pytest.skip("compares a run on every rank with one on each alone: run under mpirun -n 2")
    growth = tomllib.loads((REPO / "demos" / "cell_growth.toml").read_text())
    scene = parse_scene(growth, {"output.directory": str(tmp_path), **COARSE, "network.count": 6,
                                 "geometry.lateral_size": 24.0, "geometry.thickness": 4.0, "geometry.fine_size": 2.0,
                                 "geometry.refined_depth": 2.0, "loading.steps": 1})
    results = []
    for comm in (MPI.COMM_WORLD, MPI.COMM_SELF):
        problem, gel, _ = solved(scene, comm)
        results.append(comm.bcast(radial_profile(gel, problem.u, (0.0, 0.0), 45.0), root=0))
        problem.destroy()
    scale = np.abs(results[1][:, 1]).max()
    assert scale > 0.05
    assert np.abs(results[0][:, 1] - results[1][:, 1]).max() <= 1e-2 * scale


def test_the_run_writes_the_profile_and_the_decay(tmp_path):
    """``run_scene``: metrics, radial_profile.csv (r_um, u_um), the pictures and the decay
    exponent of a contractile cell's far field (|u| ∝ r^−n, n near 2 for a continuum)."""
    from fenicsfiber.scenes.runner import run_scene

    shared = MPI.COMM_WORLD.bcast(str(tmp_path), root=0)
    metrics = run_scene(cell_scene(shared, {**COARSE, "geometry.lateral_size": 0.0, "geometry.thickness": 20.0,
                                            "output.pictures": True}), progress=False)
    assert 1.5 <= metrics["decay_exponent"] <= 3.0
    assert metrics["sensing_depth_um"] > 0.0 and metrics["adhesions"] == 2
    if MPI.COMM_WORLD.rank == 0:
        rows = (tmp_path / "cell_continuum_h20" / "radial_profile.csv").read_text().splitlines()
        assert rows[0] == "r_um,u_um" and len(rows) == 242
        for picture in ("displacement.png", "decay.png"):
            assert (tmp_path / "cell_continuum_h20" / picture).stat().st_size > 10_000


@pytest.mark.parametrize("change, message", [
    ({"cell": {"adhesions": 40}}, "overlap"),
    ({"geometry": {"lateral_size": 20.0}}, "beyond its edge"),
    ({"cell": {"second_cell_distance": 15.0}}, "would overlap the first"),
    ({"geometry": {"fine_size": 3.0, "coarse_size": 12.0}, "cell": {"adhesion_size": 0.5}}, "holds no mesh node"),
    ({"cell": {"radius": -1.0}}, "cell.radius must be > 0"),
    ({"cell": {"speed": 1.0}}, "cell: unknown key"),
    ({"loading": {"set_point": "fa_stress", "target": 100.0}}, "loading.set_point must be one of"),
    ({"loading": {"target": 1.0}}, "needs loading.set_point"),
])
def test_bad_layouts_are_refused_before_anything_runs(tmp_path, change, message):
    with pytest.raises(SceneError, match=message):
        cell_scene(tmp_path, QUIET, change)
    assert not any(tmp_path.iterdir())


def test_unbalanced_adhesions_from_a_file_are_refused(tmp_path):
    path = tmp_path / "adhesions.csv"
    path.write_text("x_um,y_um,force_nN\n10,0,6\n-10,0,6\n0,10,3\n")
    with pytest.raises(SceneError, match="not zero: a contractile"):
        cell_scene(tmp_path, QUIET, {"cell": {"adhesions_file": str(path)}})


def test_the_adhesions_file_s_bytes_are_in_the_fingerprint(tmp_path):
    """Two files at one path with other adhesions give other fingerprints, and a file
    changed after the scene was read is refused, not run under the old fingerprint."""
    path = tmp_path / "adhesions.csv"
    path.write_text("x_um,y_um\n10,0\n-10,0\n")
    first = cell_scene(tmp_path, QUIET, {"cell": {"adhesions_file": str(path)}})
    path.write_text("x_um,y_um\n11,0\n-11,0\n")
    second = cell_scene(tmp_path, QUIET, {"cell": {"adhesions_file": str(path)}})
    assert first.fingerprint != second.fingerprint
    assert [a.centre[0] for a in second.cell.build()] == [11.0, -11.0]
    with pytest.raises(SceneError, match="has changed since the scene was read"):
        first.cell.build()


def test_a_set_point_holds_the_whole_cell_s_mean_adhesion_displacement(tmp_path):
    """The quarter model under ``loading.set_point = "fa_displacement"`` finds the force
    per adhesion; the whole block under that force, as a given load, moves its adhesions'
    nodes by the target on average (their mean |u| computed here from the nodes)."""
    from fenicsfiber.analysis.cell import top_surface_nodes
    from fenicsfiber.scenes.runner import run_scene

    shared = MPI.COMM_WORLD.bcast(str(tmp_path), root=0)
    target = 0.3  # µm: a quarter of what 6 nN per adhesion gives
    metrics = run_scene(cell_scene(shared, {**COARSE, "loading.set_point": "fa_displacement",
                                            "loading.target": target}), progress=False)
    assert metrics["set_point_value"] == pytest.approx(target, rel=1e-6)
    force = metrics["adhesion_force_nN"]
    assert 0.5 < force < 6.0 and metrics["cell_force_nN"] == pytest.approx(4 * force, rel=1e-12)
    scene = cell_scene(tmp_path, {**COARSE, "geometry.symmetry": "none", "cell.adhesion_force": force})
    problem, gel, adhesions = solved(scene)
    nodes = top_surface_nodes(gel, problem.u)
    if MPI.COMM_WORLD.rank == 0:
        inside = np.zeros(len(nodes), bool)
        for a in adhesions:
            inside |= np.all(np.abs(nodes[:, :2] - a.centre) <= 0.5 * a.size + 1e-9, axis=1)
        assert np.linalg.norm(nodes[inside, 2:], axis=1).mean() == pytest.approx(target, rel=1e-5)
    problem.destroy()


def test_two_cells_stretch_the_gel_between_them(tmp_path):
    """Two contracting cells pull the gel midway between them apart: σ1 > 0 in the top
    element at x = 0, more than at the block's far edge.  The section's elements tile the
    plane y = 0 of the model once: their areas sum to its width times h."""
    from fenicsfiber.scenes.runner import run_scene

    shared = MPI.COMM_WORLD.bcast(str(tmp_path), root=0)
    h = 12.0
    metrics = run_scene(cell_scene(shared, {**COARSE, "cell.second_cell_distance": 16.0,
                                            "geometry.lateral_size": 56.0}), progress=False)
    assert metrics["symmetry_planes"] == ["x", "y"]
    if MPI.COMM_WORLD.rank == 0:
        section = np.load(tmp_path / "cell_continuum_h12" / "section.npz")
        quads = section["quads"]
        x, z = quads[..., 0], quads[..., 1]
        area = 0.5 * np.abs(np.sum(x * np.roll(z, -1, axis=1) - np.roll(x, -1, axis=1) * z, axis=1))
        assert area.sum() == pytest.approx(28.0 * h, rel=1e-12)
        far = x.min(axis=1) >= 20.0
        assert metrics["midway_s1_Pa"] > 0.0
        assert metrics["midway_s1_Pa"] > 5 * np.abs(section["s1_Pa"][far]).max()


def test_a_fiber_cell_scene_partitions_its_networks(tmp_path):
    """The cell scene's one layout, "partition", is its default and is recorded; the
    macro problem on one rank (round_robin) is refused by name."""
    raw = tomllib.loads((REPO / "demos" / "cell_delaunay.toml").read_text())
    scene = parse_scene(raw, {"output.directory": str(tmp_path)}, base=REPO / "demos")
    assert scene.network.parallel == "partition" and scene.physics()["network"]["parallel"] == "partition"
    raw["network"]["parallel"] = "round_robin"
    with pytest.raises(SceneError, match="network.parallel = 'round_robin': a cell scene partitions"):
        parse_scene(raw, {"output.directory": str(tmp_path)}, base=REPO / "demos")


def test_a_plug_in_runs_on_the_cell_scene_as_its_continuum_twin(tmp_path):
    """demos/plugin_microscale_model.py's numpy neo-Hookean at every Gauss point of the
    cell's block gives the UFL neo-Hookean continuum's profile (full integration both)."""
    from fenicsfiber.analysis.cell import radial_profile

    serial_check()  # the two materials' sameness; the ranks' is test_one_and_two_ranks_agree's

    profiles = []
    for model in ("microscale", "continuum"):
        raw = tomllib.loads(CELL.read_text())
        raw["model"] = model
        if model == "microscale":
            del raw["material"]
            raw["microscale"] = {"model": "plugin_microscale_model.py:neo_hookean", "parameters": {"G": 0.3, "nu": 0.3}}
        else:
            raw["material"] = {"type": "neo_hookean", "G": 0.3, "nu": 0.3}
            raw["solver"] = {"volumetric_integration": "full"}
        scene = parse_scene(raw, {"output.directory": str(tmp_path), **COARSE}, base=REPO / "demos")
        problem, gel, _ = solved(scene)
        profiles.append(MPI.COMM_WORLD.bcast(radial_profile(gel, problem.u, (0.0, 0.0), 30.0), root=0))
        problem.destroy()
    plug_in, twin = profiles
    assert np.abs(twin[:, 1]).max() > 0.1
    assert np.abs(plug_in[:, 1] - twin[:, 1]).max() <= 1e-8 * np.abs(twin[:, 1]).max()


def test_a_block_too_large_for_the_memory_is_refused_with_its_size(tmp_path):
    """The estimate is the cell count of the mesh the run builds (the quarter's here), and
    the message names it and the fields that set it."""
    from fenicsfiber.mesh.cell_gel import build_cell_gel, check_cell_gel_size
    from fenicsfiber.scenes.cell_scene import model_mirrors

    scene = cell_scene(tmp_path, COARSE)
    mirrors = model_mirrors(scene)
    cells = build_cell_gel(scene.geometry, scene.cell.extent, mirrors).mesh.topology.index_map(3).size_global
    assert check_cell_gel_size(scene.geometry, scene.cell.extent, mirrors, 1e3, available=cells * 1e3) == cells
    with pytest.raises(SceneError, match=rf"would have {cells} cells .* geometry.fine_size = 1 µm"):
        check_cell_gel_size(scene.geometry, scene.cell.extent, mirrors, 1e3, available=cells * 1e3 - 1)
