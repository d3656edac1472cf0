# Position hold on vision at the paper's recognition rate (350 Hz): rendered frames,
# Harris/section-centroid LED detection, LM PnP and the m = 7 moving average (the default order) in the loop.
# Velocity comes from an alpha-beta filter on the vision position until the EKF lands;
# tilt and body rates stand in for the flight controller's IMU attitude.
feedback: vision
camera:
  rate_hz: 350
  mode: image
vision:
  processing_delay_s: 0.0005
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
