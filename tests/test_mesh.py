import numpy as np
import pytest
from dolfinx import mesh as dmesh
from mpi4py import MPI

from fenicsfiber.errors import SceneError
from fenicsfiber.mesh import FACET_TAGS, GelGeometry, build_gel_mesh, gel_node_coordinates, write_gel_msh


def owned_count(gel, dim, entities):
    im = gel.mesh.topology.index_map(dim)
    return gel.mesh.comm.allreduce(int(np.sum(entities < im.size_local)), op=MPI.SUM)


@pytest.mark.parametrize("thickness", [10.0, 0.7, 123.4])
def test_tag_counts_and_one_element_through_width(thickness):
    g = GelGeometry(thickness=thickness, fine_size=1.0, coarse_size=6.0)
    gel = build_gel_mesh(g)
    x, y = gel_node_coordinates(g)
    nx, ny = len(x) - 1, len(y) - 1
    expected = {"left": ny, "right": ny, "bottom": nx, "top": nx, "front": nx * ny, "back": nx * ny}
    for name, count in expected.items():
        assert owned_count(gel, 2, gel.facet_tags.find(FACET_TAGS[name])) == count, name
    assert gel.mesh.topology.index_map(3).size_global == nx * ny
    from fenicsfiber.mesh.gel import estimated_size

    # the estimate that guards memory counts the same cells without making the mesh
    cells, nodes = estimated_size(g)
    assert cells == nx * ny and nodes == gel.mesh.geometry.index_map().size_global
    z = gel.mesh.geometry.x[:, 2]
    assert np.all(np.isclose(z, 0.0) | np.isclose(z, g.width))
    assert np.isclose(gel.mesh.comm.allreduce(gel.mesh.geometry.x[:, 1].max(), op=MPI.MAX), thickness)


@pytest.mark.parametrize("fine_size, expected", [(0.6, 22), (1.0, 14), (1.5, 10)])
def test_fa_node_count(fine_size, expected):
    gel = build_gel_mesh(GelGeometry(thickness=10.0, fine_size=fine_size, coarse_size=max(4.0, fine_size)))
    vertices = dmesh.locate_entities_boundary(gel.mesh, 0, gel.top_fa_marker())
    assert owned_count(gel, 0, vertices) == expected


def test_refined_region_element_sizes():
    g = GelGeometry(thickness=30.0)
    x, y = gel_node_coordinates(g)
    in_x = x[:-1] < g.refined_length - 1e-9
    assert np.allclose(np.diff(x)[in_x], g.fine_size)
    in_y = y[:-1] >= g.thickness - g.refined_depth - 1e-9
    dy = np.diff(y)[in_y]
    assert np.all(dy <= g.fine_size + 1e-12) and np.allclose(dy, dy[0])
    # grading: neighbours differ by at most the growth rate, and the far field reaches coarse size
    for nodes in (x, y):
        h = np.diff(nodes)
        ratio = np.maximum(h[1:] / h[:-1], h[:-1] / h[1:])
        assert ratio.max() <= g.growth_rate * 1.05
    assert np.diff(x).max() == pytest.approx(g.coarse_size, rel=0.1)


def test_cells_in_refined_region_have_fine_size():
    g = GelGeometry(thickness=10.0)
    gel = build_gel_mesh(g)
    m = gel.mesh
    cells = dmesh.locate_entities(
        m, 3, lambda X: (X[0] <= g.refined_length + 1e-9) & (X[1] >= g.thickness - g.refined_depth - 1e-9)
    )
    geom = m.geometry.x[m.geometry.dofmaps[0][cells]]
    extent = geom.max(axis=1) - geom.min(axis=1)
    assert np.allclose(extent[:, 0], 0.6)
    assert np.all(extent[:, 1] <= 0.6 + 1e-12)
    assert m.comm.allreduce(len(cells[cells < m.topology.index_map(3).size_local]), op=MPI.SUM) == 40 * 9


