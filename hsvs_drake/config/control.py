"""Schema of the flight controller: the PX4-style cascade's rates, gains and limits, and
the setpoint it holds relative to the target."""

import dataclasses as dc

from hsvs_drake.config.rules import (
    NONNEGATIVE,
    POSITIVE,
    RATE_HZ,
    ConfigError,
    between,
    checked,
    one_of,
    vector,
)

RATE_GYROS = ("ideal", "imu")


@dc.dataclass
class ControllerConfig:
    """PX4-style cascade: position P -> velocity PID -> attitude P -> rate PID -> mixer.

    Vector gains are [x, y, z] in T (or [roll, pitch, yaw] in B). Where PX4 has a
    parameter for the same quantity its name is in the comment; PX4 rate gains are in
    normalised torque, ours are angular accelerations (torque = inertia * output).
    """

    position_rate_hz: int = checked(250, RATE_HZ)  # Hz, position and velocity loop
    attitude_rate_hz: int = checked(250, RATE_HZ)  # Hz, attitude loop
    rate_rate_hz: int = checked(1000, RATE_HZ)  # Hz, body-rate loop and mixer
    # 1/s, MPC_XY_P, MPC_Z_P
    kp_position: list[float] = checked(lambda: [2.0, 2.0, 2.0], vector(3, NONNEGATIVE))
    # 1/s, MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC
    kp_velocity: list[float] = checked(lambda: [5.0, 5.0, 6.0], vector(3, NONNEGATIVE))
    # 1/s², MPC_XY_VEL_I_ACC, MPC_Z_VEL_I_ACC
    ki_velocity: list[float] = checked(lambda: [3.0, 3.0, 4.0], vector(3, NONNEGATIVE))
    # -, MPC_XY_VEL_D_ACC, MPC_Z_VEL_D_ACC
    kd_velocity: list[float] = checked(lambda: [0.2, 0.2, 0.0], vector(3, NONNEGATIVE))
    # Hz, low-pass on the D term's velocity derivative
    velocity_derivative_cutoff_hz: float = checked(20.0, POSITIVE)
    max_velocity_xy_mps: float = checked(5.0, POSITIVE)  # m/s, MPC_XY_VEL_MAX
    max_velocity_up_mps: float = checked(3.0, POSITIVE)  # m/s, MPC_Z_VEL_MAX_UP
    max_velocity_down_mps: float = checked(1.5, POSITIVE)  # m/s, MPC_Z_VEL_MAX_DN
    max_tilt_deg: float = checked(45.0, between(0.0, 90.0, "()"))  # deg, MPC_TILTMAX_AIR
    thrust_min_fraction: float = checked(0.12, between(0.0, 1.0))  # of full collective thrust, MPC_THR_MIN
    thrust_max_fraction: float = checked(0.9, between(0.0, 1.0))  # of full collective thrust, MPC_THR_MAX
    # 1/s, MC_ROLL_P, MC_PITCH_P, MC_YAW_P
    kp_attitude: list[float] = checked(lambda: [8.0, 8.0, 4.0], vector(3, NONNEGATIVE))
    yaw_weight: float = checked(0.4, between(0.0, 1.0))  # -, MC_YAW_WEIGHT: yaw error weight against tilt
    # deg/s, MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, MC_YAWRATE_MAX
    max_rate_deg_s: list[float] = checked(lambda: [220.0, 220.0, 200.0], vector(3, POSITIVE))
    # 1/s, MC_ROLLRATE_P, MC_PITCHRATE_P, MC_YAWRATE_P
    kp_rate: list[float] = checked(lambda: [25.0, 25.0, 12.0], vector(3, NONNEGATIVE))
    # 1/s², MC_ROLLRATE_I, MC_PITCHRATE_I, MC_YAWRATE_I
    ki_rate: list[float] = checked(lambda: [20.0, 20.0, 10.0], vector(3, NONNEGATIVE))
    # -, MC_ROLLRATE_D, MC_PITCHRATE_D, MC_YAWRATE_D
    kd_rate: list[float] = checked(lambda: [0.15, 0.15, 0.0], vector(3, NONNEGATIVE))
    # rad/s², MC_RR_INT_LIM, MC_PR_INT_LIM, MC_YR_INT_LIM
    rate_integrator_limit: list[float] = checked(lambda: [30.0, 30.0, 10.0], vector(3, NONNEGATIVE))
    # What the rate loop reads: "ideal" (the true body rates) or "imu" (the IMU's gyro,
    # with its noise, biases and mounting; `feedback: vision` and `vision_ekf` only).
    rate_gyro: str = checked("ideal", one_of(*RATE_GYROS))

    def check_together(self, where: str) -> None:
        if not self.thrust_min_fraction < self.thrust_max_fraction:
            raise ConfigError(
                f"{where}thrust_min_fraction/thrust_max_fraction: must satisfy 0 <= min < max <= 1"
            )


@dc.dataclass
class SetpointConfig:
    """Where the UAV holds itself relative to the target (paper §6.2)."""

    # m, LED 1 from B, in T; within ±100 m per axis: farther, no camera resolves the plate
    # (0.21 m at 100 m is under 1 px at the paper's optics) and a study means a typo
    p_BT_m: list[float] = checked(lambda: [0.6, 0.1, 0.1], vector(3, between(-100.0, 100.0)))
    # deg, relative yaw of B in T; within ±360° (one turn either way: more is the same
    # heading, and a study means a typo)
    yaw_deg: float = checked(0.0, between(-360.0, 360.0))
