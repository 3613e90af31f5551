"""`isp-studio sweep` (`isp_studio.tuning`): seed ranges, the table, worker processes, the CLI."""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys

import pytest
from hypothesis import given
from hypothesis import strategies as st

from isp_studio import cli, sim2d
from isp_studio.isp.params import Params
from isp_studio.runtime import METRIC_KEYS, Session
from isp_studio.tuning import sweep, workers
from isp_studio.tuning.sweep import (
    RunResult,
    SweepJob,
    format_table,
    make_jobs,
    parse_scenarios,
    parse_seed_range,
    run_sweep,
    summarise,
)

PARAMS = Params()
TIMINGS = ("wall_time_s", "pipeline_ms_median", "pipeline_ms_p95")


def stderr_line(captured) -> str:
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert "Traceback" not in captured.err
    return lines[0]


# ----------------------------------------------------------------------------------------------
# Parsing


@given(st.integers(0, 10**9), st.integers(0, 1000))
def test_a_seed_range_is_inclusive(first: int, extra: int) -> None:
    assert parse_seed_range(f"{first}-{first + extra}") == range(first, first + extra + 1)
    assert parse_seed_range(f" {first} - {first + extra} ") == range(first, first + extra + 1)
    assert parse_seed_range(str(first)) == range(first, first + 1)


@given(st.integers(0, 10**6), st.integers(1, 1000))
def test_a_reversed_seed_range_is_refused(last: int, gap: int) -> None:
    with pytest.raises(ValueError, match="empty"):
        parse_seed_range(f"{last + gap}-{last}")


@pytest.mark.parametrize("text", ["", "-", "a", "1-", "-3", "1-2-3", "1.5", "0x10", "1,2", "-1"])
def test_malformed_seed_ranges_are_refused(text: str) -> None:
    with pytest.raises(ValueError, match="expected a seed or a range"):
        parse_seed_range(text)


def test_scenario_lists() -> None:
    assert parse_scenarios(None) == tuple(sim2d.SCENARIOS)
    assert parse_scenarios("crowd,head_on") == ("crowd", "head_on")
    assert parse_scenarios(" crowd , head_on ") == ("crowd", "head_on")
    with pytest.raises(ValueError, match=r"unknown scenario 'nope', 'x' \(one of: open_road"):
        parse_scenarios("nope,head_on,x")
    with pytest.raises(ValueError, match="listed twice"):
        parse_scenarios("head_on,head_on")
    with pytest.raises(ValueError, match="separated by commas"):
        parse_scenarios("head_on,")


def test_jobs_are_scenario_major_and_carry_the_options() -> None:
    jobs = make_jobs(PARAMS, "p", ["a", "b"], range(3, 5), agents=7, duration_s=2.0)
    assert [(j.scenario, j.seed) for j in jobs] == [("a", 3), ("a", 4), ("b", 3), ("b", 4)]
    assert {(j.agents, j.duration_s, j.preset) for j in jobs} == {(7, 2.0, "p")}


# ----------------------------------------------------------------------------------------------
# The table, from hand-made runs


def run(scenario: str, seed: int, **metrics) -> RunResult:
    base = {
        "collisions": 0,
        "reached_goal": True,
        "time_to_goal_s": 20.0,
        "min_ttc_s": math.inf,
        "tau_rel_error_median": math.nan,
        "stopped_short": False,
    }
    return RunResult(SweepJob(PARAMS, "p", scenario, seed), {**base, **metrics})


def hand_made_runs() -> list[RunResult]:
    return [
        run("head_on", 0, min_ttc_s=1.5, tau_rel_error_median=0.10, time_to_goal_s=30.0),
        run("head_on", 1, min_ttc_s=0.8, tau_rel_error_median=0.30, time_to_goal_s=34.0),
        run("head_on", 2, min_ttc_s=2.0, tau_rel_error_median=0.20, collisions=2,
            reached_goal=False, time_to_goal_s=math.inf),
        run("head_on", 3, min_ttc_s=None, tau_rel_error_median=None, time_to_goal_s=31.0),
        run("cul_de_sac", 0, reached_goal=False, stopped_short=True, min_ttc_s=1.2,
            tau_rel_error_median=0.5),
        run("cul_de_sac", 1, reached_goal=False, stopped_short=False, min_ttc_s=0.9,
            tau_rel_error_median=0.7),
        run("open_road", 4),
        RunResult(SweepJob(PARAMS, "p", "open_road", 5), {}, "RuntimeError: it fell over"),
    ]  # fmt: skip


