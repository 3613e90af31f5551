"""Perturbed replays (`sim2d.Perturbation`, `check.perturbation_for`) and the metrics that
regression entries promise with (`tau_rel_error_p90`, `stopped_short`)."""

from __future__ import annotations

import dataclasses
import math
import types

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from isp_studio import sim2d
from isp_studio.check import (
    PERTURB_HEADING_RAD,
    PERTURB_POSITION_M,
    PERTURB_START_S,
    perturbation_for,
)
from isp_studio.isp.params import Params
from isp_studio.preset import RegressionEntry
from isp_studio.runtime import STOPPED_SPEED_MPS, Metrics, Session

PARAMS = Params()
#: Metrics that depend on the machine's load, not on the run.
TIMINGS = ("wall_time_s", "pipeline_ms_median", "pipeline_ms_p95")


def commands_and_metrics(session: Session, ticks: int) -> tuple[list, dict]:
    commands = []
    for _ in range(ticks):
        tick = session.tick()
        commands.append((tick.command.steer_rad, tick.command.accel))
    metrics = {k: v for k, v in session.metrics.to_dict().items() if k not in TIMINGS}
    return commands, metrics


# ----------------------------------------------------------------------------------------------
# The perturbation in the world


def test_the_ego_is_moved_and_turned_by_the_perturbation() -> None:
    p = sim2d.Perturbation(dx_m=6e-4, dy_m=-8e-4, dheading_rad=5e-4)
    world = sim2d.make_world("open_road", seed=0, params=PARAMS, perturbation=p)
    assert world.ego_xy == (6e-4, -8e-4)
    assert world.heading_rad == 5e-4
    assert math.hypot(*world.ego_xy) == pytest.approx(1e-3)
    assert world.snapshot().trail_xy.tolist() == [[6e-4, -8e-4]]
    assert world._ego_body.position == (6e-4, -8e-4)  # pymunk's body moved too


def test_agents_start_from_their_position_moved_back_by_speed_times_delay() -> None:
    native = sim2d.make_world("crossing", seed=2, params=PARAMS)
    delay_s = 1e-3
    late = sim2d.make_world(
        "crossing", seed=2, params=PARAMS, perturbation=sim2d.Perturbation(start_delay_s=delay_s)
    )
    assert late.agent_count == native.agent_count == sim2d.DEFAULT_CROSSING_AGENTS
    for a, b in zip(native._agents, late._agents, strict=True):
        (ax, ay), (bx, by) = a.body.position, b.body.position
        back_m = a.speed_mps * delay_s
        assert bx == pytest.approx(ax - back_m * math.cos(a.heading_rad), abs=1e-12)
        assert by == pytest.approx(ay - back_m * math.sin(a.heading_rad), abs=1e-12)
        assert 0.0 < math.hypot(bx - ax, by - ay) <= 5.0 * delay_s  # <= 5 mm at <= 5 m/s
    # Same scenario: the same scripted agents, events and draws.
    assert late._events == native._events
    assert late.rng.bit_generator.state == native.rng.bit_generator.state
    assert late.ego_xy == native.ego_xy == (0.0, 0.0)


def test_an_earlier_start_moves_agents_forward() -> None:
    native = sim2d.make_world("head_on", seed=1, params=PARAMS)
    early = sim2d.make_world(
        "head_on", seed=1, params=PARAMS, perturbation=sim2d.Perturbation(start_delay_s=-1e-3)
    )
    (car,), (moved,) = native._agents, early._agents
    # The car drives toward the ego (−x): an earlier start is closer to it.
    assert moved.body.position.x == pytest.approx(car.body.position.x - car.speed_mps * 1e-3)


@pytest.mark.parametrize(
    "bad",
    [
        sim2d.Perturbation(dx_m=math.nan),
        sim2d.Perturbation(dheading_rad=math.inf),
        sim2d.Perturbation(start_delay_s=-math.inf),
    ],
)
def test_a_non_finite_perturbation_is_refused(bad: sim2d.Perturbation) -> None:
    with pytest.raises(ValueError, match="perturbation must be finite"):
        sim2d.make_world("head_on", seed=0, params=PARAMS, perturbation=bad)


def test_a_perturbation_applies_only_before_the_first_step() -> None:
    world = sim2d.make_world("open_road", seed=0, params=PARAMS)
    world.step(0.0, 1.0)
    with pytest.raises(ValueError, match="before the first step"):
        world.apply_perturbation(sim2d.Perturbation(dx_m=1e-4))


@pytest.mark.parametrize("perturbation", [None, sim2d.Perturbation()])
def test_no_or_a_zero_perturbation_leaves_the_run_bit_identical(
    perturbation: sim2d.Perturbation | None,
) -> None:
    native = commands_and_metrics(Session(PARAMS, "crossing", 1, agents=3), 45)
    same = commands_and_metrics(
        Session(PARAMS, "crossing", 1, agents=3, perturbation=perturbation), 45
    )
    assert same == native


