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
from hsvs_drake.config.activity import PER_AXIS, RULES, inactive_reason
from hsvs_drake.config.overrides import apply_value
from hsvs_drake.config.validation import validate
from hsvs_drake.sim.simulate import run
from hsvs_drake.studies.identity import scenario_identity

from conftest import DIAGRAMS

# Each mode: a shipped file and the edits that make it the mode (the IMU's gyro alone in
# the rate loop; a rate loop with no I term and a velocity loop with no D term).
MODES = {
    "truth": ("position_hold_truth.yaml", {}),
    "truth_no_i_rate_no_d_velocity": (
        "position_hold_truth.yaml",
        {"controller.ki_rate": [0.0, 0.0, 0.0], "controller.kd_velocity": [0.0, 0.0, 0.0]},
    ),
    "vision_features": ("position_hold_vision.yaml", {"camera.mode": "features"}),
    "vision_imu_gyro_features": (
        "position_hold_vision.yaml",
        {"camera.mode": "features", "controller.rate_gyro": "imu"},
    ),
    "vision_ekf_features": ("position_hold.yaml", {"camera.mode": "features"}),
    "vision_ekf_image": ("position_hold.yaml", {"camera.mode": "image"}),
    # the controllers on the EKF's position: the smoothing's output goes unread
    "vision_ekf_position_ekf_features": (
        "position_hold.yaml",
        {"camera.mode": "features", "position_source": "ekf"},
    ),
}
# A mode that differs from a cheaper one in one respect (rendered images, ~5x the cost of
# features; the rate loop's gyro) is walked only for the fields whose activity differs
# there: a field that acts, or does not, in both is checked in the cheaper one.
COVERED_BY = {"vision_ekf_image": "vision_ekf_features", "vision_imu_gyro_features": "vision_features"}
WORDS = (
    "none",
    "average",
    "moving_average",
    "low_pass",
    "image",
    "features",
    "ekf",
    "vision",
    "vision_ekf",
    "truth",
    "imu",
    "ideal",
    "arm",
    "static",
    "runge_kutta3",
)
# Fields that act, but on what a 0.4 s hold from the shipped start never reaches: no value
# tried changes its log (the walk below says which do not, and these say why).
ACTS_BEYOND_A_SHORT_HOLD = {
    "target.motion": "the arm starts moving at target.start_s (3 s), after the run",
    "target_lost.timeout_s": "a hold never loses the target (tests/test_long_loss.py)",
    "target_lost.escalate_after_s": "a hold never loses the target (tests/test_long_loss.py)",
    "target_lost.descent_rate_mps": "a hold never loses the target (tests/test_long_loss.py)",
    "target_lost.safe_height_m": "a hold never loses the target (tests/test_long_loss.py)",
    "ekf.reset_after_rejections": "no vision sample of a hold is gated",
    "vision.reprojection_rms_max_px": "no frame of a clean hold has a PnP residual near it",
    "vision.tracking": "a clean frame's LEDs are found alike in windows or in the whole frame",
    "vision.tracking_window_half_px": "a clean frame's LEDs are found alike in any window",
    "vision.max_bright_pixels": "only glare (camera.spurious_*) lights that many pixels",
    "imu.accel_saturation": "a hold's specific force (about 1 g) stays inside the smallest range, ±2 g",
    "imu.gyro_saturation": "a hold's body rates stay inside the smallest range, ±2 rad/s",
    "controller.max_velocity_up_mps": "the hold starts above its setpoint: it never climbs",
    "controller.thrust_min_fraction": "the hold's thrust stays near hover, 0.39 of full",
    "simulation.seed": "feedback: truth draws nothing without uncertainty dispersions or turbulence",
    "evaluation.start_s": "the evaluation window and tolerances act on the metrics, not the log",
    "evaluation.end_s": "the evaluation window and tolerances act on the metrics, not the log",
    "evaluation.settle_tolerance_mm": "the evaluation window and tolerances act on the metrics, not the log",
    "evaluation.settle_tolerance_deg": "the evaluation window and tolerances act on the metrics, not the log",
}


