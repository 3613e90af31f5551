"""Benchmark 1: one frame through the pipeline, per stage, at three image sizes.

Perception (label image -> per-label scale -> τ, τ̇), fields (C_h per label, the full-frame
hard field by a run-wise gather), control (Algorithms 1 and 2 on the horizon band), and the
band-only path used when nothing is displayed. The memory floor, one float32 `np.add` of two
H×W arrays into a third, is timed interleaved with the pipeline in the same run, so the ratio
cancels machine drift. For scale, the straightforward per-pixel computation of the fields (C_h
on every pixel of the τ image, then `ISPField` with its validation) is timed on a subset.

Frames come from the `crowd` scenario (50 agents) rendered at each size, driven closed-loop.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from isp_studio.isp.field import ISPField
from isp_studio.isp.params import Params
from isp_studio.isp.pipeline import initial_state, run_pipeline
from isp_studio.isp.transforms import hard_constraint
from isp_studio.runtime import Session

from .common import log, stats_ms, table, timed

SIZES = ((320, 240), (640, 480), (1280, 720))
STAGES = ("perception", "fields", "control", "total")


def params_for(width_px: int, height_px: int) -> Params:
    """The default parameters with the camera at the given size."""
    return Params().replace("camera.width_px", width_px).replace("camera.height_px", height_px)


def collect_frames(
    params: Params, count: int, *, scenario: str = "crowd", agents: int | None = None, seed: int = 0
) -> list:
    """`count` consecutive frames of a closed-loop run (restarted if the run ends)."""
    frames = []
    session = Session(params, scenario, seed, agents=agents)
    while len(frames) < count:
        if session.done:
            session = Session(params, scenario, seed, agents=agents)
        frames.append(session.tick().frame)
    return frames


def per_pixel_field(
    labels: np.ndarray, tau_s: np.ndarray, tau_rate: np.ndarray, params: Params
) -> ISPField:
    """The straightforward computation: C_h on every pixel of the τ image, a validated field."""
    potential, rate = hard_constraint(tau_s[labels], params.hard.shape(), tau_rate[labels])
    with np.errstate(over="ignore"):
        return ISPField(potential.astype(np.float32), rate.astype(np.float32))


def bench_size(
    width_px: int, height_px: int, *, frames_n: int, reps: int, per_pixel_reps: int
) -> dict[str, Any]:
    params = params_for(width_px, height_px)
    frames = collect_frames(params, frames_n)
    full_state = initial_state(params.perception.window_frames)
    band_state = initial_state(params.perception.window_frames)
    a = np.ones((height_px, width_px), np.float32)
    b = np.full((height_px, width_px), 2.0, np.float32)
    c = np.empty_like(a)
    samples: dict[str, list[float]] = {f"full_{s}": [] for s in STAGES}
    samples |= {f"band_{s}": [] for s in STAGES}
    for name in ("full_call", "band_call", "floor", "tau_image"):
        samples[name], samples[f"{name}_cpu"] = [], []
    samples["per_pixel"] = []
    warmup = min(30, reps // 5)
    for i in range(warmup + reps):
        frame = frames[i % len(frames)]
        full, t_full, c_full = timed(run_pipeline, frame, params, full_state, full=True)
        full_state = full.state
        band, t_band, c_band = timed(run_pipeline, frame, params, band_state, full=False)
        band_state = band.state
        _, t_floor, c_floor = timed(np.add, a, b, out=c)
        _, t_tau, c_tau = timed(full.tau_image, frame.labels)
        if i < warmup:
            continue
        for stage in STAGES:
            samples[f"full_{stage}"].append(full.timings_ms[stage] * 1e-3)
            samples[f"band_{stage}"].append(band.timings_ms[stage] * 1e-3)
        for name, wall, cpu in (
            ("full_call", t_full, c_full),
            ("band_call", t_band, c_band),
            ("floor", t_floor, c_floor),
            ("tau_image", t_tau, c_tau),
        ):
            samples[name].append(wall)
            samples[f"{name}_cpu"].append(cpu)
        if len(samples["per_pixel"]) < per_pixel_reps and i % 3 == 0:
            _, t_pixel, _ = timed(per_pixel_field, frame.labels, full.tau_s, full.tau_rate, params)
            samples["per_pixel"].append(t_pixel)
    result = {name: stats_ms(values) for name, values in samples.items()}
    floor = result["floor"]["median"]
    result["ratio_total_to_floor"] = result["full_total"]["median"] / floor
    result["ratio_band_to_floor"] = result["band_total"]["median"] / floor
    result["ratio_cpu_total_to_floor"] = (
        result["full_call_cpu"]["median"] / result["floor_cpu"]["median"]
    )
    result["labels_in_view_median"] = float(np.median([len(np.unique(f.labels)) for f in frames]))
    return result


def run(quick: bool = False) -> dict[str, Any]:
    reps = 200 if quick else 1000
    out: dict[str, Any] = {"reps": reps, "sizes": {}}
    for width_px, height_px in SIZES:
        log(f"pipeline: {width_px}x{height_px}")
        out["sizes"][f"{width_px}x{height_px}"] = bench_size(
            width_px, height_px, frames_n=60, reps=reps, per_pixel_reps=10 if quick else 40
        )
    return out


def report(result: dict[str, Any]) -> str:
    header = [
        "size",
        "perception",
        "fields",
        "control",
        "total",
        "floor (np.add)",
        "total/floor",
        "band-only control",
        "band-only total",
        "total CPU",
        "floor CPU",
        "CPU total/floor",
        "τ image (display)",
        "per-pixel fields",
    ]
    rows = []
    for size, r in result["sizes"].items():
        rows.append(
            [
                size,
                r["full_perception"]["median"],
                r["full_fields"]["median"],
                r["full_control"]["median"],
                r["full_total"]["median"],
                r["floor"]["median"],
                r["ratio_total_to_floor"],
                r["band_control"]["median"],
                r["band_total"]["median"],
                r["full_call_cpu"]["median"],
                r["floor_cpu"]["median"],
                r["ratio_cpu_total_to_floor"],
                r["tau_image"]["median"],
                r["per_pixel"]["median"],
            ]
        )
    return (
        f"Per frame (median ms over {result['reps']} frames of the crowd scenario; stages and "
        "totals in wall time, CPU = process CPU time of the same calls):\n" + table(header, rows)
    )
