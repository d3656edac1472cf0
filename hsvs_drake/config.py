"""Scenario schema: one dataclass per component, nested in `Scenario`, loaded from YAML.

Files are read with `pydrake.common.yaml.yaml_load_typed`; before that, the raw YAML is
walked against the schema so that an unknown key or a wrong type is reported with its
full dotted path, and after it `validate` applies the range checks. Every problem is a
`ConfigError` whose message is one line naming the field and what is allowed.
"""

# No `from __future__ import annotations`: Drake's YAML loader reads the field types.
import dataclasses as dc
import math
import typing
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_load_typed

from hsvs_drake.frames import GRAVITY

FEEDBACK_MODES = ("truth", "vision", "vision_ekf")
POSITION_SOURCES = ("vision", "ekf")
CAMERA_MODES = ("image", "features")
YAW_FILTERS = ("average", "none")
TARGET_MOTIONS = ("static", "arm")
INTEGRATION_SCHEMES = ("runge_kutta2", "runge_kutta3", "runge_kutta5")


class ConfigError(ValueError):
    """A scenario that cannot be used; the message is one line naming the field."""


@dc.dataclass
class VehicleConfig:
    """The quadrotor: a QAV250 racing frame carrying a Jetson TX2 and a high-speed camera."""

    mass_kg: float = 0.88  # kg, paper Table 1 (with battery)
    # kg·m², principal moments about FLU body axes. Assumption: a 0.88 kg, 250 mm
    # class frame with the battery and TX2 stacked on the centre plate.
    inertia_kgm2: list[float] = dc.field(default_factory=lambda: [0.0045, 0.0045, 0.0075])
    arm_length_m: float = 0.125  # m, centre to motor axis (250 mm motor to motor)
    # N, per rotor. Assumption: 2205-class motor on 5" props at 4S, thrust/weight ~2.5.
    thrust_max_per_rotor_n: float = 5.5
    thrust_min_per_rotor_n: float = 0.1  # N, idle thrust per rotor (assumption)
    # m, rotor drag torque per newton of thrust (assumption, 5" props).
    yaw_moment_ratio_m: float = 0.016
    motor_time_constant_s: float = 0.02  # s, first-order thrust lag (assumption)


@dc.dataclass
class TargetConfig:
    """The 4-LED plate and how the robot arm moves it."""

    motion: str = "static"  # "static" or "arm" (back and forth, trapezoidal velocity)
    p_WO_m: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 1.5])  # m, LED 1 in W
    yaw_deg: float = 0.0  # deg, heading in W of the plate normal O_z (= T_x)
    stroke_m: list[float] = dc.field(default_factory=lambda: [0.2, 0.4, 0.4])  # m, in W (|.| = 0.6)
    v_max_mps: float = 0.5  # m/s, arm cruise speed (paper §6.3)
    a_max_mps2: float = 1.0  # m/s², arm acceleration (paper: 0.1 or 1.0)
    dwell_s: float = 1.0  # s, pause at each end of the stroke
    start_s: float = 3.0  # s, time the arm starts its first leg


@dc.dataclass
class OcclusionConfig:
    """One LED hidden from the camera for a while (fault injection)."""

    led: int = 1  # 1..4, the paper's LED numbering
    start_s: float = 0.0  # s
    end_s: float = 0.0  # s


