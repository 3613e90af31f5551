"""`isp-studio serve | run | sweep | check | tune | compare | diff | import-ros`.

Exit codes: 0 ok, 1 a regression expectation failed (or a sweep's run raised), 2 bad input
(invalid preset, unknown scenario, bad flag or seed range), always with one line on stderr
naming the problem and never a traceback.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NoReturn

from .report import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, format_value
from .tuning.commands import add_parsers as add_tuning_parsers
from .tuning.commands import cmd_compare, cmd_tune

if TYPE_CHECKING:
    from .preset import PresetFolders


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


#: What a PRESET argument is, for the help of every option that takes one.
PRESET_HELP = (
    "a preset name, looked up in the user presets folder and then in the presets shipped with "
    "isp-studio, or a path to a .yaml file"
)

_EPILOG = """\
PRESET is a preset name or a path to a .yaml file. A name is looked up in the user presets
folder first, then in the presets shipped with isp-studio. The user presets folder is, in this
order: --presets-dir, the environment variable ISP_STUDIO_PRESETS_DIR, ./presets if the working
directory has one, or the per-user data folder (~/.local/share/isp-studio/presets on Linux).
Presets are saved there, never inside the installed package.

Exit codes: 0 ok, 1 a regression expectation failed (or a sweep's run raised), 2 bad input
(one line on stderr).
"""


def _add_presets_dir(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--presets-dir",
        default=None,
        metavar="D",
        help="the user presets folder: names are looked up there first, saves go there "
        "(default: $ISP_STUDIO_PRESETS_DIR, else ./presets if it exists, else the per-user "
        "data folder)",
    )


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser (one subcommand per verb)."""
    from . import __version__, sim2d
    from .recording.cli import add_record_arguments, add_replay_parser

    def agents(text: str) -> int:
        value = _non_negative_int(text)
        if value > sim2d.MAX_AGENTS:
            raise argparse.ArgumentTypeError(f"must be <= {sim2d.MAX_AGENTS}, got {value}")
        return value

    def scenario(text: str) -> str:
        if text not in sim2d.SCENARIOS:
            raise argparse.ArgumentTypeError(
                f"unknown scenario {text!r} (one of: {', '.join(sim2d.SCENARIOS)})"
            )
        return text

    agents_help = (
        f"agent count of {' and '.join(sim2d.SCENARIOS_WITH_AGENTS)} (0 to {sim2d.MAX_AGENTS}; "
        "default: the scenario's own, crowd 50); an error for the other scenarios"
    )
    parser = _Parser(
        prog="isp-studio",
        description=__doc__.splitlines()[0],
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--version", action="version", version=f"%(prog)s {__version__}", help="print the version"
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    # Every subcommand's help ends with what PRESET is, the folders and the exit codes.
    add_command = functools.partial(
        sub.add_parser, epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter
    )

    serve = add_command("serve", help="start the tuning studio in the browser")
    serve.add_argument("--preset", default="default", help=f"{PRESET_HELP} (default: default)")
    serve.add_argument(
        "--scenario",
        default="head_on",
        type=scenario,
        choices=sim2d.SCENARIOS,
        help="scenario to start with (default: head_on)",
    )
    serve.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    serve.add_argument("--port", type=_port, default=8080, help="port (default 8080)")
    serve.add_argument(
        "--seed", type=_non_negative_int, default=0, help="seed of the first run (default 0)"
    )
    serve.add_argument("--agents", type=agents, default=None, metavar="N", help=agents_help)
    _add_presets_dir(serve)
    serve.add_argument(
        "--replay", metavar="FILE.mcap", default=None, help="open a recording for replay"
    )

    run = add_command("run", help="run one scenario headless and print its metrics")
    run.add_argument(
        "--scenario", required=True, type=scenario, choices=sim2d.SCENARIOS, help="the scenario"
    )
    run.add_argument("--preset", default="default", help=f"{PRESET_HELP} (default: default)")
    run.add_argument(
        "--seed", type=_non_negative_int, default=0, help="seed of the world (default 0)"
    )
    run.add_argument("--agents", type=agents, default=None, metavar="N", help=agents_help)
    run.add_argument(
        "--duration-s",
        type=_positive_float,
        default=None,
        metavar="T",
        help="stop after T s of simulated time, at most the scenario's time limit (default: "
        "at its goal or time limit)",
    )
    run.add_argument("--json", action="store_true", help="print one JSON object")
    _add_presets_dir(run)
    add_record_arguments(run)

    sweep = add_command(
        "sweep", help="run a preset over scenarios × seeds in parallel and print a table"
    )
    sweep.add_argument("--preset", default="default", help=f"{PRESET_HELP} (default: default)")
    sweep.add_argument(
        "--scenarios",
        type=_scenario_list,
        default=None,
        metavar="S,S,...",
        help=f"comma-separated scenarios, of {', '.join(sim2d.SCENARIOS)} (default: all)",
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
        type=agents,
        default=None,
        metavar="N",
        help=f"agent count of {' and '.join(sim2d.SCENARIOS_WITH_AGENTS)} (default: the scenario's "
        "own, crowd 50); an error if no scenario of the sweep takes one",
    )
    sweep.add_argument(
        "--duration-s",
        type=_positive_float,
        default=None,
        metavar="T",
        help="stop each run after T s of simulated time (each scenario also ends at its own "
        "time limit; default: at its goal or time limit)",
    )
    sweep.add_argument(
        "--json", action="store_true", help="one metrics object per run per line, no table"
    )
    sweep.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_presets_dir(sweep)

    check = add_command("check", help="replay the regression blocks of presets")
    check.add_argument(
        "presets",
        nargs="*",
        metavar="PRESET",
        help=f"{PRESET_HELP}; none: every preset, the user folder's and the shipped ones (a "
        "user preset replaces the shipped one of the same name)",
    )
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
    _add_presets_dir(check)

    diff = add_command("diff", help="the parameters that differ between two presets")
    diff.add_argument("a", metavar="A", help=f"the old preset: {PRESET_HELP}")
    diff.add_argument("b", metavar="B", help=f"the new preset: {PRESET_HELP}")
    _add_presets_dir(diff)

    add_replay_parser(sub)
    add_tuning_parsers(sub)
    for name in ("replay", "tune", "compare"):
        # Registered by their packages: the same epilog and --presets-dir as the others.
        command = sub.choices[name]
        command.epilog = _EPILOG
        command.formatter_class = argparse.RawDescriptionHelpFormatter
        _add_presets_dir(command)

    imp = add_command("import-ros", help="convert the reference ROS parameter files into a preset")
    imp.add_argument(
        "field_params",
        metavar="ISP_FIELD_PARAMS.yaml",
        help="the reference implementation's ISP field parameter file",
    )
    imp.add_argument(
        "controller_params",
        metavar="CONTROLLER_PARAMS.yaml",
        help="the reference implementation's controller parameter file",
    )
    imp.add_argument(
        "--name", required=True, help="name of the new preset (letters, digits, _ and -)"
    )
    imp.add_argument("--overwrite", action="store_true", help="replace a user preset of that name")
    _add_presets_dir(imp)
    return parser


def _presets(args: argparse.Namespace) -> PresetFolders:
    """Where this command looks preset names up and saves (`--presets-dir`)."""
    from .preset import PresetFolders

    return PresetFolders.default(args.presets_dir)


def _check_agents(scenario: str, agents: int | None) -> None:
    from . import sim2d

    if agents is not None and scenario not in sim2d.SCENARIOS_WITH_AGENTS:
        raise UsageError(
            f"argument --agents: {scenario} has no agent count to set (only "
            f"{' and '.join(sim2d.SCENARIOS_WITH_AGENTS)} take one)"
        )


def json_safe(value: Any) -> Any:
    """`value` with every non-finite float replaced by None (JSON has no infinity)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


def cmd_run(args: argparse.Namespace) -> int:
    """`isp-studio run`: one headless run, metrics as a table or one JSON object."""
    from .preset import load_preset
    from .runtime import METRIC_KEYS, Session

    _check_agents(args.scenario, args.agents)
    preset = load_preset(args.preset, _presets(args))
    session = Session(
        preset.params, args.scenario, args.seed, agents=args.agents, preset=preset.name
    )
    limit_s = session.world.time_limit_s
    if args.duration_s is not None and args.duration_s > limit_s:
        raise UsageError(
            f"argument --duration-s: {args.scenario} ends at its time limit of {limit_s:g} s, "
            f"got {args.duration_s:g}"
        )
    if args.record is not None:
        from .recording.cli import run_recorded
        from .recording.writer import RecordingError

        try:
            metrics = run_recorded(args, session, preset)
        except RecordingError as err:
            raise UsageError(str(err)) from None
    else:
        metrics = session.run(duration_s=args.duration_s)
    if args.json:
        print(json.dumps(json_safe({k: metrics[k] for k in METRIC_KEYS}), allow_nan=False))
    else:
        width = max(map(len, METRIC_KEYS))
        for key in METRIC_KEYS:
            print(f"{key:<{width}}  {format_value(metrics[key], digits=4)}")
    return EXIT_OK


def cmd_serve(args: argparse.Namespace) -> int:
    """`isp-studio serve`: the studio, until Ctrl-C or SIGTERM."""
    from .preset import load_preset
    from .server import serve

    _check_agents(args.scenario, args.agents)
    folders = _presets(args)
    preset = load_preset(args.preset, folders)
    replay = None
    if args.replay is not None:
        from .recording.reader import read_recording
        from .recording.writer import RecordingError

        try:  # bad input is refused before the studio starts
            replay = read_recording(args.replay).path
        except RecordingError as err:
            raise UsageError(str(err)) from None
    return serve(
        preset=preset,
        scenario=args.scenario,
        seed=args.seed,
        agents=args.agents,
        host=args.host,
        port=args.port,
        presets_dir=folders,
        replay=replay,
    )


def cmd_sweep(args: argparse.Namespace) -> int:
    """`isp-studio sweep`: a table per scenario (or JSON lines); 1 if a run raised."""
    import time

    from . import sim2d
    from .preset import load_preset
    from .tuning.sweep import format_table, make_jobs, run_sweep, summarise
    from .tuning.workers import default_workers

    scenarios = sim2d.SCENARIOS if args.scenarios is None else args.scenarios
    if args.agents is not None and not set(scenarios) & set(sim2d.SCENARIOS_WITH_AGENTS):
        raise UsageError(
            f"argument --agents: no scenario of the sweep has an agent count to set (only "
            f"{' and '.join(sim2d.SCENARIOS_WITH_AGENTS)} take one)"
        )
    preset = load_preset(args.preset, _presets(args))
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
        presets_dir=_presets(args),
    )


def cmd_diff(args: argparse.Namespace) -> int:
    """`isp-studio diff A B`: the changed keys, old → new."""
    from .preset import diff_params, format_change, load_preset

    folders = _presets(args)
    a, b = load_preset(args.a, folders), load_preset(args.b, folders)
    changes = diff_params(a.params, b.params)
    for change in changes:
        print(format_change(change))
    if not changes:
        print(f"{a.name} and {b.name} have the same parameters")
    return EXIT_OK


def cmd_import_ros(args: argparse.Namespace) -> int:
    """`isp-studio import-ros`: reference ROS parameter files → a preset in the user folder."""
    from .preset import import_ros_files, save_preset

    preset, unmapped = import_ros_files(args.field_params, args.controller_params, name=args.name)
    path = save_preset(preset, _presets(args), overwrite=args.overwrite)
    print(f"wrote {path}")
    for key in unmapped:
        print(f"not mapped: {key}")
    return EXIT_OK


def cmd_replay(args: argparse.Namespace) -> int:
    """`isp-studio replay FILE.mcap`: re-decide recorded frames (`recording.cli`)."""
    from .recording.cli import cmd_replay as replay

    return replay(args)


COMMANDS = {
    "serve": cmd_serve,
    "run": cmd_run,
    "sweep": cmd_sweep,
    "check": cmd_check,
    "diff": cmd_diff,
    "import-ros": cmd_import_ros,
    "replay": cmd_replay,
    "tune": cmd_tune,
    "compare": cmd_compare,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `isp-studio` console script; returns the exit code."""
    from .preset import PresetError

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
