"""`isp-studio compare A B`: two presets over the same runs, side by side.

Both presets run every (scenario, seed) in worker processes (`sweep.run_sweep`). The runs of a
scenario, and the promises every run must keep, are A's (`tune.plan_scenarios`: `collisions: 0`
and the expectations of A's first regression entry on the scenario, without the machine-dependent
metrics), so B is judged by what A promises. The output is:

- per scenario and metric (the sweep table's: runs with a collision, goals, time to goal, path
  length, worst min true TTC, τ error, and the runs that broke a promise) A, B and Δ = B − A;
- the seeds where the outcome differs (contact, goal reached, stopped short);
- every promise B breaks on a run where A keeps it: then the exit code is 1;
- a PNG of one run's trajectories, A's and B's overlaid on the world: the first run whose
  outcome differs, else the run whose time to goal changed most, else the first run.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from ..preset import Preset, Where, load_preset
from ..report import EXIT_FAILED, EXIT_OK
from .sweep import RunResult, ScenarioSummary, SweepJob, make_jobs, run_sweep, summarise
from .tune import ScenarioPlan, plan_scenarios

__all__ = ["Broken", "outcome", "run_compare", "trajectory"]


def outcome(metrics: dict[str, Any]) -> str:
    """A run's outcome in words: `collided (2 contacts)`, `goal in 23.70 s`, `stopped short`,
    `no goal`, or `error`."""
    if not metrics:
        return "error"
    if metrics["collisions"]:
        return f"collided ({metrics['collisions']} contacts)"
    if metrics["reached_goal"]:
        return f"goal in {metrics['time_to_goal_s']:.2f} s"
    return "stopped short" if metrics["stopped_short"] else "no goal"


def _outcome_class(metrics: dict[str, Any]) -> tuple[bool, bool, bool] | None:
    if not metrics:
        return None
    return (
        bool(metrics["collisions"]),
        bool(metrics["reached_goal"]),
        bool(metrics["stopped_short"]),
    )


@dataclass(frozen=True)
class Broken:
    """A promise B breaks on a run where A keeps it."""

    scenario: str
    seed: int
    promise: str
    a_value: Any
    b_value: Any


def _runs(plans: Sequence[ScenarioPlan], preset: Preset, seeds: Sequence[int]) -> list[SweepJob]:
    jobs = []
    for plan in plans:
        jobs += make_jobs(
            preset.params,
            preset.name,
            [plan.scenario],
            seeds,
            agents=plan.agents,
            duration_s=plan.duration_s,
        )
    return jobs


def _broken(plan: ScenarioPlan, result: RunResult) -> list[str]:
    if result.error is not None:
        return [f"{metric} {exp}" for metric, exp in plan.promises]
    return [
        f"{metric} {exp}"
        for metric, exp in plan.promises
        if not exp.check(result.metrics.get(metric))
    ]


def trajectory(
    job: SweepJob,
) -> tuple[list[tuple[float, float]], dict[int, list[tuple[float, float]]], Any]:
    """Re-run one job in this process (same run, bit for bit).

    Returns:
        The ego's positions (start first), every agent's positions by label, and the world's
        last snapshot (for the static obstacles and the goal).
    """
    from ..runtime import Session

    session = Session(job.params, job.scenario, job.seed, agents=job.agents, preset=job.preset)
    limit = math.inf if job.duration_s is None else job.duration_s
    ego = [session.world.ego_xy]
    agents: dict[int, list[tuple[float, float]]] = {}
    snapshot = session.world.snapshot()
    while not session.done and session.metrics.sim_time_s < limit - 1e-9:
        session.tick()
        ego.append(session.world.ego_xy)
        snapshot = session.world.snapshot()
        for centers, labels, is_agent in (
            (snapshot.box_centers_xy, snapshot.box_labels, snapshot.box_is_agent),
            (snapshot.circle_centers_xy, snapshot.circle_labels, snapshot.circle_is_agent),
        ):
            for (x, y), label in zip(centers[is_agent], labels[is_agent], strict=True):
                agents.setdefault(int(label), []).append((float(x), float(y)))
    return ego, agents, snapshot


def _plot(job_a: SweepJob, job_b: SweepJob, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    points_a, agents_a, snapshot = trajectory(job_a)
    points_b, agents_b, _ = trajectory(job_b)
    every = np.asarray([*points_a, *points_b, *(p for t in agents_a.values() for p in t)])
    span_x, span_y = np.ptp(every[:, 0]) + 4.0, np.ptp(every[:, 1]) + 4.0
    width_in = 12.0
    figure, axes = plt.subplots(figsize=(width_in, min(max(3.5, width_in * span_y / span_x), 12)))
    for (x0, y0), (x1, y1) in snapshot.wall_endpoints_xy:
        axes.plot([x0, x1], [y0, y1], color="0.3", linewidth=3)
    for (x, y), (length, width), angle, agent in zip(
        snapshot.box_centers_xy,
        snapshot.box_sizes_m,
        snapshot.box_angles_rad,
        snapshot.box_is_agent,
        strict=True,
    ):
        if not agent:
            corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]]) * [length, width] / 2
            c, s = math.cos(angle), math.sin(angle)
            xy = corners @ np.array([[c, s], [-s, c]]) + [x, y]
            axes.fill(xy[:, 0], xy[:, 1], color="0.6")
    for (x, y), radius, agent in zip(
        snapshot.circle_centers_xy, snapshot.circle_radii_m, snapshot.circle_is_agent, strict=True
    ):
        if not agent:
            axes.add_patch(plt.Circle((x, y), radius, color="0.6"))
    goal_x, goal_y, goal_r = snapshot.goal
    axes.add_patch(plt.Circle((goal_x, goal_y), goal_r, color="tab:green", alpha=0.3))
    for tracks, job, colour, style in (
        (agents_a, job_a, "tab:blue", ":"),
        (agents_b, job_b, "tab:orange", "--"),
    ):
        for index, track in enumerate(tracks.values()):
            xy = np.asarray(track)
            label = f"{job.preset} (agents)" if index == 0 else None
            axes.plot(xy[:, 0], xy[:, 1], style, color=colour, linewidth=1, alpha=0.6, label=label)
    for points, job, colour in ((points_a, job_a, "tab:blue"), (points_b, job_b, "tab:orange")):
        xy = np.asarray(points)
        axes.plot(xy[:, 0], xy[:, 1], color=colour, label=f"{job.preset} (ego)", linewidth=2)
        axes.plot(xy[-1, 0], xy[-1, 1], "o", color=colour)
    axes.plot(*points_a[0], "k^", label="start")
    axes.set_aspect("equal")
    axes.set_xlabel("x [m]")
    axes.set_ylabel("y [m]")
    axes.set_title(f"{job_a.scenario} seed {job_a.seed}: {job_a.preset} vs {job_b.preset}")
    axes.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)
    return path


def _cells(
    summary: ScenarioSummary, results: Sequence[RunResult], broken_runs: int
) -> dict[str, float]:
    import numpy as np

    lengths = [r.metrics["path_length_m"] for r in results if r.error is None]
    return {
        "runs with a collision": summary.collision_runs,
        "goal reached": summary.reached if summary.goal_reachable else math.nan,
        "stopped short": summary.stopped_short,
        "time to goal median [s]": summary.time_to_goal_median_s,
        "time to goal max [s]": summary.time_to_goal_max_s,
        "path length median [m]": float(np.median(lengths)) if lengths else math.nan,
        "worst min true TTC [s]": summary.worst_min_ttc_s,
        "τ error median": summary.tau_error_median,
        "runs that broke a promise": broken_runs,
    }


def _shown(value: float) -> str:
    if isinstance(value, int):
        return str(value)
    if math.isnan(value):
        return "—"
    return f"{value:.3f}" if math.isfinite(value) else str(value)


def _delta(a: float, b: float) -> float:
    if isinstance(a, int) and isinstance(b, int):
        return b - a
    if math.isnan(a) or math.isnan(b) or not (math.isfinite(a) and math.isfinite(b)):
        return math.nan if a != b else 0.0
    return b - a


def run_compare(
    a_ref: str,
    b_ref: str,
    *,
    scenarios: Sequence[str] | None,
    seeds: Sequence[int],
    workers: int,
    as_json: bool = False,
    progress: bool = True,
    plot_dir: Path | None = None,
    stream: TextIO | None = None,
    presets: Where = None,
) -> int:
    """Compare B against A (looked up in `presets`, see `preset.Where`); print the table (or
    JSON) and write the plot.

    Returns:
        1 if B breaks a promise on a run where A keeps it, else 0.

    Raises:
        PresetError: for an invalid or missing preset.
    """
    from . import paths

    out = sys.stdout if stream is None else stream
    a, b = load_preset(a_ref, presets), load_preset(b_ref, presets)
    if scenarios is None:
        names = [e.scenario for e in (*a.regression, *b.regression)]
        scenarios = list(dict.fromkeys(names)) or None
    plans = plan_scenarios(a, scenarios)
    seeds = list(seeds)
    jobs_a, jobs_b = _runs(plans, a, seeds), _runs(plans, b, seeds)
    results = run_sweep([*jobs_a, *jobs_b], workers=workers, progress=progress)
    results_a, results_b = results[: len(jobs_a)], results[len(jobs_a) :]

    plan_of = {plan.scenario: plan for plan in plans}
    broken: list[Broken] = []
    differing: list[tuple[RunResult, RunResult]] = []
    broken_runs = {"a": dict.fromkeys(plan_of, 0), "b": dict.fromkeys(plan_of, 0)}
    for ra, rb in zip(results_a, results_b, strict=True):
        plan = plan_of[ra.job.scenario]
        fails_a, fails_b = _broken(plan, ra), _broken(plan, rb)
        broken_runs["a"][plan.scenario] += bool(fails_a)
        broken_runs["b"][plan.scenario] += bool(fails_b)
        for promise in fails_b:
            if promise not in fails_a:
                metric = promise.split(" ", 1)[0]
                broken.append(
                    Broken(
                        plan.scenario,
                        ra.job.seed,
                        promise,
                        ra.metrics.get(metric),
                        rb.metrics.get(metric, rb.error),
                    )
                )
        if _outcome_class(ra.metrics) != _outcome_class(rb.metrics):
            differing.append((ra, rb))

    if differing:
        chosen = differing[0]
    else:
        pairs = list(zip(results_a, results_b, strict=True))

        def change(pair: tuple[RunResult, RunResult]) -> float:
            ta = pair[0].metrics.get("time_to_goal_s", math.inf)
            tb = pair[1].metrics.get("time_to_goal_s", math.inf)
            return abs(tb - ta) if math.isfinite(ta) and math.isfinite(tb) else 0.0

        chosen = max(pairs, key=change)
    folder = paths.compare_dir() if plot_dir is None else plot_dir
    plot_path = (
        folder / f"{a.name}-vs-{b.name}-{chosen[0].job.scenario}-seed{chosen[0].job.seed}.png"
    )
    _plot(chosen[0].job, chosen[1].job, plot_path)

    summaries_a = {s.scenario: s for s in summarise(results_a)}
    summaries_b = {s.scenario: s for s in summarise(results_b)}
    rows = []
    for plan in plans:
        runs_a = [r for r in results_a if r.job.scenario == plan.scenario]
        runs_b = [r for r in results_b if r.job.scenario == plan.scenario]
        cells_a = _cells(summaries_a[plan.scenario], runs_a, broken_runs["a"][plan.scenario])
        cells_b = _cells(summaries_b[plan.scenario], runs_b, broken_runs["b"][plan.scenario])
        for metric in cells_a:
            va, vb = cells_a[metric], cells_b[metric]
            rows.append((plan.scenario, metric, va, vb, _delta(va, vb)))

    if as_json:
        from ..cli import json_safe

        document = {
            "a": a.name,
            "b": b.name,
            "seeds": seeds,
            "rows": [
                {"scenario": s, "metric": m, "a": va, "b": vb, "delta": d}
                for s, m, va, vb, d in rows
            ],
            "differing": [
                {
                    "scenario": ra.job.scenario,
                    "seed": ra.job.seed,
                    "a": outcome(ra.metrics),
                    "b": outcome(rb.metrics),
                }
                for ra, rb in differing
            ],
            "broken": [vars(item) for item in broken],
            "plot": str(plot_path),
        }
        print(json.dumps(json_safe(document), allow_nan=False, default=str), file=out)
    else:
        _print_table(out, a, b, seeds, rows, differing, broken, plot_path)
    return EXIT_FAILED if broken else EXIT_OK


def _print_table(
    out: TextIO,
    a: Preset,
    b: Preset,
    seeds: Sequence[int],
    rows: Sequence[tuple[str, str, float, float, float]],
    differing: Sequence[tuple[RunResult, RunResult]],
    broken: Sequence[Broken],
    plot_path: Path,
) -> None:
    seed_text = f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])
    print(f"A = {a.name}, B = {b.name}, seeds {seed_text} (Δ = B − A)", file=out)
    table = [("scenario", "metric", "A", "B", "Δ")] + [
        (s, m, _shown(va), _shown(vb), _shown(d)) for s, m, va, vb, d in rows
    ]
    widths = [max(len(row[i]) for row in table) for i in range(5)]
    for index, row in enumerate(table):
        cells = [
            cell.ljust(width) if column < 2 else cell.rjust(width)
            for column, (cell, width) in enumerate(zip(row, widths, strict=True))
        ]
        print("| " + " | ".join(cells) + " |", file=out)
        if index == 0:
            print("|" + "|".join("-" * (w + 2) for w in widths) + "|", file=out)
    if differing:
        print("\nruns whose outcome differs:", file=out)
        for ra, rb in differing:
            print(f"  {ra.job.label()}: A {outcome(ra.metrics)}, B {outcome(rb.metrics)}", file=out)
    else:
        print("\nevery run has the same outcome (contact, goal, stop) with A and B", file=out)
    if broken:
        print("\npromises B breaks where A keeps them:", file=out)
        for item in broken:
            print(
                f"  {item.scenario} seed {item.seed}: {item.promise} "
                f"(A {_shown_value(item.a_value)}, B {_shown_value(item.b_value)})",
                file=out,
            )
    else:
        print("B keeps every promise A keeps", file=out)
    print(f"wrote {plot_path}", file=out)


def _shown_value(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)