@dc.dataclass
class CameraConfig:
    """The forward-looking global-shutter camera (XIMEA MQ003CG-CM, Theia SY110M)."""

    rate_hz: int = 350  # Hz, recognition rate (paper: ~350, study: 30)
    mode: str = "image"  # "image": render and detect; "features": project + pixel noise
    width_px: int = 648  # px, paper Table 1
    height_px: int = 488  # px, paper Table 1
    focal_length_mm: float = 1.7  # mm, paper Table 1
    pixel_pitch_um: float = 7.4  # µm, sensor datasheet (assumption)
    distortion_k1: float = 0.0  # -, OpenCV radial coefficient (0: the lens is rectified)
    distortion_k2: float = 0.0  # -
    p_BC_m: list[float] = dc.field(default_factory=lambda: [0.08, 0.0, 0.02])  # m, in B
    # LED rendering (assumptions: 5 mm diffused LEDs, a small optical blur).
    led_radius_m: float = 0.004  # m, radius of the glowing disc
    psf_sigma_px: float = 0.8  # px, optical blur (Gaussian sigma)
    led_peak_dn: float = 200.0  # DN, peak brightness of an LED blob at led_ref_depth_m
    led_ref_depth_m: float = 0.6  # m
    exposure_s: float = 0.0005  # s; motion blur integrates the LED path over it
    motion_blur: bool = True
    black_level_dn: float = 8.0  # DN, dark background
    read_noise_dn: float = 1.5  # DN, Gaussian read noise (sigma)
    conversion_gain_e_per_dn: float = 4.0  # e-/DN; shot noise sigma = sqrt(signal / gain)
    # Faults.
    frame_drop_probability: float = 0.0  # -, per frame
    occlusions: list[OcclusionConfig] = dc.field(default_factory=list)
    spurious_spots_per_frame: float = 0.0  # -, mean count of reflections (Poisson)
    spurious_peak_dn: float = 220.0  # DN
    # Feature-level mode: pixel noise sigma. Default measured from the image pipeline
    # (tests/test_vision.py::test_feature_noise_matches_image_pipeline).
    feature_noise_px: float = 0.016  # px


@dc.dataclass
class VisionConfig:
    """LED detector (eq 1-3), PnP (eq 4), moving average (eq 5) and latencies."""

    bright_threshold_dn: float = 40.0  # DN, pre-screen for LED pixels
    harris_block_size: int = 3  # px, odd: an even block shifts the response half a pixel
    harris_aperture: int = 3  # px, Sobel aperture
    harris_k: float = 0.04  # -, eq 1
    harris_relative_threshold: float = 0.01  # -, of the strongest response in a section
    window_half_px: int = 6  # px, centroid window half-size around a feature
    tracking: bool = True  # search windows around the previous points; full frame when lost
    tracking_window_half_px: int = 16  # px
    max_bright_pixels: int = 5000  # more than this in a frame: glare, reject
    reprojection_rms_max_px: float = 1.5  # px, PnP residual above which a frame is rejected
    moving_average_order: int = 7  # m of eq 5 (averages m + 1 samples)
    yaw_filter: str = "average"  # "average" (same window as position) or "none"
    processing_delay_s: float = 0.0005  # s, capture to estimate; must be < 1/rate_hz
    transport_delay_s: float = 0.0  # s, estimator to flight controller (1 ms resolution)
    # Hz, bandwidth of the critically damped alpha-beta filter that gives velocity from
    # the vision position until the EKF lands; set in Hz so it means the same at any rate.
    velocity_filter_hz: float = 4.0


@dc.dataclass
class ImuConfig:
    """IMU on the body (Drake Accelerometer + Gyroscope), sampled with noise.

    Values are assumptions for a Pixhawk 2.1-class MEMS IMU (ICM-20xxx family).
    """

    rate_hz: int = 250  # Hz, paper §6.4
    accel_noise_density: float = 0.003  # m/s²/√Hz, white noise
    gyro_noise_density: float = 0.0003  # rad/s/√Hz, white noise
    accel_bias_random_walk: float = 0.0004  # m/s³/√Hz
    gyro_bias_random_walk: float = 0.00002  # rad/s²/√Hz
    accel_turn_on_bias: float = 0.05  # m/s², sigma of the bias drawn at start
    gyro_turn_on_bias: float = 0.002  # rad/s, sigma of the bias drawn at start
    accel_saturation: float = 156.9  # m/s², ±16 g
    gyro_saturation: float = 34.9  # rad/s, ±2000 deg/s


@dc.dataclass
class EkfConfig:
    """Error-state EKF in T: position, velocity, attitude, accelerometer and gyro biases."""

    # s, fusion horizon: the filter runs this far in the past so that measurements of
    # known capture time are fused when they were taken (PX4 EKF2_EV_DELAY); 0 fuses
    # every measurement as if it were current; negative: automatic, the scenario's
    # worst vision age on arrival (processing + transport + link hold and delay) plus
    # one IMU period, so a latency study needs no second knob.
    delay_horizon_s: float = -1.0
    # m/s²/√Hz: the target's own acceleration, which the IMU does not see (T is treated
    # as inertial), as process noise on the relative velocity. 0 for a static target.
    target_accel_noise: float = 0.1
    reset_after_rejections: int = 10  # consecutive gated vision samples before a reset to vision
    position_noise_m: float = 0.001  # m, per axis, of one unsmoothed vision position
    yaw_noise_rad: float = 0.002  # rad, of one vision yaw
    innovation_gate_sigma: float = 5.0  # -, Mahalanobis gate (EKF2_EV_POS_GATE)
    initial_position_sigma_m: float = 0.05  # m
    initial_velocity_sigma_mps: float = 0.1  # m/s
    initial_attitude_sigma_rad: float = 0.05  # rad
    initial_accel_bias_sigma: float = 0.1  # m/s²
    initial_gyro_bias_sigma: float = 0.005  # rad/s


