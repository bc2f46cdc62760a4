"""The network kernel on a real scene's deformation history, with other solver options.

A coupled run spends its time in the network kernel (growth at h = 10 µm: 83 of 89 s),
but a full run to try one solver option takes minutes and mixes in the macro Newton path.
``record`` runs a scene (the same command line as ``fenicsfiber run``) and saves every
call its networks got, per rank: each evaluation's deformation gradients, whether it
asked for the tangent and which points it linearised, its solver options (a tightened
retry changes them), the rebase / commit / rollback calls between, and the stresses and
network iterations it answered, beside the network library and the point assignment.
``replay`` repeats that sequence on fresh models, once per variant (the recorded options
with some fields replaced), alternating the variants over the repeats, and reports per
variant the network iterations, saddle escapes and kernel seconds, and how far its stresses
are from the first variant's at the step ends (the committed states).  Where the step's
later Newton iterates start (``start``) and the skip shortcut (``skip_tol``) belong to the
macro problem, so they cannot be varied here; the F history stays the recorded one, so
the comparison is of the kernel alone, not of a whole run.

The recorded run is also replayed as it was: with the code that recorded it, the first
variant (no changes) answers bit for bit what the run did (printed as "as recorded").

    .venv/bin/mpirun -n 2 .venv/bin/python benchmarks/network_replay.py record \\
        demos/growth_traction.toml --out /tmp/growth_h10 [--set geometry.thickness=50 ...]
    .venv/bin/python benchmarks/network_replay.py replay /tmp/growth_h10.rank0.npz \\
        --variant default --variant loose:stress_rtol=1e-3 [--repeats 2] [--points 1]

A variant is NAME or NAME:field=value,field=value with SolverOptions fields; values are
read as TOML (true, 1e-3, 300).  Prints tables, writes JSON (--output).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

FIXED_BY_THE_RUN = ("start", "skip_tol")  # macro-side choices: the recorded calls encode them


def record(args) -> int:
    """Run the scene with NetworkModel's calls logged, then write one file per rank."""
    from mpi4py import MPI

    from fenicsfiber.cli import main as fenicsfiber_main
    from fenicsfiber.networks import model as network_model

    calls, made = [], {}
    cls = network_model.NetworkModel
    original = {name: getattr(cls, name) for name in ("__init__", "solve", "rebase", "commit", "rollback")}

    def init(self, library, fibers, network_of_point, options=None):
        original["__init__"](self, library, fibers, network_of_point, options)
        made.update(library=library, fibers=fibers, assignment=np.asarray(network_of_point, np.int64).copy(),
                    options=self.options)
        calls.clear()  # the scene builds one model per rank; a rebuilt one starts the log again

    def solve(self, F, tangent=False, raise_on_failure=True, linearise=None):  # each evaluation, logged
        out = original["solve"](self, F, tangent, raise_on_failure, linearise)
        calls.append({"call": "evaluate", "F": np.array(F, copy=True), "tangent": bool(tangent),
                      "linearise": None if linearise is None else np.array(linearise, np.bool_),
                      "options": dataclasses.asdict(self.options), "tau": out[0].copy(),
                      "iterations": out[3].iterations.copy()})
        return out

    def logged(name):
        def call(self):
            calls.append({"call": name})
            return original[name](self)
        return call

    cls.__init__, cls.solve = init, solve
    for name in ("rebase", "commit", "rollback"):
        setattr(cls, name, logged(name))
    status = fenicsfiber_main(["run", args.scene, "--quiet", *sum((["--set", s] for s in args.set), [])])
    if not made:
        raise SystemExit(f"{args.scene} built no network model (a continuum scene?): nothing to record")
    rank = MPI.COMM_WORLD.rank
    path = Path(f"{args.out}.rank{rank}.npz")
    save(path, made, calls)
    print(f"rank {rank}: {sum(c['call'] == 'evaluate' for c in calls)} evaluations of "
          f"{len(made['assignment'])} points -> {path}")
    return status


def save(path: Path, made: dict, calls: list[dict]) -> None:
    library, fibers = made["library"], made["fibers"]
    networks = library.networks
    evaluations = [c for c in calls if c["call"] == "evaluate"]
    points = len(made["assignment"])
    meta = {"fibers": dataclasses.asdict(fibers), "options": dataclasses.asdict(made["options"]),
            "sequence": [{k: v for k, v in c.items() if k in ("call", "tangent", "options")} for c in calls],
            "command": sys.argv}
    np.savez_compressed(
        path, meta=json.dumps(meta), assignment=made["assignment"],
        node_counts=np.array([len(n.nodes) for n in networks]), fiber_counts=np.array([len(n.fibers) for n in networks]),
        nodes=np.concatenate([n.nodes for n in networks]), fibers=np.concatenate([n.fibers for n in networks]),
        boundary=np.concatenate([n.boundary for n in networks]),
        F=np.array([c["F"] for c in evaluations]).reshape(-1, points, 3, 3),
        tau=np.array([c["tau"] for c in evaluations]).reshape(-1, points, 3, 3),
        iterations=np.array([c["iterations"] for c in evaluations]).reshape(-1, points),
        linearise=np.array([np.zeros(points, np.bool_) if c["linearise"] is None else c["linearise"]
                            for c in evaluations]).reshape(-1, points),
        has_linearise=np.array([c["linearise"] is not None for c in evaluations], np.bool_))


