"""Checkpoint and resume (fenicsfiber.io.checkpoint): a run stopped after some load steps
and resumed gives the uninterrupted run's result, on the same or another rank count."""

import json
import shutil

import numpy as np
import pytest
from mpi4py import MPI

from conftest import REPO, stop_after
from fenicsfiber.errors import SceneError
from fenicsfiber.io.checkpoint import node_keys
from fenicsfiber.scenes import load_scene
from fenicsfiber.scenes.runner import run_traction

SWEEP = REPO / "demos" / "continuum_sweep.toml"
GROWTH = REPO / "demos" / "growth_traction.toml"
COARSE = {"geometry.fine_size": 1.5, "geometry.coarse_size": 8.0, "output.pictures": False,
          "output.checkpoint_every": 1}
GROWTH_SMALL = {**COARSE, "geometry.thickness": 5.0, "network.count": 6, "loading.steps": 4}
COMPARED = ("fa_displacement_mean_um", "fa_principal_stress_gauss_mean_Pa", "top_displacement_max_um",
            "newton_iterations", "load_steps")


def relative(a, b):
    return abs(a - b) / abs(b)


def test_node_keys_are_the_gmsh_node_of_each_dof(comm):
    from dolfinx import fem

    from fenicsfiber.mesh import build_gel_mesh
    from fenicsfiber.mesh.gel import GelGeometry

    geometry = GelGeometry(thickness=5.0, fine_size=1.5, coarse_size=8.0)
    V = fem.functionspace(build_gel_mesh(geometry, comm).mesh, ("Lagrange", 1, (3,)))
    keys = node_keys(V)
    assert (keys >= 0).all()
    coordinates = V.tabulate_dof_coordinates()
    alone = fem.functionspace(build_gel_mesh(geometry, MPI.COMM_SELF).mesh, ("Lagrange", 1, (3,)))
    by_key = dict(zip(node_keys(alone).tolist(), alone.tabulate_dof_coordinates().tolist()))
    assert len(by_key) == len(alone.tabulate_dof_coordinates())  # one key per node
    # the same node on any partition (dof coordinates are tabulated through a cell: round-off)
    assert np.abs(np.array([by_key[k] for k in keys]) - coordinates).max() <= 1e-12 * geometry.length


def test_continuum_resumed_equals_uninterrupted(shared_tmp, monkeypatch):
    scene = load_scene(SWEEP, {**COARSE, "loading.steps": 6, "output.directory": str(shared_tmp)})
    reference = run_traction(scene, progress=False)
    stop_after(monkeypatch, 3)
    with pytest.raises(KeyboardInterrupt):
        run_traction(scene, progress=False)
    checkpoint = shared_tmp / "continuum_h10.checkpoint"
    if MPI.COMM_WORLD.rank == 0:
        saved = json.loads((checkpoint / "checkpoint.json").read_text())
        assert saved["load"] == 0.5 and len(saved["history"]) == 3  # every step: checkpoint_every = 1
        # the last good results are those of the reference run
        assert json.loads((shared_tmp / "continuum_h10" / "metrics.json").read_text())["resumed_from_load_factor"] == 0
    monkeypatch.undo()
    resumed = run_traction(scene, progress=False, resume=True)
    assert resumed["resumed_from_load_factor"] == 0.5
    for key in COMPARED:
        assert relative(resumed[key], reference[key]) <= 1e-12, key
    assert MPI.COMM_WORLD.bcast(checkpoint.exists()) is False  # removed once the run is done


def test_resume_on_another_rank_count(shared_tmp, monkeypatch):
    """A checkpoint of a 2-rank run, continued on one rank (and a 1-rank one on 1 rank)."""
    comm = MPI.COMM_WORLD
    scene = load_scene(SWEEP, {**COARSE, "loading.steps": 6, "output.directory": str(shared_tmp)})
    reference = run_traction(scene, progress=False)
    stop_after(monkeypatch, 2)
    with pytest.raises(KeyboardInterrupt):
        run_traction(scene, progress=False)
    monkeypatch.undo()
    if comm.rank == 0:
        alone = shared_tmp / "alone"
        shutil.copytree(shared_tmp / "continuum_h10.checkpoint", alone / "continuum_h10.checkpoint")
        assert json.loads((alone / "continuum_h10.checkpoint" / "checkpoint.json").read_text())["ranks"] == comm.size
        resumed = run_traction(load_scene(SWEEP, {**COARSE, "loading.steps": 6, "output.directory": str(alone)}),
                               MPI.COMM_SELF, progress=False, resume=True)
        assert resumed["resumed_from_load_factor"] == pytest.approx(1 / 3) and resumed["ranks"] == 1
        # the continuum on 1 and 2 ranks agrees to round-off, resumed or not
        for key in COMPARED:
            assert relative(resumed[key], reference[key]) <= 1e-12, key


def test_a_checkpoint_of_other_physics_is_refused(shared_tmp, monkeypatch):
    scene = load_scene(SWEEP, {**COARSE, "loading.steps": 4, "output.directory": str(shared_tmp)})
    stop_after(monkeypatch, 2)
    with pytest.raises(KeyboardInterrupt):
        run_traction(scene, progress=False)
    monkeypatch.undo()
    other = load_scene(SWEEP, {**COARSE, "loading.steps": 4, "loading.total_force": 5.0,
                               "output.directory": str(shared_tmp)})
    with pytest.raises(SceneError, match="another scene or code version"):
        run_traction(other, progress=False, resume=True)


