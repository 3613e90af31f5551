"""`isp-studio tune`: search a preset's parameters with Optuna, under its promises.

A study tunes the parameters of `space.parse_params` starting from a BASE preset. One trial is
every (scenario, seed) of the study run headless (`sweep.run_job`, the runs `isp-studio sweep`
makes) with the sampled parameters:

- **Constraints, not weights.** Each scenario's promises are the expectations of BASE's first
  regression entry on that scenario (`collisions: 0` always among them; the machine-dependent
  `wall_time_s` and `pipeline_ms_*` left out). For every promise the trial records, with
  `Trial.set_constraint`, the number of its runs that broke it (a run that raised breaks every
  promise): a trial is feasible when every count is 0, exactly when `check` would pass those
  runs. A trial stops at its first broken promise: it is infeasible whatever the rest does.
- **Objective** (minimised, seconds): the mean over runs of the time to goal, where a run that
  misses the goal counts its simulated time plus `MISSED_GOAL_PENALTY_S`; in a scenario whose goal
  is unreachable (`sweep.UNREACHABLE_GOAL`: a stop is the right outcome) a stop short costs 0
  and anything else the penalty.
- **Pruning.** The running mean is reported after every run; a trial whose mean is worse than
  the median of the earlier trials that kept every promise, at the same run, is stopped (after
  the first scenario's runs; `pruning.FeasibleMedianPruner`: Optuna's `MedianPruner` counted the
  trials that broke a promise too, fast and unsafe, and pruned the safe ones).
- **Sampler.** TPE with `constant_liar` (parallel workers do not sample the same point), seeded
  from the study's name (`sampler_seed`), the worker's index and the trials the study held when
  the worker started (`_sampler`): a new one-worker study is reproducible, a resumed one samples
  new points, several workers are not reproducible (their order is the operating system's).
- **Workers.** `--workers N` processes (spawned, OpenCV single-threaded, `workers.init_worker`)
  share the study through its storage (`tuning.storage`). The study is created once, before
  they start. A worker starts a trial only while fewer than `trials` trials are complete or
  pruned, so the study ends with `trials` of them (a few more when workers start at the same
  moment); failed trials do not count. Re-running the command resumes the study; a study started
  with other settings (base, parameters, scenarios, seeds, runs) is refused.
- **Result.** The best feasible trial becomes the preset NEW with a description (base,
  parameters, seeds and scenarios, trials, best value, changed values) and a regression block on
  a seed the study did not use (`held_out_seed`) with the same promises; it is written to the
  user presets folder only once `check --perturb 5` passes on it (`check.run_check`). When it
  does not, the next best feasible trials are tried (`CANDIDATES` in all).
"""

from __future__ import annotations

import math
import re
import statistics
import sys
import tempfile
import threading
import time
import types
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from .. import sim2d
from ..isp.params import ParamError, Params, from_flat
from ..preset import NAME_PATTERN, Expectation, Preset, RegressionEntry, Where
from .space import Dimension, suggest
from .storage import WORKER_ATTR, fail_dead_trials, journal_path, open_storage, record_worker
from .sweep import UNREACHABLE_GOAL, SweepJob, run_job

if TYPE_CHECKING:
    import multiprocessing.process

    import optuna

__all__ = [
    "CANDIDATES",
    "CHECK_PERTURB",
    "MACHINE_METRICS",
    "MISSED_GOAL_PENALTY_S",
    "ScenarioPlan",
    "TuneConfig",
    "TuneError",
    "feasible_trials",
    "held_out_seed",
    "make_config",
    "plan_scenarios",
    "prepare_study",
    "run_cost",
    "run_study",
    "write_result",
]