@pytest.mark.parametrize("field, value", [("thickness", 0.0), ("thickness", -1.0), ("fine_size", -0.6),
                                          ("width", float("nan")), ("fa_end", 30.0), ("coarse_size", 0.1)])
def test_bad_geometry_names_field(field, value):
    with pytest.raises(SceneError, match=field):
        GelGeometry(**{field: value})


def test_write_msh(tmp_path):
    if MPI.COMM_WORLD.rank != 0:
        pytest.skip("one rank writes the file / starts the child process")
    path = write_gel_msh(GelGeometry(thickness=5.0, fine_size=1.5, coarse_size=6.0), tmp_path / "gel.msh")
    text = path.read_text()
    assert "$Elements" in text and '"top"' in text


def corner_jacobians(gel):
    """Scaled Jacobian determinant at each corner of each local hexahedron (DOLFINx's
    tensor-product vertex order: v0 = (0,0,0), v1 = (1,0,0), v2 = (0,1,0), v4 = (0,0,1))."""
    x = gel.mesh.geometry.x[gel.mesh.geometry.dofmaps[0]]  # (cells, 8, 3)
    scaled = []
    for c in range(8):
        i, j, k = c & 1, (c >> 1) & 1, (c >> 2) & 1
        edges = [x[:, c ^ bit] - x[:, c] for bit in (1, 2, 4)]
        # the edge towards the other side points "backwards" where the corner sits at 1
        edges = [e * (-1.0 if s else 1.0) for e, s in zip(edges, (i, j, k))]
        det = np.einsum("ni,ni->n", np.cross(edges[0], edges[1]), edges[2])
        scaled.append(det / np.prod([np.linalg.norm(e, axis=1) for e in edges], axis=0))
    return np.array(scaled)


@pytest.mark.parametrize("thickness, extra", [(0.7, {}), (10.0, {}), (123.4, {}), (10.0, {"refined_length": 75.0}),
                                              (3.0, {"growth_rate": 1.0, "coarse_size": 1.0})])
def test_local_layout_is_a_valid_hexahedral_block(thickness, extra):
    import dolfinx.fem as fem
    import ufl

    g = GelGeometry(thickness=thickness, layout="local", **{"fine_size": 1.0, "coarse_size": 6.0, **extra})
    gel = build_gel_mesh(g)
    m = gel.mesh

    def total(form):
        return m.comm.allreduce(fem.assemble_scalar(fem.form(form)), op=MPI.SUM)

    assert total(1.0 * ufl.dx(domain=m)) == pytest.approx(g.length * g.width * thickness, rel=1e-12)
    faces = {"left": g.width * thickness, "right": g.width * thickness, "bottom": g.length * g.width,
             "top": g.length * g.width, "front": g.length * thickness, "back": g.length * thickness}
    for name, area in faces.items():
        ds = ufl.ds(domain=m, subdomain_data=gel.facet_tags, subdomain_id=FACET_TAGS[name])
        assert total(1.0 * ds) == pytest.approx(area, rel=1e-12), name
    z = m.geometry.x[:, 2]
    assert np.all(np.isclose(z, 0.0) | np.isclose(z, g.width))  # one element through the width
    quality = corner_jacobians(gel)
    assert m.comm.allreduce(float(quality.min()), op=MPI.MIN) > 0.25  # none inverted or collapsed
    vertices = dmesh.locate_entities_boundary(m, 0, gel.top_fa_marker())
    assert owned_count(gel, 0, vertices) == 14  # the FA band's 7 node lines × 2, as in the tensor layout


