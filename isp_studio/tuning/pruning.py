"""The pruner of `isp-studio tune`: a median rule over the trials that kept every promise.

Optuna's `MedianPruner` compares the best of a trial's running means so far with the median
of every complete trial's at the same step. In a study with promises most complete trials can
be ones that broke a promise: they stop at once (`tune._objective`), fast and unsafe, with low
running means. The median then sits below every safe trial, and the safe ones were pruned: an
`agile` study of 30 trials ended with no feasible complete trial, every trial that kept its
promises so far pruned. `FeasibleMedianPruner` takes the median over the complete trials that
kept every promise only, so a trial is stopped for being slower than the safe trials, never
for being safer than the unsafe ones.

Imported only where a study runs (it imports Optuna).
"""

from __future__ import annotations

import statistics

import optuna


def kept_every_promise(trial: optuna.trial.FrozenTrial) -> bool:
    """A complete trial whose every constraint count is 0 (`Trial.set_constraint`)."""
    return trial.state == optuna.trial.TrialState.COMPLETE and all(
        value <= 0.0 for value in trial.constraints.values()
    )


class FeasibleMedianPruner(optuna.pruners.BasePruner):
    """Prune a trial whose latest running value is above the median of the feasible complete
    trials' values at the same step.

    Args:
        n_startup_trials: no pruning until this many feasible complete trials reached the step.
        n_warmup_steps: no pruning at steps below this.
    """

    def __init__(self, *, n_startup_trials: int, n_warmup_steps: int) -> None:
        if n_startup_trials < 1 or n_warmup_steps < 0:
            raise ValueError(
                "n_startup_trials must be >= 1 and n_warmup_steps >= 0, got "
                f"{n_startup_trials} and {n_warmup_steps}"
            )
        self.n_startup_trials = n_startup_trials
        self.n_warmup_steps = n_warmup_steps

    def prune(self, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> bool:
        step = trial.last_step
        if step is None or step < self.n_warmup_steps:
            return False
        complete = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
        values = [
            t.intermediate_values[step]
            for t in complete
            if kept_every_promise(t) and step in t.intermediate_values
        ]
        if len(values) < self.n_startup_trials:
            return False
        return trial.intermediate_values[step] > statistics.median(values)