def load(path: Path):
    from fenicsfiber.networks import FiberParameters, Network
    from fenicsfiber.networks.model import CompiledLibrary

    data = np.load(path)
    meta = json.loads(str(data["meta"]))
    node_ptr = np.concatenate([[0], np.cumsum(data["node_counts"])])
    fiber_ptr = np.concatenate([[0], np.cumsum(data["fiber_counts"])])
    networks = [Network(data["nodes"][a:b], data["fibers"][c:d], data["boundary"][a:b])
                for a, b, c, d in zip(node_ptr[:-1], node_ptr[1:], fiber_ptr[:-1], fiber_ptr[1:])]
    return data, meta, CompiledLibrary(networks), FiberParameters(**meta["fibers"])


def parse_variant(text: str) -> tuple[str, dict]:
    from fenicsfiber.networks.model import SolverOptions

    name, _, fields = text.partition(":")
    changes = {}
    for item in filter(None, fields.split(",")):
        key, _, value = item.partition("=")
        key = key.strip()
        if key not in {f.name for f in dataclasses.fields(SolverOptions)}:
            raise SystemExit(f"variant {name!r}: {key!r} is not a network solver option")
        if key in FIXED_BY_THE_RUN:
            raise SystemExit(f"variant {name!r}: {key} is the macro problem's choice, fixed by the recorded calls")
        changes[key] = tomllib.loads(f"v = {value.strip()}")["v"]
    return name, changes


def replay_once(data, meta, library, fibers, changes: dict, every: int):
    """The recorded sequence on a fresh model with ``changes``: per evaluation the seconds,
    iterations and saddle escapes; the stresses at the step ends (the last evaluation
    before each commit) and those evaluations' indices."""
    from fenicsfiber.networks.model import NetworkModel, SolverOptions

    chosen = np.arange(len(data["assignment"]))[::every]
    options = dataclasses.replace(SolverOptions(**meta["options"]), **changes)
    model = NetworkModel(library, fibers, data["assignment"][chosen], options)
    rows, step_ends, ends, last_tau, k = [], [], [], None, 0
    for call in meta["sequence"]:
        if call["call"] != "evaluate":
            if call["call"] == "commit" and last_tau is not None:
                step_ends.append(last_tau)
                ends.append(k - 1)
            getattr(model, call["call"])()
            continue
        # the recorded options of this call (a tightened retry has its own) with the changes
        model.options = dataclasses.replace(SolverOptions(**call["options"]), **changes)
        lin = data["linearise"][k][chosen] if data["has_linearise"][k] else None
        start = time.perf_counter()
        tau, _, _, report = model.solve(data["F"][k][chosen], call["tangent"], False, lin)
        seconds = time.perf_counter() - start
        rows.append({"seconds": seconds, "iterations": int(report.iterations.sum()),
                     "escapes": int(report.saddle_escapes.sum()), "failed": int((~report.converged).sum())})
        last_tau = tau
        k += 1
    return rows, np.array(step_ends), ends, chosen


def phase_table(meta, rows) -> list[list]:
    """Per start of an evaluation: the committed state, or (after one or two rebases) the
    state of the load step's first or second iterate (SolverOptions.start)."""
    rebases, table, k = 0, {}, 0
    for call in meta["sequence"]:
        if call["call"] in ("commit", "rollback"):
            rebases = 0
        elif call["call"] == "rebase":
            rebases += 1
        else:
            entry = table.setdefault(rebases, [0, 0, 0.0, 0])
            for i, value in enumerate((1, rows[k]["iterations"], rows[k]["seconds"], rows[k]["escapes"])):
                entry[i] += value
            k += 1
    total_it = sum(e[1] for e in table.values()) or 1
    total_s = sum(e[2] for e in table.values()) or 1.0
    names = {0: "the committed state", 1: "the step's 1st iterate", 2: "its 2nd iterate"}
    return [[names.get(p, f"rebase {p}"), e[0], e[1], f"{e[1] / total_it:.0%}", f"{e[2]:.2f}",
             f"{e[2] / total_s:.0%}", e[3]] for p, e in sorted(table.items())]


