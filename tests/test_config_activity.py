"""A field that has no effect in the scenario's configuration is refused (in files and
--param), and every "no effect" the rules claim holds in simulation: setting such a field
to another allowed value leaves a short run's log exactly as it was."""

import copy
import dataclasses as dc
import pickle
import re
import textwrap

import numpy as np
import pytest

from hsvs_drake.config import ConfigError, Scenario, load_scenario
from hsvs_drake.config.activity import RULES, inactive_reason
from hsvs_drake.config.overrides import apply_value
from hsvs_drake.config.validation import validate
from hsvs_drake.sim.simulate import run
from hsvs_drake.studies.identity import scenario_identity

from conftest import DIAGRAMS

MODES = {
    "truth": ("position_hold_truth.yaml", None),
    "vision_features": ("position_hold_vision.yaml", "features"),
    "vision_ekf_features": ("position_hold.yaml", "features"),
    "vision_ekf_image": ("position_hold.yaml", "image"),
}
WORDS = (
    "none",
    "average",
    "moving_average",
    "low_pass",
    "image",
    "features",
    "ekf",
    "vision",
    "imu",
    "ideal",
    "arm",
    "static",
)


def _base(mode: str) -> Scenario:
    name, camera = MODES[mode]
    s = load_scenario(DIAGRAMS / name)
    if camera:
        s.camera.mode = camera
    s.simulation.duration_s, s.evaluation.start_s = 0.4, 0.2
    return s


def _fields(s: Scenario):
    for f in dc.fields(s):
        node = getattr(s, f.name)
        if dc.is_dataclass(node):
            for g in dc.fields(node):
                yield f.name, g.name
        elif f.name != "name":
            yield None, f.name


def _other_values(v):
    if isinstance(v, bool):
        return [not v]
    if isinstance(v, int):
        return [v * 2, v + 1, max(v - 1, 1)]
    if isinstance(v, float):
        return [v * 1.5 if v else 0.01, v * 0.5, 0.3]
    if isinstance(v, str):
        return [w for w in WORDS if w != v]
    if isinstance(v, list) and v and all(isinstance(x, (int, float)) for x in v):
        return [[x * 1.5 if x else 0.01 for x in v], [x * 0.7 for x in v]]
    return []


def _changed(s: Scenario, section, name):
    """A copy of `s` with the field at another allowed value (None if none is found)."""
    node = s if section is None else getattr(s, section)
    for value in _other_values(getattr(node, name)):
        t = copy.deepcopy(s)
        setattr(t if section is None else getattr(t, section), name, value)
        try:
            validate(t)
        except ConfigError:
            continue
        return t
    return None


def test_every_rule_names_a_field_or_a_section():
    s = Scenario()
    known = {f"{a}.{b}" if a else b for a, b in _fields(s)} | {f.name for f in dc.fields(s)}
    assert [target for target, _, _ in RULES if target not in known] == []


@pytest.mark.slow
@pytest.mark.parametrize("mode", sorted(MODES))
def test_a_field_the_rules_call_inactive_leaves_the_run_as_it_is(mode):
    s = _base(mode)
    reference = run(s).log
    checked = []
    for section, name in _fields(s):
        path = f"{section}.{name}" if section else name
        if inactive_reason(s, path) is None:
            continue
        other = _changed(s, section, name)
        if other is None:
            continue
        log = run(other).log
        same = set(log) == set(reference) and all(np.array_equal(log[k], reference[k]) for k in log)
        assert same, f"{path} is called inactive with {mode} but changes the run"
        checked.append(path)
    assert checked  # every mode has inactive fields (truth: the camera, the EKF, ...)


@pytest.mark.parametrize(
    "mode, text, field",
    [
        ("vision", "link: {delay_s: 10.0}", "link.delay_s"),
        ("vision", "ekf: {position_noise_m: 0.01}", "ekf.position_noise_m"),
        ("truth", "camera: {rate_hz: 120}", "camera.rate_hz"),
        ("truth", "vision: {transport_delay_s: 0.01}", "vision.transport_delay_s"),
        ("vision_ekf", "vision: {velocity_filter_hz: 3.0}", "vision.velocity_filter_hz"),
        ("vision_ekf", "truth_feedback: {rate_hz: 500}", "truth_feedback.rate_hz"),
        ("vision_ekf", "camera: {mode: features, read_noise_dn: 3.0}", "camera.read_noise_dn"),
        ("vision_ekf", "vision: {smoothing: none, moving_average_order: 3}", "vision.moving_average_order"),
        ("vision", "position_source: ekf", "position_source"),
        (
            "vision",
            "controller: {rate_gyro: imu}\nimu: {accel_noise_density: 0.5}",
            "imu.accel_noise_density",
        ),
        ("vision", "controller: {rate_gyro: imu}\nimu: {accel_saturation: 50.0}", "imu.accel_saturation"),
        ("vision", "imu: {gyro_noise_density: 0.001}", "imu.gyro_noise_density"),
        (
            "truth",
            "controller: {ki_rate: [0, 0, 0], rate_integrator_limit: [1.0, 1.0, 1.0]}",
            "controller.rate_integrator_limit",
        ),
    ],
)
def test_a_file_that_sets_an_inactive_field_is_one_line_naming_it(tmp_path, mode, text, field):
    path = tmp_path / "s.yaml"
    path.write_text(textwrap.dedent(f"feedback: {mode}\n{text}\n"))
    with pytest.raises(ConfigError, match=rf"{field} has no effect here: "):
        load_scenario(path)


