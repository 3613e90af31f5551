"""`isp-studio serve | run | sweep | check | tune | compare | diff | import-ros`.

Exit codes: 0 ok, 1 a regression expectation failed (or a sweep's run raised), 2 bad input
(invalid preset, unknown scenario, bad flag or seed range), always with one line on stderr
naming the problem and never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from .tuning.commands import add_parsers as add_tuning_parsers
from .tuning.commands import cmd_compare, cmd_tune

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2


class UsageError(Exception):
    """Bad input from the command line; the message is the one line printed."""


class _Parser(argparse.ArgumentParser):
    """argparse, but an error is one line and exit code 2 (no usage dump)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see '{self.prog} --help')")


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _positive_int(text: str) -> int:
    value = _non_negative_int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _seed_range(text: str) -> range:
    from .tuning.sweep import parse_seed_range

    try:
        return parse_seed_range(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _scenario_list(text: str) -> tuple[str, ...]:
    from .tuning.sweep import parse_scenarios

    try:
        return parse_scenarios(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def _port(text: str) -> int:
    value = _non_negative_int(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"must be <= 65535, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser (one subcommand per verb)."""
    parser = _Parser(prog="isp-studio", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    serve = sub.add_parser("serve", help="start the tuning studio in the browser")
    serve.add_argument("--preset", default="default", help="preset name in presets/ or a path")
    serve.add_argument("--scenario", default="head_on", help="scenario to start with")
    serve.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    serve.add_argument("--port", type=_port, default=8080, help="port (default 8080)")
    serve.add_argument("--seed", type=_non_negative_int, default=0)
    serve.add_argument("--agents", type=_non_negative_int, default=None)

    run = sub.add_parser("run", help="run one scenario headless and print its metrics")
    run.add_argument("--scenario", required=True)
    run.add_argument("--preset", default="default")
    run.add_argument("--seed", type=_non_negative_int, default=0)
    run.add_argument("--agents", type=_non_negative_int, default=None)
    run.add_argument("--duration-s", type=_positive_float, default=None)
    run.add_argument("--json", action="store_true", help="print one JSON object")

    sweep = sub.add_parser(
        "sweep", help="run a preset over scenarios × seeds in parallel and print a table"
    )
    sweep.add_argument("--preset", default="default", help="preset name in presets/ or a path")
    sweep.add_argument(
        "--scenarios",
        type=_scenario_list,
        default=None,
        metavar="S,S,...",
        help="comma-separated scenarios (default: all)",
    )
    sweep.add_argument(
        "--seeds",
        type=_seed_range,
        required=True,
        metavar="A-B",
        help="seeds A to B inclusive, or one seed",
    )
    sweep.add_argument(
        "--workers",
        type=_positive_int,
        default=None,
        metavar="N",
        help="worker processes (default: one per core)",
    )
    sweep.add_argument(
        "--agents",
        type=_non_negative_int,
        default=None,
        metavar="N",
        help="agent count for scenarios that take one (default: the scenario's, crowd 50)",
    )
    sweep.add_argument(
        "--duration-s",
        type=_positive_float,
        default=None,
        metavar="T",
        help="stop each run after T s of simulated time (default: at its goal or time limit)",
    )
    sweep.add_argument(
        "--json", action="store_true", help="one metrics object per run per line, no table"
    )
    sweep.add_argument("--no-progress", action="store_true", help="no progress bar")

    check = sub.add_parser("check", help="replay the regression blocks of presets")
    check.add_argument("presets", nargs="*", metavar="PRESET")
    check.add_argument(
        "--perturb",
        type=_non_negative_int,
        default=0,
        metavar="K",
        help="also replay each entry under K seeded perturbations (<= 1 mm, 0.05°, 1 ms); "
        "an entry passes only if every replay passes (default 0)",
    )
    check.add_argument(
        "--workers",
        type=_positive_int,
        default=None,
        metavar="N",
        help="worker processes (default: one per core)",
    )
    check.add_argument("--no-progress", action="store_true", help="no progress bar")

    diff = sub.add_parser("diff", help="the parameters that differ between two presets")
    diff.add_argument("a", metavar="A")
    diff.add_argument("b", metavar="B")

    imp = sub.add_parser("import-ros", help="convert the reference ROS parameter files")
    imp.add_argument("field_params", metavar="ISP_FIELD_PARAMS.yaml")
    imp.add_argument("controller_params", metavar="CONTROLLER_PARAMS.yaml")
    imp.add_argument("--name", required=True)
    imp.add_argument("--overwrite", action="store_true")

    add_tuning_parsers(sub)
    return parser


def json_safe(value: Any) -> Any:
    """`value` with every non-finite float replaced by None (JSON has no infinity)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


def _format_value(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) else str(value)
    return str(value)


def cmd_run(args: argparse.Namespace) -> int:
    """`isp-studio run`: one headless run, metrics as a table or one JSON object."""
    from . import sim2d
    from .presets import load_preset
    from .runtime import METRIC_KEYS, Session

    if args.scenario not in sim2d.SCENARIOS:
        raise UsageError(
            f"unknown scenario {args.scenario!r} (one of: {', '.join(sim2d.SCENARIOS)})"
        )
    preset = load_preset(args.preset)
    try:
        session = Session(
            preset.params, args.scenario, args.seed, agents=args.agents, preset=preset.name
        )
    except ValueError as err:  # e.g. --agents out of range for the scenario
        raise UsageError(str(err)) from None
    metrics = session.run(duration_s=args.duration_s)
    if args.json:
        print(json.dumps(json_safe({k: metrics[k] for k in METRIC_KEYS}), allow_nan=False))
    else:
        width = max(map(len, METRIC_KEYS))
        for key in METRIC_KEYS:
            print(f"{key:<{width}}  {_format_value(metrics[key])}")
    return EXIT_OK


def cmd_serve(args: argparse.Namespace) -> int:
    """`isp-studio serve`: the studio, until Ctrl-C or SIGTERM."""
    from . import sim2d
    from .presets import load_preset
    from .server import serve

    if args.scenario not in sim2d.SCENARIOS:
        raise UsageError(
            f"unknown scenario {args.scenario!r} (one of: {', '.join(sim2d.SCENARIOS)})"
        )
    preset = load_preset(args.preset)
    return serve(
        preset=preset,
        scenario=args.scenario,
        seed=args.seed,
        agents=args.agents,
        host=args.host,
        port=args.port,
    )


def cmd_sweep(args: argparse.Namespace) -> int:
    """`isp-studio sweep`: a table per scenario (or JSON lines); 1 if a run raised."""
    import time

    from . import sim2d
    from .presets import load_preset
    from .tuning.sweep import format_table, make_jobs, run_sweep, summarise
    from .tuning.workers import default_workers

    if args.agents is not None and args.agents > sim2d.MAX_AGENTS:
        raise UsageError(f"argument --agents: must be <= {sim2d.MAX_AGENTS}, got {args.agents}")
    preset = load_preset(args.preset)
    scenarios = sim2d.SCENARIOS if args.scenarios is None else args.scenarios
    seeds: range = args.seeds
    jobs = make_jobs(
        preset.params,
        preset.name,
        scenarios,
        seeds,
        agents=args.agents,
        duration_s=args.duration_s,
    )
    workers = default_workers() if args.workers is None else args.workers

    def emit(result) -> None:
        if result.error is None:
            print(json.dumps(json_safe(result.metrics), allow_nan=False), flush=True)

    started = time.perf_counter()
    results = run_sweep(
        jobs,
        workers=workers,
        progress=not args.no_progress,
        on_result=emit if args.json else None,
    )
    elapsed_s = time.perf_counter() - started
    errors = [result for result in results if result.error is not None]
    if args.json:
        for result in errors:
            print(f"isp-studio: {result.job.label()}: {result.error}", file=sys.stderr)
    else:
        seed_text = str(seeds.start) if len(seeds) == 1 else f"{seeds.start}-{seeds[-1]}"
        print(f"preset {preset.name}, seeds {seed_text}:")
        print(format_table(summarise(results)))
        print(f"{len(results)} runs in {elapsed_s:.1f} s ({min(workers, len(jobs))} workers)")
    return EXIT_FAILED if errors else EXIT_OK


def cmd_check(args: argparse.Namespace) -> int:
    """`isp-studio check`: replay regression blocks; 1 if any expectation failed."""
    from .check import run_check

    return run_check(
        args.presets,
        perturb=args.perturb,
        workers=args.workers,
        progress=not args.no_progress,
    )


def cmd_diff(args: argparse.Namespace) -> int:
    """`isp-studio diff A B`: the changed keys, old → new."""
    from .presets import diff_params, format_value, load_preset

    a, b = load_preset(args.a), load_preset(args.b)
    changes = diff_params(a.params, b.params)
    for change in changes:
        print(f"{change.path}: {format_value(change.old)} → {format_value(change.new)}")
    if not changes:
        print(f"{a.name} and {b.name} have the same parameters")
    return EXIT_OK


def cmd_import_ros(args: argparse.Namespace) -> int:
    """`isp-studio import-ros`: reference ROS parameter files → a preset in presets/."""
    from .presets import import_ros_files, save_preset

    preset, unmapped = import_ros_files(args.field_params, args.controller_params, name=args.name)
    path = save_preset(preset, overwrite=args.overwrite)
    print(f"wrote {path}")
    for key in unmapped:
        print(f"not mapped: {key}")
    return EXIT_OK


COMMANDS = {
    "serve": cmd_serve,
    "run": cmd_run,
    "sweep": cmd_sweep,
    "check": cmd_check,
    "diff": cmd_diff,
    "import-ros": cmd_import_ros,
    "tune": cmd_tune,
    "compare": cmd_compare,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `isp-studio` console script; returns the exit code."""
    from .presets import PresetError

    try:
        args = build_parser().parse_args(argv)
        return COMMANDS[args.command](args)
    except (UsageError, PresetError) as err:
        print(f"isp-studio: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
