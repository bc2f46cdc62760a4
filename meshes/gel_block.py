"""Write the gel block as a Gmsh .msh file (units µm; tensor layout unless --layout local).

    .venv/bin/python meshes/gel_block.py --thickness 30 [--fine-size 0.6] [--layout local] [-o meshes/gel_h30.msh]

The solver builds the same mesh in memory (fenicsfiber.mesh.build_gel_mesh); this
file is for looking at it in Gmsh/ParaView or using it elsewhere.  Physical groups:
volume 1 "gel"; surfaces left 1, right 2, bottom 3, top 4, front 5, back 6.
"""

import argparse
import dataclasses
from pathlib import Path

from fenicsfiber.mesh import GelGeometry, write_gel_msh


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for field in dataclasses.fields(GelGeometry):
        parser.add_argument(f"--{field.name.replace('_', '-')}", type=type(field.default), default=field.default)
    parser.add_argument("-o", "--output", type=Path)
    args = parser.parse_args()
    geometry = GelGeometry(**{f.name: getattr(args, f.name) for f in dataclasses.fields(GelGeometry)})
    path = args.output or Path(__file__).parent / f"gel_h{geometry.thickness:g}.msh"
    print(write_gel_msh(geometry, path))


if __name__ == "__main__":
    main()
