"""Tests of the 2-D world: vehicle, camera geometry, collisions, ground truth, scenarios."""

from __future__ import annotations

import dataclasses
import functools
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pymunk
import pymunk.batch
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from isp_studio import sim2d
from isp_studio.isp.camera import PinholeCamera
from isp_studio.isp.frame import Frame
from isp_studio.isp.params import CameraParams, Params
from isp_studio.sim import agents, truth
from isp_studio.sim import camera as sim_camera

REPO_ROOT = Path(__file__).resolve().parents[1]
PARAMS = Params()
VEHICLE = PARAMS.vehicle
CAMERA = PARAMS.camera


def _camera() -> PinholeCamera:
    return PinholeCamera.from_hfov(CAMERA.width_px, CAMERA.height_px, CAMERA.hfov_deg)


def _run(world: sim2d.World, steps: int, steer_rad: float = 0.0, accel: float = 0.0) -> None:
    for _ in range(steps):
        world.step(steer_rad, accel)


def _expected_rows(height_m: float, depth_m: float) -> np.ndarray:
    """Rows whose centres lie in [v_top, v_bot] for an object of `height_m` at `depth_m`."""
    cam = _camera()
    v_top = cam.cy_px - cam.fx_px * (height_m - CAMERA.mount_height_m) / depth_m
    v_bot = cam.cy_px + cam.fx_px * CAMERA.mount_height_m / depth_m
    centres = np.arange(cam.height_px) + 0.5
    return np.flatnonzero((centres >= v_top) & (centres <= v_bot))


# ----------------------------------------------------------------------------------------------
# Vehicle.


def test_straight_drive_at_constant_speed() -> None:
    world = sim2d.World.empty(PARAMS, 0, ego_speed_mps=4.0)
    _run(world, 90)
    assert world.ego_xy == pytest.approx((4.0 * 90 * sim2d.DT_S, 0.0), abs=1e-9)
    assert world.heading_rad == pytest.approx(0.0, abs=1e-12)
    assert world.speed_mps == pytest.approx(4.0)
    assert world.t_s == pytest.approx(3.0)
    assert world.path_length_m == pytest.approx(12.0)


def test_constant_steer_drives_a_circle_of_radius_v_over_omega() -> None:
    speed_mps, steer_rad = 3.0, 0.2
    yaw_rate = VEHICLE.steer_gain_per_s * steer_rad  # 0.5 rad/s, below the limit
    assert yaw_rate < VEHICLE.max_yaw_rate_radps
    world = sim2d.World.empty(PARAMS, 0, ego_speed_mps=speed_mps)
    steps = round(2 * math.pi / yaw_rate / sim2d.DT_S)
    _run(world, steps, steer_rad=steer_rad)
    trail = world.snapshot().trail_xy
    # Algebraic circle fit: x² + y² = a·x + b·y + c.
    a, b, c = np.linalg.lstsq(np.c_[trail, np.ones(len(trail))], (trail**2).sum(1), rcond=None)[0]
    centre = np.array([a / 2, b / 2])
    radius = math.sqrt(c + centre @ centre)
    assert radius == pytest.approx(speed_mps / yaw_rate, rel=1e-3)
    assert centre == pytest.approx([0.0, speed_mps / yaw_rate], abs=0.05)  # turning left
    assert world.yaw_rate_radps == pytest.approx(yaw_rate)


def test_yaw_rate_and_speed_limits_and_no_reverse() -> None:
    world = sim2d.World.empty(PARAMS, 0)
    world.step(10.0, 5.0)  # steer far beyond the limit, accel clipped to +1
    assert world.yaw_rate_radps == pytest.approx(VEHICLE.max_yaw_rate_radps)
    assert world.speed_mps == pytest.approx(VEHICLE.max_accel_mps2 * sim2d.DT_S)
    world.step(-10.0, 0.0)
    assert world.yaw_rate_radps == pytest.approx(-VEHICLE.max_yaw_rate_radps)

    _run(world, 30 * 20, accel=1.0)
    assert world.speed_mps == pytest.approx(VEHICLE.max_speed_mps)

    world.step(0.0, -0.5)
    expected = VEHICLE.max_speed_mps - 0.5 * VEHICLE.max_decel_mps2 * sim2d.DT_S
    assert world.speed_mps == pytest.approx(expected)

    _run(world, 60, accel=-1.0)
    assert world.speed_mps == 0.0
    parked_xy = world.ego_xy
    _run(world, 30, accel=-1.0)
    assert world.speed_mps == 0.0
    assert world.ego_xy == pytest.approx(parked_xy)


def test_set_params_swaps_the_vehicle_limits() -> None:
    world = sim2d.World.empty(PARAMS, 0, ego_speed_mps=5.0)
    world.set_params(PARAMS.replace("vehicle.max_speed_mps", 2.0))
    world.step(0.0, 0.0)
    assert world.speed_mps == 2.0


def test_non_finite_command_is_refused() -> None:
    world = sim2d.World.empty(PARAMS, 0)
    with pytest.raises(ValueError, match="finite"):
        world.step(math.nan, 0.0)
    with pytest.raises(ValueError, match="finite"):
        world.step(0.0, math.inf)


# ----------------------------------------------------------------------------------------------
# Camera.


def test_render_spans_are_the_exact_rows_the_painted_ones_sample() -> None:
    # Per visible column the span is [v_top, v_bot] of the object there, clipped to the image:
    # its painted rows are exactly those whose centre lies inside it, its length is the
    # object's exact image height, and columns without an object have NaN.
    world = sim2d.World.empty(PARAMS, 0)
    height_m = 2.5
    world.add_box((10.0, 0.5), (2.0, 2.0), height_m=height_m)
    labels, _, _, span = world.render_spans()
    cam = _camera()
    painted = np.flatnonzero((labels > 0).any(axis=0))
    assert painted.size > 10
    assert np.isnan(span[np.setdiff1d(np.arange(cam.width_px), painted)]).all()
    centres = np.arange(cam.height_px) + 0.5
    for col in painted:
        top, bottom = span[col]
        inside = (centres >= top) & (centres <= bottom)
        assert np.array_equal(labels[:, col] > 0, inside)
        assert bottom - top == pytest.approx(cam.fx_px * height_m / 9.0, rel=1e-9)
    frame = world.frame()
    assert frame.column_span_px is not None
    assert np.array_equal(frame.column_span_px, span, equal_nan=True)


