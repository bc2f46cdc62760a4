import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mpi4py import MPI

from conftest import REPO, clean_env


def run_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "fenicsfiber", *args], capture_output=True, text=True,
                          timeout=600, cwd=cwd, env=clean_env())


def only_rank_zero():
    if MPI.COMM_WORLD.rank != 0:
        pytest.skip("starts its own job from rank 0")


def only_serial():
    # the test starts its own mpirun: from inside an MPI job that nests two jobs, which
    # hydra does not do reliably; the serial run of the suite covers it
    if MPI.COMM_WORLD.size > 1:
        pytest.skip("starts its own 2-rank job; run by the serial suite")


def test_cli_rejects_bad_scene_with_field_and_exit_code(tmp_path):
    only_rank_zero()
    bad = tmp_path / "bad.toml"
    bad.write_text((REPO / "demos" / "continuum_sweep.toml").read_text().replace("thickness = 10.0", "thickness = -3.0"))
    done = run_cli("run", str(bad), cwd=tmp_path)
    assert done.returncode == 2
    assert "geometry.thickness" in done.stderr and "> 0" in done.stderr
    assert not (tmp_path / "results").exists()


def test_cli_run_shear(tmp_path):
    only_rank_zero()
    done = run_cli("run", str(REPO / "demos" / "yeoh_shear.toml"), "--set", f"output.directory='{tmp_path}'",
                   "--set", "loading.steps=2", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("newton") == 2  # one summary line per load step
    assert (tmp_path / "yeoh_shear" / "shear_curve.csv").exists()


def test_cli_compare_rejects_a_shear_scene_and_duplicate_names(tmp_path):
    only_rank_zero()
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


def test_sweep_with_an_unwritable_output_ends_every_rank(tmp_path):
    """`mpirun -n 2 … sweep` hung when only rank 0 could not write."""
    only_serial()
    done = run_two_ranks("sweep", str(REPO / "demos" / "continuum_sweep.toml"), "--quiet", *FAST_CLI,
                         "--thickness", "10", "5", "--set", "output.directory='/proc/fenicsfiber_out'", cwd=tmp_path)
    assert done.returncode == 2 and "/proc/fenicsfiber_out" in done.stderr, done.stderr


def test_a_library_generation_failure_ends_every_rank(tmp_path):
    """Rank 0 generates the library; when that failed, rank 1 waited at the barrier for ever."""
    only_serial()
    env = {**clean_env(), "FENICSFIBER_CACHE": "/proc/fenicsfiber_cache"}  # not writable, even by root
    done = subprocess.run([str(REPO / ".venv" / "bin" / "mpirun"), "-n", "2", sys.executable, "-m", "fenicsfiber",
                           "run", str(REPO / "demos" / "delaunay_traction.toml"), "--quiet", *FAST_CLI,
                           "--set", "network.count=3", "--set", f"output.directory='{tmp_path}'"],
                          capture_output=True, text=True, timeout=180, cwd=tmp_path, env=env)
    assert done.returncode == 2, done.stderr
    assert "network library" in done.stderr and "/proc/fenicsfiber_cache" in done.stderr


@pytest.mark.parametrize("args, message", [
    (["sweep", str(REPO / "demos" / "yeoh_shear.toml"), "--thickness", "10"], "focal_adhesion"),
    (["sweep", str(REPO / "demos" / "continuum_sweep.toml"), "--set", "output.metrics=false"], "output.metrics = true"),
    (["sweep", str(REPO / "demos" / "continuum_sweep.toml"), "--thickness", "10", "-5"], "thickness must be > 0"),
    (["sweep", str(REPO / "demos" / "continuum_sweep.toml"), "--thickness", "10", "10.0000001"], "one result folder"),
    (["run", str(REPO / "demos" / "continuum_sweep.toml"), "--set", "geometry.thickness.x=1"], "is a value"),
    (["run", str(REPO / "demos" / "continuum_sweep.toml"), "--set", "name='../escaped'"], "folder name"),
])
def test_user_mistakes_get_a_message_before_anything_runs(tmp_path, args, message):
    only_rank_zero()
    done = run_cli(*args, "--quiet", "--set", f"output.directory='{tmp_path / 'out'}'", cwd=tmp_path)
    assert done.returncode == 2 and message in done.stderr, done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "out").exists() and not (tmp_path / "escaped").exists()  # nothing ran, nothing written


