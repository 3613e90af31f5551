# ISP controller parameters, as published with the reference ROS implementation (test data).
isp_controller_params:
  K_P: 1.0
  K_D: 0.0
  potential_inertia: 0.1
  erosion_kernel:
    width: 0.1      # fraction of the image width
    height: 0.05    # fraction of the image height
    horizon: 0.75   # fraction of the image height
  yaw_decay:
    left: 0.995
    right: 0.995
  shape_parameters:
    translation: -2.0
    range_min: -1.0
    range_max: 1.0
    alpha: 1.0
    beta: 1.0
  guidance_gains:
    yaw: 1.0
    control_set: 1.0
  steering_gain: 1.0