def test_box_lands_on_predicted_columns_rows_and_depth() -> None:
    world = sim2d.World.empty(PARAMS, 0)
    # Front face at x = 9 m spanning y in [-0.5, 1.5]: the ego at the origin sees only that face,
    # so the depth along the optical axis is 9 m in every column that hits it.
    height_m = 2.5
    label = world.add_box((10.0, 0.5), (2.0, 2.0), height_m=height_m)
    labels, depth_m, _ = world.render()

    assert labels.dtype == np.uint16 and depth_m.dtype == np.float32
    assert labels.shape == depth_m.shape == (CAMERA.height_px, CAMERA.width_px)
    lateral_m = 9.0 * np.tan(_camera().bearings())
    cols = np.flatnonzero((lateral_m >= -0.5) & (lateral_m <= 1.5))
    rows = _expected_rows(height_m, 9.0)
    assert len(cols) > 10 and len(rows) > 10

    expected = np.zeros_like(labels)
    expected[np.ix_(rows, cols)] = label
    np.testing.assert_array_equal(labels, expected)
    assert depth_m[np.ix_(rows, cols)] == pytest.approx(9.0, rel=1e-6)
    assert np.isposinf(depth_m[labels == 0]).all()


def test_pole_lands_on_the_column_of_its_bearing() -> None:
    world = sim2d.World.empty(PARAMS, 0)
    bearing_rad, range_m, radius_m = math.radians(20.0), 10.0, 0.3
    label = world.add_pole(
        (range_m * math.cos(bearing_rad), range_m * math.sin(bearing_rad)),
        radius_m=radius_m,
        height_m=2.0,
    )
    labels, depth_m, _ = world.render()
    cam = _camera()
    col = round(float(cam.bearing_column(bearing_rad)))
    col_bearing = float(cam.column_bearing(col))
    # Exact ray-circle hit along that column's ray, projected on the optical axis.
    centre = range_m * np.array([math.cos(bearing_rad), math.sin(bearing_rad)])
    ray = np.array([math.cos(col_bearing), math.sin(col_bearing)])
    along = centre @ ray
    hit_m = along - math.sqrt(radius_m**2 - (centre @ centre - along**2))
    z_m = hit_m * math.cos(col_bearing)
    rows = _expected_rows(2.0, z_m)
    np.testing.assert_array_equal(np.flatnonzero(labels[:, col] == label), rows)
    assert depth_m[rows, col] == pytest.approx(z_m, rel=1e-6)
    # Columns to the right of the optical axis see nothing.
    assert not labels[:, cam.width_px // 2 :].any()


def test_only_the_nearest_object_per_column_is_drawn() -> None:
    world = sim2d.World.empty(PARAMS, 0)
    near = world.add_box((5.0, 0.0), (1.0, 1.0), height_m=0.5)
    far = world.add_wall((20.0, -30.0), (20.0, 30.0), height_m=5.0)
    labels, _, _ = world.render()
    centre_col = CAMERA.width_px // 2
    assert set(np.unique(labels[:, centre_col]).tolist()) == {0, near}
    assert far in set(np.unique(labels).tolist())


def test_true_tau_of_approaching_agent_is_depth_over_closing_speed() -> None:
    world = sim2d.World.empty(PARAMS, 0, ego_speed_mps=2.0)
    person = world.add_agent(
        (12.0, 0.0), kind="person", script="constant", speed_mps=1.5, heading_rad=math.pi
    )
    box = world.add_box((20.0, 6.0), (1.0, 1.0), height_m=1.5)
    frame = world.frame()
    assert isinstance(frame, Frame)
    z_person = float(frame.depth_m[frame.labels == person].min())
    z_box = float(frame.depth_m[frame.labels == box].min())
    assert z_person == pytest.approx(12.0 - sim2d.PERSON_RADIUS_M, rel=1e-3)
    assert frame.true_tau_s[person] == pytest.approx(z_person / (2.0 + 1.5), rel=1e-6)
    assert frame.true_tau_s[box] == pytest.approx(z_box / 2.0, rel=1e-6)


def test_true_tau_is_inf_when_receding() -> None:
    world = sim2d.World.empty(PARAMS, 0, ego_speed_mps=1.0)
    person = world.add_agent(
        (12.0, 0.0), kind="person", script="constant", speed_mps=3.0, heading_rad=0.0
    )
    _, _, tau = world.render()
    assert tau[person] == math.inf


def test_frame_guidance_and_camera_resize() -> None:
    world = sim2d.World.empty(PARAMS, 0, goal_xy=(0.0, 10.0), ego_speed_mps=1.0)
    frame = world.frame()
    assert frame.desired_bearing_rad == pytest.approx(math.pi / 2)
    expected_accel = min(1.0, VEHICLE.speed_gain_per_s * (VEHICLE.cruise_speed_mps - 1.0))
    assert frame.desired_accel == pytest.approx(expected_accel)
    assert frame.dt_s == sim2d.DT_S and frame.speed_mps == 1.0

    behind = sim2d.World.empty(PARAMS, 0, goal_xy=(-10.0, 0.0))
    assert behind.frame().desired_bearing_rad == pytest.approx(math.pi)

    small = PARAMS.replace("camera.width_px", 160).replace("camera.height_px", 96)
    world.set_params(small)
    assert world.frame().labels.shape == (96, 160)


@pytest.mark.parametrize(
    ("goal_xy", "factor"),
    [
        ((10.0, 0.0), 1.0),  # ahead: cos 0 = 1, 1 + 1 clipped to 1
        ((0.0, 10.0), 1.0),  # at 90°: 1 + cos 90° = 1
        ((-5.0, 5.0 * math.sqrt(3.0)), 0.5),  # at 120°: 1 + cos 120° = 0.5
        ((-10.0, 0.0), sim2d.AWAY_SPEED_FRAC),  # behind: 1 + cos 180° = 0 clipped to 0.25
    ],
)
def test_guidance_wants_less_speed_as_the_goal_comes_behind(goal_xy, factor) -> None:
    # Rule (World.guidance): v_wanted = cruise·clip(1 + cos θ_d, AWAY_SPEED_FRAC, 1), a_d =
    # clip(speed_gain·(v_wanted − v), −1, 1). Cruise 4 m/s, gain 1, at 1.5 m/s: a_d = 4·factor −
    # 1.5 = 1 (2.5 clipped), 1, 0.5 and −0.5. Without the factor every row would be 1.
    params = PARAMS.replace("vehicle.cruise_speed_mps", 4.0)
    world = sim2d.World.empty(params, 0, goal_xy=goal_xy, ego_speed_mps=1.5)
    _, accel = world.guidance()
    wanted = params.vehicle.cruise_speed_mps * factor
    assert accel == pytest.approx(min(max(VEHICLE.speed_gain_per_s * (wanted - 1.5), -1), 1))
    assert accel == pytest.approx({1.0: 1.0, 0.5: 0.5, sim2d.AWAY_SPEED_FRAC: -0.5}[factor])


# ----------------------------------------------------------------------------------------------
# Collisions and ground truth.


def test_driving_into_a_wall_counts_one_collision_per_contact() -> None:
    world = sim2d.World.empty(PARAMS, 0, ego_speed_mps=3.0)
    wall = world.add_wall((5.0, -5.0), (5.0, 5.0), thickness_m=0.2)
    _run(world, 120)  # reaches the wall after ~1.5 s, then keeps pushing
    assert world.collisions == 1
    assert world.collided_labels == {wall}
    # The wall holds the ego: its surface rests on the wall's surface, give or take the travel
    # of one sub-step (pymunk's contact may form just before the shapes touch).
    sub_step_m = 3.0 * sim2d.DT_S / sim2d.SUBSTEPS
    assert world.ego_xy[0] == pytest.approx(5.0 - 0.1 - VEHICLE.radius_m, abs=sub_step_m + 1e-3)
    assert world.clearance_m() == pytest.approx(0.0, abs=sub_step_m + 1e-3)
    assert world.true_ttc_s() <= sim2d.DT_S / sim2d.SUBSTEPS + 1e-6

    # Turn away, leave, come back: a second contact.
    _run(world, 63, steer_rad=1.0)  # ~pi at the yaw-rate limit
    _run(world, 30)
    assert world.collisions == 1
    _run(world, 63, steer_rad=1.0)
    _run(world, 60)
    assert world.collisions == 2


def test_true_ttc_and_clearance_of_a_static_wall() -> None:
    speed_mps = 3.0
    world = sim2d.World.empty(PARAMS, 0, ego_speed_mps=speed_mps)
    assert world.true_ttc_s() == math.inf
    assert world.clearance_m() == math.inf
    world.add_wall((10.0, -5.0), (10.0, 5.0), thickness_m=0.2)
    gap_m = 10.0 - 0.1 - VEHICLE.radius_m
    assert world.true_ttc_s() == pytest.approx(gap_m / speed_mps, rel=1e-9)
    assert world.clearance_m() == pytest.approx(gap_m, rel=1e-9)


def test_true_ttc_of_moving_agents_uses_relative_motion() -> None:
    world = sim2d.World.empty(PARAMS, 0, ego_speed_mps=3.0)
    world.add_agent((20.0, 0.0), kind="car", script="head_on", speed_mps=2.0)
    gap_m = 20.0 - sim2d.CAR_LENGTH_M / 2 - VEHICLE.radius_m
    assert world.true_ttc_s() == pytest.approx(gap_m / 5.0, rel=1e-6)

    world = sim2d.World.empty(PARAMS, 0, ego_speed_mps=1.0)
    world.add_agent(
        (10.0, 0.0), kind="person", script="constant", speed_mps=0.5, heading_rad=math.pi
    )
    gap_m = 10.0 - sim2d.PERSON_RADIUS_M - VEHICLE.radius_m
    assert world.true_ttc_s() == pytest.approx(gap_m / 1.5, rel=1e-9)

    world = sim2d.World.empty(PARAMS, 0, ego_speed_mps=1.0)
    world.add_agent((10.0, 0.0), kind="person", script="constant", speed_mps=2.0, heading_rad=0.0)
    assert world.true_ttc_s() == math.inf


def test_polite_agent_stops_for_the_ego_and_resumes() -> None:
    world = sim2d.World.empty(PARAMS, 0)
    world.add_agent((15.0, 0.0), kind="car", script="head_on", speed_mps=2.5)

    def car_x() -> float:
        return float(world.snapshot().box_centers_xy[0, 0])  # the only box

    _run(world, 300)  # the ego stands still in the car's path
    stopped_x = car_x()
    gap_m = stopped_x - sim2d.CAR_LENGTH_M / 2 - VEHICLE.radius_m
    assert world.collisions == 0
    assert sim2d.POLITE_MARGIN_M * 0.9 <= gap_m <= sim2d.POLITE_MARGIN_M + 1.0
    _run(world, 30)
    assert car_x() == pytest.approx(stopped_x)  # still stopped

    # The ego turns left on the spot and drives out of the corridor: the car goes on.
    _run(world, 32, steer_rad=1.0)
    _run(world, 150, accel=1.0)
    x_before = car_x()
    _run(world, 30)
    assert x_before - car_x() == pytest.approx(2.5, rel=0.05)
    assert world.collisions == 0


class _Turns:
    """A generator stand-in for `run_events`: the wander turns given, a fixed delay."""

    def __init__(self, *turns_rad: float) -> None:
        self.turns = list(turns_rad)

    def normal(self, loc: float, scale: float) -> float:
        return self.turns.pop(0)

    def exponential(self, scale: float) -> float:
        return 1.0


def _walker(y_m: float, *, speed_mps: float = 1.0) -> agents.Agent:
    """A started wanderer at (0, y_m) heading +x; a person's radius."""
    body = pymunk.Body(1.0, math.inf)
    body.position = (0.0, y_m)
    walker = agents.Agent(
        index=0,
        label=1,
        kind="person",
        script="wander",
        body=body,
        shape=pymunk.Circle(body, sim2d.PERSON_RADIUS_M),
        speed_mps=speed_mps,
        heading_rad=0.0,
        half_length_m=sim2d.PERSON_RADIUS_M,
        half_width_m=sim2d.PERSON_RADIUS_M,
    )
    walker.started = True
    return walker


@pytest.mark.parametrize(
    ("y_m", "turn_rad", "turns"),
    [
        # 1.2 m beside the ego (at the origin, radius 0.5), a right turn of 90° faces it with a
        # gap of 1.2 - 0.35 - 0.5 = 0.35 m, inside the corridor (stopping 0.25 m + 1 m): refused.
        (1.2, -math.pi / 2, False),
        (1.2, math.pi / 2, True),  # away from the ego
        (1.2, -0.2, True),  # still past it: the ego is 1.2 m to the side of the new line
        # 3 m beside it: the gap (2.15 m) is beyond the corridor (1.25 m).
        (3.0, -math.pi / 2, True),
    ],
)
def test_a_wanderer_does_not_turn_into_the_ego_beside_it(
    y_m: float, turn_rad: float, turns: bool
) -> None:
    walker = _walker(y_m)
    events = [(5, 0)]
    agents.run_events(
        [walker],
        events,
        {},
        step_count=5,
        rng=_Turns(turn_rad),  # type: ignore[arg-type]
        ego_xy=(0.0, 0.0),
        ego_radius_m=VEHICLE.radius_m,
    )
    assert walker.heading_rad == (turn_rad if turns else 0.0)
    vx, vy = walker.body.velocity
    assert (vx, vy) == pytest.approx((math.cos(walker.heading_rad), math.sin(walker.heading_rad)))
    assert events == [(5 + round(1.0 / sim2d.DT_S), 0)]  # the next turn is scheduled either way


def test_the_corridor_is_ahead_within_its_length_and_half_width() -> None:
    walker = _walker(0.0)
    half_width_m = sim2d.PERSON_RADIUS_M + VEHICLE.radius_m + agents.POLITE_LATERAL_MARGIN_M

    def inside(x_m: float, y_m: float, length_m: float = 1.0) -> bool:
        return agents.ego_in_corridor(
            walker, 0.0, ego_xy=(x_m, y_m), ego_radius_m=VEHICLE.radius_m, length_m=length_m
        )

    front_m = sim2d.PERSON_RADIUS_M + VEHICLE.radius_m  # the ego's centre when touching
    assert inside(front_m + 1.0 - 1e-9, 0.0)
    assert not inside(front_m + 1.0 + 1e-9, 0.0)
    assert inside(front_m + 0.5, half_width_m - 1e-9)
    assert not inside(front_m + 0.5, -half_width_m - 1e-9)
    assert not inside(-front_m, 0.0)  # behind
    assert inside(front_m + 2.5, 0.0, length_m=3.0)


@pytest.mark.parametrize(
    ("ego_y_m", "ego_vy_mps", "enters"),
    [
        # A walker at 2 m/s stops in 1 s; its corridor is 1.1 m to each side of its line. The
        # ego, 1 m ahead of the walker's front, 3 m to its right, moving at 2.5 m/s toward its
        # line, is at y = -3, -2.375, -1.75, -1.125, -0.5 at 0, 1/4, ..., 1 s: inside at 1 s.
        (-3.0, 2.5, True),
        (-3.0, 0.0, False),  # standing: never inside
        (-3.0, -2.5, False),  # moving away
        (-4.0, 2.5, False),  # at 1 s still 1.5 m to the side
        (-0.5, 0.0, True),  # inside now
    ],
)
def test_a_walker_looks_ahead_over_its_stopping_time(
    ego_y_m: float, ego_vy_mps: float, enters: bool
) -> None:
    walker = _walker(0.0, speed_mps=2.0)
    assert agents.stopping_time_s(walker) == 1.0
    assert sim2d.PERSON_RADIUS_M + VEHICLE.radius_m + agents.POLITE_LATERAL_MARGIN_M == (
        pytest.approx(1.1)
    )
    front_m = sim2d.PERSON_RADIUS_M + VEHICLE.radius_m

    def check(vy: float) -> bool:
        return agents.ego_enters_corridor(
            walker,
            ego_xy=(front_m + 1.0, ego_y_m),
            ego_velocity=(0.0, vy),
            ego_radius_m=VEHICLE.radius_m,
            length_m=2.0,
        )

    assert check(ego_vy_mps) == enters


def test_a_walker_brakes_for_an_ego_about_to_cross_its_path() -> None:
    # yield_to_ego with the ego's velocity: the case of the first row above brakes the walker
    # (its speed falls by AGENT_DECEL_MPS2·dt and it is yielding); without the velocity it
    # walks on.
    for velocity, yields in [((0.0, 2.5), True), ((0.0, 0.0), False)]:
        walker = _walker(0.0, speed_mps=2.0)
        agents.set_velocity(walker, 2.0)
        yielding: dict[int, float] = {}
        front_m = sim2d.PERSON_RADIUS_M + VEHICLE.radius_m
        agents.yield_to_ego(
            [walker],
            [0],
            yielding,
            ego_xy=(front_m + 1.0, -3.0),
            ego_radius_m=VEHICLE.radius_m,
            ego_velocity=velocity,
        )
        if yields:
            assert yielding == {0: pytest.approx(2.0 - agents.AGENT_DECEL_MPS2 * sim2d.DT_S)}
            assert walker.body.velocity.x == pytest.approx(yielding[0])
        else:
            assert yielding == {}
            assert walker.body.velocity.x == pytest.approx(2.0)


def test_keep_pace_slows_an_agent_to_its_pace_and_keeps_its_direction() -> None:
    walker = _walker(0.0, speed_mps=1.0)
    walker.body.velocity = (3.0, 4.0)  # 5 m/s, as a bounce could leave it
    agents.keep_pace([walker], {})
    assert tuple(walker.body.velocity) == pytest.approx((0.6, 0.8))  # 1 m/s along (3, 4)/5
    walker.body.velocity = (-3.0, 4.0)
    agents.keep_pace([walker], {0: 0.5})  # yielding: its pace is its braking speed
    assert tuple(walker.body.velocity) == pytest.approx((-0.3, 0.4))
    walker.body.velocity = (0.0, -0.4)  # slowed by a contact: left as it is
    agents.keep_pace([walker], {})
    assert tuple(walker.body.velocity) == (0.0, -0.4)
    walker.body.velocity = (0.3, 0.4)
    agents.keep_pace([walker], {0: 0.0})  # standing for the ego: a push does not move it on
    assert tuple(walker.body.velocity) == (0.0, 0.0)
    walker.script = "lead"  # a lead's speed is its profile's
    walker.body.velocity = (3.0, 4.0)
    agents.keep_pace([walker], {})
    assert tuple(walker.body.velocity) == (3.0, 4.0)


def test_a_walker_run_into_turns_but_keeps_its_own_pace() -> None:
    # Head on, 20 m beside the standing ego (no one yields): a bounce between equal masses would
    # swap the speeds and send the slow walker back at the fast one's 1.4 m/s.
    world = sim2d.World.empty(PARAMS, 0)
    world.add_agent((10.0, 20.0), kind="person", script="constant", speed_mps=1.4, heading_rad=0.0)
    world.add_agent(
        (12.0, 20.0), kind="person", script="constant", speed_mps=0.6, heading_rad=math.pi
    )
    fast, slow = world._agents
    _run(world, 30)  # they meet after (2 - 2·0.35 m) / 2 m/s = 0.65 s
    assert fast.body.velocity.x < 0.0 and slow.body.velocity.x > 0.0  # both turned back
    assert abs(slow.body.velocity) == pytest.approx(0.6)
    assert abs(fast.body.velocity) <= 1.4 + 1e-9
    assert world.collisions == 0


# ----------------------------------------------------------------------------------------------
# Goal and time limit.


def test_goal_reached_and_time_limit() -> None:
    world = sim2d.World.empty(PARAMS, 0, goal_xy=(5.0, 0.0), ego_speed_mps=4.0)
    _run(world, 20)  # 2.67 m: not yet within 2 m of the goal
    assert not world.reached_goal and not world.done
    _run(world, 10)
    assert world.reached_goal and world.done
    assert world.frame().desired_accel < 0.0  # wants to stop at the goal

    timed = sim2d.World.empty(PARAMS, 0, time_limit_s=1.0)
    _run(timed, 29)
    assert not timed.done
    timed.step(0.0, 0.0)
    assert timed.done and not timed.reached_goal


# ----------------------------------------------------------------------------------------------
# Scenarios.


def _assert_snapshots_equal(a: sim2d.WorldSnapshot, b: sim2d.WorldSnapshot) -> None:
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray):
            assert va.dtype == vb.dtype and np.array_equal(va, vb), f.name
        else:
            assert va == vb, f.name