@dc.dataclass
class LinkConfig:
    """The companion-computer → flight-controller serial link (MAVLink, paper §6.4)."""

    rate_hz: int = 120  # Hz, zero-order hold at the link rate (0 or the camera rate: no throttle)
    delay_s: float = 0.004  # s, serial transport (1 ms resolution)


@dc.dataclass
class TargetLostConfig:
    """What the vehicle does when vision stops arriving."""

    timeout_s: float = 0.1  # s without a valid measurement before braking


@dc.dataclass
class ControllerConfig:
    """PX4-style cascade: position P -> velocity PID -> attitude P -> rate PID -> mixer.

    Vector gains are [x, y, z] in T (or [roll, pitch, yaw] in B). Where PX4 has a
    parameter for the same quantity its name is in the comment; PX4 rate gains are in
    normalised torque, ours are angular accelerations (torque = inertia * output).
    """

    position_rate_hz: int = 250  # Hz, position and velocity loop
    attitude_rate_hz: int = 250  # Hz, attitude loop
    rate_rate_hz: int = 1000  # Hz, body-rate loop and mixer
    kp_position: list[float] = dc.field(default_factory=lambda: [2.0, 2.0, 2.0])  # 1/s, MPC_XY_P, MPC_Z_P
    kp_velocity: list[float] = dc.field(
        default_factory=lambda: [5.0, 5.0, 6.0]
    )  # 1/s, MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC
    ki_velocity: list[float] = dc.field(
        default_factory=lambda: [3.0, 3.0, 4.0]
    )  # 1/s², MPC_XY_VEL_I_ACC, MPC_Z_VEL_I_ACC
    kd_velocity: list[float] = dc.field(
        default_factory=lambda: [0.2, 0.2, 0.0]
    )  # -, MPC_XY_VEL_D_ACC, MPC_Z_VEL_D_ACC
    velocity_derivative_cutoff_hz: float = 20.0  # Hz, low-pass on the D term's velocity derivative
    max_velocity_xy_mps: float = 5.0  # m/s, MPC_XY_VEL_MAX
    max_velocity_up_mps: float = 3.0  # m/s, MPC_Z_VEL_MAX_UP
    max_velocity_down_mps: float = 1.5  # m/s, MPC_Z_VEL_MAX_DN
    max_tilt_deg: float = 45.0  # deg, MPC_TILTMAX_AIR
    thrust_min_fraction: float = 0.12  # of full collective thrust, MPC_THR_MIN
    thrust_max_fraction: float = 0.9  # of full collective thrust, MPC_THR_MAX
    kp_attitude: list[float] = dc.field(
        default_factory=lambda: [8.0, 8.0, 4.0]
    )  # 1/s, MC_ROLL_P, MC_PITCH_P, MC_YAW_P
    yaw_weight: float = 0.4  # -, MC_YAW_WEIGHT: yaw error weight against tilt
    max_rate_deg_s: list[float] = dc.field(
        default_factory=lambda: [220.0, 220.0, 200.0]
    )  # deg/s, MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, MC_YAWRATE_MAX
    kp_rate: list[float] = dc.field(
        default_factory=lambda: [25.0, 25.0, 12.0]
    )  # 1/s, MC_ROLLRATE_P, MC_PITCHRATE_P, MC_YAWRATE_P
    ki_rate: list[float] = dc.field(
        default_factory=lambda: [20.0, 20.0, 10.0]
    )  # 1/s², MC_ROLLRATE_I, MC_PITCHRATE_I, MC_YAWRATE_I
    kd_rate: list[float] = dc.field(
        default_factory=lambda: [0.15, 0.15, 0.0]
    )  # -, MC_ROLLRATE_D, MC_PITCHRATE_D, MC_YAWRATE_D
    rate_integrator_limit: list[float] = dc.field(
        default_factory=lambda: [30.0, 30.0, 10.0]
    )  # rad/s², MC_RR_INT_LIM, MC_PR_INT_LIM, MC_YR_INT_LIM