def test_summaries_count_and_pick_the_worst() -> None:
    head_on, cul_de_sac, open_road = summarise(hand_made_runs())
    assert head_on.scenario == "head_on" and head_on.runs == 4
    assert head_on.collision_runs == 1
    assert (head_on.reached, head_on.missed_seeds) == (3, (2,))
    assert (head_on.worst_min_ttc_s, head_on.worst_ttc_seed) == (0.8, 1)
    # Under the 1 s floor: seed 1 (0.8 s) only; seed 3 never had a TTC (None).
    assert (head_on.ttc_floor_s, head_on.under_floor) == (1.0, 1)
    assert (cul_de_sac.ttc_floor_s, cul_de_sac.under_floor) == (1.0, 1)
    # τ: run medians 0.1, 0.3, 0.2 (seed 3 had none): median 0.2, p90 the largest.
    assert head_on.tau_error_median == 0.2 and head_on.tau_error_p90 == 0.3
    assert (head_on.time_to_goal_median_s, head_on.time_to_goal_max_s) == (31.0, 34.0)
    assert not cul_de_sac.goal_reachable and cul_de_sac.stopped_short == 1
    assert open_road.runs == 1 and open_road.errors == ((5, "RuntimeError: it fell over"),)
    assert open_road.worst_ttc_seed is None and math.isnan(open_road.tau_error_median)


def test_the_crowd_is_held_to_half_a_second() -> None:
    # Rule (ttc_floor_s): 0.5 s in the crowd, 1 s elsewhere: 0.45 s is under it, 0.7 s is not
    # (it would be under a 1 s floor).
    (crowd,) = summarise([run("crowd", 0, min_ttc_s=0.45), run("crowd", 1, min_ttc_s=0.7)])
    assert (crowd.ttc_floor_s, crowd.under_floor) == (0.5, 1)


def test_the_table_format() -> None:
    lines = format_table(summarise(hand_made_runs())).splitlines()
    cells = [[cell.strip() for cell in line.strip("|").split("|")] for line in lines[:5]]
    assert cells[0] == list(sweep.TABLE_HEADER)
    assert set(lines[1]) <= set("|-:")
    assert cells[2] == [
        "head_on", "4", "1/4", "3/4 (not: 2)", "0.80 s (seed 1)", "1/4 (< 1 s)", "20.0 %",
        "30.0 %", "31.00 / 34.00 s",
    ]  # fmt: skip
    assert cells[3] == [
        "cul_de_sac", "2", "0/2", "— (stopped short 1/2)", "0.90 s (seed 1)", "1/2 (< 1 s)",
        "60.0 %", "70.0 %", "—",
    ]  # fmt: skip
    assert cells[4] == [
        "open_road", "1", "0/1", "1/1", "—", "0/1 (< 1 s)", "—", "—", "20.00 / 20.00 s",
    ]  # fmt: skip
    assert lines[5] == "open_road seed 5: RuntimeError: it fell over"
    assert len({len(line) for line in lines[:5]}) == 1  # aligned


# ----------------------------------------------------------------------------------------------
# Real runs


def test_a_sweep_in_process_gives_what_a_session_gives() -> None:
    jobs = make_jobs(PARAMS, "default", ["open_road", "head_on"], [0], duration_s=1.0)
    streamed: list[RunResult] = []
    results = run_sweep(jobs, workers=1, progress=False, on_result=streamed.append)
    assert [r.job for r in results] == [r.job for r in streamed] == jobs
    for result in results:
        assert result.error is None and list(result.metrics) == list(METRIC_KEYS)
        alone = Session(PARAMS, result.job.scenario, 0).run(duration_s=1.0)
        assert {k: v for k, v in result.metrics.items() if k not in TIMINGS} == {
            k: v for k, v in alone.items() if k not in TIMINGS
        }


def test_a_run_that_raises_is_reported_with_its_job() -> None:
    bad = SweepJob(PARAMS, "default", "crowd", 0, agents=sim2d.MAX_AGENTS + 1)
    (result,) = run_sweep([bad], workers=1, progress=False)
    assert result.metrics == {} and result.error.startswith("ValueError: agents must be")