def test_local_layout_keeps_the_tensor_layouts_refined_elements_and_drops_far_ones():
    """At the paper's sizes the refined patch is the tensor layout's 40 columns × 9 rows
    (plus a tenth row below, for the even counts the quad recombination needs); at
    h = 200 µm the whole mesh has fewer than half the tensor layout's cells."""
    tensor, local = (build_gel_mesh(GelGeometry(thickness=200.0, layout=layout)) for layout in ("tensor", "local"))
    g = local.geometry

    def refined(gel):
        m = gel.mesh
        owned = np.arange(m.topology.index_map(3).size_local)
        corners = m.geometry.x[m.geometry.dofmaps[0][owned]]
        inside = np.all((corners[:, :, 0] <= g.refined_length + 1e-9)
                        & (corners[:, :, 1] >= g.thickness - g.refined_depth - 1e-9), axis=1)
        boxes = np.round(np.concatenate([corners[inside].min(axis=1), corners[inside].max(axis=1)], axis=1), 9)
        return sorted(map(tuple, np.concatenate(m.comm.allgather(boxes))))

    assert refined(local) == refined(tensor) and len(refined(tensor)) == 40 * 9
    cells = [gel.mesh.topology.index_map(3).size_global for gel in (tensor, local)]
    assert cells[1] < 0.5 * cells[0]
    assert corner_jacobians(local).min() > 0.25


@pytest.mark.parametrize("kwargs", [{"growth_rate": 1.0}, {"growth_rate": 2.0, "thickness": 77.0},
                                    {"layout": "local", "thickness": 200.0}, {"thickness": 1e4}])
def test_the_size_estimate_counts_the_node_lines(kwargs):
    """Counted without making them: the tensor layout's cells exactly, the local layout's
    at most."""
    from fenicsfiber.mesh.gel import estimated_size

    g = GelGeometry(**kwargs)
    x, y = gel_node_coordinates(g)
    assert estimated_size(g) == ((len(x) - 1) * (len(y) - 1), 2 * len(x) * len(y))
    if g.layout == "local":
        assert build_gel_mesh(g).mesh.topology.index_map(3).size_global < estimated_size(g)[0]


@pytest.mark.parametrize("field, value", [("fine_size", 1e-4), ("thickness", 1e6)])
def test_a_mesh_too_large_for_memory_is_refused_before_meshing(field, value):
    """fine_size = 1e-4 µm printed nothing while memory grew by 30 MB/s; thickness = 1e6 µm
    spent over 300 s grading its layers, silently."""
    from fenicsfiber.mesh.gel import BYTES_PER_CELL, check_mesh_size

    g = GelGeometry(**{field: value})
    import re

    with pytest.raises(SceneError, match=rf"about [\d.e+]+ cells .*GB are available.*"
                                         rf"{re.escape(f'geometry.{field} = {value:g}')}"):
        check_mesh_size(g, BYTES_PER_CELL["continuum"])
    cells, _ = check_mesh_size(GelGeometry(), BYTES_PER_CELL["continuum"])
    assert cells == 826
    # what fits in one machine's memory and not in a tenth of it
    with pytest.raises(SceneError):
        check_mesh_size(GelGeometry(thickness=1e4), BYTES_PER_CELL["continuum"], available=1e9)
    assert check_mesh_size(GelGeometry(thickness=1e4), BYTES_PER_CELL["continuum"], available=1e10)[0] == 148326


def test_a_large_mesh_says_its_size_before_it_is_made(capfd):
    """geometry.thickness = 1e4 µm was still in Newton after 120 s, with no word on the mesh."""
    from conftest import REPO
    from fenicsfiber.scenes import load_scene
    from fenicsfiber.scenes.runner import _check_mesh

    scene = load_scene(REPO / "demos" / "continuum_sweep.toml", {"geometry.thickness": 1e4})
    _check_mesh(scene, MPI.COMM_WORLD)
    err = capfd.readouterr().err
    assert ("continuum_h10000: a large gel mesh, about 148326 cells" in err) == (MPI.COMM_WORLD.rank == 0)
    _check_mesh(load_scene(REPO / "demos" / "continuum_sweep.toml"), MPI.COMM_WORLD)
    assert "large gel mesh" not in capfd.readouterr().err