@dc.dataclass
class TruthFeedbackConfig:
    """`feedback: truth`: the true relative state, sampled."""

    rate_hz: int = 250  # Hz


@dc.dataclass
class SetpointConfig:
    """Where the UAV holds itself relative to the target (paper §6.2)."""

    p_BT_m: list[float] = dc.field(default_factory=lambda: [0.6, 0.1, 0.1])  # m, LED 1 from B, in T
    yaw_deg: float = 0.0  # deg, relative yaw of B in T


@dc.dataclass
class SimulationConfig:
    """How long and how the diagram is integrated, and the initial condition."""

    duration_s: float = 15.0  # s
    # m, initial UAV position in T minus its setpoint position (|.| = 0.3 m).
    initial_offset_m: list[float] = dc.field(default_factory=lambda: [0.2, -0.2, 0.1])
    initial_yaw_offset_deg: float = 10.0  # deg
    integration_scheme: str = "runge_kutta2"  # fixed step between the periodic events
    max_step_s: float = 0.001  # s, at most the fastest controller period
    log_rate_hz: int = 250  # Hz, VectorLogSink publish rate
    seed: int = 0  # seeds every random source of the run


@dc.dataclass
class EvaluationConfig:
    """The window over which errors are reported."""

    start_s: float = 3.0  # s
    end_s: float = 0.0  # s; 0 means the end of the simulation
    settle_tolerance_mm: float = 5.0  # mm, per axis, for the settling time
    settle_tolerance_deg: float = 0.5  # deg, yaw, for the settling time


@dc.dataclass
class Scenario:
    """One experiment: every component's configuration."""

    name: str = ""  # defaults to the file's stem
    feedback: str = "truth"  # "truth", "vision" or "vision_ekf"
    vehicle: VehicleConfig = dc.field(default_factory=VehicleConfig)
    target: TargetConfig = dc.field(default_factory=TargetConfig)
    camera: CameraConfig = dc.field(default_factory=CameraConfig)
    vision: VisionConfig = dc.field(default_factory=VisionConfig)
    imu: ImuConfig = dc.field(default_factory=ImuConfig)
    ekf: EkfConfig = dc.field(default_factory=EkfConfig)
    link: LinkConfig = dc.field(default_factory=LinkConfig)
    target_lost: TargetLostConfig = dc.field(default_factory=TargetLostConfig)
    # "vision": the position controller takes the (moving-averaged) vision position, as
    # the paper; "ekf": the EKF's position. Velocity and attitude come from the EKF.
    position_source: str = "vision"
    controller: ControllerConfig = dc.field(default_factory=ControllerConfig)
    truth_feedback: TruthFeedbackConfig = dc.field(default_factory=TruthFeedbackConfig)
    setpoint: SetpointConfig = dc.field(default_factory=SetpointConfig)
    simulation: SimulationConfig = dc.field(default_factory=SimulationConfig)
    evaluation: EvaluationConfig = dc.field(default_factory=EvaluationConfig)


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
    if typing.get_origin(tp) is list:
        return f"a list of {_type_name(typing.get_args(tp)[0]).split(' ', 1)[1]}s"
    return str(tp)


def _check_raw(node: object, schema: type, path: str) -> None:
    """Walk raw YAML against a dataclass schema; name the first bad key or type."""
    if not isinstance(node, dict):
        raise ConfigError(f"{path or 'scenario'}: expected a mapping of fields, got {node!r}")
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
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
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
        raise ConfigError(f"{where}: got {value!r}, expected true or false")
    if not ok:
        raise ConfigError(f"{where}: got {value!r}, expected {_type_name(tp)}")


def load_scenario(filename: str | Path) -> Scenario:
    """Read, type-check and range-check a scenario file; raise ConfigError if it is bad."""
    path = Path(filename)
    if not path.is_file():
        raise ConfigError(f"{path}: no such scenario file")
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        first = str(e).strip().splitlines()[0]
        raise ConfigError(f"{path}: not valid YAML ({first})") from None
    try:
        _check_raw(raw, Scenario, "")
        scenario = yaml_load_typed(schema=Scenario, filename=str(path), defaults=Scenario())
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


