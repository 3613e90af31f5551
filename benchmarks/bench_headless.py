"""Benchmark 3: real-time factor of `isp-studio run` for every scenario, at two image sizes.

Each case runs the real command line in a subprocess (`python -m isp_studio.cli run ... --json`)
with a preset that only sets the camera size. The real-time factor is simulated time over the
wall time of the run loop (`sim_time_s / wall_time_s` of its JSON); the process time including
start-up (imports, world construction) is reported beside it. Every scenario runs at its default
entity count (crowd: 50 agents), and crowd also with 1000 agents. Beside it, "RTF (CPU)" runs
the same loop (`Session.run`) in this process and divides by CPU time instead, which leaves out
the waiting for a core on a shared machine. A run ends at its goal, at its
time limit, or after `--duration-s` of simulated time.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from isp_studio import sim2d
from isp_studio.preset import load_preset
from isp_studio.runtime import Session

from .common import log, table

SIZES = ((320, 240), (640, 480))


def cases() -> list[tuple[str, int | None]]:
    """(scenario, agents) for every scenario at its default count, and crowd with 1000."""
    return [(name, None) for name in sim2d.SCENARIOS] + [("crowd", 1000)]


def run_cli(scenario: str, agents: int | None, preset: Path, duration_s: float) -> dict[str, Any]:
    cmd = [
        sys.executable,
        "-m",
        "isp_studio.cli",
        "run",
        "--scenario",
        scenario,
        "--preset",
        str(preset),
        "--duration-s",
        str(duration_s),
        "--json",
    ]
    if agents is not None:
        cmd += ["--agents", str(agents)]
    start = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    process_s = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}): {done.stderr.strip()}")
    metrics = json.loads(done.stdout)
    sim_s, wall_s = metrics["sim_time_s"], metrics["wall_time_s"]
    return {
        "sim_time_s": sim_s,
        "wall_time_s": wall_s,
        "process_s": process_s,
        "frames": metrics["frames"],
        "real_time_factor": sim_s / wall_s if wall_s else None,
        "real_time_factor_with_startup": sim_s / process_s,
        "pipeline_ms_median": metrics["pipeline_ms_median"],
        "collisions": metrics["collisions"],
        "reached_goal": metrics["reached_goal"],
    }


def run(quick: bool = False) -> dict[str, Any]:
    duration_s = 8.0 if quick else 30.0
    out: dict[str, Any] = {"duration_s": duration_s, "sizes": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for width_px, height_px in SIZES:
            preset = Path(tmp) / f"bench_{width_px}x{height_px}.yaml"
            preset.write_text(
                "schema_version: 1\n"
                f"name: bench_{width_px}x{height_px}\n"
                f"camera: {{width_px: {width_px}, height_px: {height_px}}}\n"
            )
            size = out["sizes"][f"{width_px}x{height_px}"] = {}
            for scenario, agents in cases():
                key = scenario if agents is None else f"{scenario}-{agents}"
                log(f"headless: {key} at {width_px}x{height_px}")
                size[key] = run_cli(scenario, agents, preset, duration_s)
                size[key]["real_time_factor_cpu"] = run_in_process(
                    scenario, agents, load_preset(str(preset)).params, duration_s
                )
    return out


def run_in_process(scenario: str, agents: int | None, params, duration_s: float) -> float:
    """The same loop as `isp-studio run` (`Session.run`), timed in CPU time: simulated/CPU s."""
    session = Session(params, scenario, 0, agents=agents)
    start = time.process_time()
    metrics = session.run(duration_s=duration_s)
    return metrics["sim_time_s"] / (time.process_time() - start)


def report(result: dict[str, Any]) -> str:
    sizes = list(result["sizes"])
    header = ["scenario"]
    for size in sizes:
        header += [f"RTF {size}", f"RTF (CPU) {size}", f"pipeline ms {size}"]
    header += [f"RTF incl. start-up {sizes[0]}"]
    rows = []
    for key in result["sizes"][sizes[0]]:
        row: list[Any] = [key]
        for size in sizes:
            r = result["sizes"][size][key]
            row += [r["real_time_factor"], r["real_time_factor_cpu"], r["pipeline_ms_median"]]
        row.append(result["sizes"][sizes[0]][key]["real_time_factor_with_startup"])
        rows.append(row)
    return (
        f"Headless `isp-studio run` (up to {result['duration_s']:g} s simulated; real-time "
        "factor RTF = simulated / wall time of the run loop; RTF (CPU) = the same loop run in "
        "process, simulated / CPU time):\n" + table(header, rows)
    )