def test_a_perturbed_run_differs_from_the_native_one_by_little() -> None:
    p = sim2d.Perturbation(dx_m=-7e-4, dy_m=7e-4, dheading_rad=-PERTURB_HEADING_RAD)
    native = Session(PARAMS, "open_road", 0)
    perturbed = Session(PARAMS, "open_road", 0, perturbation=p)
    for _ in range(60):
        native.tick()
        perturbed.tick()
    (x0, y0), (x1, y1) = native.world.ego_xy, perturbed.world.ego_xy
    assert (x1, y1) != (x0, y0)
    # 2 s in: the ego has driven ~4 m and is still within a few millimetres of the native run.
    assert native.world.path_length_m > 3.0
    assert math.hypot(x1 - x0, y1 - y0) < 5e-3
    assert abs(perturbed.world.heading_rad - native.world.heading_rad) < 2e-3


# ----------------------------------------------------------------------------------------------
# The perturbations a check draws


def entry(scenario: str = "crossing", seed: int = 0, agents: int | None = None) -> RegressionEntry:
    return RegressionEntry(scenario, seed, agents, expect=types.MappingProxyType({}))


@given(
    scenario=st.sampled_from(sim2d.SCENARIOS),
    seed=st.integers(0, 2**32),
    agents=st.none() | st.integers(0, 1000),
    index=st.integers(1, 10**6),
)
def test_check_perturbations_are_negligible_and_reproducible(
    scenario: str, seed: int, agents: int | None, index: int
) -> None:
    p = perturbation_for(entry(scenario, seed, agents), index)
    assert p is not None
    assert math.hypot(p.dx_m, p.dy_m) <= PERTURB_POSITION_M
    assert abs(p.dheading_rad) <= PERTURB_HEADING_RAD == pytest.approx(math.radians(0.05))
    assert abs(p.start_delay_s) <= PERTURB_START_S == 1e-3
    assert perturbation_for(entry(scenario, seed, agents), index) == p


def test_replay_0_is_native_and_the_others_differ() -> None:
    assert perturbation_for(entry(), 0) is None
    drawn = [perturbation_for(entry(), k) for k in range(1, 6)]
    assert len(set(drawn)) == 5
    assert perturbation_for(entry(seed=1), 1) != drawn[0]
    assert perturbation_for(entry(agents=5), 1) != drawn[0]
    assert perturbation_for(entry("head_on"), 1) != drawn[0]
    # Spread over the allowed range, not stuck near zero.
    many = [perturbation_for(entry(), k) for k in range(1, 201)]
    assert max(math.hypot(p.dx_m, p.dy_m) for p in many) > 0.9 * PERTURB_POSITION_M
    assert max(abs(p.start_delay_s) for p in many) > 0.9 * PERTURB_START_S
    with pytest.raises(ValueError):
        perturbation_for(entry(), -1)


def test_perturbation_is_frozen_and_picklable() -> None:
    import pickle

    p = sim2d.Perturbation(1e-4, 2e-4, 3e-4, 4e-4)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.dx_m = 0.0  # type: ignore[misc]
    assert pickle.loads(pickle.dumps(p)) == p


# ----------------------------------------------------------------------------------------------
# The new metrics, hand-computed


def metrics(**fields) -> Metrics:
    return Metrics(scenario="x", preset="p", seed=0, agents=None, **fields)


def test_tau_rel_error_p90_is_one_of_the_errors_of_the_window() -> None:
    # τ_true 1 s, errors 0 %, 10 %, ..., 90 % (ten pairs), and two pairs outside the window.
    pairs = [(1.0, 1.0 + k / 10) for k in range(10)] + [(0.0, 5.0), (11.0, 1.0)]
    m = metrics(tau_pairs=pairs)
    assert m.tau_rel_errors() == pytest.approx([k / 10 for k in range(10)])
    assert m.tau_rel_error_p90() == pytest.approx(0.8)  # 9 of the 10 errors are <= 0.8
    assert m.tau_rel_error_median() == pytest.approx(0.45)
    assert m.to_dict()["tau_rel_error_p90"] == m.tau_rel_error_p90()


def test_tau_rel_error_p90_with_infinite_estimates_is_inf_not_nan() -> None:
    m = metrics(tau_pairs=[(2.0, math.inf)] * 3 + [(2.0, 2.0)])
    assert m.tau_rel_error_p90() == math.inf
    assert math.isnan(metrics().tau_rel_error_p90())


@pytest.mark.parametrize(
    ("fields", "expected"),
    [
        ({"frames": 10, "speed_mps": 0.0}, True),
        ({"frames": 10, "speed_mps": STOPPED_SPEED_MPS * 0.99}, True),
        ({"frames": 10, "speed_mps": STOPPED_SPEED_MPS}, False),  # still rolling
        ({"frames": 10, "speed_mps": 0.0, "collisions": 1}, False),
        ({"frames": 10, "speed_mps": 0.0, "reached_goal": True}, False),
        ({"frames": 0, "speed_mps": 0.0}, False),  # nothing ran yet
    ],
)
def test_stopped_short(fields: dict, expected: bool) -> None:
    m = metrics(**fields)
    assert m.stopped_short is expected
    assert m.to_dict()["stopped_short"] is expected


def test_stopped_short_follows_the_ego_in_a_run() -> None:
    session = Session(PARAMS, "open_road", 0)
    session.run(duration_s=1.0)
    assert session.world.speed_mps > STOPPED_SPEED_MPS
    assert session.metrics.speed_mps == session.world.speed_mps
    assert session.metrics.to_dict()["stopped_short"] is False
    assert np.isnan(session.metrics.to_dict()["tau_rel_error_p90"])  # nothing approached
