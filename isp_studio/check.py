"""`isp-studio check`: replay the regression block of every preset headless.

Each regression entry of a preset is one headless `runtime.Session` run (same preset, scenario
and seed: same result, bit for bit); every expectation of the entry is checked against the run's
metrics. With `perturb=K` the entry is also replayed under K seeded, physically negligible
perturbations of its initial state (`perturbation_for`: the ego's pose by at most
`PERTURB_POSITION_M` and `PERTURB_HEADING_RAD`, every agent's start by at most
`PERTURB_START_S`), and it passes only if every replay passes: an expectation that holds for
one trajectory bit for bit, and not for its neighbours, fails here rather than on a CPU whose
floating-point kernels differ in the last bit.

`run_check` prints one table row per entry (with K > 0 also min / median / max of every expected
metric over the replays) and the summary "N passed, M failed in T s", and returns the CLI's exit
code; `replay` runs one entry once, so pytest can parametrise over them (tests/test_check.py).
"""

from __future__ import annotations

import math
import statistics
import sys
import time
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from .isp.params import Params
from .preset import (
    Expectation,
    Preset,
    PresetError,
    PresetFolders,
    RegressionEntry,
    Where,
    display_path,
    folders_of,
    list_presets,
    load_preset,
)
from .report import EXIT_FAILED, EXIT_OK, format_value

if TYPE_CHECKING:
    from .sim2d import Perturbation

__all__ = [
    "PERTURB_HEADING_RAD",
    "PERTURB_POSITION_M",
    "PERTURB_START_S",
    "EntryReport",
    "EntryResult",
    "Outcome",
    "perturbation_for",
    "replay",
    "run_check",
]

#: Largest distance the ego's initial position is moved by a perturbation [m].
PERTURB_POSITION_M = 1e-3
#: Largest change of the ego's initial heading by a perturbation [rad] (0.05°).
PERTURB_HEADING_RAD = math.radians(0.05)
#: Largest shift of the agents' start by a perturbation [s], either way.
PERTURB_START_S = 1e-3


def perturbation_for(entry: RegressionEntry, replay_index: int) -> Perturbation | None:
    """The perturbation of replay `replay_index` of `entry`: None (native) for index 0.

    Replay k >= 1 draws from its own `numpy.random.Generator`, seeded from the entry's
    scenario, seed and agent count and from k (never from the world's generator, so the
    scenario builds the same world): the ego's position moves by a distance uniform in area
    within `PERTURB_POSITION_M`, its heading by a uniform angle within ±`PERTURB_HEADING_RAD`,
    and the agents start uniformly within ±`PERTURB_START_S` later. Same entry and index, same
    perturbation, in every process and on every machine.

    Raises:
        ValueError: if `replay_index` < 0.
    """
    if replay_index < 0:
        raise ValueError(f"replay_index must be >= 0, got {replay_index}")
    if replay_index == 0:
        return None
    from .sim2d import Perturbation  # the simulator is needed only to replay

    agents = 0 if entry.agents is None else entry.agents + 1
    key = [zlib.crc32(entry.scenario.encode()), entry.seed, agents, replay_index]
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(key)))
    distance_m = PERTURB_POSITION_M * math.sqrt(float(rng.random()))
    direction_rad = float(rng.uniform(-math.pi, math.pi))
    return Perturbation(
        dx_m=distance_m * math.cos(direction_rad),
        dy_m=distance_m * math.sin(direction_rad),
        dheading_rad=float(rng.uniform(-PERTURB_HEADING_RAD, PERTURB_HEADING_RAD)),
        start_delay_s=float(rng.uniform(-PERTURB_START_S, PERTURB_START_S)),
    )


@dataclass(frozen=True)
class Outcome:
    """One expectation of an entry against the run: the metric's value and whether it passed."""

    metric: str
    expectation: Expectation
    value: Any
    passed: bool

    def __str__(self) -> str:
        mark = "" if self.passed else " ✗"
        return f"{self.metric} {format_value(self.value, digits=4)} ({self.expectation}){mark}"


