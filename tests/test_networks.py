"""The fiber-network kernel's first pieces: fiber law, container, library file, measures."""

import sys

import numpy as np
import pytest

from fenicsfiber.errors import SceneError
from fenicsfiber.networks import FiberParameters, Network, fiber_force, fiber_stiffness, load_library, save_library
from fenicsfiber.networks.measures import alignment_2d, orientation_tensor
from network_oracles import boundary_forces, volume_averaged_stress


def face_points(rng, n):
    """Random points on the faces of [−0.5, 0.5]³."""
    p = rng.uniform(-0.5, 0.5, (n, 3))
    axis = rng.integers(0, 3, n)
    p[np.arange(n), axis] = rng.choice([-0.5, 0.5], n)
    return p


def boundary_only_network(rng, fibers=40):
    """Fibers joining points on the cube faces: no interior node, so always in equilibrium."""
    nodes = face_points(rng, 2 * fibers)
    return Network(nodes, np.arange(2 * fibers).reshape(-1, 2), np.ones(2 * fibers, bool))


def random_rotation(rng):
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_fiber_law_formula_and_tangent():
    EfAf, B = 2.0, 3.0
    lam = np.linspace(0.6, 1.5, 19)
    # the law stiffens exponentially in the Green strain: F(E) grows by e^(B ΔE) far from rest
    assert fiber_force(3.0, EfAf, B) / fiber_force(2.8, EfAf, B) == pytest.approx(
        np.exp(B * 0.5 * (3.0**2 - 2.8**2)), rel=1e-4)
    assert fiber_force(1.0, EfAf, B) == 0.0
    h = 1e-6
    fd = (fiber_force(lam + h, EfAf, B) - fiber_force(lam - h, EfAf, B)) / (2 * h)
    assert np.allclose(fiber_stiffness(lam, EfAf, B), fd, rtol=1e-8)
    # small strain: F ≈ Ef Af (λ − 1); compression is soft (|F(1−ε)| < F(1+ε))
    assert fiber_force(1 + 1e-6, EfAf, B) == pytest.approx(EfAf * 1e-6, rel=1e-5)
    assert abs(fiber_force(0.8, EfAf, B)) < fiber_force(1.2, EfAf, B)


@pytest.mark.parametrize("field, kwargs", [("fibers.B", {"B": 0.0}), ("fibers.EfAf", {"EfAf": -1.0}),
                                           ("fibers.fiber_radius", {"fiber_radius": 0.0})])
def test_fiber_parameters_validation(field, kwargs):
    base = {"EfAf": 1.0, "B": 0.2, "volume_fraction": 0.01, "fiber_radius": 0.1}
    with pytest.raises(SceneError, match=field.replace(".", r"\.")):
        FiberParameters(**{**base, **kwargs})
    p = FiberParameters(**base)
    assert p.rve_side(100.0) == pytest.approx(np.sqrt(100.0 * np.pi * 0.01 / 0.01))


def test_boundary_sum_stress_equals_affine_fiber_sum():
    rng = np.random.default_rng(0)
    net = boundary_only_network(rng)
    F = np.array([[1.2, 0.3, 0.0], [0.0, 0.9, 0.1], [0.05, 0.0, 1.05]])
    J = np.linalg.det(F)
    x = net.nodes @ F.T
    EfAf, B, a = 1.5, 3.0, 7.0
    sigma = volume_averaged_stress(x, boundary_forces(net.nodes, x, net.fibers, EfAf, B), net.boundary, J, a)
    d = x[net.fibers[:, 1]] - x[net.fibers[:, 0]]
    l = np.linalg.norm(d, axis=1)
    T = fiber_force(l / net.lengths, EfAf, B)
    expected = np.einsum("f,fi,fj->ij", T / l, d, d) / (J * a**2)
    assert np.allclose(sigma, expected, rtol=1e-12, atol=1e-15)
    assert np.allclose(sigma, sigma.T, atol=1e-14)
    zero = volume_averaged_stress(net.nodes, boundary_forces(net.nodes, net.nodes, net.fibers, EfAf, B),
                                  net.boundary, 1.0, a)
    assert np.abs(zero).max() == 0.0


def test_boundary_sum_stress_is_objective():
    rng = np.random.default_rng(1)
    net = boundary_only_network(rng)
    F = np.eye(3) + 0.2 * rng.standard_normal((3, 3))
    R = random_rotation(rng)

    def stress(G):
        x = net.nodes @ G.T
        f = boundary_forces(net.nodes, x, net.fibers, 1.0, 0.2)
        return volume_averaged_stress(x, f, net.boundary, np.linalg.det(G), 3.0)

    assert np.allclose(stress(R @ F), R @ stress(F) @ R.T, atol=1e-13)


