"""`tuning.pruning.FeasibleMedianPruner` on a real in-memory Optuna study of hand-made trials."""

from __future__ import annotations

import optuna
import pytest
from optuna.trial import TrialState, create_trial

from isp_studio.tuning.pruning import FeasibleMedianPruner, kept_every_promise


def done(values: dict[int, float], broken: int = 0) -> optuna.trial.FrozenTrial:
    """A complete trial with running means `values` (step → mean) and `broken` runs."""
    return create_trial(
        state=TrialState.COMPLETE,
        value=values[max(values)],
        intermediate_values=values,
        system_attrs={"constraints:crowd: collisions 0": float(broken)},
    )


def running(values: dict[int, float]) -> optuna.trial.FrozenTrial:
    return create_trial(state=TrialState.RUNNING, intermediate_values=values)


def study_of(*trials: optuna.trial.FrozenTrial) -> optuna.Study:
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study()
    for trial in trials:
        study.add_trial(trial)
    return study


# Three safe trials whose running mean at step 2 is 30, 40 and 50 s (median 40), and three that
# broke a promise at step 2 with means of 10 s (fast and unsafe).
SAFE = [done({0: 20.0, 1: 25.0, 2: v}) for v in (30.0, 40.0, 50.0)]
UNSAFE = [done({0: 9.0, 1: 9.5, 2: 10.0}, broken=1) for _ in range(3)]
PRUNER = FeasibleMedianPruner(n_startup_trials=3, n_warmup_steps=2)


@pytest.mark.parametrize(("mean", "pruned"), [(35.0, False), (39.0, False), (45.0, True)])
def test_the_median_is_over_the_trials_that_kept_every_promise(mean, pruned):
    # Rule: prune when the running mean is above the median of the feasible complete trials at
    # the step: 40 s here, whatever the unsafe ones did. Had the fast ones kept their promises,
    # the median of {10, 10, 10, 30, 40, 50} would be 20 s and every row pruned.
    study = study_of(*SAFE, *UNSAFE)
    assert PRUNER.prune(study, running({0: 20.0, 1: 25.0, 2: mean})) is pruned
    fast_and_safe = [done({0: 9.0, 1: 9.5, 2: 10.0}) for _ in range(3)]
    assert PRUNER.prune(study_of(*SAFE, *fast_and_safe), running({0: 20.0, 1: 25.0, 2: mean}))


def test_no_pruning_before_the_warmup_or_the_startup_trials():
    # Rules: nothing before step n_warmup_steps; nothing until n_startup_trials feasible
    # complete trials have a value at the step (two safe ones here, however many unsafe).
    study = study_of(*SAFE, *UNSAFE)
    assert not PRUNER.prune(study, running({0: 100.0, 1: 100.0}))
    few = study_of(*SAFE[:2], *UNSAFE)
    assert not PRUNER.prune(few, running({0: 100.0, 1: 100.0, 2: 100.0}))
    assert not PRUNER.prune(study_of(), running({}))


def test_a_feasible_trial_short_of_the_step_does_not_count():
    # Rule: only trials with a value at this step enter the median. A safe trial of two runs
    # (steps 0-1) has none at step 2: with it and two full ones, fewer than 3 at step 2.
    short = done({0: 5.0, 1: 5.0})
    study = study_of(short, *SAFE[:2])
    assert not PRUNER.prune(study, running({0: 20.0, 1: 25.0, 2: 99.0}))


def test_kept_every_promise_is_complete_and_no_broken_count():
    assert kept_every_promise(SAFE[0])
    assert not kept_every_promise(UNSAFE[0])
    pruned = create_trial(state=TrialState.PRUNED, intermediate_values={0: 1.0})
    assert not kept_every_promise(pruned)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="n_startup_trials"):
        FeasibleMedianPruner(n_startup_trials=0, n_warmup_steps=0)
