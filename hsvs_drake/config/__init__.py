"""Scenario schema: one dataclass per component, nested in `Scenario`, loaded from YAML.

Files are read with `pydrake.common.yaml.yaml_load_typed`; before that, the raw YAML is
walked against the schema so that an unknown key or a wrong type is reported with its
full dotted path. Each field carries its own range check (`checked(default, rule)`),
beside its unit; `validate` walks them generically and then applies the few rules that
relate fields of different sections (`Scenario.check_together`). Every problem is a
`ConfigError` whose message is one line naming the field and what is allowed.
"""

# No `from __future__ import annotations`: Drake's YAML loader reads the field types.
import dataclasses as dc
import math
import re
import typing
from collections.abc import Callable
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_load_typed

from hsvs_drake.geometry.frames import GRAVITY

FEEDBACK_MODES = ("truth", "vision", "vision_ekf")
POSITION_SOURCES = ("vision", "ekf")
CAMERA_MODES = ("image", "features")
YAW_FILTERS = ("average", "none")
SMOOTHING_FILTERS = ("moving_average", "low_pass", "none")
TARGET_MOTIONS = ("static", "arm")
RATE_GYROS = ("ideal", "imu")
INTEGRATION_SCHEMES = ("runge_kutta2", "runge_kutta3", "runge_kutta5")


class ConfigError(ValueError):
    """A scenario that cannot be used; the message is one line naming the field."""


# --- Range rules, carried by each field ------------------------------------------------


@dc.dataclass(frozen=True)
class Rule:
    """A range rule: `test(value)` is true for allowed values; `allowed` says which are,
    as the end of "must be ..."."""

    test: Callable[[object], bool]
    allowed: str

    def check(self, where: str, value: object) -> None:
        if not self.test(value):
            raise ConfigError(f"{where}: {_short(value)} is not allowed; must be {self.allowed}")


@dc.dataclass(frozen=True)
class VectorRule:
    """A list of `length` entries, each obeying `item`."""

    length: int
    item: Rule

    def check(self, where: str, value: list) -> None:
        if len(value) != self.length:
            raise ConfigError(f"{where}: has {len(value)} entries; must have {self.length}")
        for i, v in enumerate(value):
            self.item.check(f"{where}[{i}]", v)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


FINITE = Rule(lambda v: _is_number(v) and math.isfinite(v), "finite")
POSITIVE = Rule(lambda v: _is_number(v) and math.isfinite(v) and v > 0, "a positive finite number")
NONNEGATIVE = Rule(lambda v: _is_number(v) and math.isfinite(v) and v >= 0, "finite and >= 0")


def between(lo: float, hi: float, closed: str = "[]") -> Rule:
    """A number in [lo, hi] (or half-open with closed="[)", "(]", "()").

    Parameters
    ----------
    lo : float
        Lower bound.
    hi : float
        Upper bound.
    closed : str, optional
        Which ends are included: "[]" (default), "[)", "(]" or "()".

    Returns
    -------
    Rule
        Allows finite numbers (not booleans) within the bounds; its `allowed` text reads
        e.g. "in [0.0, 1.0)".
    """
    left = (lambda v: v >= lo) if closed[0] == "[" else (lambda v: v > lo)
    right = (lambda v: v <= hi) if closed[1] == "]" else (lambda v: v < hi)
    return Rule(
        lambda v: _is_number(v) and math.isfinite(v) and left(v) and right(v),
        f"in {closed[0]}{lo}, {hi}{closed[1]}",
    )


def integer(lo: int, hi: int, kind: str) -> Rule:
    """An integer `kind` (e.g. "rate in Hz", "pixel count") in lo..hi.

    Parameters
    ----------
    lo : int
        Smallest allowed value.
    hi : int
        Largest allowed value.
    kind : str
        What the integer is, for the error message.

    Returns
    -------
    Rule
        Allows ints (not booleans) with lo <= value <= hi.
    """
    return Rule(
        lambda v: isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi,
        f"an integer {kind}, {lo}..{hi}",
    )


def one_of(*options) -> Rule:
    """A value equal to one of `options` (a choice of strings or numbers)."""
    return Rule(lambda v: v in options, "one of " + ", ".join(str(o) for o in options))


def vector(length: int, item: Rule = FINITE) -> VectorRule:
    """A list of `length` numbers, each obeying `item`.

    Parameters
    ----------
    length : int
        Required number of entries.
    item : Rule, optional
        Rule every entry must obey (default: FINITE).

    Returns
    -------
    VectorRule
        The rule for the whole list.
    """
    return VectorRule(length, item)