@dataclass(frozen=True)
class EntryResult:
    """One replay of one regression entry.

    Attributes:
        preset: the preset's name.
        entry: the regression entry.
        metrics: the run's metrics (`runtime.METRIC_KEYS`); empty if the run raised.
        outcomes: one per expectation, in the entry's order.
        error: `Type: message` if the run raised instead of finishing, else None.
        perturbation: what the replay perturbed (None: the native run).
    """

    preset: str
    entry: RegressionEntry
    metrics: Mapping[str, Any]
    outcomes: tuple[Outcome, ...]
    error: str | None = None
    perturbation: Perturbation | None = None

    @property
    def passed(self) -> bool:
        """The run finished and met every expectation."""
        return self.error is None and all(outcome.passed for outcome in self.outcomes)

    def failures(self) -> list[str]:
        """One line per failed expectation (or the error), for assertion messages."""
        if self.error is not None:
            return [self.error]
        return [str(outcome) for outcome in self.outcomes if not outcome.passed]


@dataclass(frozen=True)
class EntryReport:
    """Every replay of one regression entry: the native run first, then the perturbed ones.

    Attributes:
        preset: the preset's name.
        entry: the regression entry.
        replays: one result per replay, in replay order (index 0 native).
    """

    preset: str
    entry: RegressionEntry
    replays: tuple[EntryResult, ...]

    @property
    def passed(self) -> bool:
        """Every replay finished and met every expectation."""
        return all(result.passed for result in self.replays)

    @property
    def error(self) -> str | None:
        """The first replay's error, if any replay raised."""
        return next((r.error for r in self.replays if r.error is not None), None)

    def values(self, metric: str) -> list[Any]:
        """The metric's value in each replay that finished, in replay order."""
        return [r.metrics.get(metric) for r in self.replays if r.error is None]

    def failed_count(self, metric: str) -> int:
        """Replays that finished and failed the expectation on `metric`."""
        return sum(
            not outcome.passed
            for result in self.replays
            for outcome in result.outcomes
            if outcome.metric == metric
        )

    def failures(self) -> list[str]:
        """One line per failing replay: `replay k: <failures>` (k = 0 is the native run)."""
        return [
            f"replay {index}: " + "; ".join(result.failures())
            for index, result in enumerate(self.replays)
            if not result.passed
        ]


def _evaluate(
    preset_name: str,
    entry: RegressionEntry,
    metrics: Mapping[str, Any],
    perturbation: Perturbation | None,
) -> EntryResult:
    outcomes = tuple(
        Outcome(metric, expectation, metrics.get(metric), expectation.check(metrics.get(metric)))
        for metric, expectation in entry.expect.items()
    )
    return EntryResult(preset_name, entry, metrics, outcomes, perturbation=perturbation)


def _run(
    params: Params,
    preset_name: str,
    entry: RegressionEntry,
    perturbation: Perturbation | None,
) -> dict[str, Any]:
    from .runtime import Session  # the simulator is needed only to replay

    session = Session(
        params,
        entry.scenario,
        entry.seed,
        agents=entry.agents,
        preset=preset_name,
        perturbation=perturbation,
    )
    return session.run(duration_s=entry.duration_s)


def replay(
    preset: Preset, entry: RegressionEntry, perturbation: Perturbation | None = None
) -> EntryResult:
    """Run `entry` headless with `preset.params` and check each of its expectations.

    Args:
        preset: the preset (its params and name are used).
        entry: the regression entry.
        perturbation: applied to the world's initial state (`perturbation_for`); None runs the
            entry exactly as the scenario and seed make it.

    Raises:
        Whatever the simulation raises (a bug, or e.g. ValueError for an agent count the
        scenario refuses); `run_check` reports it as a failed entry.
    """
    metrics = _run(preset.params, preset.name, entry, perturbation)
    return _evaluate(preset.name, entry, metrics, perturbation)


@dataclass(frozen=True)
class _Job:
    """One replay for a worker process (picklable, unlike a RegressionEntry's mapping)."""

    index: int
    params: Params
    preset: str
    scenario: str
    seed: int
    agents: int | None
    duration_s: float | None
    perturbation: Perturbation | None


def _replay_job(job: _Job) -> tuple[int, dict[str, Any], str | None]:
    """Worker side: the run's metrics, or `Type: message` if it raised."""
    entry = RegressionEntry(job.scenario, job.seed, job.agents, job.duration_s)
    try:
        return job.index, _run(job.params, job.preset, entry, job.perturbation), None
    except Exception as error:  # a crash fails the entry; the others still run
        return job.index, {}, f"{type(error).__name__}: {error}"


