"""Rank 0 acts, every rank learns the outcome (fenicsfiber.parallel): the one helper that
result folders, checkpoints, the report, the runs' files and the network service use."""

import pytest
from mpi4py import MPI

from fenicsfiber.errors import ConvergenceError, PluginError, SceneError, Terminated
from fenicsfiber.parallel import described, on_rank0, rebuilt


@pytest.mark.parametrize("err", [SceneError("network.count: bad"), PluginError("Law.evaluate raised"),
                                 ConvergenceError("no convergence", 0.25), KeyboardInterrupt(), Terminated(),
                                 OSError(13, "Permission denied", "/x"), OSError("network library /x: cannot write"),
                                 ValueError("bug")])
def test_another_rank_rebuilds_the_kind_the_cli_reads(err):
    """What the CLI reads of an error (its class, for the exit code; message, load, file
    name) comes back on the other ranks."""
    again = rebuilt(*described(err))
    kind = RuntimeError if type(err) is ValueError else type(err)
    assert type(again) is kind
    if isinstance(err, (SceneError, ConvergenceError, OSError)):
        assert str(again) == str(err)
    if isinstance(err, ConvergenceError):
        assert again.last_converged_load == 0.25
    if isinstance(err, OSError):
        assert (again.errno, again.strerror, again.filename) == (err.errno, err.strerror, err.filename)
    if type(err) is ValueError:  # a bug: an internal error everywhere, naming it
        assert "ValueError: bug" in str(again)


def test_rank_0s_result_and_error_reach_every_rank():
    comm = MPI.COMM_WORLD
    calls = []

    def action(value):
        calls.append(comm.rank)
        return {"value": value, "rank": comm.rank}

    assert on_rank0(comm, action, 7) == {"value": 7, "rank": 0}
    assert calls == ([0] if comm.rank == 0 else [])  # rank 0 alone acted

    def fails():
        raise OSError(28, "No space left on device", "/full/metrics.json")

    with pytest.raises(OSError) as raised:
        on_rank0(comm, fails)
    assert (raised.value.errno, raised.value.filename) == (28, "/full/metrics.json")
    with pytest.raises(KeyboardInterrupt):  # Ctrl-C in rank 0's step ends every rank as interrupted
        on_rank0(comm, lambda: (_ for _ in ()).throw(KeyboardInterrupt()))