@pytest.mark.slow
def test_sweep_json_in_worker_processes(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["sweep", "--scenarios", "open_road,head_on", "--seeds", "3", "--duration-s", "1"]
    assert cli.main([*argv, "--workers", "2", "--json"]) == 0
    captured = capsys.readouterr()
    lines = [json.loads(line) for line in captured.out.splitlines()]
    assert [(m["scenario"], m["seed"]) for m in lines] == [("open_road", 3), ("head_on", 3)]
    for metrics in lines:
        assert list(metrics) == list(METRIC_KEYS)
        assert metrics["frames"] == 30 and metrics["preset"] == "default"
    assert lines[0]["min_ttc_s"] is None  # +inf as null
    # The same numbers as `run --json` in this process.
    assert (
        cli.main(["run", "--scenario", "head_on", "--seed", "3", "--duration-s", "1", "--json"])
        == 0
    )
    alone = json.loads(capsys.readouterr().out)
    assert {k: v for k, v in lines[1].items() if k not in TIMINGS} == {
        k: v for k, v in alone.items() if k not in TIMINGS
    }


def test_sweep_prints_a_table(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["sweep", "--scenarios", "open_road", "--seeds", "0-1", "--duration-s", "0.5"]
    assert cli.main([*argv, "--workers", "1"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "preset default, seeds 0-1:"
    assert out[1].startswith("| scenario ")
    assert [c.strip() for c in out[3].strip("|").split("|")][:4] == [
        "open_road", "2", "0/2", "0/2 (not: 0, 1)"
    ]  # fmt: skip
    assert out[-1].startswith("2 runs in ") and out[-1].endswith("(1 workers)")


def test_worker_processes_refuse_zero() -> None:
    with pytest.raises(ValueError, match="workers must be >= 1"):
        list(workers.map_unordered(abs, [1, 2], workers=0))
    assert workers.default_workers() >= 1


# ----------------------------------------------------------------------------------------------
# Bad input


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["sweep", "--seeds", "5-2"], "argument --seeds: the range '5-2' is empty"),
        (["sweep", "--seeds", "x"], "argument --seeds: expected a seed or a range"),
        (["sweep"], "the following arguments are required: --seeds"),
        (["sweep", "--seeds", "0", "--scenarios", "nope"], "unknown scenario 'nope'"),
        (["sweep", "--seeds", "0", "--workers", "0"], "argument --workers: must be >= 1"),
        (["sweep", "--seeds", "0", "--agents", "5000"], "argument --agents: must be <= 1000"),
        (["sweep", "--seeds", "0", "--duration-s", "0"], "argument --duration-s"),
        (["sweep", "--seeds", "0", "--preset", "no_such_preset"], "no preset named"),
    ],
)
def test_sweep_bad_input_exits_2_with_one_line(
    argv: list[str], expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(argv) == 2
    line = stderr_line(capsys.readouterr())
    assert line.startswith("isp-studio: ") and expected in line


def test_a_sweep_whose_run_raises_exits_1(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def failing(jobs, **kwargs):
        return [RunResult(job, {}, "RuntimeError: boom") for job in jobs]

    monkeypatch.setattr(sweep, "run_sweep", failing)
    assert cli.main(["sweep", "--seeds", "0", "--scenarios", "head_on", "--json"]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert stderr_line(captured) == "isp-studio: head_on seed 0: RuntimeError: boom"


def test_sweep_help_names_every_flag() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "isp_studio.cli", "sweep", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0
    for flag in ("--preset", "--scenarios", "--seeds", "--workers", "--agents", "--json"):
        assert flag in out.stdout


def test_progress_goes_to_a_terminal_only() -> None:
    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    jobs = make_jobs(PARAMS, "default", ["open_road"], [0, 1], duration_s=0.1)
    quiet, tty = io.StringIO(), Terminal()
    run_sweep(jobs, workers=1, progress_stream=quiet)
    run_sweep(jobs, workers=1, progress_stream=tty)
    assert quiet.getvalue() == ""
    assert "0/2 [" in tty.getvalue()  # tqdm's bar (redrawn in place, cleared at the end)