#: Added to the simulated time of a run that misses a reachable goal [s].
MISSED_GOAL_PENALTY_S = 30.0
#: Metrics that measure the machine rather than the controller: never promises of a study.
MACHINE_METRICS = frozenset({"wall_time_s", "pipeline_ms_median", "pipeline_ms_p95"})
#: Perturbed replays of the result's regression block before it is written.
CHECK_PERTURB = 5
#: Best feasible trials tried in turn against the held-out regression block.
CANDIDATES = 3
#: Significant digits of the tuned values written in the result.
RESULT_DIGITS = 4
#: Presets are tuned on seeds 0 to this; the seeds above it check them.
TUNING_SEED_MAX = 99

_NAME_RE = re.compile(NAME_PATTERN)
_FINISHED_STATES = ("COMPLETE", "PRUNED")


class TuneError(ValueError):
    """Bad input to a study (the CLI prints it as one line, exit code 2)."""


@dataclass(frozen=True)
class ScenarioPlan:
    """One scenario of a study: how its runs are made and what they promise.

    Attributes:
        scenario: one of `sim2d.SCENARIOS`.
        agents: agent count (None: the scenario's default).
        duration_s: simulated time per run (None: until the goal or the time limit).
        promises: (metric, expectation) pairs every run must keep.
    """

    scenario: str
    agents: int | None = None
    duration_s: float | None = None
    promises: tuple[tuple[str, Expectation], ...] = (("collisions", Expectation("==", 0)),)

    def describe(self) -> str:
        """`head_on (agents 3, 4 s): collisions 0, min_ttc_s >=1.0`."""
        how = []
        if self.agents is not None:
            how.append(f"agents {self.agents}")
        if self.duration_s is not None:
            how.append(f"{self.duration_s:g} s")
        promises = ", ".join(f"{metric} {expectation}" for metric, expectation in self.promises)
        runs = f" ({', '.join(how)})" if how else ""
        return f"{self.scenario}{runs}: {promises}"

    def constraint_key(self, metric: str, expectation: Expectation) -> str:
        """`head_on: min_ttc_s >=1.0`, the name of a promise's constraint."""
        return f"{self.scenario}: {metric} {expectation}"


def plan_scenarios(base: Preset, scenarios: Sequence[str] | None) -> tuple[ScenarioPlan, ...]:
    """The scenarios of a study and their promises, from BASE's regression block.

    Args:
        base: the base preset.
        scenarios: the scenarios to tune on; None: those of BASE's regression block, in its
            order (every scenario when it has none).
    """
    first: dict[str, RegressionEntry] = {}
    for entry in base.regression:
        first.setdefault(entry.scenario, entry)
    names = tuple(scenarios) if scenarios is not None else tuple(first) or sim2d.SCENARIOS
    plans = []
    for name in names:
        entry = first.get(name)
        promises: dict[str, Expectation] = {"collisions": Expectation("==", 0)}
        if entry is not None:
            promises.update(
                (metric, expectation)
                for metric, expectation in entry.expect.items()
                if metric not in MACHINE_METRICS
            )
        plans.append(
            ScenarioPlan(
                name,
                entry.agents if entry else None,
                entry.duration_s if entry else None,
                tuple(promises.items()),
            )
        )
    return tuple(plans)


def run_cost(scenario: str, metrics: dict[str, Any]) -> float:
    """The objective's cost of one run [s] (see the module docstring)."""
    if scenario in UNREACHABLE_GOAL:
        return 0.0 if metrics["stopped_short"] else MISSED_GOAL_PENALTY_S
    if metrics["reached_goal"]:
        return float(metrics["time_to_goal_s"])
    return float(metrics["sim_time_s"]) + MISSED_GOAL_PENALTY_S


def held_out_seed(seeds: Sequence[int]) -> int:
    """The seed of the result's regression block: above the tuning seeds and every study seed."""
    return max(TUNING_SEED_MAX, *seeds) + 1


