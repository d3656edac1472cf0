# Position hold on the true relative state (paper §6.2 setup, static target).
feedback: truth
setpoint:
  p_BT_m: [0.6, 0.1, 0.1]   # m, LED 1 from the UAV, in T
  yaw_deg: 0.0
target:
  motion: static
simulation:
  duration_s: 15.0
  initial_offset_m: [0.2, -0.2, 0.1]   # m, |offset| = 0.3 m
  initial_yaw_offset_deg: 10.0
evaluation:
  start_s: 3.0