def checked(default, rule: Rule | VectorRule):
    """A dataclass field with its range rule; a callable default is a default factory.

    Parameters
    ----------
    default : object or callable
        The field's default value, or a zero-argument callable making it (e.g. a list).
    rule : Rule or VectorRule
        The range rule, stored in the field's metadata under "rule" (see `check_fields`).

    Returns
    -------
    dataclasses.Field
        The field, to assign in a dataclass body.
    """
    if callable(default):
        return dc.field(default_factory=default, metadata={"rule": rule})
    return dc.field(default=default, metadata={"rule": rule})


RATE_HZ = integer(1, 100_000, "rate in Hz")


@dc.dataclass
class VehicleConfig:
    """The quadrotor: a QAV250 racing frame carrying a Jetson TX2 and a high-speed camera."""

    mass_kg: float = checked(0.88, POSITIVE)  # kg, paper Table 1 (with battery)
    # kg·m², principal moments about FLU body axes. Assumption: a 0.88 kg, 250 mm
    # class frame with the battery and TX2 stacked on the centre plate.
    inertia_kgm2: list[float] = checked(lambda: [0.0045, 0.0045, 0.0075], vector(3, POSITIVE))
    arm_length_m: float = checked(0.125, POSITIVE)  # m, centre to motor axis (250 mm motor to motor)
    # N, per rotor. Assumption: 2205-class motor on 5" props at 4S, thrust/weight ~2.5.
    thrust_max_per_rotor_n: float = checked(5.5, POSITIVE)
    thrust_min_per_rotor_n: float = checked(0.1, NONNEGATIVE)  # N, idle thrust per rotor (assumption)
    # m, rotor drag torque per newton of thrust (assumption, 5" props).
    yaw_moment_ratio_m: float = checked(0.016, NONNEGATIVE)
    motor_time_constant_s: float = checked(0.02, POSITIVE)  # s, first-order thrust lag (assumption)
    # 1/s, rotor drag per unit mass along B_x, B_y: F = -m R diag(d_x, d_y, 0) Rᵀ v_rel
    # (Faessler, Franchi, Scaramuzza, RA-L 2018, identified about 0.5 and 0.4 1/s on a
    # 0.7 kg quadrotor). 0: no drag, the paper-reproduction scenarios' idealisation.
    rotor_drag_per_s: list[float] = checked(lambda: [0.0, 0.0], vector(2, between(0.0, 10.0)))
    # m², C_d · A of the airframe for quadratic body drag (a 250-class frame with its
    # camera and battery: C_d ≈ 1 over ≈ 0.01 m² frontal area, assumption). 0: none.
    body_drag_area_m2: float = checked(0.0, between(0.0, 1.0))

    def has_drag(self) -> bool:
        """Whether the airframe has any drag coefficient (else wind cannot act on it)."""
        return any(d > 0 for d in self.rotor_drag_per_s) or self.body_drag_area_m2 > 0

    def hover_thrust_n(self) -> float:
        """Collective thrust (N) that holds the vehicle's weight."""
        return self.mass_kg * GRAVITY

    def hover_thrust_per_rotor_n(self) -> float:
        """Per-rotor thrust (N) at hover."""
        return self.hover_thrust_n() / 4.0

    def check_together(self, where: str) -> None:
        if self.thrust_min_per_rotor_n >= self.thrust_max_per_rotor_n:
            raise ConfigError(f"{where}thrust_min_per_rotor_n: must be below {where}thrust_max_per_rotor_n")
        hover = self.hover_thrust_per_rotor_n()
        if not (self.thrust_min_per_rotor_n < hover < self.thrust_max_per_rotor_n):
            raise ConfigError(
                f"{where}thrust_max_per_rotor_n: hover needs {hover:.3f} N per rotor, "
                "which must lie strictly between the per-rotor thrust limits"
            )


@dc.dataclass
class TargetConfig:
    """The 4-LED plate and how the robot arm moves it."""

    motion: str = checked("static", one_of(*TARGET_MOTIONS))  # "static" or "arm" (back and forth)
    p_WO_m: list[float] = checked(
        lambda: [0.0, 0.0, 1.5], vector(3, between(-1000.0, 1000.0))
    )  # m, LED 1 in W
    yaw_deg: float = checked(0.0, FINITE)  # deg, heading in W of the plate normal O_z (= T_x)
    # m, in W (|.| = 0.6); a robot arm's reach
    stroke_m: list[float] = checked(lambda: [0.2, 0.4, 0.4], vector(3, between(-10.0, 10.0)))
    v_max_mps: float = checked(0.5, between(0.0, 20.0, "(]"))  # m/s, arm cruise speed (paper §6.3)
    a_max_mps2: float = checked(1.0, between(0.0, 100.0, "(]"))  # m/s², arm acceleration (paper: 0.1 or 1.0)
    dwell_s: float = checked(1.0, NONNEGATIVE)  # s, pause at each end of the stroke
    start_s: float = checked(3.0, NONNEGATIVE)  # s, time the arm starts its first leg


