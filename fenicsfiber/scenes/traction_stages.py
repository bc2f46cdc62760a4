"""The stages of a traction run after its problem is built: the observers of each
converged load step, the metrics of the finished run, and the files rank 0 writes.

``history_metrics`` is a pure function of the load path's history, so the counts a run
reports are tested without a run; ``TractionResults`` measures the finished state
(collective); ``write_traction_files`` is rank 0's part, called through
``parallel.on_rank0`` so that its error ends every rank alike.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from fenicsfiber.io.tables import write_csv, write_json


class Progress:
    """A tqdm bar over the load factor on rank 0 with a one-line summary per step."""

    def __init__(self, comm, steps: int, label: str, enabled: bool, start: float = 0.0):
        self.steps, self.done, self.bar = steps, start * steps, None
        if enabled and comm.rank == 0:
            from tqdm import tqdm

            self.bar = tqdm(total=steps, initial=self.done, desc=label, unit="step", file=sys.stderr,
                            bar_format="{l_bar}{bar}| {n:.1f}/{total} [{elapsed}<{remaining}]")

    def step(self, result) -> None:
        if self.bar is None:
            return
        self.bar.update(result.load_factor * self.steps - self.done)
        self.done = result.load_factor * self.steps
        self.bar.write(
            f"  load {result.load_factor:7.4f}  newton {result.iterations:2d}  "
            f"|R| {result.residual:.2e}" + (f"  after {result.cutbacks} cut-back(s)" if result.cutbacks else "")
        )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


class Microstructure:
    """The networks' alignment and fiber-force measures of the current state, computed
    once (the XDMF's last step and the metrics read the same)."""

    def __init__(self, gel, material):
        self.gel, self.material, self._value = gel, material, None

    @property
    def value(self):
        if self._value is None:
            from fenicsfiber.analysis.microstructure import microstructure_metrics

            self._value = microstructure_metrics(self.gel, self.material, self.material.deformation_gradient())
        return self._value


class FieldOutput:
    """The displacement (and cell stress, and at full load the networks' alignment) in
    ``fields.xdmf`` at every converged step.  ``close`` is collective."""

    def __init__(self, path, problem, sampler, microstructure):
        from fenicsfiber.io.xdmf import FieldWriter

        self.sampler, self.microstructure = sampler, microstructure
        self.writer = FieldWriter(path, problem, with_stress=sampler is not None)

    def step(self, result) -> None:
        sampler = self.sampler
        self.writer.write(result.load_factor, sampler.cell_average(sampler.gauss()) if sampler is not None else None)
        if self.microstructure is not None and result.load_factor >= 1.0 - 1e-12:
            alpha, delta, direction = self.microstructure.value[1]
            self.writer.write_cell_fields(1.0, {"alpha": alpha, "delta_alpha": delta,
                                                "alignment_direction": direction})

    def close(self) -> None:
        self.writer.close()


class TrackedSteps:
    """The report's tracked networks (Figs 8–9) recorded at every converged step."""

    def __init__(self, tracked):
        self.tracked = tracked

    def step(self, result) -> None:
        self.tracked.record(result.load_factor)


class CheckpointEvery:
    """A checkpoint every ``every`` committed load steps, not at the last one (collective),
    with ``extra()`` (the load control's and the observers' state) in ``path.extra``."""

    def __init__(self, checkpoint, problem, path, steps: int, every: int, extra=dict):
        self.checkpoint, self.problem, self.path, self.steps, self.every = checkpoint, problem, path, steps, every
        self.extra = extra

    def step(self, result) -> None:
        if len(self.path.history) % self.every == 0 and result.load_factor < 1.0 - 1e-12:
            self.path.extra = self.extra()
            self.checkpoint.save(self.problem, self.path, self.steps)


class WorkDone:
    """The work of the cell's force along the path (``set_points.CellWork``), committed at
    every converged step of ``problem`` (whose load factor scales its point loads)."""

    def __init__(self, problem):
        from fenicsfiber.problem.set_points import CellWork

        self.problem, self.work = problem, CellWork.of(problem)

    def step(self, result) -> None:
        self.work.commit(self.problem.u.x.petsc_vec, self.problem.load_factor)


def history_metrics(history) -> dict:
    """What the load path did, from its history (``LoadStepResult`` list) alone."""
    return {"load_steps": len(history), "newton_iterations": int(sum(r.iterations for r in history)),
            # steps accepted on the Newton step size, the residual stagnated above its tolerance
            "newton_noise_limited_steps": int(sum(r.noise_limited for r in history)),
            # steps that converged only once the microscale tolerance was tightened
            "load_steps_tightened": int(sum(r.tightened for r in history)),
            # and why each first try failed ("" if none)
            "load_steps_tightened_because": "; ".join(f"load factor {r.load_factor:.6g}: {r.tightened_because}"
                                                      for r in history if r.tightened)}


@dataclasses.dataclass
class TractionResults:
    """The finished run's metrics and the arrays behind its files (rank 0's are whole)."""

    metrics: dict
    profile: np.ndarray | None = None
    maps: dict | None = None
    networks: dict | None = None
    feedback: list | None = None  # (t, f, g) of a feedback run's time steps


def measure(scene, gel, problem, sampler, microstructure, tracked, force: float) -> TractionResults:
    """The finished state's metrics: the traction measures, the networks' microstructure,
    the quadrature-point material's solver summary, the maps and the surface profile
    (collective); ``force`` is the cell's final force (nN)."""
    from fenicsfiber.analysis.traction import top_surface_profile, traction_metrics

    outputs, metrics = scene.outputs, {}
    results = TractionResults(metrics)
    if outputs.metrics:
        from fenicsfiber.analysis.maps import cell_maps

        gauss = sampler.gauss() if sampler is not None else None
        nodal = sampler.nodal(gauss) if sampler is not None else None
        metrics.update(traction_metrics(gel, problem.u, nodal, gauss, force))
        micro = (None, None)
        if microstructure is not None:
            metrics.update(microstructure.value[0])
            micro = microstructure.value[1][:2]
            results.networks = tracked.gathered()
        if problem.supplied_at_points:  # networks or a plug-in
            metrics.update(problem.material.solver_summary())
            if nodal is not None:  # the boundary term's size, where the balance has one
                from fenicsfiber.analysis.boundary_term import boundary_term_metrics

                metrics.update(boundary_term_metrics(gel, problem, nodal))
        results.maps = cell_maps(gel, problem.u, None if gauss is None else sampler.cell_average(gauss), *micro)
    if outputs.metrics or outputs.pictures:
        results.profile = top_surface_profile(gel, problem.u)
    metrics["top_surface_profile"] = None if results.profile is None else results.profile.tolist()
    return results


def write_traction_files(out, outputs, metrics: dict, record: dict, results: TractionResults) -> None:
    """Rank 0: metrics (JSON, CSV), the surface profile, the report's arrays, status.json."""
    if outputs.metrics:
        write_json(out / "metrics.json", {**metrics, **record})
        write_csv(out / "metrics.csv", [{k: v for k, v in metrics.items() if k != "top_surface_profile"}])
        write_csv(out / "top_surface_profile.csv", [{"x_um": x, "u_magnitude_um": u} for x, u in results.profile])
        np.savez_compressed(out / "maps.npz", **results.maps)
        if results.networks is not None:
            np.savez_compressed(out / "networks.npz", **results.networks)
        if results.feedback is not None:
            write_csv(out / "feedback.csv", [{"time_s": t, "force_nN": f, "set_point_value": g}
                                             for t, f, g in results.feedback])
    write_json(out / "status.json", {"converged": True, "scene_fingerprint": metrics["scene_fingerprint"], **record})


def load_control(scene, gel, problem):
    """What ``solve_load_path`` drives: the traction ``problem`` itself (a given force), or
    the set point or feedback over it (its point loads then total 1 nN: the load factor is
    the force in nN)."""
    from fenicsfiber.problem.feedback import FeedbackProblem
    from fenicsfiber.problem.set_point import SetPointProblem
    from fenicsfiber.problem.set_points import set_point_on_gel
    from fenicsfiber.scenes.loadings import FeedbackLoading, SetPointLoading

    loading = scene.loading
    if isinstance(loading, SetPointLoading):
        return SetPointProblem(problem, set_point_on_gel(loading.set_point, problem, gel), loading.target)
    if isinstance(loading, FeedbackLoading):
        return FeedbackProblem(problem, set_point_on_gel(loading.set_point, problem, gel), loading.target,
                               loading.rate, loading.duration)
    return problem


def unit_force(loading) -> float:
    """The force (nN) of the point loads at load factor 1."""
    from fenicsfiber.scenes.loadings import FocalAdhesionLoading

    return loading.total_force if isinstance(loading, FocalAdhesionLoading) else 1.0


def control_metrics(loading, control, problem, work: float) -> dict:
    """The cell's final force and work, and what a set point or feedback found."""
    from fenicsfiber.problem.feedback import FeedbackProblem

    force = problem.load_factor * unit_force(loading)
    metrics = {"cell_force_nN": force, "cell_work_nN_um": work}
    if control is problem:
        return metrics
    value = control.set_point.value(problem.u.x.petsc_vec, problem.load_factor)
    metrics.update({"set_point": loading.set_point, "set_point_target": loading.target,
                    "set_point_value": value, "set_point_force_nN": force,
                    # the stiffness the cell senses: force per unit of what it holds
                    "stiffness_sensed": force / loading.target})
    if isinstance(control, FeedbackProblem):
        metrics.update({"feedback_met_at_s": control.met_at(loading.tolerance),
                        "feedback_overshoot": control.overshoot, "feedback_steps": len(control.series) - 1})
    return metrics