def test_param_names_the_field_that_acts_instead():
    s = load_scenario(DIAGRAMS / "position_hold_vision.yaml")
    with pytest.raises(ConfigError, match=r"link\.delay_s has no effect here: .*vision\.transport_delay_s"):
        apply_value(s, "link.delay_s", "0.2")
    assert apply_value(s, "vision.transport_delay_s", "0.2").vision.transport_delay_s == 0.2


def test_the_features_camera_runs_at_2_khz_and_still_refuses_an_exposure(tmp_path):
    path = tmp_path / "s.yaml"
    fast = "feedback: vision\ncamera: {rate_hz: 2500, mode: features}\nvision: {processing_delay_s: 0.0003}\n"
    path.write_text(fast)
    assert load_scenario(path).camera.rate_hz == 2500
    path.write_text(fast.replace("mode: features", "mode: features, exposure_s: 0.0001"))
    with pytest.raises(ConfigError, match="camera.exposure_s has no effect here: with camera.mode: features"):
        load_scenario(path)
    path.write_text(fast.replace("mode: features", "mode: image"))  # an image is exposed: 0.5 ms > 0.4 ms
    with pytest.raises(ConfigError, match=r"camera\.exposure_s: 0\.0005 is not allowed; must be shorter"):
        load_scenario(path)


# --- a file's field that a --param or grid value switches off --------------------------

EKF_WITH_LINK = "feedback: vision_ekf\nlink: {delay_s: 0.01}\n"
VISION_WITH_ORDER = "feedback: vision\nvision: {moving_average_order: 5}\n"


@pytest.mark.parametrize(
    "text, param, value, expected",
    [
        (EKF_WITH_LINK, "feedback", "vision", r"link\.delay_s \(set in the scenario file\) has no effect here: "
         r"feedback: vision has no serial link: its latency is vision\.transport_delay_s"),
        (VISION_WITH_ORDER, "vision.smoothing", "none",
         r"vision\.moving_average_order \(set in the scenario file\) has no effect here: vision\.smoothing is none"),
        ("feedback: vision\ncontroller: {rate_gyro: imu}\nimu: {gyro_noise_density: 0.001}\n",
         "controller.rate_gyro", "ideal", r"imu\.gyro_noise_density \(set in the scenario file\) has no effect"),
        ("feedback: truth\ncontroller: {rate_integrator_limit: [5.0, 5.0, 5.0]}\n", "controller.ki_rate[0]", "0",
         None),  # the other axes' I terms still act: the limit does
    ],
)  # fmt: skip
def test_a_param_that_switches_off_a_field_the_file_set_is_refused(tmp_path, text, param, value, expected):
    path = tmp_path / "s.yaml"
    path.write_text(text)
    s = load_scenario(path)
    if expected is None:
        apply_value(s, param, value)
        return
    with pytest.raises(ConfigError, match=rf"^--param {re.escape(param)}={value}: {expected}"):
        apply_value(s, param, value)


def test_only_the_fields_the_user_wrote_are_checked_not_the_defaults(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("feedback: vision_ekf\n")  # link, ekf, imu at their defaults
    assert apply_value(load_scenario(path), "feedback", "vision").feedback == "vision"
    assert apply_value(Scenario(feedback="vision_ekf"), "feedback", "vision").feedback == "vision"


def test_a_field_an_earlier_param_set_is_named_with_that_param(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("feedback: vision\n")
    s = apply_value(load_scenario(path), "vision.moving_average_order", "3")
    with pytest.raises(
        ConfigError, match=r"moving_average_order \(set in --param vision\.moving_average_order=3\)"
    ):
        apply_value(s, "vision.smoothing", "low_pass")


def test_what_the_user_wrote_is_not_part_of_a_runs_identity(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(VISION_WITH_ORDER)
    s = load_scenario(path)
    bare = copy.deepcopy(s)
    bare.user_set = ()
    assert s.user_set == (
        ("feedback", "the scenario file"),
        ("vision.moving_average_order", "the scenario file"),
    )
    assert scenario_identity(s, 1) == scenario_identity(bare, 1)
    assert pickle.loads(pickle.dumps(s)).user_set == s.user_set  # a spawn worker checks the same
