"""Command line: ``fenicsfiber run|sweep|fit SCENE.toml``, ``fenicsfiber compare SCENE.toml …`` and
``fenicsfiber networks generate|stats``."""

from __future__ import annotations

import argparse
import sys
import tomllib

from fenicsfiber.errors import ConvergenceError, SceneError


def _overrides(pairs):
    out = {}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep:
            raise SceneError(f"--set expects KEY=VALUE, got {pair!r}")
        try:  # a TOML value, as in the scene file (true, 1e-6, "text", [1, 2]); else the bare text
            out[key] = tomllib.loads(f"value = {value}")["value"]
        except tomllib.TOMLDecodeError:
            out[key] = value
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="fenicsfiber", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, help_ in (("run", "run one scene"), ("sweep", "run a traction scene over thicknesses")):
        p = sub.add_parser(name, help=help_)
        p.add_argument("scene")
        p.add_argument("--set", action="append", metavar="KEY=VALUE",
                       help="override a scene field, e.g. --set geometry.fine_size=1.0")
        p.add_argument("--quiet", action="store_true", help="no progress bar")
        if name == "sweep":
            p.add_argument("--thickness", type=float, nargs="+", help="thicknesses (µm); default: the scene's [sweep]")
    compare = sub.add_parser("compare", help="traction scenes over thicknesses in one table beside the paper's")
    compare.add_argument("scenes", nargs="+")
    compare.add_argument("--thickness", type=float, nargs="+", help="thicknesses (µm); default: each scene's [sweep]")
    compare.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a field of every scene")
    compare.add_argument("--rerun", action="store_true", help="run again even where a matching saved run exists")
    compare.add_argument("--quiet", action="store_true", help="no progress bar")
    fit = sub.add_parser("fit", help="fit Ef·Af of fiber-model shear scenes to the shear target")
    fit.add_argument("scenes", nargs="+", help="one or more shear scenes; with several, also one picture of all")
    fit.add_argument("--draws", type=int, default=3, help="network library draws (seeds) to average")
    fit.add_argument("--set", action="append", metavar="KEY=VALUE")
    networks = sub.add_parser("networks", help="fiber-network libraries").add_subparsers(dest="action", required=True)
    gen = networks.add_parser("generate", help="generate a seeded network library (npz)")
    gen.add_argument("--type", required=True, choices=["growth", "delaunay"])
    gen.add_argument("--count", type=int, required=True)
    gen.add_argument("--seed", type=int, required=True)
    gen.add_argument("-o", "--output", required=True)
    gen.add_argument("--set", action="append", metavar="KEY=VALUE",
                     help="a generator parameter, e.g. --set boundary=clip (stats prints those used)")
    stats = networks.add_parser("stats", help="print a library's statistics beside the paper's")
    stats.add_argument("library")
    args = parser.parse_args(argv)
    if args.command == "networks":
        return _networks(args)

    from mpi4py import MPI

    from fenicsfiber.scenes import load_scene

    try:
        if args.command == "compare":
            from fenicsfiber.scenes.comparison import run_comparison

            scenes = [load_scene(path, _overrides(args.set)) for path in args.scenes]
            run_comparison(scenes, args.thickness, reuse=not args.rerun, progress=not args.quiet)
            return 0
        if args.command == "fit":
            from fenicsfiber.scenes.fit import fit_fiber_stiffness, fit_picture

            scenes = [load_scene(path, _overrides(args.set)) for path in args.scenes]
            results = [fit_fiber_stiffness(scene, args.draws) for scene in scenes]
            if len(results) > 1 and MPI.COMM_WORLD.rank == 0 and scenes[0].outputs.pictures:
                path = scenes[0].output_dir / "shear_fit_all.png"
                fit_picture(results, path)
                print(f"wrote {path}")
            return 0
        scene = load_scene(args.scene, _overrides(args.set))
        if args.command == "run":
            from fenicsfiber.scenes.runner import run_scene

            result = run_scene(scene, progress=not args.quiet)
            if MPI.COMM_WORLD.rank == 0:
                shown = {k: v for k, v in result.items() if not isinstance(v, list)}
                print("  ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in shown.items()))
        else:
            from fenicsfiber.scenes.sweep import run_sweep

            thicknesses = args.thickness or scene.sweep_thickness
            if not thicknesses:
                raise SceneError("sweep needs --thickness or a [sweep] thickness list in the scene")
            run_sweep(scene, [float(h) for h in thicknesses], progress=not args.quiet)
    except SceneError as err:
        return _fail(f"invalid scene: {err}", 2)
    except ConvergenceError as err:
        return _fail(str(err), 3)
    except KeyboardInterrupt:
        return _fail("interrupted", 130)
    except OSError as err:  # an output folder that cannot be written, a scene that cannot be read
        return _fail(f"{err.strerror or err}: {err.filename or ''}", 2)
    except Exception as err:  # noqa: BLE001 - any other error must still end every rank
        import traceback

        traceback.print_exc()
        return _fail(f"internal error: {type(err).__name__}: {err}", 1)
    return 0


def _fail(message: str, code: int) -> int:
    """Print the message and end: under MPI every rank at once (an error on one rank
    would leave the others waiting in a collective call for ever)."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    print(f"fenicsfiber: {message}" + (f" (rank {comm.rank})" if comm.size > 1 else ""), file=sys.stderr, flush=True)
    if comm.size > 1:
        sys.stdout.flush()
        comm.Abort(code)
    return code


def _networks(args) -> int:
    from fenicsfiber.networks.library import generate_library, library_statistics, statistics_table

    try:
        if args.action == "generate":
            print(generate_library(args.type, args.count, args.seed, args.output, **_overrides(args.set)))
        else:
            stats, meta = library_statistics(args.library)
            print(f"{args.library}: {meta['count']} {meta['generator']} networks, seed {meta['seed']}, "
                  f"parameters {meta['parameters']}")
            print(statistics_table(stats, meta["generator"]))
    except SceneError as err:
        print(f"fenicsfiber: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
