"""Tests of the 2-D world: vehicle, camera geometry, collisions, ground truth, scenarios."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from isp_studio import sim2d
from isp_studio.isp.camera import PinholeCamera
from isp_studio.isp.frame import Frame
from isp_studio.isp.params import Params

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
# Layering.


def test_sim2d_does_not_import_viser() -> None:
    code = "import sys, isp_studio.sim2d; assert 'viser' not in sys.modules, 'viser imported'"
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True, check=False
    )
    assert result.returncode == 0, result.stderr
