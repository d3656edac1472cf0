# The target hidden for 0.5 s mid-flight (all four LEDs occluded from 6.0 s to 6.5 s),
# on the paper's position-hold loop: the vehicle brakes on the EKF velocity, keeps its
# setpoint, and re-acquires when the LEDs come back.
feedback: vision_ekf
camera:
  rate_hz: 350
  mode: image
  occlusions:
    - {led: 1, start_s: 6.0, end_s: 6.5}
    - {led: 2, start_s: 6.0, end_s: 6.5}
    - {led: 3, start_s: 6.0, end_s: 6.5}
    - {led: 4, start_s: 6.0, end_s: 6.5}
target_lost:
  timeout_s: 0.1
target:
  motion: static
simulation:
  duration_s: 10.0
  initial_offset_m: [0.0, 0.0, 0.0]
  initial_yaw_offset_deg: 0.0
  seed: 1
evaluation:
  start_s: 3.0
