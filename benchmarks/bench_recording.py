"""Benchmark: what recording a run costs per tick, and how large the files get.

The crowd scenario (50 agents) at 640×480, headless. Three sessions run interleaved, one tick
of each in turn (A B C A B C ...), so that machine drift affects all alike:

- no recording (the baseline tick);
- the default channels (views, profiles, metrics and world at 5 Hz, the replay core every
  frame);
- the replay core only (`--record-channels none`);
- every channel, depth too.

`record` is the time of `Recorder.record` alone (including its periodic flush); a tick with
recording costs tick + record. Display frames (one in six at 5 Hz of a 30 Hz camera) cost
more than the others, so the mean is reported beside the median: the mean is what a minute of
recording costs on average. File sizes are per minute of simulated time.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from isp_studio.preset import Preset
from isp_studio.recording.layout import DEFAULT_GROUPS, Group
from isp_studio.recording.writer import Recorder, RecordOptions, RunInfo
from isp_studio.runtime import Session

from .bench_pipeline import params_for
from .common import log, stats_ms, table, timed

CASES = {
    "none": None,
    "default": DEFAULT_GROUPS,
    "core only": frozenset(),
    "all + depth": frozenset(Group),
}


class _Case:
    def __init__(self, name: str, groups, params, folder: Path) -> None:
        self.name, self.groups = name, groups
        self.session = Session(params, "crowd", 0, preset="default")
        self.tick_s: list[float] = []
        self.record_s: list[float] = []
        self.record_cpu_s: list[float] = []
        self.path = folder / f"{name.replace(' ', '_').replace('+', 'and')}.mcap"
        self.recorder = None
        if groups is not None:
            info = RunInfo("crowd", 0, None, Preset("default", params=params))
            self.recorder = Recorder(self.path, info, RecordOptions(groups=groups))

    def tick(self, keep: bool) -> None:
        if self.session.done:
            return
        tick, t_tick, _ = timed(self.session.tick)
        if self.recorder is not None:
            _, t_rec, c_rec = timed(self.recorder.record, self.session, tick)
            if keep:
                self.record_s.append(t_rec)
                self.record_cpu_s.append(c_rec)
        if keep:
            self.tick_s.append(t_tick)

    def finish(self) -> dict[str, Any]:
        entry: dict[str, Any] = {"tick": stats_ms(self.tick_s), "frames": len(self.tick_s)}
        if self.recorder is None:
            return entry
        _, close_s, _ = timed(self.recorder.close)
        assert self.recorder.error is None, self.recorder.error
        sim_s = self.session.metrics.sim_time_s
        size = self.path.stat().st_size
        entry.update(
            record=stats_ms(self.record_s),
            record_cpu=stats_ms(self.record_cpu_s),
            record_mean_ms=float(np.mean(self.record_s) * 1e3),
            close_ms=close_s * 1e3,
            bytes=size,
            sim_time_s=sim_s,
            mb_per_minute=size / sim_s * 60 / 1e6,
        )
        return entry


def run(quick: bool = False) -> dict[str, Any]:
    rounds = 150 if quick else 900
    warmup = 10
    params = params_for(640, 480)
    with tempfile.TemporaryDirectory(prefix="bench-recording-") as folder:
        cases = [_Case(name, groups, params, Path(folder)) for name, groups in CASES.items()]
        for i in range(warmup + rounds):
            if i % 150 == 0:
                log(f"recording: round {i}/{warmup + rounds}")
            for case in cases:  # interleaved
                case.tick(keep=i >= warmup)
        result: dict[str, Any] = {"rounds": rounds, "size": "640x480", "cases": {}}
        for case in cases:
            result["cases"][case.name] = case.finish()
    base = result["cases"]["none"]["tick"]["median"]
    for entry in result["cases"].values():
        if "record" in entry:
            entry["ratio_to_tick"] = (base + entry["record"]["median"]) / base
            entry["mean_ratio_to_tick"] = (base + entry["record_mean_ms"]) / base
    return result


def report(result: dict[str, Any]) -> str:
    header = [
        "channels",
        "tick ms",
        "record ms (median)",
        "p95",
        "mean",
        "CPU median",
        "(tick + record) / tick",
        "with the mean",
        "MB per minute",
    ]
    rows = []
    for name, r in result["cases"].items():
        if "record" not in r:
            rows.append([name, r["tick"]["median"], "—", "—", "—", "—", 1.0, 1.0, "—"])
            continue
        rows.append(
            [
                name,
                r["tick"]["median"],
                r["record"]["median"],
                r["record"]["p95"],
                r["record_mean_ms"],
                r["record_cpu"]["median"],
                r["ratio_to_tick"],
                r["mean_ratio_to_tick"],
                r["mb_per_minute"],
            ]
        )
    return (
        f"Recording (crowd, {result['size']}, {result['rounds']} interleaved rounds; "
        "record = Recorder.record per tick, wall ms):\n" + table(header, rows)
    )
