# ISP field parameters, as published with the reference ROS implementation (test data).
# C_h acts on time-to-contact tau [s]; C_s maps bias values into the potential space.
hard_constraint_transform:
  translation: 0.0
  range_min: 0.0
  range_max: 1.5
  alpha: 1.0
  beta: 1.0
soft_constraint_transform:
  translation: 0.0
  range_min: 0.0
  range_max: 1.0
  alpha: 1.0
  beta: 1.0