@dataclass(frozen=True)
class TuneConfig:
    """Everything a worker needs to run trials of a study (picklable).

    Attributes:
        base_name: the base preset's name.
        base_params: its parameters (the values of every key not searched).
        dims: the search space.
        params_text: the canonical `--params` text of `dims` (identifies the space).
        plans: the scenarios.
        seeds: the seeds, each run on every scenario.
        trials: complete or pruned trials the study ends with.
        study_name: the Optuna study.
        storage_url: None (the journal file) or a PostgreSQL URL.
        studies_dir: the folder of journal files.
    """

    base_name: str
    base_params: Params
    dims: tuple[Dimension, ...]
    params_text: str
    plans: tuple[ScenarioPlan, ...]
    seeds: tuple[int, ...]
    trials: int
    study_name: str
    storage_url: str | None = None
    studies_dir: Path = field(default_factory=Path)

    @property
    def sampler_seed(self) -> int:
        """The TPE seed of worker 0: a function of the study's name only."""
        return zlib.crc32(self.study_name.encode())

    def settings(self) -> dict[str, str]:
        """What identifies the study's objective; stored in the study, compared on resume."""
        return {
            "base": self.base_name,
            "base_params": repr(sorted(self.base_params.flat().items())),
            "params": self.params_text,
            "scenarios": ",".join(plan.scenario for plan in self.plans),
            "seeds": _seed_text(self.seeds),
            "runs": "; ".join(plan.describe() for plan in self.plans),
        }

    def constraint_keys(self) -> list[str]:
        """Every promise's constraint name, in plan order."""
        return [plan.constraint_key(m, e) for plan in self.plans for m, e in plan.promises]

    def storage(self) -> optuna.storages.BaseStorage:
        """A new connection to the study's storage."""
        return open_storage(self.storage_url, self.study_name, self.studies_dir)


def _seed_text(seeds: Sequence[int]) -> str:
    seeds = list(seeds)
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return str(seeds[0]) if len(seeds) == 1 else f"{seeds[0]}-{seeds[-1]}"
    return ",".join(map(str, seeds))


def check_study_name(name: str) -> str:
    """Return `name` if it is a valid study name (`NAME_PATTERN`: a safe file stem)."""
    if not _NAME_RE.fullmatch(name):
        raise TuneError(
            f"--study: must match {NAME_PATTERN} (letters, digits, _ and -), got {name!r}"
        )
    return name


def check_seeds(seeds: Sequence[int]) -> tuple[int, ...]:
    """Tuning seeds must lie in 0..TUNING_SEED_MAX (the seeds above check the result)."""
    if max(seeds) > TUNING_SEED_MAX:
        raise TuneError(
            f"--seeds: presets are tuned on seeds 0-{TUNING_SEED_MAX} (the seeds above check "
            f"them), got up to {max(seeds)}"
        )
    return tuple(seeds)


def make_config(
    base_ref: str,
    name: str,
    *,
    params: str | None = None,
    scenarios: Sequence[str] | None = None,
    seeds: Sequence[int] = range(0, 5),
    trials: int = 50,
    storage_url: str | None = None,
    study_name: str | None = None,
    presets: Where = None,
) -> TuneConfig:
    """The study `isp-studio tune BASE --name NAME ...` runs (arguments as the flags; BASE is
    looked up in `presets`, see `preset.Where`).

    Raises:
        PresetError: for an invalid or missing BASE.
        TuneError: for bad `--params`, seeds beyond the tuning range or a bad study name.
    """
    from ..preset import load_preset
    from . import paths
    from .space import parse_params

    study = check_study_name(study_name or name)
    base = load_preset(base_ref, presets)
    try:
        dims, params_text = parse_params(params)
    except ValueError as err:
        raise TuneError(f"--params: {err}") from None
    return TuneConfig(
        base_name=base.name,
        base_params=base.params,
        dims=dims,
        params_text=params_text,
        plans=plan_scenarios(base, scenarios),
        seeds=check_seeds(seeds),
        trials=trials,
        study_name=study,
        storage_url=storage_url,
        studies_dir=paths.studies_dir(),
    )


# ----------------------------------------------------------------------------------------------
# One trial