@dc.dataclass
class OcclusionConfig:
    """One LED hidden from the camera for a while (fault injection)."""

    led: int = checked(1, integer(1, 4, "LED number"))  # 1..4, the paper's LED numbering
    start_s: float = checked(0.0, NONNEGATIVE)  # s
    end_s: float = checked(0.0, NONNEGATIVE)  # s

    def check_together(self, where: str) -> None:
        if self.end_s < self.start_s:
            raise ConfigError(f"{where}end_s: {self.end_s!r} is not allowed; must be >= start_s")


@dc.dataclass
class CameraConfig:
    """The forward-looking global-shutter camera (XIMEA MQ003CG-CM, Theia SY110M)."""

    rate_hz: int = checked(
        350, integer(1, 10_000, "rate in Hz")
    )  # Hz, recognition rate (paper: ~350, study: 30)
    mode: str = checked(
        "image", one_of(*CAMERA_MODES)
    )  # "image": render and detect; "features": project + noise
    width_px: int = checked(648, integer(8, 8192, "pixel count"))  # px, paper Table 1
    height_px: int = checked(488, integer(8, 8192, "pixel count"))  # px, paper Table 1
    focal_length_mm: float = checked(1.7, POSITIVE)  # mm, paper Table 1
    pixel_pitch_um: float = checked(7.4, POSITIVE)  # µm, sensor datasheet (assumption)
    distortion_k1: float = checked(0.0, FINITE)  # -, OpenCV radial coefficient (0: the lens is rectified)
    distortion_k2: float = checked(0.0, FINITE)  # -
    p_BC_m: list[float] = checked(lambda: [0.08, 0.0, 0.02], vector(3))  # m, in B
    # LED rendering (assumptions: 5 mm diffused LEDs, a small optical blur).
    led_radius_m: float = checked(0.004, POSITIVE)  # m, radius of the glowing disc
    psf_sigma_px: float = checked(0.8, POSITIVE)  # px, optical blur (Gaussian sigma)
    led_peak_dn: float = checked(200.0, POSITIVE)  # DN, peak brightness of an LED blob at led_ref_depth_m
    led_ref_depth_m: float = checked(0.6, POSITIVE)  # m
    exposure_s: float = checked(0.0005, NONNEGATIVE)  # s; motion blur integrates the LED path over it
    motion_blur: bool = True
    black_level_dn: float = checked(8.0, NONNEGATIVE)  # DN, dark background
    read_noise_dn: float = checked(1.5, NONNEGATIVE)  # DN, Gaussian read noise (sigma)
    conversion_gain_e_per_dn: float = checked(4.0, POSITIVE)  # e-/DN; shot noise sigma = sqrt(signal / gain)
    # Faults.
    frame_drop_probability: float = checked(0.0, between(0.0, 1.0, "[)"))  # -, per frame
    occlusions: list[OcclusionConfig] = dc.field(default_factory=list)
    spurious_spots_per_frame: float = checked(0.0, NONNEGATIVE)  # -, mean count of reflections (Poisson)
    spurious_peak_dn: float = checked(220.0, POSITIVE)  # DN
    # Feature-level mode: pixel noise sigma. Default measured from the image pipeline
    # (tests/test_vision.py::test_feature_noise_matches_image_pipeline).
    feature_noise_px: float = checked(0.016, NONNEGATIVE)  # px

    def check_together(self, where: str) -> None:
        if self.mode == "features" and self.spurious_spots_per_frame > 0:
            raise ConfigError(
                f"{where}spurious_spots_per_frame: reflections are rendered light; they have no effect with "
                f"{where}mode: features (use mode: image)"
            )
        if self.exposure_s >= 1.0 / self.rate_hz:
            raise ConfigError(
                f"{where}exposure_s: {self.exposure_s!r} is not allowed; must be shorter than 1/rate_hz"
            )


