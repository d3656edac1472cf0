# The paper's fast tracking with the error sources of a real flight (see diagrams/tracking_fast.yaml for the
# ideal one): wind and drag, calibration and mounting errors, a plant that is not the
# controller's model, the rate loop on the IMU's gyro.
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
# --- What a real flight has and the ideal scenario leaves out. Magnitudes are typical
# published values, not tuned to the paper's numbers; dispersions are drawn per seed.
controller:
  rate_gyro: imu              # the rate loop reads the IMU's gyro (noise, bias, mounting)
vehicle:
  # Rotor drag: Faessler, Franchi & Scaramuzza, "Differential flatness of quadrotor
  # dynamics subject to rotor drag", RA-L 2018, identified about 0.5 / 0.4 1/s (x / y)
  # on a ~0.7 kg quadrotor; 0.4 taken for both axes of this 250-class frame.
  rotor_drag_per_s: [0.4, 0.4]
  # Body drag C_d·A: C_d ≈ 1 (bluff body) over ≈ 0.01 m² frontal area of a 250 frame
  # with camera and battery (assumption from the frame's dimensions).
  body_drag_area_m2: 0.01
wind:
  # Indoor air near a moving robot arm: ASHRAE Standard 55 keeps occupied-space air
  # speeds at or below ~0.2 m/s; the arm's motion and the vehicle's own wash reflected
  # off the plate add gusts of the same order (assumption).
  mean_mps: [0.2, 0.0, 0.0]
  turbulence_sigma_mps: [0.15, 0.15, 0.1]
  correlation_time_s: 1.0
uncertainty:
  # Camera mount, machined to ISO 2768-m: ±0.5° angular tolerance for 10-50 mm features,
  # ±0.3 mm linear for 30-120 mm; taken as 1-sigma.
  camera_rotation_sigma_deg: 0.5
  camera_offset_sigma_mm: 0.3
  # Intrinsics, as an OpenCV calibrateCamera run with ~20 checkerboard views reports
  # them (stdDeviationsIntrinsics): focal length ~0.3%, principal point ~1.5 px, k1 ~0.01.
  focal_length_sigma_percent: 0.3
  principal_point_sigma_px: 1.5
  distortion_k1_sigma: 0.01
  # LED plate assembled by hand: 5 mm LEDs in drilled holes, each lens's glowing
  # centroid within about ±0.5 mm of the nominal position (assumption).
  led_position_sigma_mm: 0.5
  # Camera (USB3, software time stamps) against the flight controller's IMU clock over
  # MAVLink with no hardware trigger: a few ms (Kalibr's camera-IMU calibrations report
  # offsets of this order).
  camera_imu_time_offset_sigma_ms: 2.0
  # Flight controller on vibration-damping foam: ~0.5° (PX4 levels the horizon but not
  # the IMU-to-camera axes).
  imu_rotation_sigma_deg: 0.5
  # Weighed on a kitchen scale with and without cables: ~2%; inertia from a CAD model
  # of a hand-built frame: ~10%; thrust per command with battery sag from 4.2 to 3.8 V a
  # cell: ~5%; the motor lag rarely identified: ~20%.
  mass_sigma_percent: 2.0
  inertia_sigma_percent: 10.0
  thrust_coefficient_sigma_percent: 5.0
  motor_time_constant_sigma_percent: 20.0