def _objective(config: TuneConfig, trial: optuna.Trial) -> float:
    import optuna

    record_worker(trial)
    try:
        params = suggest(trial, config.dims, config.base_params)
    except ParamError as err:  # a cross-field rule of the declarations that sampling broke
        _set_constraints(trial, dict.fromkeys(config.constraint_keys(), 1))
        raise optuna.TrialPruned(f"the sampled parameters break {err}") from None
    broken = dict.fromkeys(config.constraint_keys(), 0)
    costs: list[float] = []
    totals = {"sim_time_s": 0.0, "run_wall_s": 0.0, "frames": 0}
    stopped = None
    for plan in config.plans:
        for seed in config.seeds:
            job = SweepJob(params, "trial", plan.scenario, seed, plan.agents, plan.duration_s)
            result = run_job(job)
            if result.error is None:
                totals["sim_time_s"] += result.metrics["sim_time_s"]
                totals["run_wall_s"] += result.metrics["wall_time_s"]
                totals["frames"] += result.metrics["frames"]
            for metric, expectation in plan.promises:
                value = result.metrics.get(metric)
                if result.error is not None or not expectation.check(value):
                    broken[plan.constraint_key(metric, expectation)] += 1
                    shown = result.error or f"{metric} {value!r}"
                    stopped = stopped or f"{job.label()}: {shown} ({expectation})"
            costs.append(
                MISSED_GOAL_PENALTY_S * 2
                if result.error is not None
                else run_cost(plan.scenario, result.metrics)
            )
            trial.report(statistics.fmean(costs), len(costs) - 1)
            if stopped is not None:
                break
            if trial.should_prune():
                _set_cost(trial, totals)
                _set_constraints(trial, broken)
                raise optuna.TrialPruned(f"mean cost {statistics.fmean(costs):.2f} s")
        if stopped is not None:
            trial.set_user_attr("stopped", stopped)
            break
    trial.set_user_attr("runs", len(costs))
    _set_cost(trial, totals)
    _set_constraints(trial, broken)
    return statistics.fmean(costs)


def _set_cost(trial: optuna.Trial, totals: dict[str, float]) -> None:
    """What the trial cost: simulated seconds, run wall seconds and frames, summed over runs."""
    for key, value in totals.items():
        trial.set_user_attr(key, value)


def _set_constraints(trial: optuna.Trial, broken: dict[str, int]) -> None:
    for key, count in broken.items():
        trial.set_constraint(key, float(count))


def _sampler(
    config: TuneConfig, worker_index: int, trials_before: int
) -> optuna.samplers.BaseSampler:
    """TPE seeded from the study, the worker and the trials the study held when it started.

    The trial count makes a resumed study sample new points instead of replaying the ones its
    first run started with; for a new one-worker study it is 0, so that study is reproducible.
    Workers on other machines (PostgreSQL) also mix in the host name.
    """
    import optuna

    key = f"{config.sampler_seed}:{worker_index}:{trials_before}"
    if config.storage_url is not None and worker_index:
        import socket

        key += f":{socket.gethostname()}"
    seed = config.sampler_seed if key == f"{config.sampler_seed}:0:0" else zlib.crc32(key.encode())
    return optuna.samplers.TPESampler(seed=seed, constant_liar=True)


def _pruner(config: TuneConfig) -> optuna.pruners.BasePruner:
    from .pruning import FeasibleMedianPruner

    return FeasibleMedianPruner(n_startup_trials=4, n_warmup_steps=len(config.seeds) - 1)


def finished_count(study: optuna.Study) -> int:
    """Complete and pruned trials (the ones `--trials` counts)."""
    from optuna.trial import TrialState

    states = tuple(TrialState[name] for name in _FINISHED_STATES)
    return len(study.get_trials(deepcopy=False, states=states))