@dc.dataclass
class VisionConfig:
    """LED detector (eq 1-3), PnP (eq 4), smoothing (eq 5) and latencies."""

    bright_threshold_dn: float = checked(40.0, POSITIVE)  # DN, pre-screen for LED pixels
    # px, odd: an even block shifts the response half a pixel
    harris_block_size: int = checked(3, one_of(3, 5, 7))
    harris_aperture: int = checked(3, one_of(3, 5, 7))  # px, Sobel aperture
    harris_k: float = checked(0.04, POSITIVE)  # -, eq 1
    # -, of the strongest response in a section
    harris_relative_threshold: float = checked(0.01, between(0.0, 1.0, "()"))
    window_half_px: int = checked(6, integer(1, 100, "pixel count"))  # px, centroid window half-size
    tracking: bool = True  # search windows around the previous points; full frame when lost
    tracking_window_half_px: int = checked(16, integer(2, 500, "pixel count"))  # px
    max_bright_pixels: int = checked(5000, integer(4, 10_000_000, "pixel count"))  # more: glare, reject
    reprojection_rms_max_px: float = checked(
        1.5, POSITIVE
    )  # px, PnP residual above which a frame is rejected
    # "moving_average" (eq 5, the paper's), "low_pass" (first order) or "none".
    smoothing: str = checked("moving_average", one_of(*SMOOTHING_FILTERS))
    moving_average_order: int = checked(
        7, integer(0, 100, "filter order")
    )  # m of eq 5 (averages m + 1 samples)
    # Hz, cutoff of the low-pass; 15 Hz lags like the m = 7 average at 350 Hz (about 10 ms).
    low_pass_cutoff_hz: float = checked(15.0, POSITIVE)
    yaw_filter: str = checked(
        "average", one_of(*YAW_FILTERS)
    )  # "average": yaw smoothed like position; "none"
    processing_delay_s: float = checked(0.0005, NONNEGATIVE)  # s, capture to estimate; must be < 1/rate_hz
    # s, estimator to flight controller (1 ms resolution; a delay line of 10 s at most)
    transport_delay_s: float = checked(0.0, between(0.0, 10.0))
    # Hz, bandwidth of the critically damped alpha-beta filter that gives `feedback: vision`
    # its velocity; set in Hz so it means the same at any rate.
    velocity_filter_hz: float = checked(4.0, POSITIVE)


@dc.dataclass
class ImuConfig:
    """IMU on the body (Drake Accelerometer + Gyroscope), sampled with noise.

    Values are assumptions for a Pixhawk 2.1-class MEMS IMU (ICM-20xxx family).
    """

    rate_hz: int = checked(250, RATE_HZ)  # Hz, paper §6.4
    accel_noise_density: float = checked(0.003, NONNEGATIVE)  # m/s²/√Hz, white noise
    gyro_noise_density: float = checked(0.0003, NONNEGATIVE)  # rad/s/√Hz, white noise
    accel_bias_random_walk: float = checked(0.0004, NONNEGATIVE)  # m/s³/√Hz
    gyro_bias_random_walk: float = checked(0.00002, NONNEGATIVE)  # rad/s²/√Hz
    accel_turn_on_bias: float = checked(0.05, NONNEGATIVE)  # m/s², sigma of the bias drawn at start
    gyro_turn_on_bias: float = checked(0.002, NONNEGATIVE)  # rad/s, sigma of the bias drawn at start
    accel_saturation: float = checked(156.9, POSITIVE)  # m/s², ±16 g
    gyro_saturation: float = checked(34.9, POSITIVE)  # rad/s, ±2000 deg/s


@dc.dataclass
class BaroConfig:
    """Barometric altimeter on the flight controller (MS5611-class): the world height
    the target-lost failsafe holds, as PX4's EKF2 always has one (EKF2_BARO_CTRL)."""

    rate_hz: int = checked(50, integer(0, 1000, "rate in Hz (0: no barometer)"))  # Hz
    noise_m: float = checked(0.05, NONNEGATIVE)  # m, sigma of each sample (PX4: EKF2_BARO_NOISE)
    # rad/s, natural frequency of the height / vertical-velocity complementary filter
    bandwidth_rad_s: float = checked(1.0, between(0.01, 100.0))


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
    initial_gyro_bias_sigma: float = checked(0.005, POSITIVE)  # rad/s


@dc.dataclass
class LinkConfig:
    """The companion-computer → flight-controller serial link (MAVLink, paper §6.4)."""

    # Hz, zero-order hold at the link rate (0: no hold, every sample passes)
    rate_hz: int = checked(120, integer(0, 100_000, "rate in Hz (0: no hold)"))
    delay_s: float = checked(0.004, between(0.0, 10.0))  # s, serial transport (1 ms resolution)