def test_network_commands_get_messages_not_tracebacks(tmp_path):
    only_rank_zero()
    import numpy as np

    (tmp_path / "scene.toml").write_text('name = "x"\n')
    np.savez(tmp_path / "foreign.npz", a=np.zeros(3))
    for library, message in ((tmp_path / "missing.npz", "does not exist"), (tmp_path, "is a directory"),
                             (tmp_path / "scene.toml", "not a network library"),
                             (tmp_path / "foreign.npz", "not a fenicsfiber network library")):
        done = run_cli("networks", "stats", str(library), cwd=tmp_path)
        assert done.returncode == 2 and message in done.stderr and "Traceback" not in done.stderr, done.stderr
    generate = ["networks", "generate", "--type", "growth", "--count", "1"]
    done = run_cli(*generate, "--seed", "-1", "-o", str(tmp_path / "lib.npz"), cwd=tmp_path)
    assert done.returncode == 2 and "seed must be an integer >= 0" in done.stderr
    before = sorted(p.name for p in tmp_path.iterdir())
    done = run_cli(*generate, "--seed", "1", "-o", str(tmp_path), cwd=tmp_path)
    assert done.returncode == 2 and "is a directory" in done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no .tmp.npz left behind


def test_help_says_where_output_goes_what_resumes_and_the_exit_codes(tmp_path):
    only_rank_zero()
    for command in ("run", "sweep", "compare"):
        text = run_cli(command, "--help", cwd=tmp_path).stdout
        for needle in ("output.directory", "<name>_h<thickness>", ".failed", ".checkpoint", "--resume",
                       "exit codes", "130 interrupted", "143 terminated", "3 no convergence"):
            assert needle in text, (command, needle)


GROWTH_CLI = ["--set", "geometry.fine_size=1.5", "--set", "geometry.coarse_size=8.0", "--set", "geometry.thickness=5.0",
              "--set", "network.count=6", "--set", "loading.steps=4", "--set", "output.checkpoint_every=1",
              "--set", "output.xdmf=false", "--set", "output.pictures=false", "--quiet"]


