"""The command line of recordings: `run --record FILE.mcap ...` and `replay FILE.mcap`.

`isp_studio.cli` registers these through `add_record_arguments` and `add_replay_parser`; nothing
here imports the foxglove SDK or `mcap` until a recording is written or read, so the other
commands start as fast as before.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from ..report import EXIT_BAD_INPUT, EXIT_OK


def _groups(text: str) -> frozenset[Any]:
    from .layout import parse_groups

    try:
        return parse_groups(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def add_record_arguments(parser: argparse.ArgumentParser) -> None:
    """Add `--record FILE.mcap` and its options to `isp-studio run`."""
    from ..cli import _positive_float, _positive_int
    from .layout import DEFAULT_GROUPS, Group

    parser.add_argument(
        "--record",
        metavar="FILE.mcap",
        default=None,
        help="record the run into an MCAP file (opens in Foxglove; see docs/recording.md)",
    )
    parser.add_argument(
        "--record-channels",
        type=_groups,
        default=DEFAULT_GROUPS,
        metavar="G,G,...",
        help=f"optional channel groups to record, of {', '.join(g.value for g in Group)} "
        f"(default: {','.join(sorted(g.value for g in DEFAULT_GROUPS))}; 'none': only what "
        "replay needs, which is always recorded)",
    )
    parser.add_argument(
        "--record-hz",
        type=_positive_float,
        default=5.0,
        metavar="HZ",
        help="rate of the views, profiles, metrics and world channels in simulated time "
        "(default 5; labels, odometry, command and parameters go in every frame)",
    )
    parser.add_argument(
        "--record-view-step",
        type=_positive_int,
        default=2,
        metavar="N",
        help="the view images keep every N-th row and column (default 2: 320×240 views of a "
        "640×480 camera; 1: full size, about 4× the cost)",
    )
    parser.add_argument(
        "--record-overwrite", action="store_true", help="replace an existing recording file"
    )


def add_replay_parser(sub: Any) -> argparse.ArgumentParser:
    """Register `isp-studio replay FILE.mcap [--preset P] [--json] [--partial]`."""
    replay = sub.add_parser(
        "replay",
        help="re-decide the frames of a recording, open loop, and count the differences",
    )
    from ..cli import PRESET_HELP

    replay.add_argument("file", metavar="FILE.mcap", help="the recording (an MCAP file)")
    replay.add_argument(
        "--preset",
        default=None,
        help=f"the preset to re-decide with: {PRESET_HELP} (default: the recording's own "
        "parameters)",
    )
    replay.add_argument("--json", action="store_true", help="print one JSON object")
    replay.add_argument(
        "--partial",
        action="store_true",
        help="read a recording that was never closed (a killed run) up to its last flush",
    )
    return replay


def run_recorded(args: argparse.Namespace, session: Any, preset: Any) -> dict[str, Any]:
    """`isp-studio run --record`: run `session` to the end, recording every tick.

    Raises:
        RecordingError: the file cannot be created (before anything ran).
    """
    from .writer import Recorder, RecordOptions, RunInfo

    options = RecordOptions(
        groups=args.record_channels, display_hz=args.record_hz, view_step=args.record_view_step
    )
    info = RunInfo(
        scenario=session.scenario, seed=session.seed, agents=session.agents, preset=preset
    )
    limit = math.inf if args.duration_s is None else args.duration_s
    with Recorder(args.record, info, options, overwrite=args.record_overwrite) as recorder:
        while not session.done and session.metrics.sim_time_s < limit - 1e-9:
            recorder.record(session, session.tick())
    return session.metrics.to_dict()


def _format(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if value is None:
        return "—"
    return str(value)


def cmd_replay(args: argparse.Namespace) -> int:
    """`isp-studio replay`: the disagreement of re-decided frames with the recording."""
    from ..cli import _presets, json_safe
    from ..preset import load_preset
    from .reader import read_recording
    from .replay import Replay
    from .writer import RecordingError

    try:
        recording = read_recording(args.file, partial=args.partial)
        preset = load_preset(args.preset, _presets(args)) if args.preset is not None else None
        replay = Replay(recording, None if preset is None else preset.params)
        tally = replay.run()
    except RecordingError as err:
        print(f"isp-studio: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    result = {
        "recording": str(recording.path),
        "scenario": recording.scenario,
        "preset": preset.name if preset is not None else f"{recording.preset_name} (recorded)",
        "truncated": recording.truncated,
        **tally.to_dict(),
    }
    if args.json:
        print(json.dumps(json_safe(result), allow_nan=False))
        return EXIT_OK
    shown = {k: v for k, v in result.items() if k != "differing_frame_indices"}
    width = max(map(len, shown))
    for key, value in shown.items():
        print(f"{key:<{width}}  {_format(value)}")
    indices = tally.differing
    if indices:
        more = f" … ({len(indices) - 20} more)" if len(indices) > 20 else ""
        print(f"{'first differing frames':<{width}}  {', '.join(map(str, indices[:20]))}{more}")
    return EXIT_OK
