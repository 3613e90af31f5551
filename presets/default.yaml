schema_version: 1
name: default
description: |-
  The declared defaults of every parameter (isp_studio/isp/params.py), unchanged: this file must
  equal Params() (a test checks it). Its regression block pins what the defaults achieve: no
  contact on open_road, head_on, crossing, slalom and cul_de_sac (where it stops short of the back
  wall). In the 50-person crowd the defaults freeze without reaching the goal: see the crowd
  preset.

  Expectations are the measured metrics with margins: time_to_goal_s <= 1.25 x measured + 2 s,
  min_ttc_s >= half the measured value (at most 3 s), min_clearance_m >= half the measured value.
hard:
  translation: 0.0
  range_min: 0.0
  range_max: 1.5
  alpha: 25.0
  beta: 1.0
soft:
  translation: 0.0
  range_min: -50.0
  range_max: 50.0
  alpha: 0.02
  beta: 1.0
control:
  k_p: 1.0
  k_d: 0.0
  horizon_frac: 0.5
  band_height_frac: 0.05
  band_reduce: min
  erosion_width_frac: 0.1
  margin_height_frac: 0.7
  edge_memory_s: 1.0
  course_margin: 2.0
  course_cap: all
  erosion_edge: open
  tau_rate_brake: 0.0
  tau_rate_horizon_s: 4.0
  inertia: 0.25
  yaw_decay_left: 0.995
  yaw_decay_right: 0.995
  guidance_gain: 0.5
  control_set_gain: 0.0
  accel_shape:
    translation: -6.0
    range_min: -1.0
    range_max: 1.0
    alpha: 0.8
    beta: 1.0
perception:
  estimator: odometry
  window_frames: 90
  memory_s: 1.0
  first_seen: block
  min_scale_px: 3.0
camera:
  width_px: 640
  height_px: 480
  hfov_deg: 90.0
  mount_height_m: 1.0
  max_range_m: 60.0
vehicle:
  cruise_speed_mps: 4.0
  max_speed_mps: 6.0
  max_accel_mps2: 2.0
  max_decel_mps2: 6.0
  max_yaw_rate_radps: 1.5
  steer_gain_per_s: 2.5
  speed_gain_per_s: 1.0
  radius_m: 0.5
regression:
- {scenario: open_road, seed: 0, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=22, min_ttc_s: '>=3'}}
- {scenario: head_on, seed: 0, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=37, min_ttc_s: '>=0.4', min_clearance_m: '>=0.2'}}
- {scenario: crossing, seed: 0, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=30, min_ttc_s: '>=0.8', min_clearance_m: '>=0.95'}}
- {scenario: crossing, seed: 1, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=29, min_ttc_s: '>=0.5', min_clearance_m: '>=0.95'}}
- {scenario: slalom, seed: 0, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=41, min_ttc_s: '>=0.8', min_clearance_m: '>=0.25'}}
- {scenario: slalom, seed: 1, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=45, min_ttc_s: '>=0.5', min_clearance_m: '>=0.15'}}
- {scenario: cul_de_sac, seed: 0, expect: {collisions: 0, min_ttc_s: '>=0.5', min_clearance_m: '>=0.35'}}
