schema_version: 1
name: crowd
description: 'For dense crowds (tuned on crowd with 200 agents): 3 m/s cruise, wider hazard margins and
  a wider collision-course margin, so wanderers that step into the path are braked for early.'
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
  margin_height_frac: 0.9
  edge_memory_s: 1.0
  course_margin: 2.5
  course_cap: all
  erosion_edge: open
  inertia: 0.25
  yaw_decay_left: 0.995
  yaw_decay_right: 0.995
  guidance_gain: 1.0
  control_set_gain: 0.0
  accel_shape:
    translation: -6.0
    range_min: -1.0
    range_max: 1.0
    alpha: 0.8
    beta: 1.0
perception:
  estimator: least_squares_auto
  window_frames: 60
  first_seen: block
  min_scale_px: 3.0
camera:
  width_px: 640
  height_px: 480
  hfov_deg: 90.0
  mount_height_m: 1.0
  max_range_m: 60.0
vehicle:
  cruise_speed_mps: 3.0
  max_speed_mps: 6.0
  max_accel_mps2: 2.0
  max_decel_mps2: 6.0
  max_yaw_rate_radps: 1.5
  steer_gain_per_s: 2.5
  speed_gain_per_s: 1.0
  radius_m: 0.5
regression:
  - {scenario: crowd, seed: 0, agents: 200, expect: {collisions: 0, reached_goal: false, min_ttc_s: '>= 0.54', min_clearance_m: '>= 0.19'}}
  - {scenario: crowd, seed: 1, agents: 200, expect: {collisions: 0, reached_goal: false, min_ttc_s: '>= 0.57', min_clearance_m: '>= 0.21'}}
  - {scenario: crowd, seed: 2, agents: 200, expect: {collisions: 0, reached_goal: false, min_ttc_s: '>= 0.53', min_clearance_m: '>= 0.13'}}
  - {scenario: crossing, seed: 0, expect: {collisions: 0, reached_goal: true, time_to_goal_s: '<= 35.02', min_ttc_s: '>= 1.00', min_clearance_m: '>= 0.50'}}
