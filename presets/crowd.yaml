schema_version: 1
name: crowd
description: |-
  Gets through a crowd of 50 wandering people where the defaults freeze: walking pace (cruise 2.5
  m/s), narrower hazards (margin_height_frac 0.5), a collision course only within 1.5 half-widths
  (course_margin 1.5) and course_cap 'hard' (a person on a collision course stops the vehicle only
  once it is a hard constraint).

  Tuned for crowd: grids over course_cap {all, hard}, course_margin {1, 1.5, 2},
  margin_height_frac {0.3, 0.5, 0.7}, cruise {2.5, 3, 4} m/s and guidance_gain {0.5, 1} on crowd
  seeds 0-4 (score: -20 per collision, +10 per goal, +0.5 x min TTC capped at 5 s, -0.1 x time to
  goal). The defaults reach the goal in 0 of 5 seeds; this preset in 3 of 5 (0, 3, 4) with no
  contact in any; a margin of 0.3 reached more goals but touched people. Seed 1 is kept to pin 'no
  contact' where it still stops short; 20 people (seed 5) and open_road check it is not tuned to
  one crowd only.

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
  margin_height_frac: 0.5
  edge_memory_s: 1.0
  course_margin: 1.5
  course_cap: hard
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
  cruise_speed_mps: 2.5
  max_speed_mps: 6.0
  max_accel_mps2: 2.0
  max_decel_mps2: 6.0
  max_yaw_rate_radps: 1.5
  steer_gain_per_s: 2.5
  speed_gain_per_s: 1.0
  radius_m: 0.5
regression:
- {scenario: crowd, seed: 0, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=43, min_ttc_s: '>=0.6', min_clearance_m: '>=0.15'}}
- {scenario: crowd, seed: 3, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=40, min_ttc_s: '>=0.6', min_clearance_m: '>=0.35'}}
- {scenario: crowd, seed: 4, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=50, min_ttc_s: '>=0.7', min_clearance_m: '>=0.5'}}
- {scenario: crowd, seed: 1, expect: {collisions: 0, min_ttc_s: '>=0.3', min_clearance_m: '>=0.05'}}
- {scenario: crowd, seed: 5, agents: 20, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=25, min_ttc_s: '>=1.5', min_clearance_m: '>=0.55'}}
- {scenario: open_road, seed: 0, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=32, min_ttc_s: '>=3'}}
