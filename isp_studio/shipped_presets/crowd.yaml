schema_version: 1
name: crowd
description: |-
  Walking pace among people: cruise 2.5 m/s, otherwise the defaults (odometry τ, guidance_gain
  0.5, hazard margins 0.7 object heights, the course cap on every collision course).

  Tuned by hand on crowd seeds 0-9 (isp-studio sweep --preset crowd --scenarios crowd --seeds
  0-9). The previous crowd settings (margins 0.5, course_margin 1.5, course_cap 'hard') touched
  people in 3 of 10 seeds once τ became accurate; with these no seed touches anyone and 7 of 10
  reach the goal within the time limit (the defaults at 4 m/s: 6 of 10; re-measured once the
  world's walkers stopped turning into the ego and began to look ahead; on seeds 0-49: 36 of
  50 goals, no contact, true TTC 0.56 s at worst). Reaching the goal in a crowd is not yet
  promised.

  The regression block replays seeds the tuning never used (100 and up) and states promises: no
  contact in a crowd of 50; the goal on the open road within twice the route over the cruise
  speed (48 s).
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
  course_memory_s: 0.0
  course_margin: 2.0
  course_cap: all
  erosion_edge: open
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
  cruise_speed_mps: 2.5
  max_speed_mps: 6.0
  max_accel_mps2: 2.0
  max_decel_mps2: 6.0
  max_yaw_rate_radps: 1.5
  steer_gain_per_s: 2.5
  speed_gain_per_s: 1.0
  radius_m: 0.5
regression:
- {scenario: crowd, seed: 100, expect: {collisions: 0}}
- {scenario: crowd, seed: 101, expect: {collisions: 0}}
- {scenario: open_road, seed: 100, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=48}}
