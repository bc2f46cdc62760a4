"""Command line: ``fenicsfiber run|sweep|fit SCENE.toml``, ``fenicsfiber compare|report SCENE.toml …`` and
``fenicsfiber networks generate|stats|compile``."""

from __future__ import annotations

import argparse
import signal
import sys
import time
import tomllib

from fenicsfiber import signals
from fenicsfiber.errors import ConvergenceError, PluginError, SceneError, Terminated

EPILOG = """output: under the scene's output.directory (default ./results): a traction run in
  <name>_h<thickness>/, a shear run in <name>/, a sweep's table in <name>_sweep/, a fit
  in <name>_fit/, a comparison in comparison/, a report in report/index.html.  A folder
  is replaced only when its run finished; a failed run writes <folder>.failed/
  (status.json says why) and leaves the last good results as they were.  Traction runs
  keep a checkpoint in <folder>.checkpoint/ every output.checkpoint_every load steps
  until they finish (none for a plug-in model that is no RestartableModel).
resume: `run --resume` continues from the checkpoint (on any rank count) or reuses
  finished results made by the same scene and code; `sweep` and `compare` reuse
  finished runs of the same scene and code (`--rerun`: run all again) and, with
  --resume, continue unfinished ones from their checkpoints.
exit codes: 0 done, 2 bad input (scene, options, files, an output folder that cannot
  be written or is in use by another run; checked before any solve; also a plug-in
  model that breaks its contract or raises), 3 no convergence, 130 interrupted
  (Ctrl-C), 143 terminated (SIGTERM, as a scheduler sends at its time limit); both keep
  the last checkpoint and write <folder>.failed/status.json saying so; 1 internal
  error.  Under MPI an error on any rank ends every rank with its message.
ranks: a fiber traction scene gives the same numbers on any rank count (the macro
  problem on rank 0, the networks solved on every rank: [network] parallel =
  "round_robin", the default); on many ranks set "partition" (each rank its part of
  the mesh and its cells' networks), which scales.
"""


def parse_overrides(pairs):
    """``--set KEY=VALUE`` pairs as the dotted-key overrides ``load_scene`` takes, each
    value read as TOML (as in a scene file), else kept as the bare text."""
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


