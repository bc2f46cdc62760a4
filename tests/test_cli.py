import subprocess
import sys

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