def start_cli(*args, cwd):
    return subprocess.Popen([sys.executable, "-m", "fenicsfiber", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=cwd, env=clean_env())


def wait_for_checkpoint(process, checkpoint, steps=1, timeout=300):
    """Until the checkpoint holds ``steps`` load steps (the run still going)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert process.poll() is None, process.communicate()
        try:
            if len(json.loads((checkpoint / "checkpoint.json").read_text())["history"]) >= steps:
                return
        except (OSError, ValueError):
            pass
        time.sleep(0.05)
    process.kill()
    raise AssertionError("no checkpoint appeared")


def test_a_killed_growth_run_resumes_to_the_uninterrupted_result(tmp_path):
    """A killed fiber run restarted from zero; now `run --resume` continues from its last
    checkpoint and ends where the uninterrupted run ends."""
    only_serial()  # three runs in child processes: the serial suite covers it
    scene = str(REPO / "demos" / "growth_traction.toml")
    done = run_cli("run", scene, *GROWTH_CLI, "--set", f"output.directory='{tmp_path / 'whole'}'", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    reference = json.loads((tmp_path / "whole" / "growth_h5" / "metrics.json").read_text())
    out = tmp_path / "killed"
    process = start_cli("run", scene, *GROWTH_CLI, "--set", f"output.directory='{out}'", cwd=tmp_path)
    wait_for_checkpoint(process, out / "growth_h5.checkpoint")
    process.kill()  # SIGKILL: nothing of the run's own clean-up happens
    process.communicate()
    assert not (out / "growth_h5").exists() and (out / "growth_h5.partial").exists()
    done = run_cli("run", scene, *GROWTH_CLI, "--set", f"output.directory='{out}'", "--resume", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    resumed = json.loads((out / "growth_h5" / "metrics.json").read_text())
    assert resumed["resumed_from_load_factor"] > 0
    for key in ("fa_displacement_mean_um", "fa_principal_stress_gauss_mean_Pa", "newton_iterations",
                "network_saddle_escapes"):
        assert abs(resumed[key] - reference[key]) <= 1e-10 * abs(reference[key]), key
    assert sorted(p.name for p in out.iterdir()) == ["growth_h5"]  # no partial, no checkpoint left


@pytest.mark.parametrize("signum, code, word", [(signal.SIGINT, 130, "interrupted"),
                                                (signal.SIGTERM, 143, "terminated")])
def test_a_signal_exits_with_its_code_one_line_and_keeps_the_checkpoint(tmp_path, signum, code, word):
    """Ctrl-C ended in a `petsc4py.PETSc.Error: error code 101` traceback and status.json
    said so; SIGTERM (a scheduler's time limit) exited 143 silently and wrote no .failed/."""
    only_rank_zero()
    scene = str(REPO / "demos" / "continuum_sweep.toml")
    args = ["run", scene, "--quiet", "--set", "output.checkpoint_every=1", "--set", "output.pictures=false",
            "--set", f"output.directory='{tmp_path}'"]
    process = start_cli(*args, cwd=tmp_path)
    wait_for_checkpoint(process, tmp_path / "continuum_h10.checkpoint", steps=2)
    process.send_signal(signum)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == code, stderr
    assert word in stderr and "Traceback" not in stderr and "PETSC ERROR" not in stderr, stderr
    assert (tmp_path / "continuum_h10.checkpoint" / "checkpoint.json").exists()
    assert not (tmp_path / "continuum_h10").exists() and not (tmp_path / "continuum_h10.partial").exists()
    status = json.loads((tmp_path / "continuum_h10.failed" / "status.json").read_text())
    assert status["message"].startswith(word) and "error code" not in status["message"]
    done = run_cli(*args, "--resume", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert json.loads((tmp_path / "continuum_h10" / "metrics.json").read_text())["resumed_from_load_factor"] > 0
    done = run_cli(*args, "--resume", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert json.loads((tmp_path / "continuum_h10" / "metrics.json").read_text())["resumed_from_load_factor"] > 0


def test_networks_compile_fills_the_kernel_cache(tmp_path):
    """Compiled once before an MPI job, the kernels are read by every rank, not compiled by each."""
    only_rank_zero()
    done = run_cli("networks", "compile", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    cache = done.stdout.strip().rsplit(" ", 1)[-1]
    assert cache and any(p.name.startswith("batch.evaluate_batch") and p.suffix == ".nbi"
                         for p in Path(cache).rglob("*"))


def test_a_failure_on_one_rank_alone_ends_the_job(tmp_path):
    """Rank 1 fails while rank 0 waits in a collective call: the job is aborted (after
    the handshake's wait) with the code and the message, instead of hanging."""
    only_serial()
    script = tmp_path / "one_rank_fails.py"
    script.write_text(
        "from mpi4py import MPI\n"
        "from fenicsfiber import cli\n"
        "cli._fail_comm = MPI.COMM_WORLD.Dup()\n"
        "if MPI.COMM_WORLD.rank == 1:\n"
        "    cli._fail('only rank 1 failed', 3)\n"
        "MPI.COMM_WORLD.Barrier()  # rank 0 waits here for ever unless the job is aborted\n")
    start = time.monotonic()
    done = subprocess.run([str(REPO / ".venv" / "bin" / "mpirun"), "-n", "2", sys.executable, str(script)],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path, env=clean_env())
    assert done.returncode == 3 and "only rank 1 failed (rank 1)" in done.stderr, done.stderr
    assert time.monotonic() - start < 60


def test_sigterm_to_mpirun_ends_every_rank_as_terminated(tmp_path):
    """A scheduler's SIGTERM reaches mpirun, which passes it to every rank: each exits 143
    with one line, the checkpoint is kept and status.json says 'terminated'."""
    only_serial()
    args = ["run", str(REPO / "demos" / "continuum_sweep.toml"), "--quiet", "--set", "loading.steps=60",
            "--set", "output.checkpoint_every=1", "--set", "output.pictures=false",
            "--set", f"output.directory='{tmp_path}'"]
    process = subprocess.Popen([str(REPO / ".venv" / "bin" / "mpirun"), "-n", "2", sys.executable, "-m", "fenicsfiber",
                                *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                               env=clean_env())
    wait_for_checkpoint(process, tmp_path / "continuum_h10.checkpoint", steps=2)
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 143, stderr
    for rank in (0, 1):
        assert f"terminated by SIGTERM (the last checkpoint, if any, is kept) (rank {rank})" in stderr, stderr
    assert "Traceback" not in stderr and "PETSC ERROR" not in stderr
    status = json.loads((tmp_path / "continuum_h10.failed" / "status.json").read_text())
    assert status["message"].startswith("terminated")
    assert (tmp_path / "continuum_h10.checkpoint" / "checkpoint.json").exists()