@dc.dataclass
class TargetLostConfig:
    """What the vehicle does when vision stops arriving."""

    timeout_s: float = checked(0.1, POSITIVE)  # s without a valid measurement before braking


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
class WindConfig:
    """Wind in W at the vehicle: a mean and Dryden turbulence (MIL-HDBK-1797 forms)."""

    mean_mps: list[float] = checked(lambda: [0.0, 0.0, 0.0], vector(3, between(-20.0, 20.0)))  # m/s, in W
    # m/s, std of the turbulence along the mean wind (u), across it (v) and up (w)
    turbulence_sigma_mps: list[float] = checked(lambda: [0.0, 0.0, 0.0], vector(3, between(0.0, 20.0)))
    # s, L/V of the Dryden forms: a hovering vehicle has no airspeed to divide by
    correlation_time_s: float = checked(1.0, between(0.01, 1000.0))
    rate_hz: int = checked(100, integer(1, 10_000, "rate in Hz"))  # Hz, turbulence filter update rate
    air_density_kgm3: float = checked(1.2, between(0.1, 2.0))  # kg/m³, indoor air at sea level

    def blows(self) -> bool:
        """Whether there is any wind: a non-zero mean or turbulence."""
        return any(v != 0 for v in self.mean_mps) or any(v != 0 for v in self.turbulence_sigma_mps)

    def check_together(self, where: str) -> None:
        speed = math.sqrt(sum(v * v for v in self.mean_mps))
        if speed > 20.0:
            raise ConfigError(
                f"{where}mean_mps: {speed:.1f} m/s is not allowed; the mean wind must be at most 20 m/s"
            )
        if any(s > 0 for s in self.turbulence_sigma_mps) and self.rate_hz * self.correlation_time_s < 2.0:
            raise ConfigError(
                f"{where}rate_hz: {self.rate_hz} is not allowed; must give at least 2 samples per correlation time"
            )


def _degrees(limit: float) -> VectorRule:
    return vector(3, between(-limit, limit))


@dc.dataclass
class UncertaintyConfig:
    """The true world minus what the onboard software assumes: fixed offsets and, in the
    `_sigma` twins, dispersions drawn per seed. The renderer, the plant and the IMU use
    the true values; the estimator, the EKF and the controllers the nominal ones."""

    # deg, true camera mounting relative to the nominal, roll/pitch/yaw about B's axes
    camera_rotation_deg: list[float] = checked(lambda: [0.0, 0.0, 0.0], _degrees(10.0))
    camera_rotation_sigma_deg: float = checked(0.0, between(0.0, 10.0))  # deg, per axis
    # mm, true camera position minus the nominal p_BC, in B
    camera_offset_mm: list[float] = checked(lambda: [0.0, 0.0, 0.0], vector(3, between(-50.0, 50.0)))
    camera_offset_sigma_mm: float = checked(0.0, between(0.0, 50.0))  # mm, per axis
    focal_length_percent: float = checked(0.0, between(-20.0, 20.0))  # %, true minus nominal focal length
    focal_length_sigma_percent: float = checked(0.0, between(0.0, 20.0))  # %
    # px, true principal point minus the nominal (the image centre)
    principal_point_px: list[float] = checked(lambda: [0.0, 0.0], vector(2, between(-50.0, 50.0)))
    principal_point_sigma_px: float = checked(0.0, between(0.0, 50.0))  # px, per axis
    distortion_k1: float = checked(0.0, between(-1.0, 1.0))  # -, true minus nominal radial k1
    distortion_k1_sigma: float = checked(0.0, between(0.0, 1.0))  # -
    led_position_sigma_mm: float = checked(0.0, between(0.0, 20.0))  # mm, per LED and axis, around the plate
    camera_imu_time_offset_ms: float = checked(0.0, between(-50.0, 50.0))  # ms, camera clock minus IMU clock
    camera_imu_time_offset_sigma_ms: float = checked(0.0, between(0.0, 50.0))  # ms
    imu_rotation_deg: list[float] = checked(
        lambda: [0.0, 0.0, 0.0], _degrees(10.0)
    )  # deg, IMU mounting error
    imu_rotation_sigma_deg: float = checked(0.0, between(0.0, 10.0))  # deg, per axis
    mass_percent: float = checked(0.0, between(-50.0, 50.0))  # %, true minus the controller's mass
    mass_sigma_percent: float = checked(0.0, between(0.0, 50.0))  # %
    inertia_percent: float = checked(0.0, between(-50.0, 50.0))  # %, true minus the controller's inertia
    inertia_sigma_percent: float = checked(0.0, between(0.0, 50.0))  # %, per axis
    thrust_coefficient_percent: float = checked(
        0.0, between(-50.0, 50.0)
    )  # %, thrust per command, true - model
    thrust_coefficient_sigma_percent: float = checked(0.0, between(0.0, 50.0))  # %
    motor_time_constant_percent: float = checked(0.0, between(-50.0, 200.0))  # %, true minus the model's
    motor_time_constant_sigma_percent: float = checked(0.0, between(0.0, 50.0))  # %

    def check_together(self, where: str) -> None:
        # A fixed offset plus three sigmas stays within each field's own limit.
        for fixed, sigma, limit, unit in (
            ("camera_rotation_deg", "camera_rotation_sigma_deg", 10.0, "deg"),
            ("imu_rotation_deg", "imu_rotation_sigma_deg", 10.0, "deg"),
            ("focal_length_percent", "focal_length_sigma_percent", 20.0, "%"),
        ):
            value = getattr(self, fixed)
            size = math.sqrt(sum(v * v for v in value)) if isinstance(value, list) else abs(value)
            if size + 3 * getattr(self, sigma) > limit:
                raise ConfigError(
                    f"{where}{sigma}: {size:g} {unit} fixed + 3 × {getattr(self, sigma):g} {unit} is more than "
                    f"{limit:g} {unit}; the total error must stay within {limit:g} {unit}"
                )