@pytest.mark.parametrize("parallel", ["round_robin", "partition"])
def test_growth_resumed_equals_uninterrupted(shared_tmp, monkeypatch, parallel):
    """The networks' committed state (node positions, dx/dF, tether choice, counters)
    comes back exactly: the resumed growth run is the uninterrupted one, with the macro
    problem on rank 0 (round robin: the checkpoint is rank 0's alone) or partitioned."""
    if parallel == "partition" and MPI.COMM_WORLD.size == 1:
        pytest.skip("on one rank both layouts are the same run")
    scene = load_scene(GROWTH, {**GROWTH_SMALL, "output.directory": str(shared_tmp), "network.parallel": parallel})
    reference = run_traction(scene, progress=False)
    stop_after(monkeypatch, 2)
    with pytest.raises(KeyboardInterrupt):
        run_traction(scene, progress=False)
    monkeypatch.undo()
    resumed = run_traction(scene, progress=False, resume=True)
    assert resumed["resumed_from_load_factor"] == 0.5
    for key in COMPARED + ("network_saddle_escapes", "network_evaluations", "network_iterations",
                           "networks_regularised_max_fraction", "networks_at_saddle_max_fraction",
                           "networks_at_saddle_last_fraction"):
        assert relative(resumed[key], reference[key]) <= 1e-10 if reference[key] else resumed[key] == 0, key


def truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def overwrite_random(path):
    path.write_bytes(np.random.default_rng(1).bytes(300))


@pytest.mark.parametrize("name, damage, message", [
    ("nodes.0.npz", truncate, "nodes.0.npz does not match its checksum"),
    ("checkpoint.json", overwrite_random, "checkpoint.json cannot be read"),
    ("checkpoint.json", lambda path: path.write_text(""), "checkpoint.json cannot be read"),
])
def test_a_corrupt_checkpoint_is_refused_by_name_and_left_in_place(shared_tmp, monkeypatch, name, damage, message):
    """A truncated points/nodes file or a bad checkpoint.json ended in BadZipFile,
    JSONDecodeError or a pickle error: exit 1 and no file named."""
    scene = load_scene(SWEEP, {**COARSE, "loading.steps": 4, "output.directory": str(shared_tmp)})
    stop_after(monkeypatch, 2)
    with pytest.raises(KeyboardInterrupt):
        run_traction(scene, progress=False)
    monkeypatch.undo()
    damaged = shared_tmp / "continuum_h10.checkpoint" / name
    if MPI.COMM_WORLD.rank == 0:
        damage(damaged)
    MPI.COMM_WORLD.barrier()
    before = damaged.read_bytes()
    with pytest.raises(SceneError, match=f"is corrupt: {message}.*left as it is"):
        run_traction(scene, progress=False, resume=True)
    assert damaged.read_bytes() == before  # refused, not removed
    if MPI.COMM_WORLD.rank == 0:
        assert not (shared_tmp / "continuum_h10.lock").exists()


def test_a_checkpoint_left_halfway_through_its_swap_is_resumed(shared_tmp, monkeypatch, capfd):
    """Killed between the two renames of the checkpoint's swap, only
    <folder>.checkpoint.replaced was left, and --resume quietly started from load 0."""
    scene = load_scene(SWEEP, {**COARSE, "loading.steps": 4, "output.directory": str(shared_tmp)})
    stop_after(monkeypatch, 2)
    with pytest.raises(KeyboardInterrupt):
        run_traction(scene, progress=False)
    monkeypatch.undo()
    checkpoint = shared_tmp / "continuum_h10.checkpoint"
    if MPI.COMM_WORLD.rank == 0:
        checkpoint.rename(checkpoint.with_name(checkpoint.name + ".replaced"))
    MPI.COMM_WORLD.barrier()
    capfd.readouterr()
    resumed = run_traction(scene, progress=False, resume=True)
    assert resumed["resumed_from_load_factor"] == 0.5
    if MPI.COMM_WORLD.rank == 0:
        assert "resuming at load factor 0.5" in capfd.readouterr().err
    # nothing to resume: said so
    shutil.rmtree(shared_tmp / "continuum_h10", ignore_errors=True) if MPI.COMM_WORLD.rank == 0 else None
    MPI.COMM_WORLD.barrier()
    run_traction(scene, progress=False, resume=True)
    if MPI.COMM_WORLD.rank == 0:
        assert "no checkpoint to resume, starting from load 0" in capfd.readouterr().err
    # finished results of the same scene and code: reused, and said so
    from fenicsfiber.scenes.runner import run_scene

    again = run_scene(scene, progress=False, resume=True)
    assert again["wall_time_s"] == MPI.COMM_WORLD.bcast(
        json.loads((shared_tmp / "continuum_h10" / "metrics.json").read_text())["wall_time_s"]
        if MPI.COMM_WORLD.rank == 0 else None)
    if MPI.COMM_WORLD.rank == 0:
        assert f"reusing the finished results in continuum_h10 (scene fingerprint {scene.fingerprint})" in \
            capfd.readouterr().err
