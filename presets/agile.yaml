schema_version: 1
name: agile
description: |-
  Fast: cruise 7 m/s (top speed 8, acceleration 3 m/s²) and control.course_cap 'hard' (an object
  on a collision course brakes only once it is a hard constraint, so the vehicle keeps its speed
  and passes crossing agents before they arrive).

  Tuned for open_road, slalom and head_on: a grid over cruise {5, 6, 7} m/s, top speed {7, 8},
  yaw-rate limit {1.5, 2.5} rad/s, acceleration {2, 3} m/s², hard.range_max {1, 1.5} and
  course_cap {all, hard} on open_road 0, slalom 0-1 and head_on 0 (score: -20 per collision, +10
  per goal, -0.1 x time to goal, +0.5 x min TTC), validated on slalom 2, head_on 1-2 and crossing
  0-4. Goal times drop from 15.6 s to 9.5 s (open_road), from 31-34 s to 10 s (slalom) and from 27
  s to 14 s (head_on); the minimum TTC in head_on rises from 0.9 s to 4.2 s because it swerves
  early. hard.range_max 1.0 lost a slalom goal; the yaw-rate limit made no difference at 1.5.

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
  cruise_speed_mps: 7.0
  max_speed_mps: 8.0
  max_accel_mps2: 3.0
  max_decel_mps2: 6.0
  max_yaw_rate_radps: 1.5
  steer_gain_per_s: 2.5
  speed_gain_per_s: 1.0
  radius_m: 0.5
regression:
- {scenario: open_road, seed: 0, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=14, min_ttc_s: '>=3'}}
- {scenario: slalom, seed: 0, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=15, min_ttc_s: '>=3', min_clearance_m: '>=0.7'}}
- {scenario: slalom, seed: 1, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=15, min_ttc_s: '>=3', min_clearance_m: '>=0.7'}}
- {scenario: slalom, seed: 2, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=15, min_ttc_s: '>=3', min_clearance_m: '>=0.7'}}
- {scenario: head_on, seed: 0, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=20, min_ttc_s: '>=2.1', min_clearance_m: '>=0.6'}}
- {scenario: crossing, seed: 0, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=15, min_ttc_s: '>=2.6', min_clearance_m: '>=1.65'}}
- {scenario: crossing, seed: 1, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=14, min_ttc_s: '>=1.6', min_clearance_m: '>=1'}}