@dc.dataclass
class TruthFeedbackConfig:
    """`feedback: truth`: the true relative state, sampled."""

    rate_hz: int = checked(250, RATE_HZ)  # Hz


@dc.dataclass
class SetpointConfig:
    """Where the UAV holds itself relative to the target (paper §6.2)."""

    p_BT_m: list[float] = checked(lambda: [0.6, 0.1, 0.1], vector(3))  # m, LED 1 from B, in T
    yaw_deg: float = checked(0.0, FINITE)  # deg, relative yaw of B in T


@dc.dataclass
class SimulationConfig:
    """How long and how the diagram is integrated, and the initial condition."""

    duration_s: float = checked(15.0, between(0.0, 3600.0, "(]"))  # s, at most an hour
    # m, initial UAV position in T minus its setpoint position (|.| = 0.3 m).
    initial_offset_m: list[float] = checked(lambda: [0.2, -0.2, 0.1], vector(3))
    initial_yaw_offset_deg: float = checked(10.0, FINITE)  # deg
    # fixed step between the periodic events
    integration_scheme: str = checked("runge_kutta2", one_of(*INTEGRATION_SCHEMES))
    max_step_s: float = checked(0.001, POSITIVE)  # s, at most the fastest controller period
    log_rate_hz: int = checked(250, RATE_HZ)  # Hz, VectorLogSink publish rate
    # seeds every random source of the run (held as a double in the Context, and seeding
    # Drake's 32-bit generator: 0..2³²-1)
    seed: int = checked(0, integer(0, 2**32 - 1, "seed"))


@dc.dataclass
class EvaluationConfig:
    """The window over which errors are reported."""

    start_s: float = checked(3.0, NONNEGATIVE)  # s
    end_s: float = checked(0.0, NONNEGATIVE)  # s; 0 means the end of the simulation
    settle_tolerance_mm: float = checked(5.0, POSITIVE)  # mm, per axis, for the settling time
    settle_tolerance_deg: float = checked(0.5, POSITIVE)  # deg, yaw, for the settling time


@dc.dataclass
class Scenario:
    """One experiment: every component's configuration."""

    name: str = ""  # defaults to the file's stem
    feedback: str = checked("truth", one_of(*FEEDBACK_MODES))  # "truth", "vision" or "vision_ekf"
    vehicle: VehicleConfig = dc.field(default_factory=VehicleConfig)
    target: TargetConfig = dc.field(default_factory=TargetConfig)
    camera: CameraConfig = dc.field(default_factory=CameraConfig)
    vision: VisionConfig = dc.field(default_factory=VisionConfig)
    imu: ImuConfig = dc.field(default_factory=ImuConfig)
    baro: BaroConfig = dc.field(default_factory=BaroConfig)
    ekf: EkfConfig = dc.field(default_factory=EkfConfig)
    link: LinkConfig = dc.field(default_factory=LinkConfig)
    target_lost: TargetLostConfig = dc.field(default_factory=TargetLostConfig)
    # "vision": the position controller takes the smoothed vision position, as the
    # paper; "ekf": the EKF's position. Velocity and attitude come from the EKF.
    position_source: str = checked("vision", one_of(*POSITION_SOURCES))
    controller: ControllerConfig = dc.field(default_factory=ControllerConfig)
    truth_feedback: TruthFeedbackConfig = dc.field(default_factory=TruthFeedbackConfig)
    setpoint: SetpointConfig = dc.field(default_factory=SetpointConfig)
    simulation: SimulationConfig = dc.field(default_factory=SimulationConfig)
    evaluation: EvaluationConfig = dc.field(default_factory=EvaluationConfig)
    wind: WindConfig = dc.field(default_factory=WindConfig)
    uncertainty: UncertaintyConfig = dc.field(default_factory=UncertaintyConfig)

    def check_together(self, where: str = "") -> None:
        """The rules that relate fields of different sections."""
        if self.wind.blows() and not self.vehicle.has_drag():
            field = "mean_mps" if any(v != 0 for v in self.wind.mean_mps) else "turbulence_sigma_mps"
            raise ConfigError(
                f"wind.{field}: wind acts on the vehicle only through drag; "
                "set vehicle.rotor_drag_per_s or vehicle.body_drag_area_m2 above 0"
            )
        if self.controller.rate_gyro == "imu" and self.feedback == "truth":
            raise ConfigError(
                "controller.rate_gyro: 'imu' needs an IMU, which feedback: truth does not have; "
                "use feedback: vision or vision_ekf, or rate_gyro: ideal"
            )
        c, vi, m, e = self.camera, self.vision, self.simulation, self.evaluation
        if vi.processing_delay_s >= 1.0 / c.rate_hz:
            raise ConfigError(
                f"vision.processing_delay_s: {vi.processing_delay_s!r} is not allowed; must be < 1/camera.rate_hz "
                f"({1.0 / c.rate_hz:.6f} s); put the rest in vision.transport_delay_s"
            )
        fastest = max(
            self.controller.rate_rate_hz, self.controller.attitude_rate_hz, self.controller.position_rate_hz
        )
        if m.max_step_s > 1.0 / fastest + 1e-12:
            raise ConfigError(
                f"simulation.max_step_s: {m.max_step_s!r} is not allowed; must be at most the fastest controller "
                f"period ({1.0 / fastest:g} s)"
            )
        if e.start_s >= m.duration_s or (e.end_s and e.end_s <= e.start_s):
            raise ConfigError(
                "evaluation.start_s: the window must start before it ends and before simulation.duration_s"
            )
        end = min(e.end_s or m.duration_s, m.duration_s)
        if end - e.start_s < 1.0 / m.log_rate_hz:
            raise ConfigError(
                f"evaluation.start_s: the window [{e.start_s}, {end}] s holds no log sample; it must span at "
                f"least 1/simulation.log_rate_hz = {1.0 / m.log_rate_hz:g} s"
            )


