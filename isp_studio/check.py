"""`isp-studio check`: replay the regression block of every preset headless.

Each regression entry of a preset is one headless `runtime.Session` run (same preset, scenario
and seed: same result, bit for bit); every expectation of the entry is checked against the run's
metrics. `run_check` prints one table row per entry and a summary, and returns the CLI's exit
code; `replay` runs one entry, so pytest can parametrise over them (tests/test_check.py).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from .presets import (
    PRESETS_DIR,
    Expectation,
    Preset,
    PresetError,
    RegressionEntry,
    list_presets,
    load_preset,
)

__all__ = ["EntryResult", "Outcome", "replay", "run_check"]

EXIT_OK = 0
EXIT_FAILED = 1

#: Width of the progress bar, in characters.
_BAR_WIDTH = 24


@dataclass(frozen=True)
class Outcome:
    """One expectation of an entry against the run: the metric's value and whether it passed."""

    metric: str
    expectation: Expectation
    value: Any
    passed: bool

    def __str__(self) -> str:
        mark = "" if self.passed else " ✗"
        return f"{self.metric} {_format_value(self.value)} ({self.expectation}){mark}"


@dataclass(frozen=True)
class EntryResult:
    """The replay of one regression entry.

    Attributes:
        preset: the preset's name.
        entry: the regression entry.
        metrics: the run's metrics (`runtime.METRIC_KEYS`); empty if the run raised.
        outcomes: one per expectation, in the entry's order.
        error: `Type: message` if the run raised instead of finishing, else None.
    """

    preset: str
    entry: RegressionEntry
    metrics: Mapping[str, Any]
    outcomes: tuple[Outcome, ...]
    error: str | None = None

    @property
    def passed(self) -> bool:
        """The run finished and met every expectation."""
        return self.error is None and all(outcome.passed for outcome in self.outcomes)

    def failures(self) -> list[str]:
        """One line per failed expectation (or the error), for assertion messages."""
        if self.error is not None:
            return [self.error]
        return [str(outcome) for outcome in self.outcomes if not outcome.passed]


def replay(preset: Preset, entry: RegressionEntry) -> EntryResult:
    """Run `entry` headless with `preset.params` and check each of its expectations.

    Raises:
        Whatever the simulation raises (a bug, or e.g. ValueError for an agent count the
        scenario refuses); `run_check` reports it as a failed entry.
    """
    from .runtime import Session  # the simulator is needed only to replay

    session = Session(
        preset.params, entry.scenario, entry.seed, agents=entry.agents, preset=preset.name
    )
    metrics = session.run(duration_s=entry.duration_s)
    outcomes = tuple(
        Outcome(metric, expectation, metrics.get(metric), expectation.check(metrics.get(metric)))
        for metric, expectation in entry.expect.items()
    )
    return EntryResult(preset=preset.name, entry=entry, metrics=metrics, outcomes=outcomes)


def run_check(
    preset_refs: Sequence[str],
    *,
    progress: bool = True,
    presets_dir: Path = PRESETS_DIR,
    stream: TextIO | None = None,
    progress_stream: TextIO | None = None,
) -> int:
    """Replay the regression blocks of presets and print a table of the results.

    Every preset is loaded before anything runs, so an invalid preset fails fast. A preset
    without a regression block is listed as such and counts as neither passed nor failed. A run
    that raises is reported as a failed entry and the others still run.

    Args:
        preset_refs: preset names or paths; empty means every preset in `presets_dir`.
        progress: show a progress bar on `progress_stream` (redrawn in place on a terminal, one
            line per entry otherwise).
        presets_dir: where names are looked up.
        stream: where the table goes (default: sys.stdout at call time).
        progress_stream: where the progress goes (default: sys.stderr at call time).

    Returns:
        0 if every expectation passed, 1 otherwise.

    Raises:
        PresetError: for an invalid or missing preset, or when there is nothing to check.
    """
    out = sys.stdout if stream is None else stream
    err = sys.stderr if progress_stream is None else progress_stream
    refs = list(preset_refs) or list_presets(presets_dir)
    if not refs:
        raise PresetError(str(presets_dir), "no preset files to check")
    presets = [load_preset(ref, presets_dir) for ref in refs]
    jobs = [(preset, entry) for preset in presets for entry in preset.regression]

    started = time.perf_counter()
    results: list[EntryResult] = []
    for index, (preset, entry) in enumerate(jobs):
        if progress:
            _draw_progress(err, index, len(jobs), f"{preset.name} {entry.label()}")
        try:
            results.append(replay(preset, entry))
        except Exception as error:  # a crash fails the entry; the others still run
            message = f"{type(error).__name__}: {error}"
            results.append(EntryResult(preset.name, entry, {}, (), error=message))
    if progress and jobs:
        _draw_progress(err, len(jobs), len(jobs), "done")
        if err.isatty():
            err.write("\n")
        err.flush()
    elapsed_s = time.perf_counter() - started

    _print_table(out, results)
    for preset in presets:
        if not preset.regression:
            print(f"{preset.name}: no regression block ({preset.source})", file=out)
    passed = sum(result.passed for result in results)
    failed = len(results) - passed
    print(f"{passed} passed, {failed} failed in {elapsed_s:.1f} s", file=out)
    return EXIT_FAILED if failed else EXIT_OK


def _draw_progress(stream: TextIO, done: int, total: int, label: str) -> None:
    """`[#####      ] 3/12 default head_on seed 0`: in place on a terminal, else one line."""
    filled = _BAR_WIDTH * done // max(total, 1)
    bar = f"[{'#' * filled}{' ' * (_BAR_WIDTH - filled)}] {done}/{total} {label}"
    if stream.isatty():
        stream.write(f"\r\x1b[K{bar}")
    else:
        stream.write(bar + "\n")
    stream.flush()


def _format_value(value: Any) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) else str(value)
    return str(value)


def _print_table(stream: TextIO, results: Sequence[EntryResult]) -> None:
    if not results:
        return
    header = ("preset", "scenario", "seed", "agents", "status", "results")
    rows = [
        (
            result.preset,
            result.entry.scenario,
            str(result.entry.seed),
            "-" if result.entry.agents is None else str(result.entry.agents),
            "PASS" if result.passed else ("ERROR" if result.error else "FAIL"),
            result.error or "  ".join(str(outcome) for outcome in result.outcomes),
        )
        for result in results
    ]
    widths = [max(len(row[i]) for row in (header, *rows)) for i in range(len(header) - 1)]
    for row in (header, *rows):
        cells = [cell.ljust(width) for cell, width in zip(row, widths, strict=False)]
        print("  ".join([*cells, row[-1]]).rstrip(), file=stream)