def _parser() -> argparse.ArgumentParser:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(prog="fenicsfiber", description=__doc__, epilog=EPILOG, formatter_class=formatter)
    sub = parser.add_subparsers(dest="command", required=True)
    parser.set_defaults(verbose=False)  # set by the scene commands' --verbose

    def scene_command(name, help_, many=False):
        p = sub.add_parser(name, help=help_, description=help_, epilog=EPILOG, formatter_class=formatter)
        p.add_argument("scenes" if many else "scene", nargs="+" if many else None, help="scene TOML file")
        p.add_argument("--set", action="append", metavar="KEY=VALUE",
                       help="override a scene field with a TOML value, e.g. --set geometry.fine_size=1.0")
        p.add_argument("--quiet", action="store_true", help="no progress bar")
        p.add_argument("--verbose", action="store_true",
                       help="log every macro Newton iterate (residual, tolerance, load scale) to stderr")
        return p

    run = scene_command("run", "run one scene")
    run.add_argument("--resume", action="store_true",
                     help="continue from the run's checkpoint, or reuse its finished results if they match")
    for p in (scene_command("sweep", "run a traction scene over thicknesses"),
              scene_command("compare", "traction scenes over thicknesses in one table beside the paper's",
                            many=True)):
        p.add_argument("--thickness", type=float, nargs="+", help="thicknesses (µm); default: the scene's [sweep]")
        p.add_argument("--rerun", action="store_true", help="run again even where a matching finished run exists")
        p.add_argument("--resume", action="store_true", help="continue unfinished runs from their checkpoints")
    report = scene_command("report", "the paper end to end as one HTML page, from the saved runs of traction "
                                     "scenes (the comparison) and shear scenes (Fig. 2); runs nothing", many=True)
    report.add_argument("--thickness", type=float, nargs="+", help="thicknesses (µm); default: the scene's [sweep]")
    report.add_argument("--movies", action="store_true", help="also animated GIFs of the networks of Figs 8-9")
    report.add_argument("--choices", nargs="+", default=(), metavar="JSON",
                        help="results of benchmarks/modelling_choices.py for the 'where we differ' section")
    report.add_argument("--boundary-term", metavar="JSON",
                        help="results of benchmarks/boundary_term.py: the comparison with and without the "
                             "boundary term of equation (5)")
    fit = sub.add_parser("fit", help="fit Ef·Af of fiber-model shear scenes, or a plug-in's --parameter, to the "
                                     "shear target")
    fit.add_argument("scenes", nargs="+", help="one or more shear scenes; with several, also one picture of all")
    fit.add_argument("--draws", type=int, default=3, help="network library draws (seeds) to average")
    fit.add_argument("--set", action="append", metavar="KEY=VALUE")
    fit.add_argument("--weighting", choices=["relative", "absolute"], default="relative",
                     help="misfit at the target strains: relative (default) or absolute")
    fit.add_argument("--max-strain", type=float, help="fit only the target strains up to this one (default all)")
    fit.add_argument("--min-strain", type=float, help="fit only the target strains from this one on (default all)")
    fit.add_argument("--parameter", help="plug-in scenes (model = 'microscale'): the microscale.parameters entry "
                                         "to fit, from the scene's value")
    networks = sub.add_parser("networks", help="fiber-network libraries").add_subparsers(dest="action", required=True)
    gen = networks.add_parser("generate", help="generate a seeded network library (npz)")
    gen.add_argument("--type", required=True, choices=["growth", "delaunay"])
    gen.add_argument("--count", type=int, required=True)
    gen.add_argument("--seed", type=int, required=True, help="random seed, an integer >= 0")
    gen.add_argument("-o", "--output", required=True, help="the library file to write (.npz)")
    gen.add_argument("--set", action="append", metavar="KEY=VALUE",
                     help="a generator parameter, e.g. --set boundary=clip (stats prints those used)")
    stats = networks.add_parser("stats", help="print a library's statistics beside the paper's")
    stats.add_argument("library")
    networks.add_parser("compile", help="compile the network kernels into numba's cache (once, before an MPI "
                                         "job: else every rank compiles them, about a minute each)")
    return parser


