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
    # A gain k (1/s) of a loop sampled at f Hz that acts on an integrator (each loop
    # below commands the derivative of what it measures) must keep k < 2 f: the sampled
    # loop's pole 1 - k/f lies on or outside the unit circle from k = 2 f on, so no hold
    # exists whatever the rest of the cascade does; an integral gain (1/s²) likewise
    # keeps ki < 4 f² (Jury's test of the PI loop on an integrator). `check_together`
    # refuses gains past these (1e308 overflowed to NaN forces and numpy warnings).
    # 1/s, MPC_XY_P, MPC_Z_P; < 2 position_rate_hz
    kp_position: list[float] = checked(lambda: [2.0, 2.0, 2.0], vector(3, NONNEGATIVE))
    # 1/s, MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC; < 2 position_rate_hz
    kp_velocity: list[float] = checked(lambda: [5.0, 5.0, 6.0], vector(3, NONNEGATIVE))
    # 1/s², MPC_XY_VEL_I_ACC, MPC_Z_VEL_I_ACC; < 4 position_rate_hz²
    ki_velocity: list[float] = checked(lambda: [3.0, 3.0, 4.0], vector(3, NONNEGATIVE))
    # -, MPC_XY_VEL_D_ACC, MPC_Z_VEL_D_ACC
    kd_velocity: list[float] = checked(lambda: [0.2, 0.2, 0.0], vector(3, NONNEGATIVE))
    # Hz, low-pass on the D term's velocity derivative
    velocity_derivative_cutoff_hz: float = checked(20.0, POSITIVE)
    # Velocity limits within about PX4's parameter ranges, widened (MPC_XY_VEL_MAX 0-20,
    # MPC_Z_VEL_MAX_UP 0.5-8, MPC_Z_VEL_MAX_DN 0.5-4 m/s): below 5 cm/s a vehicle cannot
    # servo (1e-300 "never descends" was accepted), above 30 m/s no multirotor this size flies.
    max_velocity_xy_mps: float = checked(5.0, between(0.05, 30.0))  # m/s, MPC_XY_VEL_MAX
    max_velocity_up_mps: float = checked(3.0, between(0.05, 30.0))  # m/s, MPC_Z_VEL_MAX_UP
    max_velocity_down_mps: float = checked(1.5, between(0.05, 30.0))  # m/s, MPC_Z_VEL_MAX_DN
    max_tilt_deg: float = checked(45.0, between(0.0, 90.0, "()"))  # deg, MPC_TILTMAX_AIR
    thrust_min_fraction: float = checked(0.12, between(0.0, 1.0))  # of full collective thrust, MPC_THR_MIN
    thrust_max_fraction: float = checked(0.9, between(0.0, 1.0))  # of full collective thrust, MPC_THR_MAX
    # 1/s, MC_ROLL_P, MC_PITCH_P, MC_YAW_P; < 2 attitude_rate_hz
    kp_attitude: list[float] = checked(lambda: [8.0, 8.0, 4.0], vector(3, NONNEGATIVE))
    yaw_weight: float = checked(0.4, between(0.0, 1.0))  # -, MC_YAW_WEIGHT: yaw error weight against tilt
    # deg/s, MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, MC_YAWRATE_MAX
    # (PX4: 0-1800 deg/s; the gyro saturates at 2000 deg/s)
    max_rate_deg_s: list[float] = checked(lambda: [220.0, 220.0, 200.0], vector(3, between(1.0, 3600.0)))
    # 1/s, MC_ROLLRATE_P, MC_PITCHRATE_P, MC_YAWRATE_P; < 2 rate_rate_hz
    kp_rate: list[float] = checked(lambda: [25.0, 25.0, 12.0], vector(3, NONNEGATIVE))
    # 1/s², MC_ROLLRATE_I, MC_PITCHRATE_I, MC_YAWRATE_I; < 4 rate_rate_hz²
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
        self._check_sampled_gains(where)

    def _check_sampled_gains(self, where: str) -> None:
        """Refuse a gain past its sampled loop's stability bound (see the fields' comment)."""
        loops = (
            ("kp_position", "position_rate_hz", 1),
            ("kp_velocity", "position_rate_hz", 1),
            ("ki_velocity", "position_rate_hz", 2),
            ("kp_attitude", "attitude_rate_hz", 1),
            ("kp_rate", "rate_rate_hz", 1),
            ("ki_rate", "rate_rate_hz", 2),
        )
        for gain, rate, order in loops:
            f = getattr(self, rate)
            bound = 2.0 * f if order == 1 else 4.0 * f * f
            worst = max(getattr(self, gain))
            if not worst < bound:
                law = f"2 x {rate}" if order == 1 else f"4 x {rate}²"
                raise ConfigError(
                    f"{where}{gain}: {worst:g} is past the sampled loop's stability bound "
                    f"{law} = {bound:g} (no hold exists at or beyond it); allowed: below {bound:g}"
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
