"""Schema of the estimator: the error-state EKF's horizon, noises, gates and initial
uncertainty."""

import dataclasses as dc

from hsvs_drake.config.rules import FINITE, NONNEGATIVE, POSITIVE, Rule, checked, integer


@dc.dataclass
class EkfConfig:
    """Error-state EKF in T: position, velocity, attitude, accelerometer and gyro biases."""

    # s, fusion horizon: the filter runs this far in the past so that measurements of
    # known capture time are fused when they were taken (PX4 EKF2_EV_DELAY); 0 fuses
    # every measurement as if it were current; negative: automatic, the scenario's
    # worst vision age on arrival (processing + transport + link hold and delay) plus
    # one IMU period, so a latency study needs no second knob.
    delay_horizon_s: float = checked(-1.0, Rule(lambda v: FINITE.test(v) and v <= 2.0, "finite and <= 2 s"))
    # m/s²/√Hz: the target's own acceleration, which the IMU does not see (T is treated
    # as inertial), as process noise on the relative velocity. 0 for a static target.
    target_accel_noise: float = checked(0.1, NONNEGATIVE)
    # consecutive gated vision samples before a reset to vision
    reset_after_rejections: int = checked(10, integer(1, 1_000_000, "sample count"))
    position_noise_m: float = checked(0.001, POSITIVE)  # m, per axis, of one unsmoothed vision position
    yaw_noise_rad: float = checked(0.002, POSITIVE)  # rad, of one vision yaw
    # rad, of one vision tilt (T's up axis seen in B, per axis); 0: do not fuse tilt. PnP's
    # rotation carries the tilt the paper's EKF integrates with the IMU (§4.3); without it
    # tilt is observable only through the position, which the target's own motion blurs.
    tilt_noise_rad: float = checked(0.002, NONNEGATIVE)
    # m/s², the vehicle's own acceleration above which the accelerometer bias is not
    # learned (PX4 EKF2_ABL_ACCLIM): while tracking, the vehicle accelerates with a target
    # whose acceleration the filter cannot see, and would learn it as a bias. 0: always.
    bias_learning_max_accel_mps2: float = checked(0.3, NONNEGATIVE)
    innovation_gate_sigma: float = checked(5.0, POSITIVE)  # -, Mahalanobis gate (EKF2_EV_POS_GATE)
    initial_position_sigma_m: float = checked(0.05, POSITIVE)  # m
    initial_velocity_sigma_mps: float = checked(0.1, POSITIVE)  # m/s
    initial_attitude_sigma_rad: float = checked(0.05, POSITIVE)  # rad
    initial_accel_bias_sigma: float = checked(0.1, POSITIVE)  # m/s²
    # rad/s, error of the gyro bias the EKF takes over with, drawn per seed, and the filter's
    # initial sigma of it. The flight controller calibrates its gyro at rest before the
    # flight (PX4's gyro_calibration module, while disarmed and still): gyro noise density
    # / sqrt(T) with the bias walk over T, 0.11 mrad/s after T = 10 s with the default IMU.
    # Unlearned, a gyro bias tilts the vehicle unseen once vision is lost (0.7 mrad/s left
    # 1 s into the flight strays ~2 m in 12 s of dead reckoning); the accelerometer's is
    # learned in flight, as PX4 does, from zero.
    initial_gyro_bias_sigma: float = checked(0.00011, POSITIVE)
