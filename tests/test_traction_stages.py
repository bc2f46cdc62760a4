"""The stages of a traction run (fenicsfiber.scenes.traction_stages) that need no run:
the load path's counts from its history alone, the observers' checkpoint rhythm."""

from fenicsfiber.problem.load_stepping import LoadPath, LoadStepResult
from fenicsfiber.scenes.traction_stages import CheckpointEvery, history_metrics

from conftest import RANK_FREE

pytestmark = RANK_FREE


def test_history_metrics_count_what_the_load_path_did():
    history = [LoadStepResult(0.2, 4, 1e-9, 0), LoadStepResult(0.3, 9, 2e-9, 2, noise_limited=True),
               LoadStepResult(0.6, 3, 1e-9, 0, tightened=True, tightened_because="the residual stagnated"),
               LoadStepResult(1.0, 5, 1e-9, 1, noise_limited=True)]
    metrics = history_metrics(history)
    assert metrics == {"load_steps": 4, "newton_iterations": 21, "newton_noise_limited_steps": 2,
                       "load_steps_tightened": 1,
                       "load_steps_tightened_because": "load factor 0.6: the residual stagnated"}
    assert history_metrics([]) == {"load_steps": 0, "newton_iterations": 0, "newton_noise_limited_steps": 0,
                                   "load_steps_tightened": 0, "load_steps_tightened_because": ""}


def test_a_checkpoint_every_n_steps_and_none_at_full_load():
    saved = []

    class Checkpoint:
        def save(self, problem, path, steps):
            saved.append(len(path.history))

    path = LoadPath()
    observer = CheckpointEvery(Checkpoint(), None, path, steps=10, every=3)
    for k in range(1, 11):
        result = LoadStepResult(k / 10, 3, 1e-9, 0)
        path.history.append(result)
        observer.step(result)
    assert saved == [3, 6, 9]  # not at step 10: the finished run has no use for one
