schema_version: 1
name: default
description: |-
  The declared defaults of every parameter (isp_studio/isp/params.py), unchanged: this file must
  equal Params() (a test checks it).

  Tuned by hand on seeds 0-9 of every scenario (isp-studio sweep --preset default --seeds 0-9):
  the odometry τ estimator, the course weight and guidance_gain 0.5. Seeds 0-9 gave: no contact
  in any scenario; the goal in every run of open_road, head_on, crossing, slalom and follow; a
  stop short of the back wall in cul_de_sac; 5 of 10 goals in the 50-person crowd (see the crowd
  preset; re-measured once the course weight read each object's closest approach). The minimum
  true TTC stays above 3 s in head_on, slalom and follow, but falls to 0.91-2.6 s in crossing,
  where the ego passes just in front of crossers: crossing promises no contact and the goal,
  not a TTC floor.

  The regression block replays seeds the tuning never used (100 and up) and states promises, not
  measurements: no contact; the goal within twice the route length over the cruise speed
  (open_road 30 s, head_on 35 s, crossing and slalom 30 s, follow 48 s); a true TTC of at least
  1 s where the hard constraint (1.5 s) is honoured in truth; a median τ error of at most 10 %;
  a stop short in cul_de_sac.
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
  tau_rate_brake: 0.0
  tau_rate_horizon_s: 4.0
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
- {scenario: open_road, seed: 100, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=30}}
- {scenario: head_on, seed: 100, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=35, min_ttc_s: '>=1.0', tau_rel_error_median: <=0.10}}
- {scenario: crossing, seed: 100, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=30, tau_rel_error_median: <=0.10}}
- {scenario: slalom, seed: 100, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=30, min_ttc_s: '>=1.0', tau_rel_error_median: <=0.10}}
- {scenario: follow, seed: 100, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=48, min_ttc_s: '>=1.0'}}
- {scenario: cul_de_sac, seed: 100, expect: {collisions: 0, stopped_short: true}}
