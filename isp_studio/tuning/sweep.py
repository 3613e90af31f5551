"""`isp-studio sweep`: one preset over scenarios × a seed range, in worker processes.

Every (scenario, seed) is one headless `runtime.Session` run, exactly what `isp-studio run
--scenario S --seed N --json` computes (same metrics object), run in a worker process
(`tuning.workers`). `summarise` reduces the runs to one row per scenario and `format_table`
prints the rows as a Markdown table:

- runs, and runs with a collision (n/N);
- goal reached (n/N, and the seeds that did not) for scenarios with a reachable goal; for the
  others (`UNREACHABLE_GOAL`) the runs that stopped short (`stopped_short`);
- worst min true TTC: the smallest `min_ttc_s` of all runs, and the seed it came from;
- τ error: the median over runs of the per-run `tau_rel_error_median`, and its p90 over runs;
- time to goal: median and max over the runs that reached the goal.

Medians are numpy's (the mean of the two middle values for an even count); the p90 is numpy's
"inverted_cdf" percentile: always one of the values, the smallest that at least 90 % of the
values do not exceed (as `runtime.Metrics.tau_rel_error_p90`). NaN values (a run without any τ
pair) are left out of the τ columns.
"""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, TextIO

import numpy as np

from .. import runtime, sim2d
from ..isp.params import Params
from .workers import map_unordered

__all__ = [
    "CROWD_TTC_FLOOR_S",
    "TTC_FLOOR_S",
    "UNREACHABLE_GOAL",
    "RunResult",
    "ScenarioSummary",
    "SweepJob",
    "format_table",
    "make_jobs",
    "parse_scenarios",
    "parse_seed_range",
    "run_job",
    "run_sweep",
    "summarise",
    "ttc_floor_s",
]

#: Scenarios whose goal is not meant to be reached (it lies behind a wall): the table reports
#: `stopped_short` for them instead of "goal reached".
UNREACHABLE_GOAL = frozenset({"cul_de_sac"})

#: The true TTC the closed loop is held to [s]: 1 s (the hard range ends at 1.5 s), 0.5 s in
#: the crowd, where people walk up beside the ego. The table counts the runs below it.
TTC_FLOOR_S = 1.0
CROWD_TTC_FLOOR_S = 0.5


def ttc_floor_s(scenario: str) -> float:
    """The true-TTC floor of `scenario` [s] (`TTC_FLOOR_S`, `CROWD_TTC_FLOOR_S`)."""
    return CROWD_TTC_FLOOR_S if scenario == "crowd" else TTC_FLOOR_S


