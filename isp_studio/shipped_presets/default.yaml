schema_version: 1
name: default
description: |-
  The declared defaults of every parameter (isp_studio/isp/params.py), unchanged: this file must
  equal Params() (a test checks it).

  The control values found by isp-studio tune (study default-floor-2026-12-23, 51 trials, TPE;
  every scenario, seeds 0-5; promises as constraints: no contact, the goal, a stop short in
  cul_de_sac, a true TTC of at least 1 s in head_on, crossing, slalom and follow and 0.5 s in a
  crowd of 50): course_margin 3.0 (hand-tuned 2), a later-braking acceleration shape
  (translation -9.6, alpha 0.56; hand-tuned -6, 0.8), guidance_gain 0.55 (0.5), hazard margins
  0.70 object heights (0.7), edge memory 0.86 s (1 s), cruise 3.875 m/s (4). The odometry τ
  estimator and everything else as tuned by hand on seeds 0-9.

  Seeds 0-49 (isp-studio sweep --preset default --seeds 0-49): no contact anywhere; every goal
  in open_road, head_on, crossing, slalom and follow; a stop short of the back wall in every
  cul_de_sac run; 38 of 50 goals in the crowd (hand-tuned: 31). Runs under the TTC floor:
  crossing 0 (hand-tuned: 14), crowd 0, follow 0 (1), head_on 1 (seed 7, 0.98 s; hand-tuned 0).
  Seeds 100-109 (isp-studio compare against the hand-tuned values): the same goals (crowd 8 of
  10: seed 104 gained, 106 lost), no promise broken (the hand-tuned values fell to 0.995 s in
  one head_on run), crossing's worst true TTC 0.88 -> 2.40 s; head_on and slalom 2-4 s slower.

  Since, with these values unchanged, the pipeline improved (seeds 0-49): the course cap weighs
  each object by the ego's share of its closing speed (head_on's worst true TTC 0.98 -> 3.82 s,
  crowd goals 38 -> 42), and the course test reads the bearing rate now, not half a second ago
  (crowd goals 42 -> 46); and in the world, walkers keep their own pace when they run into
  each other (crowd: no run under 0.5 s, worst 0.39 -> 0.61 s). The README's table has the
  current figures.

  The regression block replays seeds the tuning never used (100 and up) and states promises, not
  measurements: no contact; the goal within about twice the route length over the cruise speed
  (open_road and slalom 30 s, crossing 30 s, head_on 35 s, follow 48 s); a true TTC of at least
  1 s where the hard constraint (1.5 s) is honoured in truth, 0.5 s in the crowd; a median τ
  error of at most 10 %; a stop short in cul_de_sac.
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
  margin_height_frac: 0.6969
  edge_memory_s: 0.8591
  course_memory_s: 0.0
  course_margin: 2.999
  course_cap: all
  erosion_edge: open
  tau_rate_brake: 0.0
  tau_rate_horizon_s: 4.0
  inertia: 0.25
  yaw_decay_left: 0.995
  yaw_decay_right: 0.995
  guidance_gain: 0.5504
  control_set_gain: 0.0
  accel_shape:
    translation: -9.589
    range_min: -1.0
    range_max: 1.0
    alpha: 0.5563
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
  cruise_speed_mps: 3.875
  max_speed_mps: 6.0
  max_accel_mps2: 2.0
  max_decel_mps2: 6.0
  max_yaw_rate_radps: 1.5
  steer_gain_per_s: 2.5
  speed_gain_per_s: 1.0
  radius_m: 0.5
regression:
- {scenario: open_road, seed: 100, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=30}}
- {scenario: head_on, seed: 100, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=35, min_ttc_s: '>=1', tau_rel_error_median: <=0.1}}
- {scenario: crossing, seed: 100, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=30, min_ttc_s: '>=1', tau_rel_error_median: <=0.1}}
- {scenario: crowd, seed: 100, expect: {collisions: 0, min_ttc_s: '>=0.5'}}
- {scenario: slalom, seed: 100, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=30, min_ttc_s: '>=1', tau_rel_error_median: <=0.1}}
- {scenario: follow, seed: 100, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=48, min_ttc_s: '>=1'}}
- {scenario: cul_de_sac, seed: 100, expect: {collisions: 0, stopped_short: true}}
