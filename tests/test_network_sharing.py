"""Networks dealt round-robin over the ranks with the macro problem on rank 0
(fenicsfiber.coupling.network_sharing, ``[network] parallel = "round_robin"``).

The claim is exactness: the shares of a model answer what one model of every point
answers, bit for bit, and a 2-rank run of a growth traction scene gives the 1-rank run's
numbers exactly (the partitioned 2-rank run does not: the floppy networks amplify the
other summation order)."""

import numpy as np
import pytest
from conftest import REPO
from mpi4py import MPI

from fenicsfiber.errors import ConvergenceError, SceneError
from fenicsfiber.coupling.network_sharing import (NetworkShare, ShareFailure, SharedNetworkModel, _answer, _merge,
                                                  _split, _start)
from fenicsfiber.networks import FiberParameters
from fenicsfiber.networks.library import generate
from fenicsfiber.networks.model import CompiledLibrary, NetworkModel, SolverOptions
from fenicsfiber.scenes import load_scene
from fenicsfiber.scenes.runner import run_traction

GROWTH = REPO / "demos" / "growth_traction.toml"
#: the coarse growth gel (h = 5 µm, 6 networks), 4 steps, checkpoints at every step
SMALL = {"geometry.thickness": 5.0, "geometry.fine_size": 1.5, "geometry.coarse_size": 8.0, "network.count": 6,
         "loading.steps": 4, "output.pictures": False, "output.xdmf": False, "output.checkpoint_every": 1}
EXACT = ("fa_displacement_mean_um", "fa_principal_stress_nodal_mean_Pa", "fa_principal_stress_gauss_mean_Pa",
         "delta_alpha_top_elements_to_fa_end", "depth_u_above_threshold_um", "network_iterations",
         "network_saddle_escapes", "newton_iterations")


#: the growth networks' fibers of tests/test_coupling.py
FIBERS = FiberParameters(EfAf=21.2, B=0.2, volume_fraction=0.005, fiber_radius=0.05)


def growth_library(count):
    return CompiledLibrary(generate("growth", count, seed=9)[0])


def test_merge_and_split_are_the_per_point_concatenation():
    rng = np.random.default_rng(3)
    sizes = rng.integers(0, 5, 11)
    values = [rng.standard_normal(s) for s in sizes]  # one chunk per point
    shares = [np.arange(r, 11, 3) for r in range(3)]
    parts = [(mine, sizes[mine], np.concatenate([values[p] for p in mine])) for mine in shares]
    merged_sizes, flat = _merge(11, parts)
    assert np.array_equal(merged_sizes, sizes) and np.array_equal(flat, np.concatenate(values))
    for mine, per_point, part in parts:
        back_sizes, back = _split(mine, merged_sizes, flat)
        assert np.array_equal(back_sizes, per_point) and np.array_equal(back, part)


def test_shares_answer_what_one_model_of_every_point_answers():
    """Three shares of 13 growth points through a load, a cut-back and a rebase: τ, dτ/dF,
    the iterations and the committed state are those of a single model, bit for bit."""
    library, fibers = growth_library(4), FIBERS
    options = SolverOptions(stress_rtol=1e-6, max_iterations=300, start="second_iterate")
    assignment = np.arange(13) % 4
    whole = NetworkModel(library, fibers, assignment, options, boundary_term=True)
    shares = [NetworkShare(rank, 3, library, fibers, assignment, options, True) for rank in range(3)]
    rng = np.random.default_rng(1)
    direction = rng.standard_normal((13, 3, 3))
    for command, scale in (("evaluate", 0.02), ("rebase", None), ("evaluate", 0.03), ("commit", None),
                           ("evaluate", 0.06), ("rollback", None), ("evaluate", 0.05), ("commit", None)):
        if command != "evaluate":
            getattr(whole, command)()
            for share in shares:
                getattr(share, command)()
            continue
        F = np.eye(3) + scale * direction
        tau, _, dtau, report = whole.solve(F, tangent=True, raise_on_failure=False)
        assert report.converged.all() and report.iterations.sum() > 0
        for share in shares:
            t, dt, part, _ = share.solve(F, True, None)
            assert np.array_equal(t, tau[share.mine]) and np.array_equal(dt, dtau[share.mine])
            assert np.array_equal(part.iterations, report.iterations[share.mine])
            for mine, whole_term in zip(part.boundary_term, report.boundary_term):
                assert np.array_equal(mine, whole_term[share.mine])
    fields = whole.committed_fields()
    for name, (sizes, flat) in fields.items():
        parts = [(share.mine, *share.committed_fields()[name]) for share in shares]
        merged = _merge(13, parts)
        assert np.array_equal(merged[0], sizes) and np.array_equal(merged[1], flat), name


