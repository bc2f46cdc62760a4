"""Gel meshes (µm): the Gmsh gel block and its boundary tags."""

from fenicsfiber.environment import check_dolfinx

check_dolfinx()  # one clear line, not an ImportError deep inside

from fenicsfiber.mesh.gel import (
    FACET_TAGS,
    GelGeometry,
    GelMesh,
    build_gel_mesh,
    gel_node_coordinates,
    write_gel_msh,
)

__all__ = ["FACET_TAGS", "GelGeometry", "GelMesh", "build_gel_mesh", "gel_node_coordinates", "write_gel_msh"]
