# Fast target tracking on the true relative state: the arm moves the plate
# 0.6 m back and forth at v = 0.5 m/s, a = 1.0 m/s² (paper §6.3, Fig 16).
feedback: truth
setpoint:
  p_BT_m: [0.6, 0.1, 0.1]
  yaw_deg: 0.0
target:
  motion: arm
  stroke_m: [0.2, 0.4, 0.4]   # m, in W (|stroke| = 0.6 m)
  v_max_mps: 0.5
  a_max_mps2: 1.0
  dwell_s: 1.0
  start_s: 3.0
simulation:
  duration_s: 20.0
  initial_offset_m: [0.0, 0.0, 0.0]
  initial_yaw_offset_deg: 0.0
evaluation:
  start_s: 3.0