@pytest.mark.parametrize("scenario", sim2d.SCENARIOS)
def test_every_scenario_builds_and_runs(scenario: str) -> None:
    world = sim2d.make_world(scenario, seed=0, params=PARAMS)
    assert world.scenario == scenario
    assert math.isfinite(world.time_limit_s) and world.time_limit_s > 0
    assert world.goal_radius_m == sim2d.GOAL_RADIUS_M
    assert world.distance_to_goal_m() > world.goal_radius_m
    assert scenario == "crowd" or len(world.objects) <= 50
    _run(world, 10, accel=1.0)
    frame = world.frame()
    assert frame.labels.shape == (CAMERA.height_px, CAMERA.width_px)
    snap = world.snapshot()
    labels = np.concatenate([snap.box_labels, snap.wall_labels, snap.circle_labels])
    assert sorted(labels.tolist()) == sorted(world.objects)
    assert set(np.unique(frame.labels).tolist()) <= {0, *world.objects}
    assert not snap.trail_xy.flags.writeable


def test_scenario_layouts() -> None:
    assert sim2d.make_world("open_road", seed=0, params=PARAMS).objects == {}
    head_on = sim2d.make_world("head_on", seed=0, params=PARAMS).snapshot()
    assert head_on.box_is_agent.tolist() == [True]
    assert 40.0 <= head_on.box_centers_xy[0, 0] <= 50.0
    crossing = sim2d.make_world("crossing", seed=0, params=PARAMS)
    assert 4 <= crossing.agent_count <= 6
    assert {o.kind for o in crossing.objects.values()} == {"person", "car"}
    assert sim2d.make_world("crossing", seed=0, params=PARAMS, agents=8).agent_count == 8
    slalom = sim2d.make_world("slalom", seed=0, params=PARAMS).snapshot()
    assert len(slalom.box_labels) >= 1 and len(slalom.circle_labels) >= 1
    assert (slalom.circle_heights_m == 2.0).all()
    trap = sim2d.make_world("cul_de_sac", seed=0, params=PARAMS)
    back_x = trap.snapshot().wall_endpoints_xy[:, :, 0].max()
    assert trap.goal_xy[0] - trap.goal_radius_m > back_x  # the goal is behind the back wall