# --- Loading -------------------------------------------------------------------------


def _type_name(tp: object) -> str:
    if tp is bool:
        return "a boolean"
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is str:
        return "a string"
    if dc.is_dataclass(tp):
        return "a mapping of fields"
    if typing.get_origin(tp) is list:
        item = typing.get_args(tp)[0]
        if dc.is_dataclass(item):
            return "a list of mappings of fields"
        return f"a list of {_type_name(item).split(' ', 1)[1]}s"
    return str(tp)


# YAML 1.2 numbers that PyYAML (YAML 1.1) reads as strings, e.g. 5e-4 (no dot); Drake's
# own loader reads them as numbers.
_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")


def _check_raw(node: object, schema: type, path: str) -> None:
    """Walk raw YAML against a dataclass schema; name the first bad key or type."""
    if not isinstance(node, dict):
        raise ConfigError(f"{path or 'scenario'}: expected a mapping of fields, got {_short(node)}")
    hints = typing.get_type_hints(schema)
    for key, value in node.items():
        where = f"{path}.{key}" if path else str(key)
        if key not in hints:
            allowed = ", ".join(f.name for f in dc.fields(schema))
            raise ConfigError(f"{where}: unknown key; allowed keys here: {allowed}")
        _check_value(value, hints[key], where)


def _check_value(value: object, tp: object, where: str) -> None:
    if dc.is_dataclass(tp):
        _check_raw(value, tp, where)
        return
    ok = True
    if tp is bool:
        ok = isinstance(value, bool)
    elif tp is float:
        ok = (isinstance(value, (int, float)) and not isinstance(value, bool)) or (
            isinstance(value, str) and _NUMBER.fullmatch(value) is not None
        )
    elif tp is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif tp is str:
        ok = isinstance(value, str)
    elif typing.get_origin(tp) is list:
        ok = isinstance(value, list)
        if ok:
            (item,) = typing.get_args(tp)
            for i, v in enumerate(value):
                _check_value(v, item, f"{where}[{i}]")
    if not ok and tp is bool:
        raise ConfigError(f"{where}: got {_short(value)}, expected true or false")
    if not ok:
        raise ConfigError(f"{where}: got {_short(value)}, expected {_type_name(tp)}")


def load_scenario(filename: str | Path) -> Scenario:
    """Read, type-check and range-check a scenario file; raise ConfigError if it is bad.

    Parameters
    ----------
    filename : str or Path
        The scenario's YAML file.

    Returns
    -------
    Scenario
        The scenario, every unset field at its default; its name is the file's stem
        unless the file sets one.
    """
    path = Path(filename)
    if not path.is_file():
        raise ConfigError(f"{path}: no such scenario file")
    raw = read_yaml(path)
    try:
        _check_raw(raw, Scenario, "")
        # An empty file (or only comments) is the default scenario; Drake's loader would
        # refuse its null root.
        scenario = (
            yaml_load_typed(schema=Scenario, filename=str(path), defaults=Scenario()) if raw else Scenario()
        )
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
    except (RuntimeError, ValueError, TypeError, AssertionError) as e:
        first = str(e).strip().splitlines()[0]
        raise ConfigError(f"{path}: {first}") from None
    if not scenario.name:
        scenario.name = path.stem
    try:
        validate(scenario)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
    return scenario


