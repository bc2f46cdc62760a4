"""Network generators against the paper's statistics table (docs/model.md §3)."""

import numpy as np
import pytest

from fenicsfiber.errors import SceneError
from fenicsfiber.networks.generators import clean_network
from fenicsfiber.networks.library import PAPER_STATISTICS, generate, statistics
from fenicsfiber.networks.network import load_library

from conftest import RANK_FREE

pytestmark = RANK_FREE

COUNT = 12


@pytest.fixture(scope="module", params=["growth", "delaunay"])
def library(request):
    networks, _ = generate(request.param, COUNT, seed=2016)
    return request.param, networks


def test_statistics_match_paper(library):
    kind, networks = library
    ours, paper = statistics(networks), PAPER_STATISTICS[kind]
    for key in ("fibers", "fiber_length", "total_length", "connectivity"):
        mean, sd = paper[key]
        # growth connectivity is exactly 3 in the paper; collapsing fibers shorter than
        # 0.02 (solver robustness) leaves ~4 % degree-4 crosslinks: within 2 %
        assert abs(ours[key][0] - mean) <= max(sd, 0.02 * mean), (key, ours[key], paper[key])
    assert ours["bare_face_fraction"] == 0.0  # every network is anchored on every face
    for ours_eig, mean, sd in zip(ours["eigenvalues"][0], *paper["eigenvalues"]):
        assert abs(ours_eig - mean) <= sd


def test_clipped_delaunay_crosses_the_faces_as_cauchy_crofton_says():
    # isotropic straight fibers of total length L in the unit cube cross its faces 3 L
    # times on average; with the box twice the cube every cut point is such a crossing.
    # This is why clipped libraries cannot have the paper's 470 fibers of mean 0.38:
    # their stubs (one per crossing) pull the mean length down to ~0.25
    networks, _ = generate("delaunay", 12, seed=7, boundary="clip")
    crossings = np.mean([n.boundary.sum() for n in networks])
    total = np.mean([n.total_length for n in networks])
    assert abs(crossings - 3.0 * total) <= 0.06 * 3.0 * total, (crossings, total)
    for net in networks:  # cut points lie on the faces, the rest inside
        assert np.allclose(np.max(np.abs(net.nodes[net.boundary]), axis=1), 0.5)
        assert np.all(np.max(np.abs(net.nodes[~net.boundary]), axis=1) < 0.5)
    assert statistics(networks)["fiber_length"][0] < 0.3


def test_networks_are_clean(library):
    kind, networks = library
    for net in networks:
        degree = np.bincount(net.fibers.ravel(), minlength=len(net.nodes))
        assert np.all(degree[net.boundary] >= 1)
        assert np.all(degree[~net.boundary] >= 3)  # no dangling, no kinks
        on_face_or_outside = np.max(np.abs(net.nodes), axis=1) >= 0.5 - 1e-9
        assert np.array_equal(on_face_or_outside, net.boundary)
        if kind == "growth":
            assert np.mean(degree[~net.boundary] == 3) > 0.94
            assert net.lengths[~np.any(net.boundary[net.fibers], axis=1)].min() >= 0.02 - 1e-12


def test_generation_is_reproducible():
    a, _ = generate("growth", 2, seed=5)
    b, _ = generate("growth", 2, seed=5)
    c, _ = generate("growth", 2, seed=6)
    assert all(np.array_equal(x.nodes, y.nodes) for x, y in zip(a, b))
    assert not np.array_equal(a[0].nodes, c[0].nodes)


def test_clean_network_prunes_and_merges():
    # boundary(0) - 1 - 2 - boundary(3) with a dangling 4 off node 1 and a floating pair 5-6
    nodes = np.array([[-0.5, 0, 0], [-0.2, 0, 0], [0.1, 0, 0], [0.5, 0, 0], [-0.2, 0.2, 0],
                      [0, 0.1, 0.1], [0.1, 0.1, 0.1]])
    net = clean_network(nodes, np.array([[0, 1], [1, 2], [2, 3], [1, 4], [5, 6]]))
    assert len(net.nodes) == 2 and net.fibers.tolist() == [[0, 1]] and net.boundary.all()


