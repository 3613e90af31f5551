schema_version: 1
name: cautious
description: 'Slower (3 m/s), a wider hard range (τ < 2 s is forbidden) and wider hazard margins: for
  head-on traffic, crossings and dead ends, where it keeps more clearance than the default.'
hard:
  translation: 0.0
  range_min: 0.0
  range_max: 2.0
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
  course_margin: 2.0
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
  - {scenario: head_on, seed: 0, expect: {collisions: 0, reached_goal: true, time_to_goal_s: '<= 43.73', min_ttc_s: '>= 0.39', min_clearance_m: '>= 0.24'}}
  - {scenario: head_on, seed: 2, expect: {collisions: 0, reached_goal: true, time_to_goal_s: '<= 43.43', min_ttc_s: '>= 0.38', min_clearance_m: '>= 0.23'}}
  - {scenario: cul_de_sac, seed: 1, expect: {collisions: 0, reached_goal: false, min_ttc_s: '>= 0.44', min_clearance_m: '>= 0.39'}}
  - {scenario: crossing, seed: 1, expect: {collisions: 0, reached_goal: true, time_to_goal_s: '<= 32.90', min_clearance_m: '>= 0.50'}}
  - {scenario: crossing, seed: 2, expect: {collisions: 0, reached_goal: true, time_to_goal_s: '<= 34.54', min_ttc_s: '>= 1.14', min_clearance_m: '>= 0.50'}}