def _lead(world: sim2d.World):
    """The follow scenario's one agent (its `_Agent`)."""
    (agent,) = world._agents
    return agent


def test_follow_has_a_slower_lead_car_ahead_on_the_ego_line() -> None:
    for seed in (0, 1):
        world = sim2d.make_world("follow", seed=seed, params=PARAMS)
        (info,) = world.objects.values()
        assert (info.kind, info.script) == ("car", "lead")
        snap = world.snapshot()
        x_m, y_m = snap.box_centers_xy[0]
        assert 12.0 <= x_m <= 16.0 and y_m == 0.0 and snap.box_angles_rad[0] == 0.0
        assert world.goal_xy[1] == 0.0 and world.goal_xy[0] > x_m + 50.0
        assert 0.0 < _lead(world).speed_mps < VEHICLE.cruise_speed_mps


def test_follow_lead_brakes_stands_and_drives_away() -> None:
    world = sim2d.make_world("follow", seed=0, params=PARAMS)
    lead = _lead(world)
    profile, cruise_mps = lead.profile, lead.speed_mps
    stop_at_s = profile.brake_at_s + cruise_mps / profile.brake_mps2
    go_at_s = stop_at_s + profile.stand_s
    top_at_s = go_at_s + profile.top_speed_mps / profile.accel_mps2

    def speed_at(t_s: float) -> float:
        """The lead's speed after stepping (the ego standing still) up to `t_s`."""
        while world.t_s < t_s:
            world.step(0.0, -1.0)
        vx, vy = lead.body.velocity
        assert vy == 0.0
        return vx

    assert speed_at(profile.brake_at_s - 0.5) == cruise_mps < VEHICLE.cruise_speed_mps
    mid_brake_s = (profile.brake_at_s + stop_at_s) / 2
    assert speed_at(mid_brake_s) == pytest.approx(cruise_mps / 2, abs=profile.brake_mps2 * 0.05)
    assert speed_at((stop_at_s + go_at_s) / 2) == 0.0
    assert speed_at(top_at_s + 1.0) == profile.top_speed_mps > VEHICLE.cruise_speed_mps
    assert not world._events  # nothing left to schedule at the top speed
    assert world.collisions == 0


