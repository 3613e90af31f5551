schema_version: 1
name: cautious
description: |-
  Wider berth around everything that moves. hard.range_max 3.0 (τ below 3 s is forbidden, was 1.5)
  and control.margin_height_frac 1.2 (hazards widened by 1.2 object heights, was 0.7).

  Tuned for crossing (and head_on, cul_de_sac): a grid over hard.range_max {1.5, 3},
  margin_height_frac {0.7, 1.2} and vehicle.cruise_speed_mps {3, 4} on crossing seeds 0-2, head_on
  0, slalom 0 and cul_de_sac 0 (score: -20 per collision, +10 per goal, +0.5 x min TTC capped at 5
  s, -0.1 x time to goal), then validated on crossing seeds 3-4, head_on 1-2 and cul_de_sac 1. In
  crossing the minimum TTC rises from 1.1-1.6 s (default) to 2.0-2.5 s and the closest approach
  from about 2 m to 3.5-4.3 m in three of four seeds; in cul_de_sac it stops 4.4 s (TTC) from the
  back wall instead of 1 s. The price: it does not squeeze through the slalom (it stops, without
  contact), so slalom is left to default and agile.

  Expectations are the measured metrics with margins: time_to_goal_s <= 1.25 x measured + 2 s,
  min_ttc_s >= half the measured value (at most 3 s), min_clearance_m >= half the measured value.
hard:
  translation: 0.0
  range_min: 0.0
  range_max: 3.0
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
  margin_height_frac: 1.2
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
  cruise_speed_mps: 4.0
  max_speed_mps: 6.0
  max_accel_mps2: 2.0
  max_decel_mps2: 6.0
  max_yaw_rate_radps: 1.5
  steer_gain_per_s: 2.5
  speed_gain_per_s: 1.0
  radius_m: 0.5
regression:
- {scenario: crossing, seed: 0, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=32, min_ttc_s: '>=1.2', min_clearance_m: '>=1.7'}}
- {scenario: crossing, seed: 1, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=31, min_ttc_s: '>=1.1', min_clearance_m: '>=2.1'}}
- {scenario: crossing, seed: 2, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=30, min_ttc_s: '>=1.2', min_clearance_m: '>=1.7'}}
- {scenario: crossing, seed: 3, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=31, min_ttc_s: '>=0.9', min_clearance_m: '>=0.45'}}
- {scenario: head_on, seed: 0, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=37, min_ttc_s: '>=0.3', min_clearance_m: '>=0.2'}}
- {scenario: cul_de_sac, seed: 0, expect: {collisions: 0, min_ttc_s: '>=2.1', min_clearance_m: '>=1.65'}}