_SEED_RANGE_RE = re.compile(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?")


def parse_seed_range(text: str) -> range:
    """`"A-B"` → range(A, B + 1) (inclusive), `"A"` → range(A, A + 1).

    Raises:
        ValueError: if `text` is not one non-negative integer or `A-B` with A <= B (the message
            says which).
    """
    match = _SEED_RANGE_RE.fullmatch(text)
    if match is None:
        raise ValueError(f"expected a seed or a range A-B such as 0-19, got {text!r}")
    first = int(match.group(1))
    last = first if match.group(2) is None else int(match.group(2))
    if last < first:
        raise ValueError(f"the range {text!r} is empty: its end is before its start")
    return range(first, last + 1)


def parse_scenarios(text: str | None) -> tuple[str, ...]:
    """`"head_on,crowd"` → ("head_on", "crowd"); None → every scenario of `sim2d.SCENARIOS`.

    Raises:
        ValueError: for an empty list, an unknown name (listing the valid ones) or a repeated
            one.
    """
    if text is None:
        return tuple(sim2d.SCENARIOS)
    names = [name.strip() for name in text.split(",")]
    if not all(names):
        raise ValueError(f"expected scenario names separated by commas, got {text!r}")
    unknown = [name for name in names if name not in sim2d.SCENARIOS]
    if unknown:
        raise ValueError(
            f"unknown scenario {', '.join(map(repr, unknown))} "
            f"(one of: {', '.join(sim2d.SCENARIOS)})"
        )
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise ValueError(f"scenario {', '.join(map(repr, repeated))} is listed twice")
    return tuple(names)


@dataclass(frozen=True)
class SweepJob:
    """One run of a sweep (picklable: it travels to a worker process).

    Attributes:
        params: the preset's parameters.
        preset: the preset's name (reported in the metrics).
        scenario: one of `sim2d.SCENARIOS`.
        seed: the world's seed.
        agents: agent count for scenarios that take one (None: the scenario's default).
        duration_s: stop after this much simulated time (None: until done).
    """

    params: Params
    preset: str
    scenario: str
    seed: int
    agents: int | None = None
    duration_s: float | None = None

    def label(self) -> str:
        """`head_on seed 3`."""
        return f"{self.scenario} seed {self.seed}"


@dataclass(frozen=True)
class RunResult:
    """A finished run: its metrics (`runtime.METRIC_KEYS`), or the error it raised."""

    job: SweepJob
    metrics: dict[str, Any]
    error: str | None = None


def make_jobs(
    params: Params,
    preset: str,
    scenarios: Sequence[str],
    seeds: Iterable[int],
    *,
    agents: int | None = None,
    duration_s: float | None = None,
) -> list[SweepJob]:
    """One job per (scenario, seed), scenario-major, in the given orders."""
    seeds = list(seeds)
    return [
        SweepJob(params, preset, scenario, seed, agents, duration_s)
        for scenario in scenarios
        for seed in seeds
    ]


def run_job(job: SweepJob) -> RunResult:
    """One run, in this process; an exception comes back as the result's `Type: message`."""
    try:
        session = runtime.Session(
            job.params, job.scenario, job.seed, agents=job.agents, preset=job.preset
        )
        metrics = session.run(duration_s=job.duration_s)
    except Exception as error:  # reported with its run; the other runs go on
        return RunResult(job, {}, f"{type(error).__name__}: {error}")
    return RunResult(job, {key: metrics[key] for key in runtime.METRIC_KEYS})


def _run_job(indexed: tuple[int, SweepJob]) -> tuple[int, dict[str, Any], str | None]:
    """Worker side of `run_sweep`: `run_job` with the job's index."""
    index, job = indexed
    result = run_job(job)
    return index, result.metrics, result.error


def run_sweep(
    jobs: Sequence[SweepJob],
    *,
    workers: int | None = None,
    progress: bool = True,
    progress_stream: TextIO | None = None,
    on_result: Callable[[RunResult], None] | None = None,
) -> list[RunResult]:
    """Run every job, in worker processes, and return the results in job order.

    Args:
        jobs: the runs (see `make_jobs`).
        workers: processes (None: one per core; 1: in this process).
        progress: a tqdm bar on `progress_stream`, shown only when that is a terminal.
        progress_stream: default sys.stderr at call time.
        on_result: called in job order with each result as soon as it and every earlier one
            are done (to stream output while later runs are still going).

    Raises:
        ValueError: if `workers` < 1.
    """
    from tqdm import tqdm

    stream = sys.stderr if progress_stream is None else progress_stream
    results: list[RunResult | None] = [None] * len(jobs)
    next_index = 0
    bar = tqdm(
        total=len(jobs), file=stream, disable=None if progress else True, unit="run", leave=False
    )
    try:
        for index, metrics, error in map_unordered(
            _run_job, list(enumerate(jobs)), workers=workers
        ):
            results[index] = RunResult(jobs[index], metrics, error)
            bar.set_postfix_str(jobs[index].label(), refresh=False)
            bar.update(1)
            while next_index < len(jobs) and (ready := results[next_index]) is not None:
                if on_result is not None:
                    on_result(ready)
                next_index += 1
    finally:
        bar.close()
    return [result for result in results if result is not None]


@dataclass(frozen=True)
class ScenarioSummary:
    """One scenario's row of the sweep table.

    Attributes:
        scenario: the scenario.
        runs: runs that finished (errors not counted).
        errors: `(seed, message)` of the runs that raised.
        collision_runs: runs with at least one collision.
        goal_reachable: False for `UNREACHABLE_GOAL` scenarios.
        reached: runs that reached the goal.
        missed_seeds: seeds that did not reach the goal, ascending.
        stopped_short: runs with `stopped_short`.
        worst_min_ttc_s: the smallest `min_ttc_s` (+inf when nothing ever approached).
        worst_ttc_seed: the seed of that run (None when there is no finite one).
        ttc_floor_s: the scenario's true-TTC floor (`ttc_floor_s`).
        under_floor: runs whose `min_ttc_s` is below it.
        tau_error_median: median over runs of `tau_rel_error_median` (NaN: none).
        tau_error_p90: p90 over runs of `tau_rel_error_median` (NaN: none).
        time_to_goal_median_s: over the runs that reached the goal (NaN: none did).
        time_to_goal_max_s: the same, the max.
    """

    scenario: str
    runs: int
    errors: tuple[tuple[int, str], ...]
    collision_runs: int
    goal_reachable: bool
    reached: int
    missed_seeds: tuple[int, ...]
    stopped_short: int
    worst_min_ttc_s: float
    worst_ttc_seed: int | None
    ttc_floor_s: float
    under_floor: int
    tau_error_median: float
    tau_error_p90: float
    time_to_goal_median_s: float
    time_to_goal_max_s: float


def _median(values: Sequence[float]) -> float:
    present = [value for value in values if not math.isnan(value)]
    return float(np.median(present)) if present else math.nan


def _p90(values: Sequence[float]) -> float:
    present = [value for value in values if not math.isnan(value)]
    return float(np.percentile(present, 90, method="inverted_cdf")) if present else math.nan


def _number(value: Any) -> float:
    """A metric as a float: None (JSON's null for a non-finite value) and NaN become NaN."""
    return math.nan if value is None else float(value)


def summarise(results: Iterable[RunResult]) -> list[ScenarioSummary]:
    """One summary per scenario, in the order the scenarios first appear in `results`."""
    by_scenario: dict[str, list[RunResult]] = {}
    for result in results:
        by_scenario.setdefault(result.job.scenario, []).append(result)
    summaries = []
    for scenario, group in by_scenario.items():
        done = [r for r in group if r.error is None]
        errors = tuple((r.job.seed, r.error or "") for r in group if r.error is not None)
        ttc = [(_number(r.metrics["min_ttc_s"]), r.job.seed) for r in done]
        finite_ttc = [pair for pair in ttc if math.isfinite(pair[0])]
        worst_ttc, worst_seed = min(finite_ttc) if finite_ttc else (math.inf, None)
        floor = ttc_floor_s(scenario)
        tau = [_number(r.metrics["tau_rel_error_median"]) for r in done]
        times = [_number(r.metrics["time_to_goal_s"]) for r in done if r.metrics["reached_goal"]]
        summaries.append(
            ScenarioSummary(
                scenario=scenario,
                runs=len(done),
                errors=errors,
                collision_runs=sum(r.metrics["collisions"] > 0 for r in done),
                goal_reachable=scenario not in UNREACHABLE_GOAL,
                reached=sum(bool(r.metrics["reached_goal"]) for r in done),
                missed_seeds=tuple(
                    sorted(r.job.seed for r in done if not r.metrics["reached_goal"])
                ),
                stopped_short=sum(bool(r.metrics["stopped_short"]) for r in done),
                worst_min_ttc_s=worst_ttc,
                worst_ttc_seed=worst_seed,
                ttc_floor_s=floor,
                under_floor=sum(value < floor for value, _ in finite_ttc),
                tau_error_median=_median(tau),
                tau_error_p90=_p90(tau),
                time_to_goal_median_s=_median(times),
                time_to_goal_max_s=max(times) if times else math.nan,
            )
        )
    return summaries


TABLE_HEADER = (
    "scenario",
    "runs",
    "with a collision",
    "goal reached",
    "worst min true TTC",
    "under the TTC floor",
    "τ error median",
    "τ error p90",
    "time to goal median / max",
)


def _percent(value: float) -> str:
    return "—" if math.isnan(value) else f"{100.0 * value:.1f} %"


def _seconds(value: float) -> str:
    return "—" if not math.isfinite(value) else f"{value:.2f}"


def _row(summary: ScenarioSummary) -> list[str]:
    n = summary.runs
    if summary.goal_reachable:
        goal = f"{summary.reached}/{n}"
        if summary.missed_seeds:
            goal += f" (not: {', '.join(map(str, summary.missed_seeds))})"
    else:
        goal = f"— (stopped short {summary.stopped_short}/{n})"
    if summary.worst_ttc_seed is None:
        ttc = "—"
    else:
        ttc = f"{summary.worst_min_ttc_s:.2f} s (seed {summary.worst_ttc_seed})"
    if math.isnan(summary.time_to_goal_median_s):
        time_to_goal = "—"
    else:
        median, worst = summary.time_to_goal_median_s, summary.time_to_goal_max_s
        time_to_goal = f"{_seconds(median)} / {_seconds(worst)} s"
    return [
        summary.scenario,
        str(n),
        f"{summary.collision_runs}/{n}",
        goal,
        ttc,
        f"{summary.under_floor}/{n} (< {summary.ttc_floor_s:g} s)",
        _percent(summary.tau_error_median),
        _percent(summary.tau_error_p90),
        time_to_goal,
    ]


def format_table(summaries: Sequence[ScenarioSummary]) -> str:
    """The sweep table in Markdown (also readable as plain text), then one line per error.

    A "—" means there is nothing to show: no run reached the goal, nothing ever approached the
    ego (TTC), or no run had a τ pair.
    """
    rows = [list(TABLE_HEADER), *(_row(summary) for summary in summaries)]
    widths = [max(len(row[i]) for row in rows) for i in range(len(TABLE_HEADER))]
    right = [False, True, True, False, False, True, True, True, False]

    def line(cells: Sequence[str]) -> str:
        padded = [
            cell.rjust(width) if align else cell.ljust(width)
            for cell, width, align in zip(cells, widths, right, strict=True)
        ]
        return "| " + " | ".join(padded) + " |"

    rule = (
        "|"
        + "|".join(
            "-" * (width + 1) + (":" if align else "-")
            for width, align in zip(widths, right, strict=True)
        )
        + "|"
    )
    lines = [line(rows[0]), rule, *(line(row) for row in rows[1:])]
    for summary in summaries:
        for seed, message in summary.errors:
            lines.append(f"{summary.scenario} seed {seed}: {message}")
    return "\n".join(lines)
