schema_version: 1
name: cautious
description: |-
  Wider berth around everything that moves: hard.range_max 3.0 (τ below 3 s is forbidden, the
  default 1.5) and control.margin_height_frac 1.2 (hazards widened by 1.2 object heights, the
  default 0.7). Otherwise the defaults (odometry τ, guidance_gain 0.5).

  Tuned by hand on seeds 0-4 of crossing, head_on and cul_de_sac (isp-studio sweep --preset
  cautious --seeds 0-4): no contact, every crossing and head_on goal, a stop short in cul_de_sac.
  Re-checked on crossing seeds 0-9 after the collision-course test began to scale its threshold
  with each object's size: the minimum true TTC in crossing is 0.55-2.26 s (median 1.4 s; the
  defaults: 0.16-2.9 s), no longer 1 s on every seed. The price: it does not squeeze through the
  slalom.

  The regression block replays seeds the tuning never used (100 and up) and states promises: no
  contact; the goal within twice the route length over the cruise speed (30 s); a true TTC of at
  least 0.5 s in crossing; a stop short in cul_de_sac.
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
  cruise_speed_mps: 4.0
  max_speed_mps: 6.0
  max_accel_mps2: 2.0
  max_decel_mps2: 6.0
  max_yaw_rate_radps: 1.5
  steer_gain_per_s: 2.5
  speed_gain_per_s: 1.0
  radius_m: 0.5
regression:
- {scenario: crossing, seed: 100, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=30, min_ttc_s: '>=0.5'}}
- {scenario: crossing, seed: 101, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=30, min_ttc_s: '>=0.5'}}
- {scenario: cul_de_sac, seed: 100, expect: {collisions: 0, stopped_short: true}}
