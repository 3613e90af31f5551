schema_version: 1
name: crowd
description: |-
  Among people: cruise 3.85 m/s, wider hazard margins (1.01 object heights) and a narrower
  collision-course margin (2.0), a later-braking acceleration shape (translation -8.8, alpha
  0.57), guidance_gain 0.35 and an edge memory of 0.59 s; otherwise the hand-tuned defaults of
  before the default preset was tuned (odometry τ).

  Found by isp-studio tune from the previous crowd preset, its crowd entries promising a true
  TTC of at least 0.5 s as well (study crowd-floor-2026-12-23, 38 trials, TPE; scenarios crowd
  and open_road, seeds 0-29; the promises as constraints: no contact, that floor, the open-road
  goal). Best trial #29: mean time to goal 22.1 s, a missed goal counting its time plus 30 s.
  Crowd seeds 0-49 (isp-studio sweep --preset crowd --scenarios crowd --seeds 0-49): 45 of 50
  goals (the hand-tuned preset: 29), no contact, one run (seed 23) with a true TTC of 0.30 s
  under the 0.5 s floor (the hand-tuned preset: one, 0.46 s). Seeds 100-109 (isp-studio
  compare against the hand-tuned preset): 10 goals against 9, a contact in one run of each. A
  first study with no TTC promise and seeds 0-9 reached 45 goals too but touched people in 4 of
  the 40 seeds it had not seen: the floor is what generalises.

  The collision-course margin was 1.04 from that study. Once the course test read the bearing
  rate now, not half a second ago, its predicted misses were no longer too small, and that
  margin cost goals: crowd seeds 0-49, 45 -> 40 goals. Among 1.04, 1.5 and 2.0 on seeds 0-49
  (sweep --preset crowd --scenarios crowd): 40, 48 and 47 goals, the worst true TTC 0.64, 0.16
  and 0.66 s; 2.0 is kept, the one without a run under the 0.5 s floor. With 2.0: crowd seeds
  50-99, 48 of 50 goals, no contact, worst 0.69 s; seeds 100-109, 10 of 10 goals (as with
  1.04), no contact, worst 0.81 s (1.04: 0.82 s).

  Since, walkers keep their own pace when they run into each other (the world; no parameter
  changed): crowd seeds 0-49, 47 -> 46 goals, worst true TTC 0.66 -> 0.74 s; seeds 50-99, 48 ->
  46 goals, one run under the 0.5 s floor (seed 88, 0.48 s); seeds 100-109, 10 of 10 goals,
  worst 0.81 -> 0.84 s; no contact in any.

  The regression block replays seeds the tuning never used (100 and up) and states promises: no
  contact and a true TTC of at least 0.5 s in a crowd of 50; the goal on the open road within
  twice the route over the cruise speed (31 s).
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
  margin_height_frac: 1.009
  edge_memory_s: 0.5914
  course_memory_s: 0.0
  course_margin: 2.0
  course_cap: all
  erosion_edge: open
  tau_rate_brake: 0.0
  tau_rate_horizon_s: 4.0
  inertia: 0.25
  yaw_decay_left: 0.995
  yaw_decay_right: 0.995
  guidance_gain: 0.3482
  control_set_gain: 0.0
  accel_shape:
    translation: -8.818
    range_min: -1.0
    range_max: 1.0
    alpha: 0.5711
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
  cruise_speed_mps: 3.854
  max_speed_mps: 6.0
  max_accel_mps2: 2.0
  max_decel_mps2: 6.0
  max_yaw_rate_radps: 1.5
  steer_gain_per_s: 2.5
  speed_gain_per_s: 1.0
  radius_m: 0.5
regression:
- {scenario: crowd, seed: 100, expect: {collisions: 0, min_ttc_s: '>=0.5'}}
- {scenario: crowd, seed: 101, expect: {collisions: 0, min_ttc_s: '>=0.5'}}
- {scenario: open_road, seed: 100, expect: {collisions: 0, reached_goal: true, time_to_goal_s: <=31}}
