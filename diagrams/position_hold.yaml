# The paper's position hold (§6.2, Fig 12): vision at 350 Hz, link to the flight
# controller at 120 Hz, IMU at 250 Hz, EKF; position from vision, velocity and
# attitude from the EKF.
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
  motion: static
simulation:
  duration_s: 15.0
  initial_offset_m: [0.2, -0.2, 0.1]
  initial_yaw_offset_deg: 10.0
  seed: 1
evaluation:
  start_s: 3.0