MAX_SCENARIO_BYTES = 1_000_000  # a scenario is a page of YAML, not a data file
MAX_YAML_NODES = 20_000  # mappings, lists and scalars, counting each alias use


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing a key given twice in one mapping (PyYAML would
    keep the last silently)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise ConfigError(
                    f"{_short(key)}: given twice (line {key_node.start_mark.line + 1}); give each key once"
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def _count_nodes(node, budget: list[int]) -> None:
    budget[0] -= 1
    if budget[0] < 0:
        raise ConfigError(f"more than {MAX_YAML_NODES} values (nested aliases?); a scenario is far smaller")
    if isinstance(node, dict):
        for k, v in node.items():
            _count_nodes(k, budget)
            _count_nodes(v, budget)
    elif isinstance(node, list):
        for v in node:
            _count_nodes(v, budget)


def read_yaml(path: Path) -> dict:
    """The raw YAML of a scenario file: UTF-8 text of bounded size, each key once, a
    bounded number of values; ConfigError naming the file otherwise."""
    size = path.stat().st_size
    if size > MAX_SCENARIO_BYTES:
        raise ConfigError(f"{path}: {size} bytes; a scenario file must be under {MAX_SCENARIO_BYTES} bytes")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(
            f"{path}: not UTF-8 text (byte {e.start}); a scenario is a YAML text file"
        ) from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot be read ({e.strerror})") from None
    try:
        raw = yaml.load(text, Loader=_UniqueKeyLoader)
        raw = {} if raw is None else raw  # an empty file (or only comments); `false` is not
        _count_nodes(raw, [MAX_YAML_NODES])
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
    except yaml.YAMLError as e:
        first = str(e).strip().splitlines()[0]
        raise ConfigError(f"{path}: not valid YAML ({_short(first, 120)})") from None
    return raw


def _short(value, limit: int = 60) -> str:
    """A value as a message shows it: its repr, cut to `limit` characters."""
    text = value if isinstance(value, str) and limit > 60 else repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


# --- Validation ----------------------------------------------------------------------


def vision_age_on_arrival_s(s: Scenario) -> float:
    """Worst age (s) of a vision measurement when it reaches the EKF.

    Processing, transport and link delays, plus one link period when the link holds samples
    (rate_hz > 0).

    Parameters
    ----------
    s : Scenario
        The scenario (its vision and link sections are read).

    Returns
    -------
    float
        The age, s.
    """
    age = s.vision.processing_delay_s + s.vision.transport_delay_s + s.link.delay_s
    if s.link.rate_hz > 0:
        age += 1.0 / s.link.rate_hz
    return age


def ekf_horizon_s(s: Scenario) -> float:
    """The EKF's fusion horizon (s): as configured, or automatic when negative.

    Automatic: the worst vision age on arrival (`vision_age_on_arrival_s`) plus one IMU period.

    Parameters
    ----------
    s : Scenario
        The scenario (its ekf, vision, link and imu sections are read).

    Returns
    -------
    float
        The horizon, s (>= 0).
    """
    if s.ekf.delay_horizon_s >= 0:
        return s.ekf.delay_horizon_s
    return vision_age_on_arrival_s(s) + 1.0 / s.imu.rate_hz


def check_fields(obj: object, where: str = "") -> None:
    """Apply every field's own rule, depth first, then the section's `check_together`.

    Parameters
    ----------
    obj : dataclass instance
        A Scenario or one of its sections.
    where : str, optional
        Dotted path prefix of `obj` in error messages, e.g. "camera." ("" at the root).

    Returns
    -------
    None
        Raises ConfigError at the first field that breaks its rule.
    """
    for f in dc.fields(obj):
        value = getattr(obj, f.name)
        path = f"{where}{f.name}"
        if dc.is_dataclass(value):
            check_fields(value, path + ".")
        elif isinstance(value, list) and value and dc.is_dataclass(value[0]):
            for i, item in enumerate(value):
                check_fields(item, f"{path}[{i}].")
        elif "rule" in f.metadata:
            f.metadata["rule"].check(path, value)
    together = getattr(obj, "check_together", None)
    if together is not None:
        together(where)


def validate(s: Scenario) -> None:
    """Range-check a Scenario; raise ConfigError naming the first bad field.

    Parameters
    ----------
    s : Scenario
        The scenario to check.

    Returns
    -------
    None
    """
    check_fields(s)
