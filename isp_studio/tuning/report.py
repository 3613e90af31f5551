"""`isp-studio tune --report --study NAME`: what a study found.

Prints the study's settings, its trials by state, the best feasible trials with their values
and parameters, and the parameter importances over the complete trials
(`optuna.importance.get_param_importances`, Optuna's default evaluator: PED-ANOVA in Optuna 5);
writes the optimisation history and a parallel-coordinate plot as PNG files in the studies
folder and prints their paths.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

if TYPE_CHECKING:
    import optuna

__all__ = ["BEST_SHOWN", "report", "write_plots"]

#: Feasible trials listed, best first.
BEST_SHOWN = 5


def _load(study_name: str, storage_url: str | None) -> optuna.Study:
    import optuna

    from ..cli import UsageError
    from . import paths
    from .storage import journal_path, open_storage

    studies = paths.studies_dir()
    if storage_url is None and not journal_path(study_name, studies).exists():
        raise UsageError(
            f"--study: no study {study_name!r} (no {journal_path(study_name, studies)})"
        )
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        return optuna.load_study(
            study_name=study_name, storage=open_storage(storage_url, study_name, studies)
        )
    except KeyError:
        raise UsageError(f"--study: no study {study_name!r} in {storage_url}") from None


def write_plots(study: optuna.Study, folder: Path) -> list[Path]:
    """The optimisation history and the parallel coordinates of `study` as PNG files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna

    written = []
    with warnings.catch_warnings():
        # optuna.visualization.matplotlib is experimental in Optuna 5: the plots are a report
        # for a person, nothing depends on their API staying the same.
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        from optuna.visualization import matplotlib as plots

        for suffix, title, draw in (
            ("history", "optimisation history (grey: infeasible)", plots.plot_optimization_history),
            ("parallel", "parameters of the trials", plots.plot_parallel_coordinate),
        ):
            axes = draw(study)
            figure = axes.figure
            figure.set_size_inches(11, 6)
            # Optuna's own title sits under the feasible/infeasible legend of the parallel plot.
            axes.set_title("")
            axes.set_title(f"study {study.study_name}: {title}", pad=30, loc="left")
            figure.tight_layout()
            path = folder / f"{study.study_name}-{suffix}.png"
            figure.savefig(path, dpi=100)
            plt.close(figure)
            written.append(path)
    return written


def report(study_name: str, storage_url: str | None, stream: TextIO | None = None) -> int:
    """Print the report of a study and write its plots; 0, or 1 if it has no feasible trial."""
    import optuna
    from optuna.trial import TrialState

    from . import paths
    from .tune import feasible_trials

    out = sys.stdout if stream is None else stream
    study = _load(study_name, storage_url)
    trials = study.get_trials(deepcopy=False)
    print(f"study {study_name}", file=out)
    for key, value in study.user_attrs.items():
        if key != "base_params":
            print(f"  {key}: {value}", file=out)
    counts = {state.name.lower(): 0 for state in TrialState}
    for trial in trials:
        counts[trial.state.name.lower()] += 1
    print("  trials: " + ", ".join(f"{n} {s}" for s, n in counts.items() if n), file=out)
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    best = feasible_trials(study)
    print(
        f"  feasible: {len(best)} of {len(complete)} complete trials kept every promise",
        file=out,
    )
    if not best:
        broken = {}
        for trial in complete:
            for key, value in trial.constraints.items():
                broken[key] = broken.get(key, 0) + (value > 0)
        for key, count in sorted(broken.items(), key=lambda item: -item[1]):
            print(f"    {key}: broken in {count} trials", file=out)
    print(f"\nbest {min(BEST_SHOWN, len(best))} feasible trials (value: mean cost [s]):", file=out)
    for trial in best[:BEST_SHOWN]:
        values = ", ".join(
            f"{key}={value:.4g}" if isinstance(value, float) else f"{key}={value}"
            for key, value in trial.params.items()
        )
        print(f"  #{trial.number:<4} {trial.value:8.3f}  {values}", file=out)
    if len(complete) < 2 or not complete[0].params:
        print("\nparameter importances need at least 2 complete trials", file=out)
    elif len({t.value for t in complete}) == 1:
        print("\nparameter importances: every complete trial has the same value", file=out)
    else:
        importances = optuna.importance.get_param_importances(study)
        print("\nparameter importances (Optuna's default evaluator, PED-ANOVA):", file=out)
        for key, value in importances.items():
            print(f"  {key:<40} {value:.3f}", file=out)
    if complete:
        for path in write_plots(study, paths.studies_dir()):
            print(f"wrote {path}", file=out)
    return 0 if best else 1
