schema_version: 1
name: cautious
description: |-
  Wider berth around everything that moves: hard.range_max 2.77 (τ below 2.77 s is forbidden, the
  default 1.5), control.margin_height_frac 1.41 (hazards widened by 1.41 object heights, the
  hand-tuned default 0.7) and course_margin 2.6 (2); cruise 4.3 m/s, guidance_gain 0.36,
  acceleration shape translation -6.8; otherwise the hand-tuned defaults of before the default
  preset was tuned (odometry τ, edge memory 1 s, alpha 0.8).

  Found by isp-studio tune from the hand-tuned cautious preset with its crossing promise raised
  to a true TTC of at least 1 s (study cautious-floor-2026-12-23, 30 trials, TPE; crossing and
  cul_de_sac seeds 0-9; the promises as constraints). Best trial #24: mean cost 10.0 s (crossing's
  time to goal, a stop short in cul_de_sac costing 0). A study that kept the hand-tuned 0.5 s
  promise found a crossing 2.6 s faster, but its worst true TTC on seeds 100-109 fell from
  0.89 to 0.68 s: faster, not more cautious, so not this preset. isp-studio compare of the
  hand-tuned and this preset on seeds 100-109: every outcome the same, crossing's goal 20.8 →
  20.6 s (median), its worst true TTC 0.89 s in both, cul_de_sac's 3.1 → 4.5 s. It now also
  gets through the slalom (seeds 0-3: every goal, 15.3 s), which the hand-tuned values did not.

  The regression block replays seeds the tuning never used (100 and up) and states promises: no
  contact; the goal within 30 s; a true TTC of at least 1 s in crossing; a stop short in
  cul_de_sac.
hard:
  translation: 0.0
  range_min: 0.0
  range_max: 2.768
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
  margin_height_frac: 1.412
  edge_memory_s: 1.0
  course_memory_s: 0.0
  course_margin: 2.595
  course_cap: all
  erosion_edge: open
  tau_rate_brake: 0.0
  tau_rate_horizon_s: 4.0
  inertia: 0.25
  yaw_decay_left: 0.995
  yaw_decay_right: 0.995
  guidance_gain: 0.36
  control_set_gain: 0.0
  accel_shape:
    translation: -6.784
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
  cruise_speed_mps: 4.303
  max_speed_mps: 6.0
  max_accel_mps2: 2.0
  max_decel_mps2: 6.0
  max_yaw_rate_radps: 1.5
  steer_gain_per_s: 2.5
  speed_gain_per_s: 1.0
  radius_m: 0.5
regression:
- {scenario: crossing, seed: 100, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=30, min_ttc_s: '>=1'}}
- {scenario: cul_de_sac, seed: 100, expect: {collisions: 0, stopped_short: true}}
