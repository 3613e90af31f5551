"""Benchmark 6: `isp-studio tune`: trials per hour with 1 and 2 workers, and what a trial costs.

A study of the default preset over its default search space (`tuning.space.DEFAULT_KEYS`) on
head_on and slalom × seeds 0-1 (`--quick`: head_on only), 6 trials (`--quick`: 4), with the
default preset's promises, in a journal file in a temporary data folder, first with one
worker (in this process), then with two (spawned processes, as `tune --workers 2` runs them).
The held-out check of the result is not part of it. The wall time includes starting the
workers; trials per hour is finished trials over that wall time.

Per trial the table gives its runs, simulated seconds and the runs' own wall seconds (summed,
from the trials' user attributes), and the run cost per tick (run wall / frames): the bound on
trials per hour is runs per trial × ticks per run × that per-tick cost, over the workers.
Trials that break a promise stop at once and pruned trials end early, so the rate depends on
how much of the space is infeasible; the table says how many trials ran to the end.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from typing import Any

from isp_studio.tuning import tune

from .common import log, table


def _study(workers: int, quick: bool) -> dict[str, Any]:
    from optuna.trial import TrialState

    scenarios = ["head_on"] if quick else ["head_on", "slalom"]
    trials = 4 if quick else 6
    config = tune.make_config(
        "default", f"bench-{workers}", scenarios=scenarios, seeds=range(2), trials=trials
    )
    log(f"tune: {trials} trials, {len(scenarios)} scenarios × 2 seeds, {workers} workers")
    start = time.perf_counter()
    study = tune.run_study(config, workers=workers, progress=False)
    wall_s = time.perf_counter() - start
    done = study.get_trials(states=(TrialState.COMPLETE, TrialState.PRUNED))
    full = [t for t in done if t.state == TrialState.COMPLETE and "stopped" not in t.user_attrs]
    frames = sum(t.user_attrs["frames"] for t in done)
    run_wall = sum(t.user_attrs["run_wall_s"] for t in done)
    return {
        "workers": workers,
        "scenarios": scenarios,
        "trials": len(done),
        "full_trials": len(full),
        "wall_s": wall_s,
        "trials_per_hour": len(done) / wall_s * 3600.0,
        "runs_per_trial_max": len(scenarios) * 2,
        "runs_per_trial_mean": statistics.fmean(t.user_attrs["runs"] for t in done),
        "sim_s_per_trial": statistics.fmean(t.user_attrs["sim_time_s"] for t in done),
        "run_wall_s_per_trial": run_wall / len(done),
        "ms_per_tick": 1000.0 * run_wall / frames if frames else float("nan"),
    }


def run(quick: bool = False) -> dict[str, Any]:
    previous = os.environ.get("XDG_DATA_HOME")
    with tempfile.TemporaryDirectory() as home:
        os.environ["XDG_DATA_HOME"] = home  # spawned workers inherit it
        try:
            rows = [_study(workers, quick) for workers in (1, 2)]
        finally:
            if previous is None:
                os.environ.pop("XDG_DATA_HOME", None)
            else:
                os.environ["XDG_DATA_HOME"] = previous
    return {"quick": quick, "studies": rows}


def report(result: dict[str, Any]) -> str:
    header = [
        "workers",
        "trials (run to the end)",
        "wall s",
        "trials / h",
        "runs / trial",
        "simulated s / trial",
        "run wall s / trial",
        "ms / tick",
    ]
    rows = [
        [
            r["workers"],
            f"{r['trials']} ({r['full_trials']})",
            r["wall_s"],
            r["trials_per_hour"],
            f"{r['runs_per_trial_mean']:.1f} of {r['runs_per_trial_max']}",
            r["sim_s_per_trial"],
            r["run_wall_s_per_trial"],
            r["ms_per_tick"],
        ]
        for r in result["studies"]
    ]
    scenarios = ",".join(result["studies"][0]["scenarios"])
    one, two = (r["trials_per_hour"] for r in result["studies"])
    return (
        f"`isp-studio tune default --scenarios {scenarios} --seeds 0-1` (default search space, "
        f"journal file; wall time includes starting the workers):\n"
        + table(header, rows)
        + f"\n\n2 workers / 1 worker: {two / one:.2f}× the trials per hour."
    )
