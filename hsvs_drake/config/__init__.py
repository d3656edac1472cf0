"""Scenario schema: one dataclass per component, nested in `Scenario`, loaded from YAML.

Each field carries its own range check (`checked(default, rule)`) beside its unit;
`validate` walks them generically and then applies the few rules that relate fields of
different sections (`Scenario.check_together`). Every problem is a `ConfigError` whose
message is one line naming the field and what is allowed.

The modules, by what they hold:

- `rules`: the rule language (`Rule`, `between`, `integer`, `one_of`, `vector`,
  `checked`) and `ConfigError`;
- the schema, by the package folder it configures: `world` (vehicle, wind,
  uncertainty), `target` (the LED plate and its arm), `sensors` (camera, IMU,
  barometer, truth sampler), `vision`, `estimation` (EKF), `feedback` (serial link,
  target-lost timeout), `control` (cascade gains, setpoint) and `scenario` (the whole
  `Scenario`, simulation and evaluation settings);
- `loading`: reading a file (`load_scenario`, `read_yaml`); `validation`: range-checking (`validate`);
  `latency`: the vision-age and EKF-horizon helpers; `overrides`: setting one field
  from text (`--param`).

Everything is importable from `hsvs_drake.config` itself.
"""

from hsvs_drake.config.control import RATE_GYROS, ControllerConfig, SetpointConfig
from hsvs_drake.config.estimation import EkfConfig
from hsvs_drake.config.feedback import LinkConfig, TargetLostConfig
from hsvs_drake.config.latency import ekf_horizon_s, vision_age_on_arrival_s
from hsvs_drake.config.loading import MAX_SCENARIO_BYTES, MAX_YAML_NODES, load_scenario, read_yaml
from hsvs_drake.config.overrides import apply_value, normalize_value, normalized_values, parse_param
from hsvs_drake.config.rules import (
    FINITE,
    NONNEGATIVE,
    POSITIVE,
    RATE_HZ,
    ConfigError,
    Rule,
    VectorRule,
    between,
    checked,
    integer,
    one_of,
    vector,
)
from hsvs_drake.config.scenario import (
    FEEDBACK_MODES,
    INTEGRATION_SCHEMES,
    POSITION_SOURCES,
    EvaluationConfig,
    Scenario,
    SimulationConfig,
)
from hsvs_drake.config.sensors import (
    CAMERA_MODES,
    BaroConfig,
    CameraConfig,
    ImuConfig,
    OcclusionConfig,
    TruthFeedbackConfig,
)
from hsvs_drake.config.target import TARGET_MOTIONS, TargetConfig
from hsvs_drake.config.validation import check_fields, validate
from hsvs_drake.config.vision import SMOOTHING_FILTERS, YAW_FILTERS, VisionConfig
from hsvs_drake.config.world import UncertaintyConfig, VehicleConfig, WindConfig

__all__ = [
    "CAMERA_MODES",
    "FEEDBACK_MODES",
    "FINITE",
    "INTEGRATION_SCHEMES",
    "MAX_SCENARIO_BYTES",
    "MAX_YAML_NODES",
    "NONNEGATIVE",
    "POSITION_SOURCES",
    "POSITIVE",
    "RATE_GYROS",
    "RATE_HZ",
    "SMOOTHING_FILTERS",
    "TARGET_MOTIONS",
    "YAW_FILTERS",
    "BaroConfig",
    "CameraConfig",
    "ConfigError",
    "ControllerConfig",
    "EkfConfig",
    "EvaluationConfig",
    "ImuConfig",
    "LinkConfig",
    "OcclusionConfig",
    "Rule",
    "Scenario",
    "SetpointConfig",
    "SimulationConfig",
    "TargetConfig",
    "TargetLostConfig",
    "TruthFeedbackConfig",
    "UncertaintyConfig",
    "VectorRule",
    "VehicleConfig",
    "VisionConfig",
    "WindConfig",
    "apply_value",
    "between",
    "check_fields",
    "checked",
    "ekf_horizon_s",
    "integer",
    "load_scenario",
    "normalize_value",
    "normalized_values",
    "one_of",
    "parse_param",
    "read_yaml",
    "validate",
    "vector",
    "vision_age_on_arrival_s",
]
