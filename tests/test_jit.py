"""The form cache survives compiles killed midway and compiles running side by side
(fenicsfiber.jit).  Each test compiles an expression no cache holds (a random constant
baked into it) into a cache folder of its own."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from mpi4py import MPI

from conftest import REPO, clean_env

# one expression per test and process: a module name no cache holds yet
SCRIPT = textwrap.dedent("""
    import mpi4py.MPI as MPI
    import sys, time
    import numpy as np, ufl
    from dolfinx import fem, mesh
    from fenicsfiber import jit

    def unique_expression(value):
        domain = mesh.create_unit_cube(MPI.COMM_SELF, 1, 1, 1, mesh.CellType.hexahedron)
        u = fem.Function(fem.functionspace(domain, ("Lagrange", 1, (3,))))
        F = ufl.Identity(3) + ufl.grad(u)
        return domain, ufl.exp(value * ufl.tr(F.T * F)) * ufl.det(F) ** value

    def compile_it(value, cache, plain=False, timeout=None):
        domain, e = unique_expression(value)
        options = {"cache_dir": cache, **({"timeout": timeout} if timeout else {})}
        points = np.zeros((1, 3))
        if plain:
            return fem.Expression(e, points, jit_options=options)
        return jit.expression(e, points, jit_options=options)
""")


def only_rank_zero():
    if MPI.COMM_WORLD.rank != 0:
        pytest.skip("compiles on rank 0 alone (COMM_SELF)")


@pytest.fixture
def helpers(tmp_path):
    namespace = {}
    exec(SCRIPT, namespace)
    return namespace


def python(code, **kwargs):
    return subprocess.Popen([sys.executable, "-c", SCRIPT + textwrap.dedent(code)], env=clean_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, **kwargs)


def module_name(helpers, value, tmp_path):
    """The module name of the expression with ``value``, learnt by compiling it in a
    scratch cache (the name does not depend on the cache folder)."""
    scratch = tmp_path / "scratch"
    helpers["compile_it"](value, scratch)
    (c_file,) = scratch.glob("libffcx_expressions_*.c")
    return c_file.stem


def test_a_compile_killed_midway_does_not_break_the_next(tmp_path, helpers):
    """A compile SIGKILLed after it claimed its module (the .c without its marker): the
    next run compiles the module at once instead of failing after DOLFINx's wait."""
    only_rank_zero()
    cache, value = tmp_path / "cache", float(np.random.default_rng().uniform(1, 2))
    child = python(f"""
        import ffcx.codegeneration.jit as fj
        def stuck(*args, **kwargs):
            time.sleep(600)
        fj._compile_objects = stuck
        compile_it({value!r}, {str(cache)!r})
    """)
    deadline = time.monotonic() + 120
    while not list(cache.glob("libffcx_expressions_*.c")):
        assert child.poll() is None, child.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.1)
    child.send_signal(signal.SIGKILL)
    child.wait()
    (claimed,) = cache.glob("libffcx_expressions_*.c")
    assert not claimed.with_suffix(".c.cached").exists()
    assert json.loads((cache / "fenicsfiber-jit.lock").read_text())["pid"] == child.pid
    # DOLFINx alone waits for the dead compile and fails (a short wait for the test)
    with pytest.raises((RuntimeError, TimeoutError), match="timed out"):
        helpers["compile_it"](value, cache, plain=True, timeout=2)
    start = time.monotonic()
    compiled = helpers["compile_it"](value, cache)
    assert compiled is not None and time.monotonic() - start < 60
    assert claimed.with_suffix(".c.cached").exists()
    assert (cache / "fenicsfiber-jit.lock").read_text() == ""


def test_a_stale_claim_from_another_tool_is_cleared(tmp_path, helpers):
    """An unfinished .c older than the compile timeout, with no record of who made it,
    is stale: cleared and compiled again."""
    only_rank_zero()
    from fenicsfiber import jit

    value = float(np.random.default_rng().uniform(2, 3))
    name = module_name(helpers, value, tmp_path)
    cache = tmp_path / "cache"
    cache.mkdir()
    planted = cache / f"{name}.c"
    planted.write_text("")
    old = time.time() - jit.JIT_TIMEOUT_S - 10
    os.utime(planted, (old, old))
    assert helpers["compile_it"](value, cache) is not None
    assert planted.with_suffix(".c.cached").exists()


def test_an_interrupted_compile_leaves_nothing_behind(tmp_path, helpers, monkeypatch):
    only_rank_zero()
    import ffcx.codegeneration.jit as ffcx_jit

    value, cache = float(np.random.default_rng().uniform(3, 4)), tmp_path / "cache"

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(ffcx_jit, "_compile_objects", interrupted)
        with pytest.raises(KeyboardInterrupt):
            helpers["compile_it"](value, cache)
    assert not list(cache.glob("libffcx_*.c"))
    assert helpers["compile_it"](value, cache, timeout=2) is not None


def test_two_processes_compiling_one_new_expression_both_succeed(tmp_path):
    only_rank_zero()
    value, cache = float(np.random.default_rng().uniform(4, 5)), tmp_path / "cache"
    code = f"""
        import ffcx.codegeneration.jit as fj
        compile_objects = fj._compile_objects
        def slow(*args, **kwargs):  # a compile slower than DOLFINx's own 10 s wait
            time.sleep(12)
            return compile_objects(*args, **kwargs)
        fj._compile_objects = slow
        compile_it({value!r}, {str(cache)!r})
        print("compiled")
    """
    children = [python(code), python(code)]
    outputs = [child.communicate(timeout=300) for child in children]
    for child, (out, err) in zip(children, outputs):
        assert child.returncode == 0, err
        assert "compiled" in out
    assert len(list(cache.glob("libffcx_expressions_*.c.cached"))) == 1
