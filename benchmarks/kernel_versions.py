"""Network kernel of another commit against this checkout's, alternating in one process.

On these shared hosts the same run's time moves by up to 1.5× within minutes, more than
most kernel changes are worth; two runs one after the other cannot resolve 10 %.  This
script extracts ``fenicsfiber/`` at ``--base`` (``git archive``) as the package
``fenicsfiber_base`` (once per commit, under the temporary folder), builds both kernels'
libraries from the same networks, and times the same load ramp on each in turn,
``--repeats`` times: the ratio of the best times, and the median and quartiles of the
per-repeat ratios (the host's slow phases last seconds, so single pairs still scatter:
three runs of 8–10 repeats of the same pair of commits gave medians of 1.06, 1.13 and
1.14).  It also checks that the two gave the same network iterations and the same
stresses (bit for bit), so a change meant to do the same steps for less work is seen to.

    .venv/bin/python benchmarks/kernel_versions.py --base b8b6ec0 [--types growth delaunay]
        [--networks 24] [--steps 10] [--repeats 20]

The ramp: simple shear 0.03 per step with 1 % compression along z per step (buckling and
saddles, as in the coupled runs), the ``[network.solver]`` options of each type's
traction demo, committed after every step.  One thread (``NUMBA_NUM_THREADS=1``).  The
base must share this checkout's ``CompiledLibrary`` / ``NetworkModel`` / ``SolverOptions``
interface and know the solver options of the demos it reads (`network_kernel.demo_solver_options`).
"""

from __future__ import annotations

import argparse
import importlib
import io
import re
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

from fenicsfiber.io.tables import format_table, write_json
from fenicsfiber.networks import FiberParameters
from fenicsfiber.networks.library import generate
from fenicsfiber.networks.model import CompiledLibrary, NetworkModel, SolverOptions
from network_kernel import B_OF, demo_solver_options

ROOT = Path(__file__).resolve().parent.parent


def import_base(commit: str):
    """``fenicsfiber`` at ``commit`` as the package ``fenicsfiber_base`` (its absolute
    imports renamed), extracted once per commit under the temporary folder, so that
    numba's cache serves its kernels the next time."""
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", commit], check=True, capture_output=True,
                         text=True).stdout.strip()
    folder = Path(tempfile.gettempdir()) / f"fenicsfiber-base-{sha}"
    package = folder / "fenicsfiber_base"
    if not package.is_dir():
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", sha, "fenicsfiber"], check=True,
                                 capture_output=True).stdout
        staging = Path(tempfile.mkdtemp(dir=tempfile.gettempdir()))
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            tar.extractall(staging, filter="data")
        for source in (staging / "fenicsfiber").rglob("*.py"):
            source.write_text(re.sub(r"\bfenicsfiber(?=[.\s])", "fenicsfiber_base", source.read_text()))
        folder.mkdir(exist_ok=True)
        (staging / "fenicsfiber").rename(package)  # whole or not at all
        staging.rmdir()
    sys.path.insert(0, str(folder))
    return importlib.import_module("fenicsfiber_base.networks.model"), \
        importlib.import_module("fenicsfiber_base.networks")


def ramp(model, count: int, steps: int):
    """Seconds, network iterations and the last stresses of the load ramp on ``count`` points."""
    iterations = 0
    start = time.perf_counter()
    for step in range(1, steps + 1):
        F = np.tile(np.eye(3), (count, 1, 1))
        F[:, 0, 1] = 0.03 * step
        F[:, 2, 2] = 1.0 - 0.01 * step
        # the networks' full call: solve (evaluate in a base from before it was renamed)
        call = model.solve if hasattr(type(model), "solve") else model.evaluate
        tau, _, _, report = call(F, tangent=True, raise_on_failure=False)
        iterations += int(np.sum(report.iterations))
        model.commit()
    return time.perf_counter() - start, iterations, tau


def compare(kind: str, base_modules, count: int, steps: int, repeats: int) -> dict:
    base_model, base_networks = base_modules
    networks, _ = generate(kind, count, 2016)
    options = demo_solver_options(kind)
    parameters = dict(EfAf=1.0, B=B_OF[kind], volume_fraction=0.01, fiber_radius=0.05)
    points = np.arange(count)
    new_library = CompiledLibrary(networks)
    old_library = base_model.CompiledLibrary(networks)
    make_new = lambda: NetworkModel(new_library, FiberParameters(**parameters), points, SolverOptions(**options))
    make_old = lambda: base_model.NetworkModel(old_library, base_networks.FiberParameters(**parameters), points,
                                               base_model.SolverOptions(**options))
    ramp(make_old(), count, steps)  # compiled (or loaded from numba's cache) outside the timing
    ramp(make_new(), count, steps)
    old_times, new_times = [], []
    for _ in range(repeats):
        old = ramp(make_old(), count, steps)
        new = ramp(make_new(), count, steps)
        old_times.append(old[0])
        new_times.append(new[0])
    ratios = np.array(old_times) / np.array(new_times)
    return {"type": kind, "networks": count, "iterations_base": old[1], "iterations": new[1],
            "same_stress": bool(np.array_equal(old[2], new[2], equal_nan=True)),
            "base_best_s": min(old_times), "best_s": min(new_times),
            "speedup_best": min(old_times) / min(new_times), "speedup_median": float(np.median(ratios)),
            "speedup_quartiles": [float(q) for q in np.percentile(ratios, [25, 75])]}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", required=True, help="the commit to compare against (git rev)")
    parser.add_argument("--types", nargs="+", default=["growth", "delaunay"], choices=sorted(B_OF))
    parser.add_argument("--networks", type=int, default=24)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    base_modules = import_base(args.base)
    rows = [compare(kind, base_modules, args.networks, args.steps, args.repeats) for kind in args.types]
    print(f"network kernel, {args.base} (base) against this checkout, alternating in one process")
    shown = [{**row, "speedup_quartiles": "–".join(f"{q:.3g}" for q in row["speedup_quartiles"])} for row in rows]
    print(format_table(list(shown[0]), [list(row.values()) for row in shown]))
    out = Path(__file__).with_suffix(".json")
    write_json(out, {"base": args.base, "rows": rows})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
