"""DOLFINx from the environment (fenicsfiber.environment, pyproject.toml)."""

import json
import subprocess
import sys

import pytest
from mpi4py import MPI

from conftest import REPO, clean_env
from fenicsfiber.environment import check_dolfinx


def test_installing_next_to_an_existing_dolfinx_adds_no_second_one(tmp_path):
    """pip resolves the package (with and without the wheel extra) from what this venv
    has, offline: it installs fenicsfiber and nothing else, no DOLFINx and no MPI."""
    if MPI.COMM_WORLD.rank != 0:
        pytest.skip("one rank runs pip")
    for target in (str(REPO), f"{REPO}[wheel]"):
        report = tmp_path / "report.json"
        done = subprocess.run([sys.executable, "-m", "pip", "install", "--dry-run", "--no-index",
                               "--no-build-isolation", "--quiet", "--report", str(report), target],
                              capture_output=True, text=True, timeout=300, env=clean_env())
        assert done.returncode == 0, done.stderr
        names = [item["metadata"]["name"] for item in json.loads(report.read_text())["install"]]
        assert names == ["fenicsfiber"], (target, names)


def test_an_old_dolfinx_is_named_with_what_to_install():
    with pytest.raises(ImportError, match=r"needs DOLFINx >= 0\.11, found 0\.10\.0; install .*fenicsfiber\[wheel\]"):
        check_dolfinx("0.10.0")
    assert check_dolfinx("0.11.0.post0") == "0.11.0.post0"


def test_a_missing_dolfinx_is_one_clear_line(tmp_path):
    if MPI.COMM_WORLD.rank != 0:
        pytest.skip("one rank starts the child process")
    code = ("import sys; sys.modules['dolfinx'] = None\n"  # as if DOLFINx were not installed
            "from fenicsfiber.cli import main\n"
            f"sys.exit(main(['run', {str(REPO / 'demos' / 'continuum_sweep.toml')!r}]))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          env=clean_env(), cwd=tmp_path)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.count("\n") == 1 and "needs DOLFINx" in done.stderr and "conda" in done.stderr
