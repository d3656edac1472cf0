"""Schema of the estimator: the error-state EKF's horizon, noises, gates and initial
uncertainty."""

import dataclasses as dc
import math

from hsvs_drake.config.rules import FINITE, Rule, between, checked, integer


def _angle_sigma(closed: str) -> Rule:
    """A sigma of an angle: at most half a turn (pi rad), beyond which it says nothing."""
    bounded = between(0.0, math.pi, closed)
    return Rule(bounded.test, f"in {closed[0]}0, pi] rad (half a turn)")


@dc.dataclass
class EkfConfig:
    """Error-state EKF in T: position, velocity, attitude, accelerometer and gyro biases."""

    # s, fusion horizon: the filter runs this far in the past so that measurements of
    # known capture time are fused when they were taken (PX4 EKF2_EV_DELAY); 0 fuses
    # every measurement as if it were current; negative: automatic, the scenario's
    # worst vision age on arrival (processing + transport + link hold and delay) plus
    # one IMU period, so a latency study needs no second knob.
    delay_horizon_s: float = checked(-1.0, Rule(lambda v: FINITE.test(v) and v <= 2.0, "finite and <= 2 s"))
    # The upper bounds below are where a sigma stops saying anything (an angle's beyond
    # half a turn, a position's beyond the ±100 m the setpoint and the start keep to): far
    # past them the filter's variances overflowed (1e300: OverflowError in ekf.py).
    # m/s²/√Hz: the target's own acceleration, which the IMU does not see (T is treated
    # as inertial), as process noise on the relative velocity. 0 for a static target; at
    # most 10 (a 1 g white acceleration over a 1 Hz band: no robot arm carries a plate so)
    target_accel_noise: float = checked(0.1, between(0.0, 10.0))
    # consecutive gated vision samples before a reset to vision
    reset_after_rejections: int = checked(10, integer(1, 1_000_000, "sample count"))
    # m, per axis, of one unsmoothed vision position; at most 10 m (10 000 times the
    # default: the filter would ignore vision)
    position_noise_m: float = checked(0.001, between(0.0, 10.0, "(]"))
    yaw_noise_rad: float = checked(0.002, _angle_sigma("(]"))  # rad, of one vision yaw
    # rad, of one vision tilt (T's up axis seen in B, per axis); 0: do not fuse tilt. PnP's
    # rotation carries the tilt the paper's EKF integrates with the IMU (§4.3); without it
    # tilt is observable only through the position, which the target's own motion blurs.
    tilt_noise_rad: float = checked(0.002, _angle_sigma("[]"))
    # m/s², the vehicle's own acceleration above which the accelerometer bias is not
    # learned (PX4 EKF2_ABL_ACCLIM): while tracking, the vehicle accelerates with a target
    # whose acceleration the filter cannot see, and would learn it as a bias. 0: always; at
    # most 100 (about 10 g, past any multirotor's own acceleration: learning always too).
    bias_learning_max_accel_mps2: float = checked(0.3, between(0.0, 100.0))
    # -, Mahalanobis gate (EKF2_EV_POS_GATE, 5 there too); at most 100 sigma: a gate that
    # wide passes everything
    innovation_gate_sigma: float = checked(5.0, between(0.0, 100.0, "(]"))
    # m, at most 100 m: the start lies within ±100 m of the setpoint per axis
    # (simulation.initial_offset_m)
    initial_position_sigma_m: float = checked(0.05, between(0.0, 100.0, "(]"))
    # m/s, at most 100 m/s (360 km/h, past any multirotor's speed)
    initial_velocity_sigma_mps: float = checked(0.1, between(0.0, 100.0, "(]"))
    initial_attitude_sigma_rad: float = checked(0.05, _angle_sigma("(]"))  # rad
    # m/s², at most 10 (about 1 g), as imu.accel_turn_on_bias
    initial_accel_bias_sigma: float = checked(0.1, between(0.0, 10.0, "(]"))
    # rad/s, error of the gyro bias the EKF takes over with, drawn per seed, and the filter's
    # initial sigma of it. The flight controller calibrates its gyro at rest before the
    # flight (PX4's gyro_calibration module, while disarmed and still): gyro noise density
    # / sqrt(T) with the bias walk over T, 0.11 mrad/s after T = 10 s with the default IMU.
    # Unlearned, a gyro bias tilts the vehicle unseen once vision is lost (0.7 mrad/s left
    # 1 s into the flight strays ~2 m in 12 s of dead reckoning); the accelerometer's is
    # learned in flight, as PX4 does, from zero. At most 1 rad/s, as imu.gyro_turn_on_bias
    # (1e300 drew a bias whose rotation is no number: a math domain error).
    initial_gyro_bias_sigma: float = checked(0.00011, between(0.0, 1.0, "(]"))
