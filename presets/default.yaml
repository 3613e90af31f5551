# The declared defaults: only the schema version, so that this preset always equals
# Params(). Regression entries measured with the defaults, with margins.
schema_version: 1
name: default
description: "The declared defaults (isp_studio/isp/params.py): all six scenarios without a collision; swerves around the head-on car, stops short in the cul-de-sac."
regression:
  - {scenario: open_road, seed: 0, expect: {collisions: 0, reached_goal: true, time_to_goal_s: '<= 22.24'}}
  - {scenario: head_on, seed: 0, expect: {collisions: 0, reached_goal: true, time_to_goal_s: '<= 37.40', min_ttc_s: '>= 0.43', min_clearance_m: '>= 0.21'}}
  - {scenario: head_on, seed: 1, expect: {collisions: 0, reached_goal: true, time_to_goal_s: '<= 36.58', min_ttc_s: '>= 0.43', min_clearance_m: '>= 0.21'}}
  - {scenario: slalom, seed: 0, expect: {collisions: 0, reached_goal: true, time_to_goal_s: '<= 42.43', min_ttc_s: '>= 0.80', min_clearance_m: '>= 0.26'}}
  - {scenario: crossing, seed: 0, expect: {collisions: 0, reached_goal: true, time_to_goal_s: '<= 30.17', min_ttc_s: '>= 0.81', min_clearance_m: '>= 0.50'}}
  - {scenario: cul_de_sac, seed: 0, expect: {collisions: 0, reached_goal: false, min_ttc_s: '>= 0.51', min_clearance_m: '>= 0.40'}}