# --- Range checks --------------------------------------------------------------------


def _finite(where: str, value: float) -> None:
    if not math.isfinite(value):
        raise ConfigError(f"{where}: {value} is not allowed; must be finite")


def _positive(where: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{where}: {value} is not allowed; must be a positive finite number")


def _nonnegative(where: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0):
        raise ConfigError(f"{where}: {value} is not allowed; must be finite and >= 0")


def _rate(where: str, value: int, lo: int = 1, hi: int = 100_000) -> None:
    if not (isinstance(value, int) and lo <= value <= hi):
        raise ConfigError(f"{where}: {value} is not allowed; must be an integer rate in Hz, {lo}..{hi}")


def _vector(where: str, value: list[float], n: int, check=_finite) -> None:
    if len(value) != n:
        raise ConfigError(f"{where}: has {len(value)} entries; must have {n}")
    for i, v in enumerate(value):
        check(f"{where}[{i}]", v)


def _choice(where: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ConfigError(f"{where}: {value!r} is not allowed; must be one of {', '.join(allowed)}")


def vision_age_on_arrival_s(s: Scenario) -> float:
    """Worst age (s) of a vision measurement when it reaches the EKF."""
    age = s.vision.processing_delay_s + s.vision.transport_delay_s + s.link.delay_s
    if s.link.rate_hz > 0:
        age += 1.0 / s.link.rate_hz
    return age


def ekf_horizon_s(s: Scenario) -> float:
    """The EKF's fusion horizon (s): as configured, or automatic when negative."""
    if s.ekf.delay_horizon_s >= 0:
        return s.ekf.delay_horizon_s
    return vision_age_on_arrival_s(s) + 1.0 / s.imu.rate_hz


def validate(s: Scenario) -> None:
    """Range-check a Scenario; raise ConfigError naming the first bad field."""
    _choice("feedback", s.feedback, FEEDBACK_MODES)
    v = s.vehicle
    _positive("vehicle.mass_kg", v.mass_kg)
    _vector("vehicle.inertia_kgm2", v.inertia_kgm2, 3, _positive)
    _positive("vehicle.arm_length_m", v.arm_length_m)
    _positive("vehicle.thrust_max_per_rotor_n", v.thrust_max_per_rotor_n)
    _nonnegative("vehicle.thrust_min_per_rotor_n", v.thrust_min_per_rotor_n)
    if v.thrust_min_per_rotor_n >= v.thrust_max_per_rotor_n:
        raise ConfigError("vehicle.thrust_min_per_rotor_n: must be below vehicle.thrust_max_per_rotor_n")
    hover = v.mass_kg * GRAVITY / 4
    if not (v.thrust_min_per_rotor_n < hover < v.thrust_max_per_rotor_n):
        raise ConfigError(
            f"vehicle.thrust_max_per_rotor_n: hover needs {hover:.3f} N per rotor, "
            "which must lie strictly between the per-rotor thrust limits"
        )
    _nonnegative("vehicle.yaw_moment_ratio_m", v.yaw_moment_ratio_m)
    _positive("vehicle.motor_time_constant_s", v.motor_time_constant_s)

    t = s.target
    _choice("target.motion", t.motion, TARGET_MOTIONS)
    _vector("target.p_WO_m", t.p_WO_m, 3)
    _finite("target.yaw_deg", t.yaw_deg)
    _vector("target.stroke_m", t.stroke_m, 3)
    _positive("target.v_max_mps", t.v_max_mps)
    _positive("target.a_max_mps2", t.a_max_mps2)
    _nonnegative("target.dwell_s", t.dwell_s)
    _nonnegative("target.start_s", t.start_s)

    c = s.camera
    _rate("camera.rate_hz", c.rate_hz, 1, 10_000)
    _choice("camera.mode", c.mode, CAMERA_MODES)
    _finite("camera.distortion_k1", c.distortion_k1)
    _finite("camera.distortion_k2", c.distortion_k2)
    _positive("camera.led_radius_m", c.led_radius_m)
    _positive("camera.psf_sigma_px", c.psf_sigma_px)
    _positive("camera.led_peak_dn", c.led_peak_dn)
    _positive("camera.led_ref_depth_m", c.led_ref_depth_m)
    _nonnegative("camera.exposure_s", c.exposure_s)
    if c.exposure_s >= 1.0 / c.rate_hz:
        raise ConfigError(f"camera.exposure_s: {c.exposure_s} is not allowed; must be shorter than 1/rate_hz")
    _nonnegative("camera.black_level_dn", c.black_level_dn)
    _nonnegative("camera.read_noise_dn", c.read_noise_dn)
    _positive("camera.conversion_gain_e_per_dn", c.conversion_gain_e_per_dn)
    if not (0.0 <= c.frame_drop_probability < 1.0):
        raise ConfigError(
            f"camera.frame_drop_probability: {c.frame_drop_probability} is not allowed; must be in [0, 1)"
        )
    for i, o in enumerate(c.occlusions):
        if o.led not in (1, 2, 3, 4):
            raise ConfigError(f"camera.occlusions[{i}].led: {o.led} is not allowed; must be 1, 2, 3 or 4")
        _nonnegative(f"camera.occlusions[{i}].start_s", o.start_s)
        if not (math.isfinite(o.end_s) and o.end_s >= o.start_s):
            raise ConfigError(f"camera.occlusions[{i}].end_s: must be finite and >= start_s")
    _nonnegative("camera.spurious_spots_per_frame", c.spurious_spots_per_frame)
    _positive("camera.spurious_peak_dn", c.spurious_peak_dn)
    _nonnegative("camera.feature_noise_px", c.feature_noise_px)
    _rate("camera.width_px", c.width_px, 8, 100_000)
    _rate("camera.height_px", c.height_px, 8, 100_000)
    _positive("camera.focal_length_mm", c.focal_length_mm)
    _positive("camera.pixel_pitch_um", c.pixel_pitch_um)
    _vector("camera.p_BC_m", c.p_BC_m, 3)

    vi = s.vision
    _positive("vision.bright_threshold_dn", vi.bright_threshold_dn)
    if vi.harris_block_size not in (3, 5, 7):
        raise ConfigError(
            f"vision.harris_block_size: {vi.harris_block_size} is not allowed; must be 3, 5 or 7"
        )
    if vi.harris_aperture not in (3, 5, 7):
        raise ConfigError(f"vision.harris_aperture: {vi.harris_aperture} is not allowed; must be 3, 5 or 7")
    _positive("vision.harris_k", vi.harris_k)
    if not (0 < vi.harris_relative_threshold < 1):
        raise ConfigError("vision.harris_relative_threshold: must be in (0, 1)")
    _rate("vision.window_half_px", vi.window_half_px, 1, 100)
    _rate("vision.tracking_window_half_px", vi.tracking_window_half_px, 2, 500)
    _rate("vision.max_bright_pixels", vi.max_bright_pixels, 4, 10_000_000)
    _positive("vision.reprojection_rms_max_px", vi.reprojection_rms_max_px)
    if not (isinstance(vi.moving_average_order, int) and 0 <= vi.moving_average_order <= 100):
        raise ConfigError(
            f"vision.moving_average_order: {vi.moving_average_order} is not allowed; must be an integer 0..100"
        )
    _choice("vision.yaw_filter", vi.yaw_filter, YAW_FILTERS)
    _nonnegative("vision.processing_delay_s", vi.processing_delay_s)
    if vi.processing_delay_s >= 1.0 / c.rate_hz:
        raise ConfigError(
            f"vision.processing_delay_s: {vi.processing_delay_s} is not allowed; must be < 1/camera.rate_hz "
            f"({1.0 / c.rate_hz:.6f} s); put the rest in vision.transport_delay_s"
        )
    _nonnegative("vision.transport_delay_s", vi.transport_delay_s)
    _positive("vision.velocity_filter_hz", vi.velocity_filter_hz)

    im = s.imu
    _rate("imu.rate_hz", im.rate_hz)
    for name in (
        "accel_noise_density",
        "gyro_noise_density",
        "accel_bias_random_walk",
        "gyro_bias_random_walk",
        "accel_turn_on_bias",
        "gyro_turn_on_bias",
    ):
        _nonnegative(f"imu.{name}", getattr(im, name))
    _positive("imu.accel_saturation", im.accel_saturation)
    _positive("imu.gyro_saturation", im.gyro_saturation)
    e = s.ekf
    _finite("ekf.delay_horizon_s", e.delay_horizon_s)
    _nonnegative("ekf.target_accel_noise", e.target_accel_noise)
    _rate("ekf.reset_after_rejections", e.reset_after_rejections, 1, 1_000_000)
    if e.delay_horizon_s > 2.0:
        raise ConfigError(f"ekf.delay_horizon_s: {e.delay_horizon_s} is not allowed; must be <= 2 s")
    for name in (
        "position_noise_m",
        "yaw_noise_rad",
        "innovation_gate_sigma",
        "initial_position_sigma_m",
        "initial_velocity_sigma_mps",
        "initial_attitude_sigma_rad",
        "initial_accel_bias_sigma",
        "initial_gyro_bias_sigma",
    ):
        _positive(f"ekf.{name}", getattr(e, name))
    if not (isinstance(s.link.rate_hz, int) and 0 <= s.link.rate_hz <= 100_000):
        raise ConfigError(
            f"link.rate_hz: {s.link.rate_hz} is not allowed; must be an integer 0..100000 (0: no hold)"
        )
    _nonnegative("link.delay_s", s.link.delay_s)
    _positive("target_lost.timeout_s", s.target_lost.timeout_s)
    _choice("position_source", s.position_source, POSITION_SOURCES)

    k = s.controller
    _rate("controller.position_rate_hz", k.position_rate_hz)
    _rate("controller.attitude_rate_hz", k.attitude_rate_hz)
    _rate("controller.rate_rate_hz", k.rate_rate_hz)
    for name in ("kp_position", "kp_velocity", "kp_attitude", "kp_rate"):
        _vector(f"controller.{name}", getattr(k, name), 3, _nonnegative)
    for name in ("ki_velocity", "kd_velocity", "ki_rate", "kd_rate", "rate_integrator_limit"):
        _vector(f"controller.{name}", getattr(k, name), 3, _nonnegative)
    _positive("controller.velocity_derivative_cutoff_hz", k.velocity_derivative_cutoff_hz)
    _positive("controller.max_velocity_xy_mps", k.max_velocity_xy_mps)
    _positive("controller.max_velocity_up_mps", k.max_velocity_up_mps)
    _positive("controller.max_velocity_down_mps", k.max_velocity_down_mps)
    if not (0 < k.max_tilt_deg < 90):
        raise ConfigError(f"controller.max_tilt_deg: {k.max_tilt_deg} is not allowed; must be in (0, 90)")
    if not (0 <= k.thrust_min_fraction < k.thrust_max_fraction <= 1):
        raise ConfigError(
            "controller.thrust_min_fraction/thrust_max_fraction: must satisfy 0 <= min < max <= 1"
        )
    if not (0 <= k.yaw_weight <= 1):
        raise ConfigError(f"controller.yaw_weight: {k.yaw_weight} is not allowed; must be in [0, 1]")
    _vector("controller.max_rate_deg_s", k.max_rate_deg_s, 3, _positive)

    _rate("truth_feedback.rate_hz", s.truth_feedback.rate_hz)
    _vector("setpoint.p_BT_m", s.setpoint.p_BT_m, 3)
    _finite("setpoint.yaw_deg", s.setpoint.yaw_deg)

    m = s.simulation
    _positive("simulation.duration_s", m.duration_s)
    _vector("simulation.initial_offset_m", m.initial_offset_m, 3)
    _finite("simulation.initial_yaw_offset_deg", m.initial_yaw_offset_deg)
    _choice("simulation.integration_scheme", m.integration_scheme, INTEGRATION_SCHEMES)
    _positive("simulation.max_step_s", m.max_step_s)
    _rate("simulation.log_rate_hz", m.log_rate_hz)
    if m.seed < 0:
        raise ConfigError(f"simulation.seed: {m.seed} is not allowed; must be >= 0")

    e = s.evaluation
    _nonnegative("evaluation.start_s", e.start_s)
    _nonnegative("evaluation.end_s", e.end_s)
    if e.start_s >= m.duration_s or (e.end_s and e.end_s <= e.start_s):
        raise ConfigError(
            "evaluation.start_s: the window must start before it ends and before simulation.duration_s"
        )
    _positive("evaluation.settle_tolerance_mm", e.settle_tolerance_mm)
    _positive("evaluation.settle_tolerance_deg", e.settle_tolerance_deg)
