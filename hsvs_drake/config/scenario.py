"""The whole scenario: every component's section, the integration and evaluation
settings, and the rules that relate fields of different sections."""

import dataclasses as dc
import unicodedata

from hsvs_drake.config.control import ControllerConfig, SetpointConfig
from hsvs_drake.config.estimation import EkfConfig
from hsvs_drake.config.feedback import LinkConfig, TargetLostConfig
from hsvs_drake.config.rules import (
    NONNEGATIVE,
    POSITIVE,
    RATE_HZ,
    STEP_S,
    ConfigError,
    Rule,
    between,
    checked,
    integer,
    one_of,
    vector,
)
from hsvs_drake.config.sensors import BaroConfig, CameraConfig, ImuConfig, TruthFeedbackConfig
from hsvs_drake.config.target import TargetConfig
from hsvs_drake.config.vision import VisionConfig
from hsvs_drake.config.world import UncertaintyConfig, VehicleConfig, WindConfig

# The least a drawn mass, inertia, thrust or motor lag may be, as a fraction of the
# nominal (`hsvs_drake.world.uncertainty.MIN_FACTOR`; a test keeps the two equal).
TRUE_WORLD_MIN_FACTOR = 0.1
FEEDBACK_MODES = ("truth", "vision", "vision_ekf")
POSITION_SOURCES = ("vision", "ekf")
INTEGRATION_SCHEMES = ("runge_kutta2", "runge_kutta3", "runge_kutta5")
# A name is free text, shown in figure titles, tables and messages: a control character
# has no glyph (NUL ran, with matplotlib's "Glyph 0 missing" warning on stderr) and breaks
# the line it is printed in (a line break, ESC).
NAME = Rule(
    lambda v: isinstance(v, str) and not any(unicodedata.category(c) == "Cc" for c in v),
    "text without control characters (Unicode category Cc: NUL, tab, line breaks, ESC, ...);"
    " without name: it is the file's stem",
)


@dc.dataclass
class SimulationConfig:
    """How long and how the diagram is integrated, and the initial condition."""

    duration_s: float = checked(15.0, between(0.0, 3600.0, "(]"))  # s, at most an hour
    # m, initial UAV position in T minus its setpoint position (|.| = 0.3 m); within ±100 m
    # per axis (at the controller's 5 m/s, 20 s to close; beyond, a typo, not a start)
    initial_offset_m: list[float] = checked(lambda: [0.2, -0.2, 0.1], vector(3, between(-100.0, 100.0)))
    # deg, within ±180°: a yaw offset is a heading error, beyond half a turn the same one
    initial_yaw_offset_deg: float = checked(10.0, between(-180.0, 180.0))
    # fixed step between the periodic events
    integration_scheme: str = checked("runge_kutta2", one_of(*INTEGRATION_SCHEMES))
    max_step_s: float = checked(0.001, STEP_S)  # s, at most the fastest controller period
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

    name: str = checked("", NAME)  # defaults to the file's stem
    feedback: str = checked("truth", one_of(*FEEDBACK_MODES))  # "truth", "vision" or "vision_ekf"
    # "vision": the position controller takes the smoothed vision position, as the
    # paper; "ekf": the EKF's position. Velocity and attitude come from the EKF.
    position_source: str = checked("vision", one_of(*POSITION_SOURCES))
    vehicle: VehicleConfig = dc.field(default_factory=VehicleConfig)
    target: TargetConfig = dc.field(default_factory=TargetConfig)
    camera: CameraConfig = dc.field(default_factory=CameraConfig)
    vision: VisionConfig = dc.field(default_factory=VisionConfig)
    imu: ImuConfig = dc.field(default_factory=ImuConfig)
    baro: BaroConfig = dc.field(default_factory=BaroConfig)
    ekf: EkfConfig = dc.field(default_factory=EkfConfig)
    link: LinkConfig = dc.field(default_factory=LinkConfig)
    target_lost: TargetLostConfig = dc.field(default_factory=TargetLostConfig)
    controller: ControllerConfig = dc.field(default_factory=ControllerConfig)
    truth_feedback: TruthFeedbackConfig = dc.field(default_factory=TruthFeedbackConfig)
    setpoint: SetpointConfig = dc.field(default_factory=SetpointConfig)
    simulation: SimulationConfig = dc.field(default_factory=SimulationConfig)
    evaluation: EvaluationConfig = dc.field(default_factory=EvaluationConfig)
    wind: WindConfig = dc.field(default_factory=WindConfig)
    uncertainty: UncertaintyConfig = dc.field(default_factory=UncertaintyConfig)
    # The fields the user wrote, ((path, where), ...): the file's (`load_scenario`), then each
    # `--param` or grid value's (`apply_value`), so that a later value that makes one of them
    # inactive is refused as the same edit in the file would be. Not a schema field (no
    # annotation): outside `dc.asdict`, so no run's identity changes; deepcopy and pickling
    # keep it. The class's empty tuple stands for a scenario built in code.
    user_set = ()

    def _check_motor_lag(self) -> None:
        """The motor lag's pole, -1/tau, integrated at the fixed step h = max_step_s: explicit
        Runge-Kutta 2 is stable for h <= 2 tau (0.4 ms at 1 ms diverged, 0.1 ms overflowed),
        for the true tau, which `uncertainty` may draw down to a tenth of the nominal
        (`hsvs_drake.world.uncertainty.MIN_FACTOR`, `TRUE_WORLD_MIN_FACTOR` here)."""
        u, h = self.uncertainty, self.simulation.max_step_s
        lowest = 1.0 + u.motor_time_constant_percent / 100.0
        if u.motor_time_constant_sigma_percent > 0:
            lowest = TRUE_WORLD_MIN_FACTOR  # a tail draw reaches the floor
        lowest = max(lowest, TRUE_WORLD_MIN_FACTOR)
        tau = self.vehicle.motor_time_constant_s
        if tau * lowest < h / 2:
            drawn = f" (uncertainty draws it down to {lowest:g} x nominal)" if lowest < 1 else ""
            raise ConfigError(
                f"vehicle.motor_time_constant_s: {tau!r} is not allowed with simulation.max_step_s {h!r}; the true"
                f" lag{drawn} must be at least max_step_s / 2 for the fixed step to integrate it: at least"
                f" {h / 2 / lowest:g} s, or a smaller max_step_s"
            )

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
        self._check_motor_lag()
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
        if e.end_s > m.duration_s:
            raise ConfigError(
                f"evaluation.end_s: {e.end_s!r} is not allowed; must be at most simulation.duration_s "
                f"({m.duration_s:g} s), or 0 for the end of the simulation"
            )
        end = e.end_s or m.duration_s
        if end - e.start_s < 1.0 / m.log_rate_hz:
            raise ConfigError(
                f"evaluation.start_s: the window [{e.start_s}, {end}] s holds no log sample; it must span at "
                f"least 1/simulation.log_rate_hz = {1.0 / m.log_rate_hz:g} s"
            )