def test_bare_faces_counts_faces_without_a_boundary_node(library):
    # one fiber from the −x face to the +x face: the four y and z faces are bare
    nodes = np.array([[-0.5, 0.1, 0.0], [0.5, -0.1, 0.2]])
    net = clean_network(nodes, np.array([[0, 1]]))
    assert net.bare_faces() == 4
    kind, networks = library
    assert all(n.bare_faces() == 0 for n in networks)


def test_delaunay_draws_that_miss_a_face_are_drawn_again():
    from fenicsfiber.networks.generators import _delaunay_draw

    # a thin shell (margin 0.03) holds ~7 seeds: about a third of the raw draws leave a
    # face without a boundary node
    rng = np.random.default_rng(3)
    assert any(_delaunay_draw(rng, 73.0, 0.03, 0.18, "clip").bare_faces() > 0 for _ in range(20))
    networks, _ = generate("delaunay", 3, seed=3, margin=0.03, points=73.0, spacing=0.18, boundary="clip")
    assert all(n.bare_faces() == 0 for n in networks)
    with pytest.raises(SceneError, match="anchored on all six"):
        generate("delaunay", 1, seed=3, margin=0.0005, points=20.0, spacing=0.1)


def test_delaunay_seed_boundary_keeps_the_stars_of_the_inside_seeds():
    (net,), used = generate("delaunay", 1, seed=4)
    assert used["boundary"] == "seed"
    inside = ~net.boundary
    assert inside.sum() == round(used["points"])  # every inside seed is a crosslink
    assert np.all(np.any(inside[net.fibers], axis=1))  # no fiber joins two outside seeds
    assert np.all(np.max(np.abs(net.nodes[net.boundary]), axis=1) > 0.5)  # whole fibers


def test_bad_generator_input():
    with pytest.raises(SceneError, match="network type"):
        generate("voronoi", 1, 0)
    with pytest.raises(SceneError, match="count"):
        generate("growth", 0, 0)
    with pytest.raises(SceneError, match="unknown growth"):
        generate("growth", 1, 0, spacing=0.1)
    with pytest.raises(SceneError, match="boundary must be one of"):
        generate("delaunay", 1, 0, boundary="cut")
    with pytest.raises(SceneError, match=r"margin must be a number in \[0.0, 2.0\]"):
        generate("delaunay", 1, 0, margin=-0.1)
    with pytest.raises(SceneError, match=r"growth generator: step must be a number in \[0.0001, 0.5\]"):
        generate("growth", 1, 0, step=0.0)
    with pytest.raises(SceneError, match="seeds must be an integer"):
        generate("growth", 1, 0, seeds=10.5)


def test_cli_generate_and_stats(tmp_path):
    from fenicsfiber.cli import main

    lib = tmp_path / "lib.npz"
    assert main(["networks", "generate", "--type", "delaunay", "--count", "2", "--seed", "3", "-o", str(lib)]) == 0
    assert main(["networks", "stats", str(lib)]) == 0
    clipped = tmp_path / "clipped.npz"
    assert main(["networks", "generate", "--type", "delaunay", "--count", "1", "--seed", "3", "-o", str(clipped),
                 "--set", "boundary=clip"]) == 0
    networks, meta = load_library(clipped)
    assert meta["parameters"]["boundary"] == "clip"
    assert np.allclose(np.max(np.abs(networks[0].nodes[networks[0].boundary]), axis=1), 0.5)
    assert main(["networks", "generate", "--type", "growth", "--count", "1", "--seed", "3", "-o",
                 str(tmp_path / "bad.npz"), "--set", "step=-1"]) == 2
    assert not (tmp_path / "bad.npz").exists()  # nothing half-written