def _base(mode: str) -> Scenario:
    name, edits = MODES[mode]
    s = load_scenario(DIAGRAMS / name)
    for path, value in edits.items():
        *section, field = path.split(".")
        setattr(getattr(s, section[0]) if section else s, field, value)
    s.simulation.duration_s, s.evaluation.start_s = 0.4, 0.2
    validate(s)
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
    """Other values of a field's type, the nearby first, then ten times and a tenth (a
    hundredth for a list: a limit a hold reaches)."""
    if isinstance(v, bool):
        return [not v]
    if isinstance(v, int):
        return [v * 2, v + 1, max(v - 1, 1), v * 10, max(v // 10, 1)]
    if isinstance(v, float):
        return [v * 1.5 if v else 0.01, v * 0.5, 0.3, v * 10 if v else 1.0, v * 0.1]
    if isinstance(v, str):
        return [w for w in WORDS if w != v]
    if isinstance(v, list) and v and all(isinstance(x, (int, float)) for x in v):
        return [[x * 1.5 if x else 0.01 for x in v], [x * 0.7 for x in v], [x * 0.01 for x in v]]
    return []


def _same(log, reference) -> bool:
    return set(log) == set(reference) and all(np.array_equal(log[k], reference[k]) for k in log)


def _named_fields(message: str) -> list[str]:
    """The fields a ConfigError names first ("a.b: ...", "a.b/c: ...", "a.b[1]: ...")."""
    head = message.split(": ", 1)[0]
    first, *rest = head.split("/")
    section = first.split(".")[0] + "."
    return [first.split("[")[0]] + [section + r.split("[")[0] for r in rest]


def _variants(s: Scenario, section, name):
    """Copies of `s` with the field at each other allowed value, in `_other_values` order."""
    node = s if section is None else getattr(s, section)
    for value in _other_values(getattr(node, name)):
        t = copy.deepcopy(s)
        setattr(t if section is None else getattr(t, section), name, value)
        try:
            validate(t)
        except ConfigError:
            continue
        yield t


def _changed(s: Scenario, section, name):
    """A copy of `s` with the field at another allowed value (None if none is found)."""
    return next(_variants(s, section, name), None)


def test_every_rule_names_a_field_or_a_section():
    s = Scenario()
    known = {f"{a}.{b}" if a else b for a, b in _fields(s)} | {f.name for f in dc.fields(s)}
    assert [target for target, _, _ in RULES if target not in known] == []


@pytest.mark.slow
@pytest.mark.parametrize("mode", sorted(MODES))
def test_a_field_the_rules_call_inactive_leaves_the_run_as_it_is(mode):
    s = _base(mode)
    reference = run(s).log
    covering = _base(COVERED_BY[mode]) if mode in COVERED_BY else None
    checked = []
    for section, name in _fields(s):
        path = f"{section}.{name}" if section else name
        if inactive_reason(s, path) is None:
            continue
        if covering is not None and inactive_reason(covering, path) is not None:
            continue  # checked in the covering mode
        other = _changed(s, section, name)
        if other is None:
            continue
        assert _same(run(other).log, reference), f"{path} is called inactive with {mode} but changes the run"
        checked.append(path)
    # every mode has inactive fields of its own (truth: the camera, the EKF, ...); a
    # covered mode may have none beyond its covering mode's (the IMU's gyro: none)
    assert checked or covering is not None


@pytest.mark.slow
@pytest.mark.parametrize("mode", sorted(MODES))
def test_a_field_the_rules_call_active_changes_the_run(mode):
    """The converse: each field that may be set here changes a short run's log at some
    other allowed value (the accelerometer with only the gyro wired, an integrator limit
    with no I term did not), unless it acts only on what the hold never reaches."""
    s = _base(mode)
    reference = run(s).log
    # A field that acts in the covering mode too is checked there (`COVERED_BY`).
    covering = _base(COVERED_BY[mode]) if mode in COVERED_BY else None
    idle = []
    for section, name in _fields(s):
        path = f"{section}.{name}" if section else name
        if inactive_reason(s, path) is not None or path in ACTS_BEYOND_A_SHORT_HOLD:
            continue
        if covering is not None and inactive_reason(covering, path) is None:
            continue
        tried = False
        for other in _variants(s, section, name):
            tried = True
            if not _same(run(other).log, reference):
                break
        else:
            if tried:
                idle.append(path)
    assert idle == [], f"with {mode} these fields are accepted but no value tried changes the run"


@pytest.mark.parametrize("mode", sorted(MODES))
def test_a_value_is_refused_for_a_field_that_acts(mode):
    """Setting a field that acts is never refused by a rule on one that does not (a 2 kHz
    feature-level camera was refused for its exposure, which only an image has)."""
    s = _base(mode)
    wrong = []
    for section, name in _fields(s):
        path = f"{section}.{name}" if section else name
        if inactive_reason(s, path) is not None:
            continue
        for value in _other_values(getattr(s if section is None else getattr(s, section), name)):
            other = copy.deepcopy(s)
            setattr(other if section is None else getattr(other, section), name, value)
            try:
                validate(other)
            except ConfigError as e:
                wrong += [f"{path}={value!r}: {e}" for f in _named_fields(str(e)) if inactive_reason(s, f)]
    assert wrong == []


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
        ("vision_ekf", "position_source: ekf\nvision: {smoothing: none}", "vision.smoothing"),
        ("vision_ekf", "position_source: ekf\nvision: {low_pass_cutoff_hz: 5}", "vision.low_pass_cutoff_hz"),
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


def test_the_smoothing_is_refused_on_the_ekf_position_and_acts_on_the_vision_position(tmp_path):
    """With position_source: ekf the controllers read the EKF's position, which fuses each
    frame unsmoothed: `vision.smoothing: none` and `low_pass` gave byte-identical logs. It
    is refused there, naming the EKF's noise, and every smoothing field acts on vision's."""
    path = tmp_path / "s.yaml"
    path.write_text("feedback: vision_ekf\nposition_source: ekf\n")
    s = load_scenario(path)
    expected = (
        r"vision\.{} has no effect here: with position_source: ekf the controllers read the EKF's position, "
        r"which fuses each frame unsmoothed \(its noise is ekf\.position_noise_m\)$"
    )
    edits = {"smoothing": "low_pass", "moving_average_order": "3", "low_pass_cutoff_hz": "5"}
    for field, value in edits.items():
        with pytest.raises(ConfigError, match=f"^--param vision\\.{field}={value}: {expected.format(field)}"):
            apply_value(s, f"vision.{field}", value)
    assert apply_value(s, "ekf.position_noise_m", "0.002").ekf.position_noise_m == 0.002
    vision = apply_value(s, "position_source", "vision")
    assert apply_value(vision, "vision.moving_average_order", "3").vision.moving_average_order == 3
    low_pass = apply_value(vision, "vision.smoothing", "low_pass")
    assert apply_value(low_pass, "vision.low_pass_cutoff_hz", "5").vision.low_pass_cutoff_hz == 5.0


def test_param_names_the_field_that_acts_instead():
    s = load_scenario(DIAGRAMS / "position_hold_vision.yaml")
    with pytest.raises(ConfigError, match=r"link\.delay_s has no effect here: .*vision\.transport_delay_s"):
        apply_value(s, "link.delay_s", "0.2")
    assert apply_value(s, "vision.transport_delay_s", "0.2").vision.transport_delay_s == 0.2


# --- a per-axis field's entry that acts on nothing (`PER_AXIS`) --------------------------


def test_every_per_axis_rule_names_two_list_fields_of_one_length():
    s = Scenario()
    for field, through, _ in PER_AXIS:
        values = [getattr(getattr(s, f.split(".")[0]), f.split(".")[1]) for f in (field, through)]
        assert all(isinstance(v, list) for v in values) and len(values[0]) == len(values[1]), field


def test_an_integrator_limit_is_refused_only_on_the_axis_without_an_i_term(tmp_path):
    """`ki_rate: [0.2, 0.2, 0]` took any z limit (the rule asked whether any axis had an I
    term): the z limit acts on nothing there and is refused by name, the x and y limits act."""
    path = tmp_path / "s.yaml"
    text = "feedback: truth\ncontroller: {ki_rate: [0.2, 0.2, 0], rate_integrator_limit: %s}\n"
    expected = r"controller\.rate_integrator_limit\[2\] has no effect here: controller\.ki_rate\[2\] is zero"
    path.write_text(text % "[5.0, 7.0, 5.0]")
    with pytest.raises(ConfigError, match=expected):
        load_scenario(path)
    path.write_text(text % "[5.0, 7.0, 10.0]")  # z at its default: the x and y limits act
    s = load_scenario(path)
    assert apply_value(s, "controller.rate_integrator_limit[1]", "3").controller.rate_integrator_limit[1] == 3
    with pytest.raises(ConfigError, match=rf"^--param controller\.rate_integrator_limit\[2\]=3: {expected}"):
        apply_value(s, "controller.rate_integrator_limit[2]", "3")


def _entry_variants(s: Scenario, field: str, i: int):
    """Copies of `s` with entry `i` of the list `field` at each other allowed value."""
    section, name = field.split(".")
    for value in _other_values(getattr(getattr(s, section), name)[i]):
        t = copy.deepcopy(s)
        getattr(getattr(t, section), name)[i] = value
        try:
            validate(t)
        except ConfigError:
            continue
        yield t


@pytest.mark.slow
@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("rule", PER_AXIS, ids=lambda rule: rule[0])
def test_an_entry_the_rules_call_inactive_leaves_the_run_as_it_is_and_the_others_act(rule, axis):
    """The walk of the per-axis rules: with the field an entry acts through zero on one
    axis, that entry is inactive and no other value of it changes a short run's log, while
    the field acts (on the other axes) and each other entry changes it at some value."""
    field, through, _ = rule
    s = _base("truth")
    section, name = through.split(".")
    getattr(getattr(s, section), name)[axis] = 0.0
    validate(s)
    reference = run(s).log
    assert inactive_reason(s, field) is None
    for i in range(len(getattr(getattr(s, section), name))):
        path = f"{field}[{i}]"
        inactive = inactive_reason(s, path) is not None
        assert inactive == (i == axis), path
        same = [_same(run(t).log, reference) for t in _entry_variants(s, field, i)]
        assert same and (all(same) if inactive else not all(same)), (path, same)


# --- a file's field that a --param or grid value switches off --------------------------

EKF_WITH_LINK = "feedback: vision_ekf\nlink: {delay_s: 0.01}\n"
VISION_WITH_ORDER = "feedback: vision\nvision: {moving_average_order: 5}\n"
EKF_WITH_LOW_PASS = "feedback: vision_ekf\nvision: {smoothing: low_pass, low_pass_cutoff_hz: 5}\n"


@pytest.mark.parametrize(
    "text, param, value, expected",
    [
        (EKF_WITH_LINK, "feedback", "vision", r"link\.delay_s \(set in the scenario file\) has no effect here: "
         r"feedback: vision has no serial link: its latency is vision\.transport_delay_s"),
        (VISION_WITH_ORDER, "vision.smoothing", "none",
         r"vision\.moving_average_order \(set in the scenario file\) has no effect here: vision\.smoothing is none"),
        (EKF_WITH_LOW_PASS, "position_source", "ekf", r"vision\.smoothing \(set in the scenario file\) has no "
         r"effect here: with position_source: ekf the controllers read the EKF's position"),
        ("feedback: vision\ncontroller: {rate_gyro: imu}\nimu: {gyro_noise_density: 0.001}\n",
         "controller.rate_gyro", "ideal", r"imu\.gyro_noise_density \(set in the scenario file\) has no effect"),
        ("feedback: truth\ncontroller: {rate_integrator_limit: [30.0, 5.0, 5.0]}\n", "controller.ki_rate[0]", "0",
         None),  # the other axes' I terms still act, and x's limit is its default: the limit does
        ("feedback: truth\ncontroller: {rate_integrator_limit: [5.0, 5.0, 5.0]}\n", "controller.ki_rate[0]", "0",
         r"controller\.rate_integrator_limit\[0\] \(set in the scenario file\) has no effect here: "
         r"controller\.ki_rate\[0\] is zero \(no I term on that axis to limit\); leave it at its default 30"),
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
