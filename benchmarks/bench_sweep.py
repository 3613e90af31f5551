"""Benchmark 5: `isp-studio sweep`, a small one: runs per second in worker processes.

The default preset over head_on, crossing and slalom × seeds 0-3 (`--quick`: head_on and
crossing × seeds 0-1, each run cut at 10 s simulated), in one worker process per core, exactly
as `isp-studio sweep` runs it (`tuning.sweep.run_sweep`). The wall time includes starting the
workers (a fresh interpreter each: numpy, OpenCV and pymunk imported); runs per second are
runs over that wall time, and simulated seconds per wall second is the sweep's real-time factor
summed over the workers. The sweep's own table is printed beside it.
"""

from __future__ import annotations

import time
from typing import Any

from isp_studio.preset import load_preset
from isp_studio.tuning.sweep import format_table, make_jobs, run_sweep, summarise
from isp_studio.tuning.workers import default_workers

from .common import log, table


def run(quick: bool = False) -> dict[str, Any]:
    scenarios = ["head_on", "crossing"] if quick else ["head_on", "crossing", "slalom"]
    seeds = range(2) if quick else range(4)
    duration_s = 10.0 if quick else None
    preset = load_preset("default")
    jobs = make_jobs(preset.params, preset.name, scenarios, seeds, duration_s=duration_s)
    workers = min(default_workers(), len(jobs))
    log(f"sweep: {len(jobs)} runs in {workers} workers")
    start = time.perf_counter()
    results = run_sweep(jobs, workers=workers, progress=False)
    wall_s = time.perf_counter() - start
    finished = [r for r in results if r.error is None]
    sim_s = sum(r.metrics["sim_time_s"] for r in finished)
    return {
        "scenarios": scenarios,
        "seeds": [seeds.start, seeds[-1]],
        "duration_s": duration_s,
        "workers": workers,
        "runs": len(results),
        "errors": len(results) - len(finished),
        "wall_s": wall_s,
        "runs_per_s": len(results) / wall_s,
        "sim_s_per_wall_s": sim_s / wall_s,
        "run_wall_s_total": sum(r.metrics["wall_time_s"] for r in finished),
        "table": format_table(summarise(results)),
    }


def report(result: dict[str, Any]) -> str:
    cut = f", each cut at {result['duration_s']:g} s" if result["duration_s"] else ""
    first, last = result["seeds"]
    header = ["runs", "workers", "wall s", "runs / s", "simulated s / wall s", "errors"]
    row = [
        result["runs"],
        result["workers"],
        result["wall_s"],
        result["runs_per_s"],
        result["sim_s_per_wall_s"],
        result["errors"],
    ]
    return (
        f"`isp-studio sweep --preset default --scenarios {','.join(result['scenarios'])} "
        f"--seeds {first}-{last}`{cut} (wall time includes starting the workers):\n"
        + table(header, [row])
        + "\n\n"
        + result["table"]
    )
