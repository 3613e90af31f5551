"""The closed loop: determinism, metrics, the default behaviour in every scenario, the CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from isp_studio.cli import json_safe
from isp_studio.isp.params import Params
from isp_studio.runtime import METRIC_KEYS, Metrics, Session

REQUIRED_KEYS = {
    "scenario",
    "preset",
    "seed",
    "collisions",
    "reached_goal",
    "time_to_goal_s",
    "min_ttc_s",
    "min_clearance_m",
    "path_length_m",
    "frames",
    "sim_time_s",
    "wall_time_s",
    "pipeline_ms_median",
    "pipeline_ms_p95",
    "tau_rel_error_median",
}


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "isp_studio.cli", *args], capture_output=True, text=True, timeout=300
    )


def test_same_seed_gives_the_same_commands_bit_for_bit():
    def commands(seed: int) -> list[tuple[float, float]]:
        session = Session(Params(), "crowd", seed, agents=30)
        return [
            (t.command.steer_rad, t.command.accel) for t in (session.tick() for _ in range(120))
        ]

    assert commands(3) == commands(3)
    assert commands(3) != commands(4)


def test_two_runs_with_one_seed_give_identical_metrics():
    def metrics() -> dict:
        m = Session(Params(), "crossing", 1).run(duration_s=6.0)
        return {
            k: v
            for k, v in m.items()
            if k not in ("wall_time_s", "pipeline_ms_median", "pipeline_ms_p95")
        }

    assert metrics() == metrics()


def test_metric_keys_are_the_contract():
    assert REQUIRED_KEYS <= set(METRIC_KEYS)
    metrics = Session(Params(), "open_road", 0).run(duration_s=1.0)
    assert set(metrics) == set(METRIC_KEYS)
    assert metrics["frames"] == 30
    assert metrics["sim_time_s"] == pytest.approx(1.0)


def test_json_safe_writes_null_for_non_finite():
    assert json_safe({"a": math.inf, "b": [math.nan, 1.0], "c": 2}) == {
        "a": None,
        "b": [None, 1.0],
        "c": 2,
    }


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["head_on", "crossing", "slalom"])
def test_tau_is_accurate_in_the_default_configuration(scenario):
    # The contract metric (0 < τ_true <= 10 s, every estimate counted, first-seen placeholders
    # too) in the default configuration, while the controller brakes, sets off and swerves:
    # the odometry estimator takes the ego's own motion out. Seed 100 is outside the seeds the
    # defaults were tuned on (0-99). Measured 3-7 %; the line fit it replaced gave 20-35 %.
    metrics = Session(Params(), scenario, 100).run()
    assert metrics["collisions"] == 0
    assert metrics["tau_rel_error_median"] <= 0.10


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("scenario", ["open_road", "slalom", "crossing"])
def test_default_reaches_the_goal_without_collision(scenario, seed):
    metrics = Session(Params(), scenario, seed).run()
    assert metrics["collisions"] == 0
    assert metrics["reached_goal"]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_default_head_on_brakes_or_swerves(seed):
    metrics = Session(Params(), "head_on", seed).run()
    assert metrics["collisions"] == 0
    assert metrics["min_ttc_s"] > 0
    assert metrics["reached_goal"]  # it swerved: braking alone would leave it facing the car


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_default_stops_short_in_the_cul_de_sac(seed):
    metrics = Session(Params(), "cul_de_sac", seed).run()
    assert metrics["collisions"] == 0
    assert not metrics["reached_goal"]  # the goal is behind the back wall


@pytest.mark.slow
def test_crowd_of_200_is_mostly_collision_free():
    # 10 of 10 seeds were collision-free when this was written (see the closing note); five
    # keep CI short, "most" means at least four.
    free = [
        Session(Params(), "crowd", seed, agents=200).run()["collisions"] == 0 for seed in range(5)
    ]
    assert sum(free) >= 4


class TestRunCommand:
    def test_json_has_the_contract_keys_and_null_for_infinity(self):
        out = run_cli("run", "--scenario", "open_road", "--duration-s", "2", "--json")
        assert out.returncode == 0, out.stderr
        data = json.loads(out.stdout)
        assert REQUIRED_KEYS <= set(data)
        assert data["min_ttc_s"] is None  # nothing to hit on the open road: +inf
        assert data["scenario"] == "open_road" and data["preset"] == "default"

    def test_table_output(self):
        out = run_cli("run", "--scenario", "open_road", "--duration-s", "1")
        assert out.returncode == 0, out.stderr
        assert "collisions" in out.stdout and "pipeline_ms_median" in out.stdout

    @pytest.mark.parametrize(
        ("args", "needle"),
        [
            (["run", "--scenario", "nowhere"], "unknown scenario 'nowhere'"),
            (["run"], "--scenario"),
            (["run", "--scenario", "crowd", "--agents", "5000"], "agents"),
            (["run", "--scenario", "crowd", "--seed", "-1"], "--seed"),
            (["run", "--scenario", "crowd", "--duration-s", "nan"], "--duration-s"),
            (["run", "--scenario", "crowd", "--bogus"], "--bogus"),
            (["fly"], "fly"),
            (["run", "--scenario", "crowd", "--preset", "no_such_preset"], "no_such_preset"),
        ],
    )
    def test_bad_input_exits_2_with_one_line_and_no_traceback(self, args, needle):
        out = run_cli(*args)
        assert out.returncode == 2
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1, out.stderr
        assert needle in lines[0]
        assert "Traceback" not in out.stderr and out.stdout == ""


def test_pipeline_timings_are_recorded():
    session = Session(Params(), "head_on", 0)
    tick = session.tick()
    assert set(tick.output.timings_ms) >= {"perception", "fields", "control", "total"}
    assert np.isfinite(tick.output.timings_ms["total"])


@settings(max_examples=60, deadline=None)
@given(
    chunks=st.lists(
        st.lists(
            st.tuples(
                st.floats(0.1, 50.0),  # the tick's pipeline time [ms]
                st.floats(0.01, 12.0),  # τ_true [s] (some outside the 10 s window)
                st.one_of(st.floats(0.0, 30.0), st.just(math.inf)),  # τ_est
            ),
            max_size=8,
        ),
        min_size=1,
        max_size=12,
    ),
    restart_at=st.integers(0, 12),
)
def test_the_statistics_read_at_every_tick_equal_those_of_the_whole_lists(chunks, restart_at):
    """`to_dict` keeps float64 copies of the lists it takes order statistics of, extended as
    the run appends; its values are those of numpy over the whole lists, bit for bit (a new
    list, as a caller may assign, starts the copies again)."""
    metrics = Metrics(scenario="crowd", preset="default", seed=0, agents=None)
    for index, chunk in enumerate(chunks):
        if index == restart_at:
            metrics.pipeline_ms = list(metrics.pipeline_ms[:1])
            metrics.tau_pairs = list(metrics.tau_pairs[:2])
        for ms, true, est in chunk:
            metrics.pipeline_ms.append(ms)
            metrics.tau_pairs.append((true, est))
        got = metrics.to_dict()
        ms_all = np.asarray(metrics.pipeline_ms) if metrics.pipeline_ms else np.array([math.nan])
        errors = [abs(e - t) / t for t, e in metrics.tau_pairs if 0.0 < t <= 10.0]
        want = {
            "pipeline_ms_median": float(np.median(ms_all)),
            "pipeline_ms_p95": float(np.percentile(ms_all, 95)),
            "tau_rel_error_median": float(np.median(errors)) if errors else math.nan,
            "tau_rel_error_p90": (
                float(np.percentile(errors, 90, method="inverted_cdf")) if errors else math.nan
            ),
        }
        for key, value in want.items():
            assert got[key] == value or (math.isnan(got[key]) and math.isnan(value)), key