def run_check(
    preset_refs: Sequence[str],
    *,
    perturb: int = 0,
    workers: int | None = 1,
    progress: bool = True,
    presets_dir: Where = None,
    stream: TextIO | None = None,
    progress_stream: TextIO | None = None,
) -> int:
    """Replay the regression blocks of presets and print a table of the results.

    Every preset is loaded before anything runs, so an invalid preset fails fast. A preset
    without a regression block is listed as such and counts as neither passed nor failed. A run
    that raises is reported as a failed entry and the others still run.

    Args:
        preset_refs: preset names or paths; empty means every preset `presets_dir` names (a
            user preset replaces the shipped one of the same name).
        perturb: perturbed replays per entry besides the native one (`perturbation_for`); the
            entry passes only if all 1 + perturb replays pass.
        workers: worker processes (None: one per core). 1 runs everything in this process,
            through `replay`.
        progress: a tqdm progress bar on `progress_stream`, shown only when it is a terminal.
        presets_dir: where names are looked up (a folder alone, `PresetFolders`, or None:
            the user presets folder, then the shipped presets).
        stream: where the table goes (default: sys.stdout at call time).
        progress_stream: where the progress goes (default: sys.stderr at call time).

    Returns:
        0 if every expectation passed in every replay, 1 otherwise.

    Raises:
        PresetError: for an invalid or missing preset, or when there is nothing to check.
        ValueError: if `perturb` < 0 or `workers` < 1.
    """
    from tqdm import tqdm

    from .tuning.workers import default_workers, map_unordered

    if perturb < 0:
        raise ValueError(f"perturb must be >= 0, got {perturb}")
    count = default_workers() if workers is None else workers
    if count < 1:
        raise ValueError(f"workers must be >= 1, got {count}")
    out = sys.stdout if stream is None else stream
    err = sys.stderr if progress_stream is None else progress_stream
    folders = folders_of(presets_dir)
    refs = list(preset_refs) or list_presets(folders)
    if not refs:
        raise PresetError(folders.describe(), "no preset files to check")
    presets = [load_preset(ref, folders) for ref in refs]
    entries = [(preset, entry) for preset in presets for entry in preset.regression]
    replays = 1 + perturb
    # (entry index, replay index, perturbation), entry-major.
    todo = [
        (e, k, perturbation_for(entry, k))
        for e, (_, entry) in enumerate(entries)
        for k in range(replays)
    ]
    results: list[EntryResult | None] = [None] * len(todo)

    started = time.perf_counter()
    bar = tqdm(
        total=len(todo), file=err, disable=None if progress else True, unit="run", leave=False
    )
    try:
        if count == 1 or len(todo) <= 1:
            for index, (e, _, perturbation) in enumerate(todo):
                preset, entry = entries[e]
                bar.set_postfix_str(f"{preset.name} {entry.label()}", refresh=False)
                try:
                    results[index] = replay(preset, entry, perturbation=perturbation)
                except Exception as error:  # a crash fails the entry; the others still run
                    message = f"{type(error).__name__}: {error}"
                    results[index] = EntryResult(
                        preset.name, entry, {}, (), error=message, perturbation=perturbation
                    )
                bar.update(1)
        else:
            jobs = [
                _Job(
                    index,
                    entries[e][0].params,
                    entries[e][0].name,
                    entries[e][1].scenario,
                    entries[e][1].seed,
                    entries[e][1].agents,
                    entries[e][1].duration_s,
                    perturbation,
                )
                for index, (e, _, perturbation) in enumerate(todo)
            ]
            for index, metrics, error in map_unordered(_replay_job, jobs, workers=count):
                preset, entry = entries[todo[index][0]]
                perturbation = todo[index][2]
                if error is None:
                    results[index] = _evaluate(preset.name, entry, metrics, perturbation)
                else:
                    results[index] = EntryResult(
                        preset.name, entry, {}, (), error=error, perturbation=perturbation
                    )
                bar.set_postfix_str(f"{preset.name} {entry.label()}", refresh=False)
                bar.update(1)
    finally:
        bar.close()
    elapsed_s = time.perf_counter() - started

    reports = [
        EntryReport(
            preset.name,
            entry,
            tuple(r for r in results[e * replays : (e + 1) * replays] if r is not None),
        )
        for e, (preset, entry) in enumerate(entries)
    ]
    if perturb:
        _print_spread_table(out, reports, perturb)
    else:
        _print_table(out, [report.replays[0] for report in reports])
    for preset in presets:
        if not preset.regression:
            print(f"{preset.name}: no regression block ({preset.source})", file=out)
    if not preset_refs:
        print(_checked_folders(folders, refs), file=out)
    passed = sum(report.passed for report in reports)
    failed = len(reports) - passed
    print(f"{passed} passed, {failed} failed in {elapsed_s:.1f} s", file=out)
    return EXIT_FAILED if failed else EXIT_OK