def small(shared_tmp, **more):
    return load_scene(GROWTH, {**SMALL, "output.directory": str(shared_tmp), **more})


def needs_two_ranks():
    if MPI.COMM_WORLD.size == 1:
        pytest.skip("compares a 2-rank run with a serial one: run under mpirun -n 2")


@pytest.mark.parametrize("term", [False, True], ids=["div_sigma_0", "boundary_term"])
def test_a_round_robin_run_on_two_ranks_is_the_serial_run(shared_tmp, term):
    needs_two_ranks()
    shared = run_traction(small(shared_tmp / "shared", **{"network.parallel": "round_robin",
                                                          "network.boundary_term": term}), progress=False)
    serial = run_traction(small(shared_tmp / f"serial{MPI.COMM_WORLD.rank}", **{"network.boundary_term": term}),
                          MPI.COMM_SELF, progress=False)
    for key in EXACT + (("boundary_term_ratio_fa_mean", "boundary_term_fa_mean_kPa_per_um") if term else ()):
        assert shared[key] == serial[key], key
    assert ("boundary_term_ratio_fa_mean" in shared) == term
    # Gauss point p on rank p mod 2: the larger share holds ceil(N/2) of the N = 8 × cells points
    points = 8 * shared["cells"]
    assert shared["ranks"] == 2 and shared["network_points_imbalance"] == -(-points // 2) / (points / 2)


def test_a_round_robin_run_that_fails_ends_every_rank_with_its_error(shared_tmp):
    """A run that does not converge (on rank 0, the only one that steps) raises the
    ConvergenceError on every rank.  (A round-robin run's resume: tests/test_checkpoint.py.)"""
    needs_two_ranks()
    with pytest.raises(ConvergenceError, match="did not converge"):
        run_traction(small(shared_tmp, **{"network.parallel": "round_robin", "loading.steps": 1,
                                          "loading.max_cutbacks": 0, "solver.petsc_options.snes_max_it": 1}),
                     progress=False)


def test_parallel_names_its_choices():
    with pytest.raises(SceneError, match=r"network\.parallel"):
        load_scene(GROWTH, {"network.parallel": "scatter"})


def test_a_share_that_cannot_start_answers_its_failure():
    """Told to rank 0 in the gather the others wait in, not raised on the spot (which would
    leave them waiting)."""
    library = growth_library(2)
    share, failure = _start(0, 2, (library, FIBERS, np.array([0, 1, 7]), SolverOptions()))
    assert share is None and "network_of_point must index the 2 library networks" in failure.message
    share, failure = _start(1, 2, (library, FIBERS, np.array([0, 1, 1]), SolverOptions()))
    assert failure is None and list(share.mine) == [1]


def test_ctrl_c_in_a_share_is_answered_and_ends_the_run_as_interrupted():
    """A rank interrupted while it solves its share answers the gather (rank 0 would else
    wait in it for ever), and rank 0, told so, raises KeyboardInterrupt: the run ends as
    interrupted (exit 130), not as an internal error."""
    library = growth_library(2)
    share, _ = _start(0, 1, (library, FIBERS, np.array([0, 1, 1]), SolverOptions()))

    def interrupted(share):
        raise KeyboardInterrupt

    answer = _answer(share, interrupted, ())
    assert isinstance(answer, ShareFailure) and answer.interrupted

    class TwoRanks:  # rank 1 answers that it was interrupted
        size = 2

        def bcast(self, value, root):
            return value

        def gather(self, value, root):
            return [value, answer]

    model = SharedNetworkModel(MPI.COMM_SELF, library, FIBERS, np.array([0, 1, 1]), SolverOptions())
    model.comm = TwoRanks()
    with pytest.raises(KeyboardInterrupt):
        model.commit()
