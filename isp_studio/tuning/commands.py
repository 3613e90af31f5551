"""The `tune` and `compare` subcommands: their parsers and what they run.

`cli.build_parser` calls `add_parsers`; `cli.COMMANDS` maps the verbs to `cmd_tune` and
`cmd_compare`. Bad input raises `cli.UsageError` (one line, exit code 2).
"""

from __future__ import annotations

import argparse
import sys
import textwrap
from typing import Any

__all__ = ["add_parsers", "cmd_compare", "cmd_tune"]


def _add_run_arguments(parser: argparse.ArgumentParser, scenarios_from: str, seeds: range) -> None:
    """--scenarios, --seeds and --workers, as sweep has them."""
    from ..cli import _positive_int, _scenario_list, _seed_range

    parser.add_argument(
        "--scenarios",
        type=_scenario_list,
        default=None,
        metavar="S,...",
        help=f"scenarios (default: those of {scenarios_from})",
    )
    parser.add_argument(
        "--seeds",
        type=_seed_range,
        default=seeds,
        metavar="A-B",
        help=f"default {seeds.start}-{seeds[-1]}",
    )
    parser.add_argument(
        "--workers",
        type=_positive_int,
        default=None,
        metavar="N",
        help="worker processes on this machine (default: one per core)",
    )


def add_parsers(sub: Any) -> None:
    """Add `tune` and `compare` to the subcommands of the `isp-studio` parser."""
    from ..cli import PRESET_HELP, _positive_int
    from .space import DEFAULT_KEYS

    tune = sub.add_parser(
        "tune",
        help="search a preset's parameters with Optuna under its promises",
        description=textwrap.fill(
            "Search the parameters of BASE with Optuna: its regression promises are "
            "constraints, the objective is the mean time to goal (a missed goal costs its time + "
            "30 s). The best feasible trial is written as preset NEW in the user presets folder "
            "once its regression block, on a seed the study did not use, passes check --perturb 5. "
            "Re-running the same command resumes the study; other machines join it with the same "
            "--storage and --study.",
            width=88,
        ),
    )
    tune.add_argument(
        "base", nargs="?", metavar="BASE", help=f"the preset to start from: {PRESET_HELP}"
    )
    tune.add_argument("--name", metavar="NEW", help="the preset to write")
    tune.add_argument(
        "--params",
        metavar="KEY,...",
        default=None,
        help="keys to tune, each optionally narrowed as KEY=LO:HI; 'all' for every tunable key "
        f"(default: {', '.join(DEFAULT_KEYS)})",
    )
    _add_run_arguments(tune, "BASE's regression block", range(0, 5))
    tune.add_argument("--trials", type=_positive_int, default=50, metavar="N", help="default 50")
    tune.add_argument(
        "--storage",
        metavar="URL",
        default=None,
        help="postgresql+psycopg://user@host:port/db to share the study between machines "
        "(default: a journal file per study in the user data folder)",
    )
    tune.add_argument("--study", metavar="NAME", default=None, help="study name (default: NEW)")
    tune.add_argument(
        "--report",
        action="store_true",
        help="print the study's best trials and parameter importances and write its plots",
    )
    tune.add_argument("--no-progress", action="store_true", help="no progress bar")

    compare = sub.add_parser(
        "compare", help="two presets over the same runs: metrics, differing seeds, a plot"
    )
    compare.add_argument("a", metavar="A", help=f"the reference preset: {PRESET_HELP}")
    compare.add_argument(
        "b", metavar="B", help=f"the preset that must keep A's promises: {PRESET_HELP}"
    )
    _add_run_arguments(compare, "A's and B's regression blocks", range(100, 105))
    compare.add_argument("--json", action="store_true", help="one JSON object, no table")
    compare.add_argument("--no-progress", action="store_true", help="no progress bar")


def cmd_tune(args: argparse.Namespace) -> int:
    """`isp-studio tune`: run (or resume) a study and write its best preset; or `--report`."""
    from ..cli import UsageError, _presets
    from ..preset import SHIPPED_PRESETS_DIR, check_name, list_presets
    from ..report import EXIT_FAILED, EXIT_OK
    from .storage import StorageError
    from .tune import (
        TuneError,
        check_study_name,
        journal_file,
        make_config,
        prepare_study,
        run_study,
        write_result,
        written_by,
    )
    from .workers import default_workers

    try:
        if args.report:
            from .report import report

            if args.study is None:
                raise UsageError("tune --report needs --study NAME")
            return report(check_study_name(args.study), args.storage)
        if args.base is None or args.name is None:
            raise UsageError("tune needs BASE and --name NEW (or --report --study NAME)")
        name = check_name(args.name, "--name")
        folders = _presets(args)
        if name in list_presets(SHIPPED_PRESETS_DIR):
            raise UsageError(f"--name: {name!r} is a shipped preset; choose another name")
        config = make_config(
            args.base,
            name,
            params=args.params,
            scenarios=args.scenarios,
            seeds=args.seeds,
            trials=args.trials,
            storage_url=args.storage,
            study_name=args.study,
            presets=folders,
        )
        presets_dir = folders.user
        presets_dir.mkdir(parents=True, exist_ok=True)
        target = presets_dir / f"{name}.yaml"
        if target.exists() and not written_by(target, config.study_name):
            raise UsageError(
                f"--name: {target} exists and was not written by study {config.study_name!r}; "
                "choose another name or remove it"
            )
        prepare_study(config)  # refuses a study started with other settings, before any output
        workers = default_workers() if args.workers is None else args.workers
        print(
            f"study {config.study_name} ({journal_file(config) or 'PostgreSQL'}): "
            f"{len(config.dims)} parameters, {len(config.plans)} scenarios × "
            f"{len(config.seeds)} seeds per trial, {config.trials} trials, "
            f"{workers} worker{'' if workers == 1 else 's'}",
            file=sys.stderr,
        )
        study = run_study(config, workers=workers, progress=not args.no_progress)
        path = write_result(
            config, study, name, presets_dir, workers=workers, progress=not args.no_progress
        )
    except (TuneError, StorageError) as err:
        raise UsageError(str(err)) from None
    if path is None:
        return EXIT_FAILED
    print(f"wrote {path}")
    return EXIT_OK


def cmd_compare(args: argparse.Namespace) -> int:
    """`isp-studio compare A B`: see `tuning.compare`."""
    from ..cli import _presets
    from .compare import run_compare
    from .workers import default_workers

    workers = default_workers() if args.workers is None else args.workers
    return run_compare(
        args.a,
        args.b,
        scenarios=args.scenarios,
        seeds=args.seeds,
        workers=workers,
        as_json=args.json,
        progress=not args.no_progress,
        presets=_presets(args),
    )