def test_follow_lead_profile_is_seeded() -> None:
    def speeds(seed: int) -> list[float]:
        world = sim2d.make_world("follow", seed=seed, params=PARAMS)
        trace = []
        for _ in range(round(11.0 / sim2d.DT_S)):
            world.step(0.0, -1.0)
            trace.append(_lead(world).body.velocity.x)
        return trace

    def brake_step(trace: list[float]) -> int:
        return next(i for i, v in enumerate(trace) if v < trace[0])

    assert speeds(3) == speeds(3)
    assert len({brake_step(speeds(seed)) for seed in (0, 1, 2)}) == 3


def test_lead_never_yields_to_the_ego() -> None:
    world = sim2d.World.empty(PARAMS, 0)
    profile = sim2d.LeadProfile(
        brake_at_s=100.0, brake_mps2=4.0, stand_s=1.0, accel_mps2=1.5, top_speed_mps=7.0
    )
    # The ego stands 2 m ahead of the lead's nose: a polite car would brake. A polite car far
    # away (driving away) widens the world's yielding search to cover the lead.
    world.add_agent(
        (-4.5, 0.0), kind="car", script="lead", speed_mps=2.0, heading_rad=0.0, profile=profile
    )
    world.add_agent(
        (0.0, 40.0), kind="car", script="constant", speed_mps=4.0, heading_rad=math.pi / 2
    )
    _run(world, 20)  # the nose comes to 0.67 m from the ego
    assert world.collisions == 0
    assert world._agents[0].body.velocity.x == 2.0
    assert not world._yielding


def test_lead_profile_is_required_for_lead_only() -> None:
    world = sim2d.World.empty(PARAMS, 0)
    profile = sim2d.LeadProfile(
        brake_at_s=1.0, brake_mps2=4.0, stand_s=1.0, accel_mps2=1.5, top_speed_mps=7.0
    )
    with pytest.raises(ValueError, match="profile"):
        world.add_agent((5.0, 0.0), kind="car", script="lead", speed_mps=2.0, heading_rad=0.0)
    with pytest.raises(ValueError, match="profile"):
        world.add_agent(
            (5.0, 0.0),
            kind="car",
            script="constant",
            speed_mps=2.0,
            heading_rad=0.0,
            profile=profile,
        )
    with pytest.raises(ValueError, match="brake_mps2"):
        dataclasses.replace(profile, brake_mps2=0.0)


def test_follow_ground_truth_sees_the_lead() -> None:
    world = sim2d.make_world("follow", seed=0, params=PARAMS)
    lead = _lead(world)
    (label,) = world.objects
    assert world.true_ttc_s() == math.inf  # the ego stands still
    _run(world, 60, accel=1.0)  # 2 s at max_accel_mps2: 4 m/s, faster than the lead
    closing_mps = world.speed_mps - lead.body.velocity.x
    assert closing_mps > 0.0
    gap_m = lead.body.position.x - sim2d.CAR_LENGTH_M / 2 - world.ego_xy[0] - VEHICLE.radius_m
    assert world.true_ttc_s() == pytest.approx(gap_m / closing_mps, rel=1e-6)
    depth_m = gap_m + VEHICLE.radius_m  # the camera sits at the ego's centre
    assert world.frame().true_tau_s[label] == pytest.approx(depth_m / closing_mps, rel=1e-6)
    assert world.clearance_m() == pytest.approx(gap_m, rel=1e-6)


