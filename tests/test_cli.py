import subprocess
import sys

import pytest
from mpi4py import MPI

from conftest import REPO, clean_env


def run_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "fenicsfiber", *args], capture_output=True, text=True,
                          timeout=600, cwd=cwd, env=clean_env())


def test_cli_rejects_bad_scene_with_field_and_exit_code(tmp_path):
    if MPI.COMM_WORLD.rank != 0:
        return
    bad = tmp_path / "bad.toml"
    bad.write_text((REPO / "demos" / "continuum_sweep.toml").read_text().replace("thickness = 10.0", "thickness = -3.0"))
    done = run_cli("run", str(bad), cwd=tmp_path)
    assert done.returncode == 2
    assert "geometry.thickness" in done.stderr and "> 0" in done.stderr
    assert not (tmp_path / "results").exists()


def test_cli_run_shear(tmp_path):
    if MPI.COMM_WORLD.rank != 0:
        return
    done = run_cli("run", str(REPO / "demos" / "yeoh_shear.toml"), "--set", f"output.directory='{tmp_path}'",
                   "--set", "loading.steps=2", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("newton") == 2  # one summary line per load step
    assert (tmp_path / "yeoh_shear" / "shear_curve.csv").exists()


def test_cli_compare_rejects_a_shear_scene_and_duplicate_names(tmp_path):
    if MPI.COMM_WORLD.rank != 0:
        return
    done = run_cli("compare", str(REPO / "demos" / "yeoh_shear.toml"), "--thickness", "10", cwd=tmp_path)
    assert done.returncode == 2 and "focal_adhesion" in done.stderr
    scene = str(REPO / "demos" / "continuum_sweep.toml")
    done = run_cli("compare", scene, scene, cwd=tmp_path)
    assert done.returncode == 2 and "names must differ" in done.stderr
    assert not (tmp_path / "results").exists()


FAST_CLI = ["--set", "geometry.fine_size=1.5", "--set", "geometry.coarse_size=8.0", "--set", "loading.steps=2",
            "--set", "output.xdmf=false", "--set", "output.pictures=false"]


def run_two_ranks(*args, cwd, timeout=180):
    """The CLI as its own 2-rank job (a hang fails the test with TimeoutExpired)."""
    return subprocess.run([str(REPO / ".venv" / "bin" / "mpirun"), "-n", "2", sys.executable, "-m", "fenicsfiber",
                           *args], capture_output=True, text=True, timeout=timeout, cwd=cwd, env=clean_env())


def only_rank_zero():
    if MPI.COMM_WORLD.rank != 0:
        pytest.skip("starts its own job from rank 0")


def only_serial():
    # the test starts its own mpirun: from inside an MPI job that nests two jobs, which
    # hydra does not do reliably; the serial run of the suite covers it
    if MPI.COMM_WORLD.size > 1:
        pytest.skip("starts its own 2-rank job; run by the serial suite")


@pytest.mark.parametrize("override, code, message", [
    ("output.directory='/proc/fenicsfiber_out'", 2, "/proc/fenicsfiber_out"),  # not writable, even by root
    ("solver.petsc_options.snes_type='bogus'", 2, "solver.petsc_options"),
])
def test_an_error_ends_every_rank_with_its_message(tmp_path, override, code, message):
    only_serial()
    done = run_two_ranks("run", str(REPO / "demos" / "continuum_sweep.toml"), "--quiet", *FAST_CLI,
                         "--set", override, cwd=tmp_path)
    assert done.returncode == code, done.stderr
    assert message in done.stderr


def test_unreadable_scenes_get_a_message_not_a_traceback(tmp_path):
    only_rank_zero()
    binary = tmp_path / "scene.toml"
    binary.write_bytes(b"\xff\xfe name = 1")
    for scene, message in ((tmp_path, "is a directory"), (binary, "not UTF-8")):
        done = run_cli("run", str(scene), cwd=tmp_path)
        assert done.returncode == 2 and message in done.stderr and "Traceback" not in done.stderr


def test_set_values_are_toml(tmp_path):
    only_rank_zero()
    done = run_cli("run", str(REPO / "demos" / "continuum_sweep.toml"), "--quiet", *FAST_CLI,
                   "--set", f"output.directory='{tmp_path}'", cwd=tmp_path)  # false, not Python's False
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "continuum_h10" / "metrics.json").exists()
    assert not (tmp_path / "continuum_h10" / "fields.xdmf").exists()
