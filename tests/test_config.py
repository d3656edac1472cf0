"""Scenario loading: every shipped file loads; bad files give one line naming the field."""

import dataclasses as dc
import re
import subprocess
import sys

import pytest

from hsvs_drake.cli import main
from hsvs_drake.config import ConfigError, Scenario, load_scenario, validate

from conftest import DIAGRAMS


def test_defaults_are_valid():
    validate(Scenario())


@pytest.mark.parametrize("path", sorted(DIAGRAMS.glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_scenarios_load(path):
    s = load_scenario(path)
    assert s.name == path.stem


def test_values_from_file_override_defaults(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("controller:\n  rate_rate_hz: 500\nsetpoint:\n  p_BT_m: [0.7, 0.0, 0.2]\n")
    s = load_scenario(f)
    assert s.controller.rate_rate_hz == 500
    assert s.setpoint.p_BT_m == [0.7, 0.0, 0.2]
    assert s.controller.position_rate_hz == Scenario().controller.position_rate_hz


BAD = {
    "unknown_key": ("controller:\n  kp_pos: [1, 1, 1]\n", "controller.kp_pos: unknown key"),
    "unknown_top": ("bogus: 1\n", "bogus: unknown key"),
    "wrong_type": (
        "controller:\n  rate_rate_hz: 2.5\n",
        "controller.rate_rate_hz: got 2.5, expected an integer",
    ),
    "negative_rate": ("truth_feedback:\n  rate_hz: -250\n", "truth_feedback.rate_hz: -250 is not allowed"),
    "zero_rate": ("controller:\n  position_rate_hz: 0\n", "controller.position_rate_hz: 0 is not allowed"),
    "non_numeric": ("vehicle:\n  mass_kg: heavy\n", "vehicle.mass_kg: got 'heavy', expected a number"),
    "non_numeric_list": ("setpoint:\n  p_BT_m: [0.6, x, 0.1]\n", "setpoint.p_BT_m[1]: got 'x'"),
    "negative_mass": ("vehicle:\n  mass_kg: -1.0\n", "vehicle.mass_kg: -1.0 is not allowed"),
    "zero_time_constant": ("vehicle:\n  motor_time_constant_s: 0.0\n", "vehicle.motor_time_constant_s"),
    "infinite_gain": ("controller:\n  kp_position: [.inf, 1, 1]\n", "controller.kp_position[0]"),
    "nan_setpoint": ("setpoint:\n  yaw_deg: .nan\n", "setpoint.yaw_deg"),
    "short_vector": ("setpoint:\n  p_BT_m: [0.6, 0.1]\n", "setpoint.p_BT_m: has 2 entries; must have 3"),
    "bad_choice": ("feedback: gps\n", "feedback: 'gps' is not allowed; must be one of truth"),
    "bad_yaml": ("controller: [unclosed\n", "not valid YAML"),
    "control_in_name": ('name: "a\\x00b"\n', "name: 'a\\x00b' is not allowed; must be text without control"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_file_names_the_field(tmp_path, case):
    text, expected = BAD[case]
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_scenario(f)
    message = str(err.value)
    assert expected in message
    assert "\n" not in message


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="no such scenario file"):
        load_scenario(tmp_path / "nope.yaml")


@pytest.mark.parametrize("case", ["unknown_key", "wrong_type", "negative_rate", "non_numeric"])
def test_cli_bad_file_exit_2_one_line(tmp_path, capsys, case):
    f = tmp_path / "bad.yaml"
    f.write_text(BAD[case][0])
    out_dir = tmp_path / "out"
    assert main(["simulate", str(f), "--out", str(out_dir)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and BAD[case][1] in err
    assert not out_dir.exists()


def test_cli_missing_file_via_console_script(tmp_path):
    """The real entry point: one line on stderr, exit code 2, no traceback."""
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "hsvs_drake.cli",
            "simulate",
            str(tmp_path / "x.yaml"),
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "no such scenario file" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_cli_bad_arguments_exit_2(capsys):
    with pytest.raises(SystemExit) as e:
        main(["simulate"])
    assert e.value.code == 2
    assert capsys.readouterr().err.count("\n") == 1


def _fields(schema=Scenario, prefix=""):
    """(dotted path, dataclass field, owner type) of every leaf field reachable from Scenario."""
    import dataclasses as dc
    import typing

    from hsvs_drake.config import OcclusionConfig

    hints = typing.get_type_hints(schema)
    for f in dc.fields(schema):
        tp = hints[f.name]
        if dc.is_dataclass(tp):
            yield from _fields(tp, f"{prefix}{f.name}.")
        elif typing.get_origin(tp) is list and typing.get_args(tp)[0] is OcclusionConfig:
            yield from _fields(OcclusionConfig, f"{prefix}{f.name}[0].")
        else:
            yield f"{prefix}{f.name}", f, tp


NUMERIC = (int, float, list[float], list[int])


def test_every_numeric_or_choice_field_carries_a_rule():
    missing = [path for path, f, tp in _fields() if (tp in NUMERIC or tp is str) and "rule" not in f.metadata]
    assert missing == []  # a scenario's name too: free text, without control characters


def _bad_value(tp):
    if tp is float:
        return float("nan")
    if tp is int:
        return -(10**9)
    if tp is str:
        return "no_such_choice"
    return [float("nan")] * 3


@pytest.mark.parametrize("path", [p for p, f, tp in _fields() if "rule" in f.metadata])
def test_each_rule_rejects_a_bad_value_naming_its_field(path):
    import copy

    from hsvs_drake.config import OcclusionConfig

    s = copy.deepcopy(Scenario())
    s.camera.occlusions = [OcclusionConfig(led=1, start_s=1.0, end_s=2.0)]
    *sections, name = path.split(".")
    node = s
    for part in sections:
        node = node.occlusions[0] if part == "occlusions[0]" else getattr(node, part)
    tp = type(getattr(node, name))
    bad = "a\x00b" if path == "name" else _bad_value(list[float] if tp is list else tp)  # free text
    setattr(node, name, bad)
    with pytest.raises(ConfigError) as err:
        validate(s)
    message = str(err.value)
    assert message.startswith((path + ":", path + "[0]:")), message
    assert "\n" not in message


@pytest.mark.parametrize(
    "text, expected",
    [
        (
            "camera:\n  width_px: 4\n",
            "camera.width_px: 4 is not allowed; must be an integer pixel count, 8..8192",
        ),
        (
            "camera:\n  rate_hz: 0\n",
            "camera.rate_hz: 0 is not allowed; must be an integer rate in Hz, 1..10000",
        ),
        (
            "vision:\n  smoothing: median\n",
            "vision.smoothing: 'median' is not allowed; must be one of moving_average",
        ),
        ("simulation:\n  max_step_s: 0.01\n", "simulation.max_step_s: 0.01 is not allowed; must be at most"),
        ("camera:\n  occlusions:\n    - {led: 5}\n", "camera.occlusions[0].led: 5 is not allowed"),
        ("camera:\n  occlusions:\n    - {start_s: 2.0, end_s: 1.0}\n", "camera.occlusions[0].end_s"),
        ("vehicle:\n  thrust_max_per_rotor_n: 2.0\n", "vehicle.thrust_max_per_rotor_n: hover needs 2.158 N"),
    ],
)
def test_messages_name_the_field_and_the_right_kind(tmp_path, text, expected):
    f = tmp_path / "s.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_scenario(f)
    assert expected in str(err.value)


def test_simulate_by_absolute_path_from_another_directory(tmp_path):
    """The package reads no repository path: a scenario given by absolute path runs from
    any working directory."""
    scenario = tmp_path / "short.yaml"
    scenario.write_text(
        (DIAGRAMS / "position_hold_truth.yaml").read_text().replace("duration_s: 15.0", "duration_s: 4.0")
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "hsvs_drake.cli", "simulate", str(scenario.resolve()), "--out", str(out)],
        cwd=elsewhere,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    assert (out / "metrics.json").is_file() and (out / "log.csv").is_file()


@pytest.mark.parametrize(
    "argv_tail",
    [
        ["simulate", "SCENARIO", "--out", "/dev/null/x"],
        ["simulate", "SCENARIO", "--out", "/proc/no_such_dir"],
        ["diagram", "SCENARIO", "--out", "/dev/null/x/d.svg"],
        ["margins", "SCENARIO", "--out", "/dev/null/x"],
        ["sweep", "SCENARIO", "--param", "simulation.duration_s=10", "--out", "/dev/null/x"],
        ["budget", "SCENARIO", "--out", "/dev/null/x"],
    ],
)
def test_unwritable_output_is_one_line_and_exit_2_before_anything_runs(argv_tail, capsys):
    argv = [str(DIAGRAMS / "position_hold_truth.yaml") if a == "SCENARIO" else a for a in argv_tail]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out" in err and "Traceback" not in err


def test_an_existing_file_as_out_dir_is_refused(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("")
    assert main(["simulate", str(DIAGRAMS / "position_hold_truth.yaml"), "--out", str(f)]) == 2
    assert "exists and is not a directory" in capsys.readouterr().err


def test_numbers_in_every_yaml_spelling_are_numbers(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text(
        "feedback: vision_ekf\nlink: {delay_s: 4e-3}\nvision: {processing_delay_s: 5E-4}\n"
        "setpoint: {p_BT_m: [6e-1, 1e-1, .1]}\n"
    )
    s = load_scenario(f)
    assert s.link.delay_s == 0.004 and s.vision.processing_delay_s == 0.0005
    assert s.setpoint.p_BT_m == [0.6, 0.1, 0.1]


def test_a_list_of_sections_given_a_number_says_so(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("camera: {occlusions: 3}\n")
    with pytest.raises(
        ConfigError, match=r"camera.occlusions: got 3, expected a list of mappings of fields$"
    ):
        load_scenario(f)


def _as_json(s: Scenario) -> str:
    import dataclasses as dc
    import json

    return json.dumps(dc.asdict(s), sort_keys=True)  # 1 and 1.0 differ here


MIXED_SPELLINGS = (
    "feedback: vision_ekf\n"
    "vehicle: {mass_kg: 1, inertia_kgm2: [0.005, 5e-3, '0.0075']}\n"
    "camera:\n  rate_hz: 200\n  occlusions:\n    - {led: 2, start_s: 1, end_s: 2}\n    - {led: 3}\n"
    "link: {delay_s: 4e-3}\n"
    "controller: {kp_rate: [20, 20.5, 10]}\n"
)


@pytest.mark.parametrize(
    "path", [*sorted(DIAGRAMS.glob("*.yaml")), "mixed"], ids=lambda p: getattr(p, "name", p)
)
def test_the_schema_walk_builds_what_drakes_loader_builds(tmp_path, path):
    """The file is parsed once and the walk builds the scenario; Drake's `yaml_load_typed`,
    an independent loader of the same dataclasses, reads every shipped file (and one of
    ints for floats, YAML 1.2 exponents, quoted numbers, partial list items) to the same
    values of the same types."""
    from pydrake.common.yaml import yaml_load_typed

    if path == "mixed":
        path = tmp_path / "mixed.yaml"
        path.write_text(MIXED_SPELLINGS)
    ours = load_scenario(path)
    drakes = yaml_load_typed(schema=Scenario, filename=str(path), defaults=Scenario())
    drakes.name = drakes.name or path.stem
    assert _as_json(ours) == _as_json(drakes)


def test_a_number_too_large_for_a_float_is_one_line(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("vehicle: {mass_kg: " + "9" * 400 + "}\n")
    with pytest.raises(ConfigError, match=r"vehicle\.mass_kg: 9+… is too large for a number$"):
        load_scenario(f)


def _numbers(section: str) -> list[str]:
    """The float and float-list fields of one section of the schema."""
    node = getattr(Scenario(), section)
    return [
        f"{section}.{f.name}"
        for f in dc.fields(node)
        if isinstance(getattr(node, f.name), float)
        or (isinstance(getattr(node, f.name), list) and isinstance(getattr(node, f.name)[0], float))
    ]


@pytest.mark.parametrize("path", [p for s in ("vehicle", "imu", "baro", "ekf") for p in _numbers(s)])
def test_vehicle_imu_baro_and_ekf_numbers_have_a_finite_bound(path):
    """1e300 is refused by the field's own rule (it overflowed the EKF, drew a rotation that
    is no number, or "held" the start offset with 1e300 m arms), in one line naming it."""
    section, name = path.split(".")
    s = Scenario(feedback="vision_ekf")
    node = getattr(s, section)
    old = getattr(node, name)
    setattr(node, name, [1e300] * len(old) if isinstance(old, list) else 1e300)
    with pytest.raises(ConfigError, match=rf"^{re.escape(path)}(\[0\])?: 1e\+300 is not allowed; must be "):
        validate(s)


def test_a_log_of_more_than_a_million_samples_is_refused():
    s = Scenario()
    s.simulation.duration_s, s.simulation.log_rate_hz = 3600.0, 100_000
    with pytest.raises(
        ConfigError,
        match=r"^simulation\.log_rate_hz: 100000 over duration_s 3600\.0 makes 3\.6e\+08 log samples; "
        r"at most 1,000,000 \(about 2 GB of memory\)",
    ):
        validate(s)
    s.simulation.log_rate_hz = 250  # an hour at the default rate: 900 000 samples
    validate(s)


def test_a_motor_lag_the_fixed_step_cannot_integrate_is_refused():
    """RK2 integrates the lag's pole -1/tau stably for max_step_s <= 2 tau, for the true tau
    (a tenth of the nominal at the least, with a dispersion)."""
    from hsvs_drake.config.scenario import TRUE_WORLD_MIN_FACTOR
    from hsvs_drake.world.uncertainty import MIN_FACTOR

    assert TRUE_WORLD_MIN_FACTOR == MIN_FACTOR
    s = Scenario()
    s.vehicle.motor_time_constant_s = 0.005
    s.uncertainty.motor_time_constant_sigma_percent = 10.0
    validate(s)  # 0.5 ms at the least, integrated at 1 ms: on the bound
    s.controller.rate_rate_hz = s.controller.attitude_rate_hz = 250
    s.simulation.max_step_s = 0.004
    with pytest.raises(ConfigError, match=r"at least 0\.02 s, or a smaller max_step_s$"):
        validate(s)
    s.uncertainty.motor_time_constant_sigma_percent = 0.0
    s.uncertainty.motor_time_constant_percent = -50.0
    validate(s)  # 2.5 ms, integrated at 4 ms
    s.controller.rate_rate_hz = s.controller.attitude_rate_hz = s.controller.position_rate_hz = 100
    s.simulation.max_step_s = 0.01
    with pytest.raises(
        ConfigError, match=r"^vehicle\.motor_time_constant_s: .*0\.5 x nominal.*at least 0\.01 s"
    ):
        validate(s)


def test_a_rotor_without_drag_torque_is_refused():
    """0 leaves yaw uncontrollable: the mixer's allocation matrix was singular (LinAlgError)."""
    s = Scenario()
    s.vehicle.yaw_moment_ratio_m = 0.0
    with pytest.raises(
        ConfigError, match=r"^vehicle\.yaw_moment_ratio_m: 0\.0 is not allowed; must be in \[0\.001"
    ):
        validate(s)