def test_crowd_spawns_clear_of_start_goal_and_each_other() -> None:
    world = sim2d.make_world("crowd", seed=3, params=PARAMS, agents=200)
    snap = world.snapshot()
    people = snap.circle_centers_xy[snap.circle_is_agent]
    assert len(people) == 200 and (snap.circle_heights_m == sim2d.PERSON_HEIGHT_M).all()
    r = sim2d.PERSON_RADIUS_M
    for point in ((0.0, 0.0), world.goal_xy):
        assert (np.hypot(*(people - point).T) - r >= sim2d.CROWD_SPAWN_CLEARANCE_M).all()
    pairwise = np.hypot(*(people[:, None, :] - people[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(pairwise, np.inf)
    assert pairwise.min() > 2 * r
    walls = snap.wall_endpoints_xy.reshape(-1, 2)
    assert (people > walls.min(0) + r).all() and (people < walls.max(0) - r).all()
    assert world.time_limit_s == pytest.approx(
        2 * world.distance_to_goal_m() / sim2d.NOMINAL_CRUISE_MPS + 20.0
    )


def test_crowd_of_1000_builds_and_steps() -> None:
    world = sim2d.make_world("crowd", seed=0, params=PARAMS, agents=1000)
    assert world.agent_count == 1000
    _run(world, 30, accel=1.0)
    frame = world.frame()
    assert frame.labels.any()
    assert math.isfinite(world.clearance_m())


def test_same_seed_same_run_bit_for_bit() -> None:
    commands = np.random.default_rng(0).uniform(-1.0, 1.0, size=(120, 2)).tolist()

    def run(seed: int) -> tuple[sim2d.WorldSnapshot, Frame]:
        world = sim2d.make_world("crowd", seed=seed, params=PARAMS, agents=60)
        for steer_rad, accel in commands:
            world.step(steer_rad, accel)
        return world.snapshot(), world.frame()

    (snap_a, frame_a), (snap_b, frame_b) = run(11), run(11)
    _assert_snapshots_equal(snap_a, snap_b)
    np.testing.assert_array_equal(frame_a.labels, frame_b.labels)
    np.testing.assert_array_equal(frame_a.depth_m, frame_b.depth_m)
    assert frame_a.true_tau_s == frame_b.true_tau_s
    snap_c, _ = run(12)
    assert not np.array_equal(snap_a.circle_centers_xy, snap_c.circle_centers_xy)


def test_unknown_scenario_lists_the_valid_names() -> None:
    with pytest.raises(sim2d.UnknownScenarioError) as info:
        sim2d.make_world("moon_base", seed=0, params=PARAMS)
    assert isinstance(info.value, ValueError)
    for name in sim2d.SCENARIOS:
        assert name in str(info.value)


@pytest.mark.parametrize("agents", [-1, sim2d.MAX_AGENTS + 1, 2.5, True])
def test_agents_out_of_range_are_refused(agents: object) -> None:
    with pytest.raises(ValueError, match="agents"):
        sim2d.make_world("crowd", seed=0, params=PARAMS, agents=agents)  # type: ignore[arg-type]


def test_crowd_accepts_zero_agents() -> None:
    assert sim2d.make_world("crowd", seed=0, params=PARAMS, agents=0).agent_count == 0


def test_trail_is_bounded() -> None:
    world = sim2d.World.empty(PARAMS, 0, ego_speed_mps=1.0)
    _run(world, sim2d.TRAIL_MAX_POINTS + 50)
    trail = world.snapshot().trail_xy
    assert trail.shape == (sim2d.TRAIL_MAX_POINTS, 2)
    assert trail[-1] == pytest.approx(world.ego_xy)


# ----------------------------------------------------------------------------------------------
# The vectorised ray caster and `true_ttc_s` against the pymunk code they replaced.

#: Cameras compared: the two benchmark sizes and the widest field of view the studio allows.
REFERENCE_CAMERAS = {
    "320x240": dataclasses.replace(CAMERA, width_px=320, height_px=240),
    "640x480": dataclasses.replace(CAMERA, width_px=640, height_px=480),
    "320x240-170deg": dataclasses.replace(CAMERA, width_px=320, height_px=240, hfov_deg=170.0),
}
#: A column may differ from pymunk's only at a tie; at most this fraction of all columns.
MAX_TIE_FRACTION = 1e-3


def _pymunk_ray(world: sim2d.World, angle_rad: float, length_m: float) -> tuple[int, float]:
    """(label, alpha) of pymunk's first hit along one ray from the ego centre; (0, inf) if none."""
    ex, ey = world.ego_xy
    end = (ex + length_m * math.cos(angle_rad), ey + length_m * math.sin(angle_rad))
    hit = world._space.segment_query_first((ex, ey), end, 0.0, world._camera_filter)
    if hit is None:
        return 0, math.inf
    return world._label_of_shape[hit.shape], hit.alpha


def _pymunk_columns(world: sim2d.World, rig: sim_camera.CameraRig) -> tuple[np.ndarray, np.ndarray]:
    """The renderer's former ray loop: one `segment_query_first` per column (the reference)."""
    ex, ey = world.ego_xy
    angles = world._angle_rad + rig.bearings_rad
    ends_x = (ex + rig.ray_length_m * np.cos(angles)).tolist()
    ends_y = (ey + rig.ray_length_m * np.sin(angles)).tolist()
    column_labels = [0] * len(ends_x)
    column_alpha = [math.inf] * len(ends_x)
    query = world._space.segment_query_first
    for col in range(len(ends_x)):
        hit = query((ex, ey), (ends_x[col], ends_y[col]), 0.0, world._camera_filter)
        if hit is not None:
            column_labels[col] = world._label_of_shape[hit.shape]
            column_alpha[col] = hit.alpha
    return np.asarray(column_labels, dtype=np.uint16), np.asarray(column_alpha)


def _is_tie(
    world: sim2d.World, rig: sim_camera.CameraRig, col: int, label: int, alpha: float
) -> bool:
    """Whether (label, alpha) is pymunk's answer for column `col` at a tie: another shape at the
    same distance, or the answer for the ray turned by a hair (a ray grazing an outline)."""
    ref_label, ref_alpha = _pymunk_ray(
        world, world._angle_rad + rig.bearings_rad[col], rig.ray_length_m[col]
    )
    if label != ref_label and alpha == pytest.approx(ref_alpha, rel=1e-9, abs=1e-12):
        return True
    for turn_rad in (-1e-7, 1e-7):
        near_label, near_alpha = _pymunk_ray(
            world, world._angle_rad + rig.bearings_rad[col] + turn_rad, rig.ray_length_m[col]
        )
        if near_label == label and (
            near_alpha == alpha or near_alpha == pytest.approx(alpha, rel=1e-4)
        ):
            return True
    return False


def _paint_like_before(
    world: sim2d.World, camera: CameraParams, labels_col: np.ndarray, alpha_col: np.ndarray
) -> tuple[np.ndarray, np.ndarray, dict[int, float]]:
    """The renderer's former painting of per-column hits: row centres compared as floats."""
    cam = PinholeCamera.from_hfov(camera.width_px, camera.height_px, camera.hfov_deg)
    heights = np.zeros(max(world.objects, default=0) + 1)
    for label, info in world.objects.items():
        heights[label] = info.height_m
    hit = labels_col > 0
    depth_col = np.maximum(alpha_col * camera.max_range_m, sim2d.MIN_DEPTH_M)
    mount_m = camera.mount_height_m
    v_top = np.where(
        hit, cam.cy_px - cam.fx_px * (heights[labels_col] - mount_m) / depth_col, np.inf
    )
    v_bot = np.where(hit, cam.cy_px + cam.fx_px * mount_m / depth_col, -np.inf)
    centres = (np.arange(cam.height_px) + 0.5)[:, None]
    covered = (centres >= v_top) & (centres <= v_bot)
    labels = np.where(covered, labels_col, 0).astype(np.uint16)
    depth_m = np.where(covered, depth_col.astype(np.float32), np.float32(np.inf))
    first_row, last_row = np.ceil(v_top - 0.5), np.floor(v_bot - 0.5)
    visible = hit & (np.maximum(first_row, 0) <= np.minimum(last_row, cam.height_px - 1))
    return labels, depth_m, world._true_tau(labels_col[visible], depth_col[visible])


def _assert_render_matches_pymunk(world: sim2d.World, camera: CameraParams) -> tuple[int, int]:
    """Compare `render(camera)` with the pymunk ray loop and the former painting.

    Returns:
        (columns compared, columns that differ at a tie). Every other column must have the same
        label and an alpha within 1e-6 relative, and the images must agree there.
    """
    rig = world._camera_rig(camera)
    labels_col, alpha_col = world._cast_columns(rig)
    ref_labels_col, ref_alpha_col = _pymunk_columns(world, rig)
    labels, depth_m, tau = world.render(camera)
    ref_labels, ref_depth_m, ref_tau = _paint_like_before(
        world, camera, ref_labels_col, ref_alpha_col
    )
    assert labels.dtype == np.uint16 and depth_m.dtype == np.float32

    same = (labels_col == ref_labels_col) & (
        (alpha_col == ref_alpha_col) | np.isclose(alpha_col, ref_alpha_col, rtol=1e-6, atol=0.0)
    )
    ties = np.flatnonzero(~same)
    for col in ties.tolist():
        assert _is_tie(world, rig, col, int(labels_col[col]), float(alpha_col[col])), (
            f"column {col}: {labels_col[col]} at alpha {alpha_col[col]!r}, pymunk "
            f"{ref_labels_col[col]} at {ref_alpha_col[col]!r}"
        )
    np.testing.assert_array_equal(labels[:, same], ref_labels[:, same])
    np.testing.assert_allclose(depth_m[:, same], ref_depth_m[:, same], rtol=1e-6)
    if ties.size == 0:
        assert tau.keys() == ref_tau.keys()
        for label, tau_s in tau.items():
            assert tau_s == pytest.approx(ref_tau[label], rel=1e-6)
    return labels_col.size, ties.size


def _pymunk_true_ttc_s(world: sim2d.World) -> float:
    """`World.true_ttc_s` as it was before its agents were read in one batch (the reference)."""
    ex, ey = world.ego_xy
    r_e = world.ego_radius_m
    fx, fy = math.cos(world._angle_rad), math.sin(world._angle_rad)
    vx, vy = world.speed_mps * fx, world.speed_mps * fy
    horizon_s = sim2d.TTC_HORIZON_S
    best_s = math.inf
    if world.speed_mps > 0.0:
        end = (ex + vx * horizon_s, ey + vy * horizon_s)
        hit = world._space.segment_query_first((ex, ey), end, r_e, world._static_filter)
        if hit is not None:
            best_s = hit.alpha * horizon_s
    if not world._agents:
        return best_s
    margin_m = (
        sim2d.AGENT_SPEED_BOUND_FACTOR * world._max_agent_speed_mps * horizon_s
        + world._max_agent_extent_m
        + r_e
    )
    bb = pymunk.BB(
        min(ex, ex + vx * horizon_s) - margin_m,
        min(ey, ey + vy * horizon_s) - margin_m,
        max(ex, ex + vx * horizon_s) + margin_m,
        max(ey, ey + vy * horizon_s) + margin_m,
    )
    people_xy: list[tuple[float, float]] = []
    people_vel: list[tuple[float, float]] = []
    for shape in world._space.bb_query(bb, world._agent_filter):
        agent = world._agent_of_shape[shape]
        avx, avy = agent.body.velocity
        if agent.kind == "person":
            people_xy.append(tuple(agent.body.position))
            people_vel.append((avx, avy))
            continue
        rel_end = (ex + (vx - avx) * horizon_s, ey + (vy - avy) * horizon_s)
        hit = shape.segment_query((ex, ey), rel_end, r_e)
        if hit is not None:
            best_s = min(best_s, hit.alpha * horizon_s)
    if people_xy:
        rel_xy = np.asarray(people_xy) - (ex, ey)
        rel_vel = np.asarray(people_vel) - (vx, vy)
        t_s = truth.circle_contact_time_s(
            rel_xy, rel_vel, np.full(len(people_xy), sim2d.PERSON_RADIUS_M + r_e)
        )
        t_min = float(t_s.min())
        if t_min <= horizon_s:
            best_s = min(best_s, t_min)
    return best_s


def _place_ego(world: sim2d.World, x_m: float, y_m: float, heading_rad: float) -> None:
    """Move the ego's pose as the camera and `true_ttc_s` read it (the pymunk body stays)."""
    world._x_m, world._y_m, world._angle_rad = x_m, y_m, heading_rad


@pytest.mark.parametrize("camera_name", sorted(REFERENCE_CAMERAS))
@pytest.mark.parametrize("scenario", sim2d.SCENARIOS)
def test_render_matches_the_pymunk_ray_loop(scenario: str, camera_name: str) -> None:
    camera = REFERENCE_CAMERAS[camera_name]
    columns = ties = 0
    for seed in (0, 1, 2):
        world = sim2d.make_world(scenario, seed=seed, params=PARAMS)
        rng = np.random.default_rng(seed)
        for step in range(120):
            # Random commands: the ego wanders (into obstacles too) and the agents move.
            world.step(float(rng.uniform(-0.6, 0.6)), float(rng.uniform(-0.3, 1.0)))
            if step % 12 == 0:
                compared, tied = _assert_render_matches_pymunk(world, camera)
                columns, ties = columns + compared, ties + tied
    assert ties <= MAX_TIE_FRACTION * columns


def test_render_matches_the_pymunk_ray_loop_among_1000_agents() -> None:
    world = sim2d.make_world("crowd", seed=0, params=PARAMS, agents=1000)
    rng = np.random.default_rng(0)
    columns = ties = 0
    for step in range(90):
        world.step(float(rng.uniform(-0.4, 0.4)), 1.0)
        if step % 15 == 0:
            for camera in REFERENCE_CAMERAS.values():
                compared, tied = _assert_render_matches_pymunk(world, camera)
                columns, ties = columns + compared, ties + tied
    # Far more agents than the camera can see: the culled ones must not matter.
    assert ties <= MAX_TIE_FRACTION * columns


def test_pair_blocks_hold_every_pair_once_and_stay_bounded() -> None:
    start, stop = np.array([0, 5, 3, 0]), np.array([4, 5, 10, 2])
    pairs = [
        pair for block in sim_camera.pair_blocks(start, stop) for pair in zip(*block, strict=True)
    ]
    assert [(int(k), int(c)) for k, c in pairs] == [
        (k, c) for k in range(4) for c in range(start[k], stop[k])
    ]
    start, stop = np.zeros(600, dtype=np.intp), np.full(600, 640)
    blocks = list(sim_camera.pair_blocks(start, stop))
    assert len(blocks) > 1 and all(len(shape) <= sim_camera.MAX_RAY_PAIRS for shape, _ in blocks)
    shape = np.concatenate([shape for shape, _ in blocks])
    column = np.concatenate([column for _, column in blocks])
    np.testing.assert_array_equal(shape, np.repeat(np.arange(600), 640))
    np.testing.assert_array_equal(column, np.tile(np.arange(640), 600))


def test_render_matches_pymunk_when_the_pairs_fill_several_blocks() -> None:
    # 300 walls across the whole view within range: 300 x 640 (wall, column) pairs.
    world = sim2d.World.empty(PARAMS, 0)
    for x_m in np.linspace(5.0, 59.0, 300).tolist():
        world.add_wall((x_m, -500.0), (x_m, 500.0 + x_m))
    world.add_agent((4.0, 1.0), kind="car", script="constant", speed_mps=0.0, heading_rad=0.3)
    camera = REFERENCE_CAMERAS["640x480"]
    assert 300 * camera.width_px > sim_camera.MAX_RAY_PAIRS
    _, tied = _assert_render_matches_pymunk(world, camera)
    assert tied == 0


def test_agent_states_follow_the_bodies_whatever_their_order_in_pymunk() -> None:
    world = sim2d.make_world("crossing", seed=0, params=PARAMS)
    _run(world, 60, accel=1.0)
    first = world._agents[0]
    world._space.remove(first.body, first.shape)
    world._space.add(first.body, first.shape)
    buffer = pymunk.batch.Buffer()
    pymunk.batch.get_space_bodies(world._space, pymunk.batch.BodyFields.BODY_ID, buffer)
    body_ids = np.frombuffer(buffer.int_buf(), dtype=np.uintp).tolist()
    assert body_ids != [world._ego_body.id, *(a.body.id for a in world._agents)]
    states = world._agent_states(world._camera_rig(CAMERA).shapes)
    expected = [(*a.body.position, a.body.angle, *a.body.velocity) for a in world._agents]
    np.testing.assert_array_equal(states, expected)


@functools.cache
def _posed_world(scenario: str) -> sim2d.World:
    """A scenario world a few seconds in (agents moving), shared by the random-pose tests."""
    world = sim2d.make_world(scenario, seed=5, params=PARAMS, agents=40)
    for _ in range(90):
        world.step(0.1, 1.0)
    return world


@settings(max_examples=150, deadline=None)
@given(
    scenario=st.sampled_from(["crossing", "slalom", "crowd", "cul_de_sac", "head_on"]),
    x_m=st.floats(-5.0, 50.0),
    y_m=st.floats(-12.0, 12.0),
    heading_rad=st.floats(-math.pi, math.pi),
    hfov_deg=st.floats(10.0, 170.0),
    width_px=st.sampled_from([16, 320, 640]),
)
@example(scenario="slalom", x_m=12.0, y_m=0.0, heading_rad=0.3, hfov_deg=90.0, width_px=320)
@example(scenario="cul_de_sac", x_m=28.0, y_m=0.0, heading_rad=0.0, hfov_deg=90.0, width_px=320)
@example(scenario="cul_de_sac", x_m=28.05, y_m=4.0, heading_rad=2.0, hfov_deg=170.0, width_px=16)
@example(scenario="cul_de_sac", x_m=10.0, y_m=4.05, heading_rad=0.0, hfov_deg=60.0, width_px=640)
def test_render_matches_the_pymunk_ray_loop_at_random_poses(
    scenario: str,
    x_m: float,
    y_m: float,
    heading_rad: float,
    hfov_deg: float,
    width_px: int,
) -> None:
    world = _posed_world(scenario)
    if scenario == "slalom" and (x_m, y_m) == (12.0, 0.0):
        # Inside the first obstacle: every column sees it at once.
        x_m, y_m = world.snapshot().circle_centers_xy[0]
    _place_ego(world, x_m, y_m, heading_rad)
    camera = dataclasses.replace(CAMERA, width_px=width_px, height_px=48, hfov_deg=hfov_deg)
    compared, tied = _assert_render_matches_pymunk(world, camera)
    assert tied <= max(1, MAX_TIE_FRACTION * compared)


@pytest.mark.parametrize("scenario", sim2d.SCENARIOS)
def test_true_ttc_matches_the_pymunk_implementation(scenario: str) -> None:
    for seed in (0, 1, 2):
        world = sim2d.make_world(scenario, seed=seed, params=PARAMS)
        rng = np.random.default_rng(seed)
        for _ in range(240):
            world.step(float(rng.uniform(-0.6, 0.6)), float(rng.uniform(-0.3, 1.0)))
            assert world.true_ttc_s() == _pymunk_true_ttc_s(world)


@settings(max_examples=150, deadline=None)
@given(
    scenario=st.sampled_from(["crossing", "crowd", "head_on"]),
    x_m=st.floats(-5.0, 50.0),
    y_m=st.floats(-12.0, 12.0),
    heading_rad=st.floats(-math.pi, math.pi),
    speed_mps=st.floats(0.0, 8.0),
)
def test_true_ttc_matches_the_pymunk_implementation_at_random_poses(
    scenario: str, x_m: float, y_m: float, heading_rad: float, speed_mps: float
) -> None:
    world = _posed_world(scenario)
    _place_ego(world, x_m, y_m, heading_rad)
    world._speed_mps = speed_mps
    assert world.true_ttc_s() == _pymunk_true_ttc_s(world)


# ----------------------------------------------------------------------------------------------
# Layering.


def test_sim2d_does_not_import_viser() -> None:
    code = "import sys, isp_studio.sim2d; assert 'viser' not in sys.modules, 'viser imported'"
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True, check=False
    )
    assert result.returncode == 0, result.stderr
