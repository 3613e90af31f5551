"""Benchmark 2: per-frame cost against the number of entities (the report's central claim).

The crowd scenario with 1, 10, 100 and 1000 agents at 640×480. For each case: the pipeline
(full fields, as the studio runs it, and band-only, as headless runs do), the camera render
(`World.frame`: one ray per column and the label/depth images), the world step, and the full
headless tick (`Session.tick`: render + pipeline + step + metrics). The cases are interleaved,
one tick of each in turn (A B C D A B C D ...), so that machine drift affects all alike, and
every ratio is to the 1-agent case of the same run. Wall times are reported with the CPU
time of the same calls beside them (the latter leaves out waiting for a core on a shared box).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from isp_studio.isp.pipeline import initial_state, run_pipeline
from isp_studio.runtime import Session

from .bench_pipeline import params_for
from .common import log, stats_ms, table, timed

AGENTS = (1, 10, 100, 1000)
METRICS = (
    "pipeline_full",
    "pipeline_band",
    "render",
    "step",
    "tick",
    "pipeline_full_cpu",
    "tick_cpu",
)


class _Case:
    """One crowd session with its world's frame() and step() timed in place."""

    def __init__(self, agents: int, params, seed: int) -> None:
        self.agents, self.params, self.seed = agents, params, seed
        self.samples: dict[str, list[float]] = {m: [] for m in METRICS}
        self.labels_in_view: list[int] = []
        self._start()

    def _start(self) -> None:
        self.session = Session(self.params, "crowd", self.seed, agents=self.agents)
        self.shadow_state = initial_state(self.params.perception.window_frames)
        world = self.session.world
        self._last: dict[str, float] = {}
        for name, key in (("frame", "render"), ("step", "step")):
            method = getattr(world, name)

            def wrapper(*args, _method=method, _key=key, **kwargs):
                start = time.perf_counter()
                result = _method(*args, **kwargs)
                self._last[_key] = time.perf_counter() - start
                return result

            setattr(world, name, wrapper)  # instance attribute: times this world only

    def tick(self, record: bool) -> None:
        if self.session.done:
            self._start()
        tick, t_tick, c_tick = timed(self.session.tick)
        # The same frame through the full-field pipeline, on a state of its own.
        out, _, c_full = timed(run_pipeline, tick.frame, self.params, self.shadow_state, full=True)
        self.shadow_state = out.state
        if record:
            self.samples["tick"].append(t_tick)
            self.samples["tick_cpu"].append(c_tick)
            self.samples["render"].append(self._last["render"])
            self.samples["step"].append(self._last["step"])
            self.samples["pipeline_band"].append(tick.output.timings_ms["total"] * 1e-3)
            self.samples["pipeline_full"].append(out.timings_ms["total"] * 1e-3)
            self.samples["pipeline_full_cpu"].append(c_full)
            self.labels_in_view.append(
                int(np.count_nonzero(np.bincount(tick.frame.labels.ravel())[1:]))
            )


def run(quick: bool = False) -> dict[str, Any]:
    rounds = 150 if quick else 600
    params = params_for(640, 480)
    log("entities: building worlds")
    cases = [_Case(n, params, seed=0) for n in AGENTS]
    warmup = 20
    for i in range(warmup + rounds):
        if i % 100 == 0:
            log(f"entities: round {i}/{warmup + rounds}")
        for case in cases:  # interleaved: A B C D A B C D ...
            case.tick(record=i >= warmup)
    result: dict[str, Any] = {"rounds": rounds, "size": "640x480", "cases": {}}
    base = None
    for case in cases:
        entry = {m: stats_ms(case.samples[m]) for m in METRICS}
        entry["labels_in_view_median"] = float(np.median(case.labels_in_view))
        entry["world_labels"] = case.session.world.agent_count
        if base is None:
            base = entry
        for m in METRICS:
            entry[f"{m}_ratio"] = entry[m]["median"] / base[m]["median"]
        result["cases"][str(case.agents)] = entry
    return result


def report(result: dict[str, Any]) -> str:
    header = [
        "agents",
        "objects in view",
        "pipeline (full)",
        "ratio",
        "CPU ratio",
        "pipeline (band)",
        "ratio",
        "render",
        "ratio",
        "step",
        "tick",
        "ratio",
        "CPU ratio",
    ]
    rows = []
    for agents, r in result["cases"].items():
        rows.append(
            [
                agents,
                r["labels_in_view_median"],
                r["pipeline_full"]["median"],
                r["pipeline_full_ratio"],
                r["pipeline_full_cpu_ratio"],
                r["pipeline_band"]["median"],
                r["pipeline_band_ratio"],
                r["render"]["median"],
                r["render_ratio"],
                r["step"]["median"],
                r["tick"]["median"],
                r["tick_ratio"],
                r["tick_cpu_ratio"],
            ]
        )
    return (
        f"Entities (crowd, {result['size']}, median wall ms over {result['rounds']} interleaved "
        "rounds; ratios to 1 agent, wall and CPU time):\n" + table(header, rows)
    )
