schema_version: 1
name: agile
description: |-
  Fast: cruise 8 m/s (top speed 8, acceleration 3 m/s²) and control.course_cap 'hard' (an object
  on a collision course brakes only once it is a hard constraint, so the vehicle keeps its speed
  and passes crossing agents before they arrive); course_margin 1.43, guidance_gain 0.29, a
  later-braking acceleration shape (translation -8.5, alpha 0.98); otherwise the hand-tuned
  defaults of before the default preset was tuned (hazard margins 0.7, edge memory 1 s).

  Found by isp-studio tune from the hand-tuned agile preset (study agile-feasible-2026-12-23, 30
  trials, TPE; open_road, slalom, head_on and crossing, seeds 0-9; its promises as constraints).
  Best trial #12: mean time to goal 9.39 s. The hand-tuned values broke a promise on those
  seeds (crossing seed 5: true TTC 0.87 s, under 1 s); 13 of the 30 trials ran to the end
  keeping every one.
  isp-studio compare on seeds 100-109: every run the same outcome, every promise kept, time to
  goal 0.1-1.4 s shorter (open_road 9.5 → 8.6 s, slalom 9.8 → 9.2 s, head_on 11.4 → 10.0 s,
  crossing 9.8 → 9.7 s), worst true TTC 3.0 → 2.9 s in head_on and 3.3 s in crossing.

  The regression block replays seeds the tuning never used (100 and up) and states promises: no
  contact; the goal within twice the route length over the hand-tuned cruise speed (open_road,
  slalom and crossing 17 s, head_on 20 s); a true TTC of at least 1 s.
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
  margin_height_frac: 0.7404
  edge_memory_s: 1.0
  course_memory_s: 0.0
  course_margin: 1.43
  course_cap: hard
  erosion_edge: open
  tau_rate_brake: 0.0
  tau_rate_horizon_s: 4.0
  inertia: 0.25
  yaw_decay_left: 0.995
  yaw_decay_right: 0.995
  guidance_gain: 0.2866
  control_set_gain: 0.0
  accel_shape:
    translation: -8.473
    range_min: -1.0
    range_max: 1.0
    alpha: 0.9792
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
  cruise_speed_mps: 7.998
  max_speed_mps: 8.0
  max_accel_mps2: 3.0
  max_decel_mps2: 6.0
  max_yaw_rate_radps: 1.5
  steer_gain_per_s: 2.5
  speed_gain_per_s: 1.0
  radius_m: 0.5
regression:
- {scenario: open_road, seed: 100, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=17}}
- {scenario: slalom, seed: 100, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=17, min_ttc_s: '>=1'}}
- {scenario: head_on, seed: 100, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=20, min_ttc_s: '>=1'}}
- {scenario: crossing, seed: 100, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=17, min_ttc_s: '>=1'}}