def replay(args) -> int:
    import numba

    from fenicsfiber.io.tables import format_table
    from fenicsfiber.networks.model import compile_kernels

    numba.set_num_threads(args.threads)
    compile_kernels()  # compiled (or loaded from numba's cache) before anything is timed
    data, meta, library, fibers = load(Path(args.file))
    variants = [parse_variant(v) for v in (args.variant or ["default"])]
    if len({name for name, _ in variants}) < len(variants):
        raise SystemExit("variant names must differ")
    results = {name: {"changes": changes, "seconds": [], "runs": []} for name, changes in variants}
    for repeat in range(args.repeats):
        for name, changes in (variants if repeat % 2 == 0 else variants[::-1]):
            rows, ends, end_index, chosen = replay_once(data, meta, library, fibers, changes, args.points)
            results[name]["seconds"].append(sum(r["seconds"] for r in rows))
            results[name]["runs"].append((rows, ends))
    base_name = variants[0][0]
    base_rows, base_ends = results[base_name]["runs"][0]
    recorded_ends = data["tau"][end_index][:, chosen]
    as_recorded = None if variants[0][1] else bool(np.array_equal(base_ends, recorded_ends))
    from_recording = quantiles(relative_difference(base_ends, recorded_ends))
    table = []
    for name, result in results.items():
        rows, ends = result["runs"][0]
        diff = relative_difference(ends, base_ends)
        best = min(result["seconds"])
        result.update(iterations=sum(r["iterations"] for r in rows), escapes=sum(r["escapes"] for r in rows),
                      failed=sum(r["failed"] for r in rows), best_seconds=best,
                      stress_difference=quantiles(diff))
        table.append([name, ",".join(f"{k}={v}" for k, v in result["changes"].items()) or "(as recorded)",
                      result["iterations"], result["escapes"], result["failed"], f"{best:.2f}",
                      f"{best / min(results[base_name]['seconds']):.3f}",
                      "/".join(f"{result['stress_difference'][q]:.1e}" for q in ("median", "p90", "max"))])
        result.pop("runs")
    print(f"{args.file}: {len(chosen)} points (every {args.points}), {len(base_rows)} evaluations, "
          f"{args.threads} thread(s), {args.repeats} repeat(s) alternating")
    if as_recorded is not None:
        print(f"as recorded (first variant, bit for bit at the step ends): {'yes' if as_recorded else 'no'}")
    print(f"{base_name} against the recorded run (this code against the recording's, step-end τ): median / p90 / "
          "max " + " / ".join(f"{v:.1e}" for v in from_recording.values()))
    print(format_table(["variant", "changes", "network iterations", "saddle escapes", "failed", "kernel s (best)",
                        f"× {base_name}", f"step-end τ diff from {base_name}: median/p90/max"], table))
    print()
    print(f"{base_name}, by where an evaluation starts:")
    print(format_table(["start", "evaluations", "network iterations", "share", "kernel s", "share", "saddle escapes"],
                       phase_table(meta, base_rows)))
    Path(args.output).write_text(json.dumps({"file": args.file, "points": len(chosen), "threads": args.threads,
                                             "variants": results, "as_recorded": as_recorded,
                                             "first_variant_against_recording": from_recording}, indent=2))
    return 0


def relative_difference(tau, reference) -> np.ndarray:
    """Per step end and point: max |τ − τ_ref| over components / max |τ_ref|."""
    shape = reference.shape[:2]
    scale = np.maximum(np.abs(reference).reshape(*shape, 9).max(axis=2), 1e-300)
    return np.abs(tau - reference).reshape(*shape, 9).max(axis=2) / scale


def quantiles(diff: np.ndarray) -> dict:
    return {"median": float(np.median(diff)), "p90": float(np.percentile(diff, 90)), "max": float(diff.max())}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record", help="run a scene and save its networks' calls, one file per rank")
    rec.add_argument("scene")
    rec.add_argument("--out", required=True, help="file prefix: <out>.rank<r>.npz")
    rec.add_argument("--set", action="append", default=[], help="scene override, as for fenicsfiber run")
    rep = sub.add_parser("replay", help="replay a recorded file with solver-option variants")
    rep.add_argument("file")
    rep.add_argument("--variant", action="append", help="NAME or NAME:field=value,...; the first is the baseline")
    rep.add_argument("--repeats", type=int, default=1)
    rep.add_argument("--points", type=int, default=1, help="replay every n-th point only")
    rep.add_argument("--threads", type=int, default=1)
    rep.add_argument("--output", default=str(Path(__file__).with_suffix(".json")))
    args = parser.parse_args()
    return record(args) if args.command == "record" else replay(args)


if __name__ == "__main__":
    import mpi4py.MPI  # noqa: F401  (before any PETSc import: libmpi)

    sys.exit(main())