def run_worker(
    config: TuneConfig,
    worker_index: int,
    on_trial: Callable[[optuna.Study], None] | None = None,
) -> None:
    """Run trials of the study until it holds `config.trials` finished ones."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = config.storage()
    study_id = storage.get_study_id_from_name(config.study_name)
    study = optuna.load_study(
        study_name=config.study_name,
        storage=storage,
        sampler=_sampler(config, worker_index, len(storage.get_all_trials(study_id))),
        pruner=_pruner(config),
    )
    callbacks = [] if on_trial is None else [lambda study, _trial: on_trial(study)]
    while True:
        fail_dead_trials(storage, config.study_name)
        if finished_count(study) >= config.trials:
            return
        study.optimize(
            lambda trial: _objective(config, trial),
            n_trials=1,
            callbacks=callbacks,
            gc_after_trial=False,
        )


def _worker_process(config: TuneConfig, worker_index: int) -> None:
    from .workers import init_worker

    init_worker()
    run_worker(config, worker_index)


# ----------------------------------------------------------------------------------------------
# The study


def prepare_study(
    config: TuneConfig, storage: optuna.storages.BaseStorage | None = None
) -> optuna.Study:
    """Create the study (or load it to resume), before any worker starts.

    `storage` is the study's storage if already open (else one is opened).

    Raises:
        TuneError: if the study exists with other settings.
    """
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    settings = config.settings()
    study = optuna.create_study(
        storage=storage or config.storage(),
        study_name=config.study_name,
        direction="minimize",
        load_if_exists=True,
    )
    stored = study.user_attrs
    if not stored:
        for key, value in settings.items():
            study.set_user_attr(key, value)
        return study
    differ = [key for key, value in settings.items() if stored.get(key) != value]
    if differ:
        shown = "; ".join(
            f"{key} was {stored.get(key)!r}" for key in differ if key != "base_params"
        )
        if "base_params" in differ:
            shown = "; ".join(filter(None, [shown, "the base preset's values changed"]))
        raise TuneError(
            f"study {config.study_name!r} was started with other settings ({shown}): "
            "run it with those, or choose another --study"
        )
    return study


class _Progress:
    """The stderr bar: trials finished, the best feasible value so far, trials per hour.

    Disabled, it creates no tqdm bar at all (tqdm starts a monitor thread for every bar, even a
    disabled one, and the studio must not leave threads behind).
    """

    def __init__(self, config: TuneConfig, study: optuna.Study, enabled: bool, stream: TextIO):
        from tqdm import tqdm

        self._started = time.perf_counter()
        self._initial = finished_count(study)
        self._bar = None
        if enabled:
            self._bar = tqdm(
                total=config.trials,
                initial=min(self._initial, config.trials),
                file=stream,
                disable=None,
                unit="trial",
                leave=False,
            )

    def update(self, study: optuna.Study) -> None:
        if self._bar is None or self._bar.disable:
            return
        done = finished_count(study)
        self._bar.n = min(done, self._bar.total)
        hours = (time.perf_counter() - self._started) / 3600.0
        rate = (done - self._initial) / hours if hours > 0 else 0.0
        best = feasible_trials(study)
        shown = (
            f"best {best[0].value:.2f} s (#{best[0].number})" if best else "no feasible trial yet"
        )
        self._bar.set_postfix_str(f"{shown}, {rate:.0f} trials/h", refresh=False)
        self._bar.refresh()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def feasible_trials(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    """Complete trials that kept every promise, best (lowest value) first."""
    from optuna.trial import TrialState

    from .pruning import kept_every_promise

    trials = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    feasible = [t for t in trials if kept_every_promise(t)]
    return sorted(feasible, key=lambda t: (t.value, t.number))


def run_study(
    config: TuneConfig,
    *,
    workers: int,
    progress: bool = True,
    progress_stream: TextIO | None = None,
    spawn: bool = False,
    stop: threading.Event | None = None,
    on_progress: Callable[[optuna.Study], None] | None = None,
) -> optuna.Study:
    """Prepare the study and run `workers` workers on it until it holds `config.trials`.

    One worker runs in this process unless `spawn`; more always run in spawned processes. A
    worker process that dies (killed) has its running trial failed at once and the others go
    on; if every worker dies before the study is done, the study is returned as it is.

    Args:
        config: the study.
        workers: worker processes.
        progress: the stderr bar (`progress_stream`, default sys.stderr; shown on a terminal).
        spawn: run even a single worker in a process of its own (the studio: its threads keep
            the interpreter).
        stop: when set, the workers are terminated and their running trials failed (spawned
            workers only); the study stays resumable.
        on_progress: called with the study about twice a second while spawned workers run, and
            after every trial of an in-process worker.
    """
    import multiprocessing

    import optuna

    err = sys.stderr if progress_stream is None else progress_stream
    storage = config.storage()
    study = prepare_study(config, storage)
    fail_dead_trials(storage, config.study_name)
    bar = _Progress(config, study, progress, err)

    def update(study: optuna.Study) -> None:
        bar.update(study)
        if on_progress is not None:
            on_progress(study)

    try:
        if workers == 1 and not spawn:
            run_worker(config, 0, on_trial=update)
        else:
            context = multiprocessing.get_context("spawn")
            processes = [
                context.Process(target=_worker_process, args=(config, index), daemon=True)
                for index in range(workers)
            ]
            for process in processes:
                process.start()
            try:
                _watch(processes, storage, config, study, update, err, stop)
            finally:
                for process in processes:
                    if process.is_alive():
                        process.terminate()
                for process in processes:
                    process.join()
                fail_dead_trials(storage, config.study_name)
    finally:
        bar.close()
    study = optuna.load_study(study_name=config.study_name, storage=storage)
    done = finished_count(study)
    if done < config.trials and not (stop is not None and stop.is_set()):
        print(
            f"isp-studio: every worker ended with the study at {done} of {config.trials} "
            "trials; re-run the command to resume it",
            file=err,
        )
    return study


def trials_of_worker(
    study: optuna.Study, pid: int, state: optuna.trial.TrialState
) -> list[optuna.trial.FrozenTrial]:
    """The trials in `state` that a worker process of this host ran."""
    import socket

    worker = f"{socket.gethostname()}:{pid}"
    trials = study.get_trials(deepcopy=False, states=(state,))
    return [t for t in trials if t.user_attrs.get(WORKER_ATTR) == worker]


def _watch(
    processes: Sequence[multiprocessing.process.BaseProcess],
    storage: optuna.storages.BaseStorage,
    config: TuneConfig,
    study: optuna.Study,
    update: Callable[[optuna.Study], None],
    err: TextIO,
    stop: threading.Event | None,
) -> None:
    """Poll the workers: progress, and the trials of a worker that died."""
    from optuna.trial import TrialState

    reported: set[int] = set()
    while any(process.is_alive() for process in processes):
        if stop is not None and stop.wait(0.5):
            return
        if stop is None:
            time.sleep(0.5)
        for index, process in enumerate(processes):
            if process.exitcode not in (None, 0) and index not in reported:
                reported.add(index)
                fail_dead_trials(storage, config.study_name)  # unless another worker did
                failed = trials_of_worker(study, process.pid, TrialState.FAIL)
                trials = ", ".join(f"#{t.number}" for t in failed) or "none"
                print(
                    f"isp-studio: tune worker {index} (pid {process.pid}) ended with code "
                    f"{process.exitcode}; its trials failed: {trials}; the others go on",
                    file=err,
                )
        update(study)


# ----------------------------------------------------------------------------------------------
# The result


def _rounded(value: Any) -> Any:
    """A sampled float to `RESULT_DIGITS` significant digits (other values unchanged)."""
    if isinstance(value, float) and math.isfinite(value) and value != 0.0:
        return float(f"{value:.{RESULT_DIGITS}g}")
    return value


def trial_params(config: TuneConfig, trial: optuna.trial.FrozenTrial) -> Params:
    """The base parameters with a trial's values, floats rounded to `RESULT_DIGITS` digits.

    A preset reads better with `0.5123` than `0.51234987654321`, and the digits beyond that
    are noise of the sampler. The rounded parameters are the ones checked and written; if
    rounding would break a declaration (a value at an open bound), the exact ones are used.
    """
    flat = config.base_params.flat()
    try:
        return from_flat({**flat, **{k: _rounded(v) for k, v in trial.params.items()}})
    except ParamError:
        return from_flat({**flat, **trial.params})


def result_preset(
    config: TuneConfig, name: str, trial: optuna.trial.FrozenTrial, trials_done: int
) -> Preset:
    """The preset NEW a trial gives: parameters, description and held-out regression block."""
    from ..preset import diff_params
    from ..report import format_value

    params = trial_params(config, trial)
    seed = held_out_seed(config.seeds)
    regression = tuple(
        RegressionEntry(
            plan.scenario,
            seed,
            plan.agents,
            plan.duration_s,
            types.MappingProxyType(dict(plan.promises)),
        )
        for plan in config.plans
    )
    changes = diff_params(config.base_params, params)
    changed = "; ".join(f"{c.path} {format_value(c.old)} → {format_value(c.new)}" for c in changes)
    description = (
        f"Tuned by isp-studio tune from {config.base_name} (study {config.study_name}, "
        f"{trials_done} trials, TPE seed {config.sampler_seed}).\n"
        f"Parameters tuned: {', '.join(d.path for d in config.dims)}.\n"
        f"Scenarios: {', '.join(p.scenario for p in config.plans)}; seeds "
        f"{_seed_text(config.seeds)}.\n"
        f"Best value: trial #{trial.number}, {trial.value:.3f} s (mean time to goal, a run short "
        f"of the goal counting its time plus {MISSED_GOAL_PENALTY_S:g} s), every promise kept; "
        f"its values rounded to {RESULT_DIGITS} digits here.\n"
        f"Changed from {config.base_name}: {changed or 'nothing'}.\n"
        f"The regression block replays seed {seed} (not used by the study) with the study's "
        f"promises; it passed check --perturb {CHECK_PERTURB} before this file was written."
    )
    return Preset(name=name, description=description, params=params, regression=regression)


def written_by(preset_path: Path, study_name: str) -> bool:
    """Whether the preset file was written by this study (so re-running may replace it)."""
    try:
        text = preset_path.read_text(encoding="utf-8")
    except OSError:
        return False
    return f"(study {study_name}," in text


def write_result(
    config: TuneConfig,
    study: optuna.Study,
    name: str,
    presets_dir: Path,
    *,
    workers: int,
    progress: bool = True,
    stream: TextIO | None = None,
) -> Path | None:
    """Check the best feasible trials on the held-out block; write the first that passes.

    Returns:
        The written preset's path, or None when no trial kept every promise or none of the
        `CANDIDATES` best passed the check.
    """
    from ..check import run_check
    from ..preset import save_preset

    out = sys.stdout if stream is None else stream
    candidates = feasible_trials(study)
    if not candidates:
        print(f"no trial of study {config.study_name} kept every promise", file=out)
        return None
    done = finished_count(study)
    for trial in candidates[:CANDIDATES]:
        preset = result_preset(config, name, trial, done)
        print(
            f"trial #{trial.number} ({trial.value:.3f} s): held-out check, seed "
            f"{held_out_seed(config.seeds)}, --perturb {CHECK_PERTURB}",
            file=out,
        )
        with tempfile.TemporaryDirectory() as folder:
            path = save_preset(preset, Path(folder))
            # At most one worker per scenario: a pool's start-up costs more than a few replays.
            check_workers = min(workers, len(config.plans))
            code = run_check(
                [str(path)],
                perturb=CHECK_PERTURB,
                workers=check_workers,
                progress=progress,
                stream=out,
            )
        if code == 0:
            return save_preset(preset, presets_dir, overwrite=True)
    print(f"none of the {min(CANDIDATES, len(candidates))} best trials passed the check", file=out)
    return None


def journal_file(config: TuneConfig) -> Path | None:
    """The study's journal file (None for PostgreSQL)."""
    return None if config.storage_url else journal_path(config.study_name, config.studies_dir)
