# The paper's fast tracking (§6.3, Fig 16): v = 0.5 m/s, a = 1.0 m/s².
# Camera 350 Hz, link 120 Hz, IMU 250 Hz, EKF; the arm moves the plate 0.6 m back and forth.
feedback: vision_ekf
position_source: vision
camera:
  rate_hz: 350
  mode: image
link:
  rate_hz: 120
  delay_s: 0.004
imu:
  rate_hz: 250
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
  seed: 1
evaluation:
  start_s: 3.0