def test_orientation_tensor_limits():
    rng = np.random.default_rng(2)
    n = 20000
    directions = rng.standard_normal((n, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    nodes = np.concatenate([-0.2 * directions, 0.2 * directions])
    fibers = np.column_stack([np.arange(n), np.arange(n) + n])
    omega = orientation_tensor(nodes, fibers)
    assert np.trace(omega) == pytest.approx(1.0)
    assert np.allclose(np.linalg.eigvalsh(omega), 1 / 3, atol=0.01)
    alpha, _ = alignment_2d(nodes, fibers)
    assert alpha < 0.05
    aligned = np.zeros_like(nodes)
    aligned[:n, 2], aligned[n:, 2] = -0.2, 0.2
    aligned[:, 0] = np.tile(rng.uniform(-0.4, 0.4, n), 2)
    assert np.allclose(np.linalg.eigvalsh(orientation_tensor(aligned, fibers)), [0, 0, 1], atol=1e-12)


def test_stretch_aligns_fibers_along_stretch():
    rng = np.random.default_rng(3)
    n = 5000
    nodes = rng.uniform(-0.3, 0.3, (2 * n, 3))
    fibers = np.column_stack([np.arange(n), np.arange(n) + n])
    alpha0, _ = alignment_2d(nodes, fibers)
    F = np.diag([1.0, 1.4, 1 / 1.4])
    alpha, direction = alignment_2d(nodes @ F.T, fibers)
    assert alpha > alpha0 + 0.3
    assert abs(direction[1]) > 0.99  # principal direction follows the y stretch


def test_network_validation():
    nodes = np.array([[-0.5, 0, 0], [0.5, 0, 0]])
    with pytest.raises(ValueError, match="nodes"):
        Network(nodes[:, :2], np.array([[0, 1]]), np.ones(2, bool))
    with pytest.raises(ValueError, match="fibers"):
        Network(nodes, np.array([[0, 2]]), np.ones(2, bool))
    with pytest.raises(ValueError, match="boundary"):
        Network(nodes, np.array([[0, 1]]), np.ones(3, bool))
    with pytest.raises(ValueError, match="interior nodes must lie in the cube"):
        Network(2 * nodes, np.array([[0, 1]]), np.array([True, False]))
    with pytest.raises(ValueError, match="boundary nodes must lie on a face"):
        Network(0.5 * nodes, np.array([[0, 1]]), np.ones(2, bool))
    Network(2 * nodes, np.array([[0, 1]]), np.ones(2, bool))  # outside seeds may be boundary nodes
    with pytest.raises(ValueError, match="positive length"):
        Network(np.full((2, 3), 0.5), np.array([[0, 1]]), np.ones(2, bool))


def test_library_round_trip(tmp_path):
    rng = np.random.default_rng(4)
    nets = [boundary_only_network(rng, 5), boundary_only_network(rng, 7)]
    path = save_library(tmp_path / "lib.npz", nets, "test", {"fibers": [5, 7]}, seed=4)
    loaded, meta = load_library(path)
    digest = meta.pop("sha256")
    assert meta == {"generator": "test", "parameters": {"fibers": [5, 7]}, "seed": 4, "count": 2}
    assert len(digest) == 64 and int(digest, 16) >= 0
    for a, b in zip(nets, loaded):
        assert np.array_equal(a.nodes, b.nodes) and np.array_equal(a.fibers, b.fibers)
    assert not list(tmp_path.glob("*.tmp*"))
    # one node moved, the metadata kept: the checksum tells
    with np.load(path) as data:
        arrays = dict(data)
    arrays["nodes_1"] = arrays["nodes_1"].copy()
    arrays["nodes_1"][0, 0] += 1e-12
    np.savez(tmp_path / "edited.npz", **arrays)
    from fenicsfiber.networks.network import CorruptLibrary

    with pytest.raises(CorruptLibrary, match="do not match the checksum"):
        load_library(tmp_path / "edited.npz")


def truncated(path):
    path.write_bytes(path.read_bytes()[:200])


def other_arrays(path):
    np.savez(path, nodes=np.zeros((2, 3)))


@pytest.mark.parametrize("damage", [truncated, lambda path: path.write_bytes(b""), other_arrays])
def test_a_corrupt_cached_library_is_generated_again(tmp_path, monkeypatch, caplog, damage):
    """A truncated, emptied or foreign library in $FENICSFIBER_CACHE failed every later run
    (BadZipFile, EOFError, KeyError 'metadata') and was never generated again."""
    from mpi4py import MPI

    from fenicsfiber.scenes.fiber_model import NetworkSpec, cached_library

    monkeypatch.setenv("FENICSFIBER_CACHE", str(tmp_path))
    from fenicsfiber.networks.library import generator_parameters

    spec = NetworkSpec(count=3, seed=5, generator=generator_parameters("delaunay", {}))
    first = cached_library("delaunay", spec, MPI.COMM_SELF)
    (path,) = (tmp_path / "networks").glob("delaunay-*.npz")
    good = path.read_bytes()
    damage(path)
    with caplog.at_level("WARNING", logger="fenicsfiber.scenes.fiber_model"):
        again = cached_library("delaunay", spec, MPI.COMM_SELF)
    assert str(path) in caplog.text and "generating it again" in caplog.text
    assert path.read_bytes() == good  # the same seeded library, whole
    assert len(again.networks) == len(first.networks) == 3


def test_kernel_imports_no_dolfinx():
    import subprocess

    code = "import fenicsfiber.networks.measures, sys; print('dolfinx' in sys.modules, 'ufl' in sys.modules)"
    from conftest import clean_env

    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=clean_env(), timeout=120)
    assert done.stdout.split() == ["False", "False"], done.stderr


def test_numba_cache_follows_every_kernel_source(tmp_path):
    """numba's cache checks only a function's own file: the package keys its cache
    folder by all its sources, so editing kernel.py also recompiles batch.py's driver."""
    import os
    import shutil
    from pathlib import Path

    import numba

    import fenicsfiber.networks as networks

    here = Path(networks.__file__).parent
    assert numba.config.CACHE_DIR == os.environ["NUMBA_CACHE_DIR"]
    if networks._numba_cache_chosen:
        assert os.environ["NUMBA_CACHE_DIR"] == networks._numba_cache_dir(here)
    copy = tmp_path / "networks"
    shutil.copytree(here, copy, ignore=shutil.ignore_patterns("__pycache__"))
    before = networks._numba_cache_dir(copy)
    assert before == networks._numba_cache_dir(here)
    with open(copy / "kernel.py", "a") as f:
        f.write("\n# an edit\n")
    assert networks._numba_cache_dir(copy) != before
