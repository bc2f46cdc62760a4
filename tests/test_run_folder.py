"""Result folders replaced whole or not at all (fenicsfiber.io.run_folder), through real runs."""

import json

import pytest
from mpi4py import MPI

from conftest import REPO
from fenicsfiber.errors import ConvergenceError
from fenicsfiber.io.run_folder import RunFolder
from fenicsfiber.scenes import load_scene
from fenicsfiber.scenes import runner
from fenicsfiber.scenes.runner import run_traction

SWEEP = REPO / "demos" / "continuum_sweep.toml"
FAST = {"geometry.fine_size": 1.5, "geometry.coarse_size": 8.0, "loading.steps": 3, "output.pictures": False}
#: One Newton iteration, no cut-back: the run fails at once.
FAILING = {"solver.petsc_options.snes_max_it": 1, "loading.steps": 1, "loading.max_cutbacks": 0}


def scene(directory, **overrides):
    return load_scene(SWEEP, {**FAST, "output.directory": str(directory), **overrides})


def snapshot(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_a_failed_rerun_leaves_the_last_good_results_whole(shared_tmp):
    """A rerun truncated fields.xdmf/.h5 at once; when it failed, the old metrics and a
    status.json {"converged": true} stayed beside the broken fields."""
    run_traction(scene(shared_tmp), progress=False)
    folder = shared_tmp / "continuum_h10"
    before = snapshot(folder) if MPI.COMM_WORLD.rank == 0 else None
    with pytest.raises(ConvergenceError):
        run_traction(scene(shared_tmp, **FAILING), progress=False)
    if MPI.COMM_WORLD.rank == 0:
        assert snapshot(folder) == before  # every file, byte for byte
        status = json.loads((shared_tmp / "continuum_h10.failed" / "status.json").read_text())
        assert status["converged"] is False and "did not converge" in status["message"]
        assert not (shared_tmp / "continuum_h10.partial").exists()
    MPI.COMM_WORLD.barrier()
    run_traction(scene(shared_tmp), progress=False)  # a later success clears the failure
    if MPI.COMM_WORLD.rank == 0:
        assert not (shared_tmp / "continuum_h10.failed").exists()
        assert json.loads((folder / "status.json").read_text())["converged"] is True


def test_a_rerun_never_mixes_two_runs(shared_tmp):
    """A rerun with output.xdmf = false left the previous run's fields beside new metrics."""
    run_traction(scene(shared_tmp), progress=False)
    folder = shared_tmp / "continuum_h10"
    if MPI.COMM_WORLD.rank == 0:
        assert (folder / "fields.xdmf").exists()
    MPI.COMM_WORLD.barrier()
    metrics = run_traction(scene(shared_tmp, **{"output.xdmf": False, "loading.total_force": 5.0}), progress=False)
    if MPI.COMM_WORLD.rank == 0:
        assert sorted(p.name for p in folder.iterdir()) == ["maps.npz", "metrics.csv", "metrics.json", "status.json",
                                                            "top_surface_profile.csv"]
        saved = json.loads((folder / "metrics.json").read_text())
        assert saved["fa_displacement_mean_um"] == metrics["fa_displacement_mean_um"]
        assert saved["scene_resolved"]["loading"]["total_force"] == 5.0


def test_leftovers_of_a_killed_run_are_cleared_and_exceptions_keep_the_old_folder(shared_tmp):
    comm = MPI.COMM_WORLD
    final = shared_tmp / "run"
    with RunFolder(final, comm) as path:
        if comm.rank == 0:
            (path / "a.txt").write_text("first")
    if comm.rank == 0:  # what a run killed outright leaves
        (shared_tmp / "run.partial").mkdir()
        (shared_tmp / "run.partial" / "junk").write_text("half")
    comm.barrier()
    with pytest.raises(RuntimeError):
        with RunFolder(final, comm) as path:
            if comm.rank == 0:
                assert not (path / "junk").exists()
                (path / "b.txt").write_text("second")
            raise RuntimeError("the run failed")
    if comm.rank == 0:
        assert sorted(p.name for p in final.iterdir()) == ["a.txt"]
        failed = shared_tmp / "run.failed"
        assert (failed / "b.txt").read_text() == "second"
        assert "RuntimeError: the run failed" in json.loads((failed / "status.json").read_text())["message"]


def test_an_unwritable_output_directory_is_found_before_anything_is_built(shared_tmp, monkeypatch):
    """With output.xdmf = false the folder was first written after the whole solve."""
    if MPI.COMM_WORLD.rank == 0:
        (shared_tmp / "a_file").write_text("")
    MPI.COMM_WORLD.barrier()

    def no_mesh(*args, **kwargs):
        raise AssertionError("the mesh was built before the output folder was checked")

    monkeypatch.setattr("fenicsfiber.mesh.build_gel_mesh", no_mesh)
    with pytest.raises(OSError):  # on every rank
        run_traction(scene(shared_tmp / "a_file" / "out", **{"output.xdmf": False}), progress=False)


def test_sweep_reuses_finished_thicknesses(shared_tmp, monkeypatch):
    """A killed sweep recomputed every thickness; now it is a one-scene comparison."""
    from fenicsfiber.scenes.sweep import run_sweep

    first = run_sweep(scene(shared_tmp), [10.0, 5.0], progress=False)

    def no_run(*args, **kwargs):
        raise AssertionError("a finished thickness was run again")

    monkeypatch.setattr(runner, "run_traction", no_run)
    again = run_sweep(scene(shared_tmp), [10.0, 5.0], progress=False)
    assert again == json.loads(json.dumps(first))
    with pytest.raises(AssertionError, match="run again"):  # --rerun runs them
        run_sweep(scene(shared_tmp), [10.0, 5.0], progress=False, reuse=False)


def cli(*args, cwd):
    import subprocess
    import sys

    from conftest import clean_env

    return subprocess.Popen([sys.executable, "-m", "fenicsfiber", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=cwd, env=clean_env())


def only_rank_zero():
    if MPI.COMM_WORLD.rank != 0:
        pytest.skip("starts its own runs from rank 0")


def test_a_second_run_into_a_folder_in_use_is_refused_naming_the_first(tmp_path):
    """Two runs into one folder both exited 0: the second cleared the first's staging
    folder under its open XDMF file, and the first then committed the second's."""
    import time

    only_rank_zero()
    args = ["run", str(SWEEP), "--quiet", "--set", "geometry.fine_size=1.5", "--set", "loading.steps=150",
            "--set", "output.checkpoint_every=1", "--set", "output.pictures=false",
            "--set", f"output.directory='{tmp_path}'"]
    first = cli(*args, cwd=tmp_path)
    lock = tmp_path / "continuum_h10.lock"
    deadline = time.monotonic() + 120
    while not (tmp_path / "continuum_h10.checkpoint").exists():
        assert first.poll() is None and time.monotonic() < deadline, first.communicate()
        time.sleep(0.05)
    assert json.loads(lock.read_text())["pid"] == first.pid
    second = cli(*args, "--set", "material.C10=0.2", cwd=tmp_path)
    _, err = second.communicate(timeout=120)
    assert second.returncode == 2 and f"pid {first.pid}" in err and "continuum_h10.lock" in err, err
    assert first.poll() is None  # the first run was not disturbed
    _, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    folder = tmp_path / "continuum_h10"
    assert {"fields.xdmf", "fields.h5", "metrics.json"} <= {p.name for p in folder.iterdir()}
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["load_steps"] == 150 and metrics["resumed_from_load_factor"] == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["continuum_h10"]  # no lock, staging or checkpoint


def test_a_stale_lock_is_reported_and_removed(shared_tmp, caplog):
    import os
    import socket
    import subprocess
    import sys

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    if MPI.COMM_WORLD.rank == 0:
        lock = shared_tmp / "continuum_h10.lock"
        lock.write_text(json.dumps({"host": socket.gethostname(), "pid": int(gone.stdout), "started": "earlier"}))
    MPI.COMM_WORLD.barrier()
    with caplog.at_level("WARNING", logger="fenicsfiber.io.run_folder"):
        run_traction(scene(shared_tmp), progress=False)
    if MPI.COMM_WORLD.rank == 0:
        assert "stale lock" in caplog.text and f"pid {int(gone.stdout)}" in caplog.text
        assert not (shared_tmp / "continuum_h10.lock").exists()
        assert json.loads((shared_tmp / "continuum_h10" / "status.json").read_text())["converged"] is True
    # a live process's lock (this one's parent: alive for sure) is refused
    if MPI.COMM_WORLD.rank == 0:
        (shared_tmp / "continuum_h10.lock").write_text(json.dumps({"host": socket.gethostname(), "pid": os.getppid()}))
    MPI.COMM_WORLD.barrier()
    with pytest.raises(OSError, match=f"pid {os.getppid() if MPI.COMM_WORLD.rank == 0 else ''}"):
        run_traction(scene(shared_tmp), progress=False)


def test_a_swap_killed_between_its_renames_is_finished(tmp_path):
    """A kill between the two renames of the folder swap left <folder>.replaced and no
    <folder>: the finished staging folder is swapped in; without one the old results
    go back."""
    from fenicsfiber.io.run_folder import finish_interrupted_swap

    only_rank_zero()
    for staged, kept in ((True, "new"), (False, "old")):
        final = tmp_path / f"run_{kept}"
        (tmp_path / f"run_{kept}.replaced").mkdir()
        (tmp_path / f"run_{kept}.replaced" / "metrics.json").write_text("old")
        if staged:
            (tmp_path / f"run_{kept}.partial").mkdir()
            (tmp_path / f"run_{kept}.partial" / "metrics.json").write_text("new")
        finish_interrupted_swap(final)
        assert (final / "metrics.json").read_text() == kept
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(final.name)) == [final.name]


def test_a_corrupt_finished_run_is_taken_as_missing(shared_tmp, caplog):
    """A truncated metrics.json of a finished run broke `sweep`, `report` and
    `run --resume` with a JSONDecodeError."""
    from fenicsfiber.scenes.runner import run_scene, saved_metrics

    first = scene(shared_tmp)
    run_traction(first, progress=False)
    metrics = shared_tmp / "continuum_h10" / "metrics.json"
    if MPI.COMM_WORLD.rank == 0:
        metrics.write_text(metrics.read_text()[:100])
    MPI.COMM_WORLD.barrier()
    with caplog.at_level("WARNING", logger="fenicsfiber.scenes.runner"):
        assert saved_metrics(first) is None
        again = run_scene(first, progress=False, resume=True)  # run again, not a traceback
    if MPI.COMM_WORLD.rank == 0:
        assert f"{metrics} cannot be read" in caplog.text and "taken as no finished run" in caplog.text
        assert json.loads(metrics.read_text())["fa_displacement_mean_um"] == again["fa_displacement_mean_um"]