def _run(args) -> None:
    import logging

    from mpi4py import MPI

    if args.verbose:
        logging.basicConfig(format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
        logging.getLogger("fenicsfiber").setLevel(logging.DEBUG)

    from fenicsfiber.scenes import load_scene

    if args.command in ("compare", "fit", "report"):
        scenes = [load_scene(path, parse_overrides(args.set)) for path in args.scenes]
    else:
        scene = load_scene(args.scene, parse_overrides(args.set))
    if args.command == "compare":
        from fenicsfiber.scenes.comparison import run_comparison

        run_comparison(scenes, args.thickness, reuse=not args.rerun, progress=not args.quiet, resume=args.resume)
    elif args.command == "report":
        from fenicsfiber.scenes.report import write_report

        page = write_report(scenes, args.thickness, movies=args.movies, choices=args.choices,
                            boundary_term=args.boundary_term)
        if MPI.COMM_WORLD.rank == 0:
            print(f"wrote {page}")
    elif args.command == "fit":
        from fenicsfiber.scenes.fit import fit_fiber_stiffness, fit_picture, fit_plugin_parameter

        if args.parameter is not None and any(scene.microscale is None for scene in scenes):
            raise SceneError("fit: --parameter is for plug-in scenes (model = 'microscale'); a fiber model's "
                             "Ef·Af is fitted without it")
        options = {"weighting": args.weighting, "max_strain": args.max_strain, "min_strain": args.min_strain}
        results = [fit_plugin_parameter(scene, args.parameter, **options) if scene.microscale is not None
                   else fit_fiber_stiffness(scene, args.draws, **options) for scene in scenes]
        if len(results) > 1 and MPI.COMM_WORLD.rank == 0 and scenes[0].outputs.pictures:
            path = scenes[0].output_dir / "shear_fit_all.png"
            fit_picture(results, path)
            print(f"wrote {path}")
    elif args.command == "run":
        from fenicsfiber.scenes.runner import run_scene

        result = run_scene(scene, progress=not args.quiet, resume=args.resume)
        if MPI.COMM_WORLD.rank == 0:
            shown = {k: v for k, v in result.items() if not isinstance(v, (list, dict))}
            print("  ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in shown.items()))
    else:
        from fenicsfiber.scenes.sweep import run_sweep

        run_sweep(scene, args.thickness, progress=not args.quiet, reuse=not args.rerun, resume=args.resume)


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "networks":
        return _networks(args)
    interrupted = []

    def on_signal(signum, frame):
        # remembered: should the exception be turned into another on its way out (by a
        # library), the run still ends as interrupted or terminated
        interrupted.append(signum)
        signals.handler(signum, frame)

    from fenicsfiber.environment import check_dolfinx

    try:
        check_dolfinx()
    except ImportError as err:
        print(f"fenicsfiber: {err}", file=sys.stderr)
        return 2
    from mpi4py import MPI
    from petsc4py import PETSc  # noqa: F401  (initialised first: it installs a SIGTERM handler of its own)

    global _fail_comm
    _fail_comm = MPI.COMM_WORLD.Dup()  # its Ibarrier never matches a collective of the run
    previous = {signum: signal.signal(signum, on_signal) for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        _run(args)
    except PluginError as err:
        return _fail(f"plug-in model: {err}", 2)
    except SceneError as err:
        return _fail(f"invalid input: {err}", 2)
    except ConvergenceError as err:
        return _fail(str(err), 3)
    except KeyboardInterrupt as err:
        return _stopped(err, interrupted)
    except OSError as err:  # an output folder that cannot be written, a scene that cannot be read
        where = f": {err.filename}" if err.filename else ""
        return _fail(f"{err.strerror or err}{where}", 2)
    except Exception as err:  # noqa: BLE001 - any other error must still end every rank
        if interrupted:
            return _stopped(None, interrupted)
        import traceback

        traceback.print_exc()
        return _fail(f"internal error: {type(err).__name__}: {err}", 1)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    return 0


#: Exit codes of a run stopped by a signal (128 + the signal's number, as a shell reports it).
INTERRUPTED_EXIT, TERMINATED_EXIT = 130, 143


def _stopped(err, received) -> int:
    if isinstance(err, Terminated) or (err is None and signal.SIGTERM in received):
        return _fail("terminated by SIGTERM (the last checkpoint, if any, is kept)", TERMINATED_EXIT)
    return _fail("interrupted (the last checkpoint, if any, is kept)", INTERRUPTED_EXIT)


#: Seconds the ranks wait for each other at a failure before the job is aborted.
FAIL_WAIT_S = 5.0
_fail_comm = None  # a communicator of its own for the failure handshake (set in main)


def _fail(message: str, code: int) -> int:
    """Print the message and end every rank.  When every rank failed (a collective error:
    bad input, no convergence, Ctrl-C) they meet within FAIL_WAIT_S and exit normally
    with the code, so that every message reaches the terminal; when one rank failed
    alone (the others wait in a collective call for ever) the job is aborted."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    print(f"fenicsfiber: {message}" + (f" (rank {comm.rank})" if comm.size > 1 else ""), file=sys.stderr, flush=True)
    if comm.size > 1:
        sys.stdout.flush()
        if _fail_comm is None:
            comm.Abort(code)
        request, deadline = _fail_comm.Ibarrier(), time.monotonic() + FAIL_WAIT_S
        while not request.Test():
            if time.monotonic() > deadline:
                comm.Abort(code)
            time.sleep(0.01)
    return code


def _networks(args) -> int:
    from fenicsfiber.networks.library import generate_library, library_statistics, statistics_table

    try:
        if args.action == "compile":
            from fenicsfiber.networks.model import compile_kernels

            print(f"network kernels compiled into {compile_kernels()}")
        elif args.action == "generate":
            print(generate_library(args.type, args.count, args.seed, args.output, **parse_overrides(args.set)))
        else:
            stats, meta = library_statistics(args.library)
            print(f"{args.library}: {meta['count']} {meta['generator']} networks, seed {meta['seed']}, "
                  f"parameters {meta['parameters']}")
            print(statistics_table(stats, meta["generator"]))
    except SceneError as err:
        print(f"fenicsfiber: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"fenicsfiber: {err.strerror or err}" + (f": {err.filename}" if err.filename else ""), file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