def _checked_folders(folders: PresetFolders, names: Sequence[str]) -> str:
    """`checked every preset: a, b in presets/; c shipped` (which folder each name came from)."""
    by_folder: dict[Path | None, list[str]] = {}
    for name in names:
        by_folder.setdefault(folders.folder_of(name), []).append(name)
    parts = [
        ", ".join(found)
        + (" shipped" if folder == folders.shipped else f" in {display_path(folder or Path())}/")
        for folder, found in by_folder.items()
    ]
    return "checked every preset: " + "; ".join(parts)


def _status(passed: bool, error: str | None) -> str:
    return "PASS" if passed else ("ERROR" if error else "FAIL")


def _aligned(stream: TextIO, rows: Sequence[Sequence[str]], indent: str = "") -> None:
    """Left-aligned columns; the last column is not padded."""
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]) - 1)]
    for row in rows:
        cells = [cell.ljust(width) for cell, width in zip(row, widths, strict=False)]
        print((indent + "  ".join([*cells, row[-1]])).rstrip(), file=stream)


def _entry_cells(preset: str, entry: RegressionEntry) -> tuple[str, str, str, str]:
    """The preset, scenario, seed and agents columns of an entry's row."""
    agents = "-" if entry.agents is None else str(entry.agents)
    return preset, entry.scenario, str(entry.seed), agents


def _print_table(stream: TextIO, results: Sequence[EntryResult]) -> None:
    if not results:
        return
    header = ("preset", "scenario", "seed", "agents", "status", "results")
    rows = [
        (
            *_entry_cells(result.preset, result.entry),
            _status(result.passed, result.error),
            result.error or "  ".join(str(outcome) for outcome in result.outcomes),
        )
        for result in results
    ]
    _aligned(stream, [header, *rows])


def _spread(values: Sequence[Any]) -> tuple[str, str, str]:
    """`min X`, `median Y`, `max Z` of one metric's values (NaN and missing left out); a bool
    metric as `true in n/N`."""
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return f"true in {sum(present)}/{len(values)}", "", ""
    numbers = sorted(float(v) for v in present if not math.isnan(float(v)))
    if not numbers:
        return "min n/a", "median n/a", "max n/a"
    low, median, high = numbers[0], statistics.median(numbers), numbers[-1]
    return (
        f"min {format_value(low, digits=4)}",
        f"median {format_value(median, digits=4)}",
        f"max {format_value(high, digits=4)}",
    )


def _print_spread_table(stream: TextIO, reports: Sequence[EntryReport], perturb: int) -> None:
    """An entry row, then per expected metric: its bound and min / median / max over replays."""
    if not reports:
        return
    replays = 1 + perturb
    print(
        f"Each entry: 1 native + {perturb} perturbed replays; per expected metric: its "
        "expectation, then min / median / max over the replays that finished, and how many "
        "replays failed it (✗).",
        file=stream,
    )
    header = ("preset", "scenario", "seed", "agents", "status", "replays passed")
    rows = [
        (
            *_entry_cells(report.preset, report.entry),
            _status(report.passed, report.error),
            f"{sum(r.passed for r in report.replays)}/{replays}",
        )
        for report in reports
    ]
    metric_rows = [
        [
            (
                metric,
                f"({expectation})",
                *_spread(report.values(metric)),
                f"✗ {n}/{replays}" if (n := report.failed_count(metric)) else "",
            )
            for metric, expectation in report.entry.expect.items()
        ]
        for report in reports
    ]
    head_widths = [max(len(row[i]) for row in (header, *rows)) for i in range(len(header))]
    flat = [row for group in metric_rows for row in group]
    widths = [max(len(row[i]) for row in flat) for i in range(6)] if flat else [0] * 6

    def line(cells: Sequence[str], sizes: Sequence[int], indent: str = "") -> str:
        return (indent + "  ".join(c.ljust(w) for c, w in zip(cells, sizes, strict=True))).rstrip()

    print(line(header, head_widths), file=stream)
    for row, group, report in zip(rows, metric_rows, reports, strict=True):
        print(line(row, head_widths), file=stream)
        for metric_row in group:
            print(line(metric_row, widths, "    "), file=stream)
        for index, result in enumerate(report.replays):
            if result.error is not None:
                print(f"    replay {index}: {result.error}", file=stream)
