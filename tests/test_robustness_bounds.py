"""Hostile input from issue 19's fresh-clone review, through the CLI entry
(`hsvs_drake.cli.main`): a field that would do nothing in the scenario's configuration,
a name with a control character, noise, vehicle, limit and lens values past their bounds,
and studies past the run limit
(counted before any value is checked), refused alike in every command in one line, exit
2, before anything runs."""

import re

import numpy as np
import pytest
from cli_checks import SHORT_TRUTH, one_line, write

from hsvs_drake.config import ConfigError, load_scenario
from hsvs_drake.config.overrides import apply_value

from conftest import DIAGRAMS

# --- the fresh-clone review of issue 19: fields that do nothing, absurd numbers --------

SHORT = "simulation: {duration_s: 0.6}\nevaluation: {start_s: 0.2}\n"
EKF_LINK = "feedback: vision_ekf\ncamera: {mode: features}\nlink: {delay_s: 0.01}\n" + SHORT
VISION_ORDER = "feedback: vision\ncamera: {mode: features}\nvision: {moving_average_order: 7}\n" + SHORT
VISION_GYRO = "feedback: vision\ncamera: {mode: features}\ncontroller: {rate_gyro: imu}\n" + SHORT
ENVELOPE = ["--rates", "350", "--latencies", "0.002", "--require", "pos_error_mean_mm<=1000"]
# The controllers on the EKF's position, which fuses each frame unsmoothed; and a file of
# `position_source: vision` that sets the smoothing, where it acts.
EKF_POSITION = "feedback: vision_ekf\nposition_source: ekf\ncamera: {mode: features}\n" + SHORT
EKF_LOW_PASS = "feedback: vision_ekf\ncamera: {mode: features}\nvision: {smoothing: low_pass}\n" + SHORT
NO_SMOOTHING = "vision.smoothing has no effect here: with position_source: ekf the controllers read the EKF's"


@pytest.mark.parametrize(
    "text, argv, expected",
    [
        (EKF_LINK, ["sweep", "--param", "feedback=vision,vision_ekf", "--seeds", "1"],
         "--param feedback=vision: link.delay_s (set in the scenario file) has no effect here"),
        (VISION_ORDER, ["sweep", "--param", "vision.smoothing=none,low_pass", "--seeds", "1"],
         "--param vision.smoothing=none: vision.moving_average_order (set in the scenario file) has no effect"),
        (VISION_ORDER, ["envelope", "--smoothing", "none", *ENVELOPE],
         "--smoothing none: vision.moving_average_order (set in the scenario file) has no effect here"),
        (EKF_LINK, ["envelope", "--param", "feedback=vision", *ENVELOPE],
         "--param feedback=vision: link.delay_s (set in the scenario file) has no effect here"),
        (VISION_GYRO, ["sweep", "--param", "imu.accel_noise_density=0.003,3", "--seeds", "1"],
         "imu.accel_noise_density has no effect here: with feedback: vision the rate loop reads the IMU's gyro"),
        (VISION_GYRO, ["envelope", "--param", "imu.accel_turn_on_bias=5", *ENVELOPE],
         "imu.accel_turn_on_bias has no effect here"),
        (VISION_GYRO + "imu: {accel_noise_density: 0.5}\n", ["simulate"], "imu.accel_noise_density has no effect"),
        ("controller: {ki_rate: [0, 0, 0], rate_integrator_limit: [0.001, 0.001, 0.001]}\n" + SHORT,
         ["simulate"], "controller.rate_integrator_limit has no effect here: controller.ki_rate is zero"),
        (EKF_POSITION + "vision: {smoothing: low_pass}\n", ["simulate"], NO_SMOOTHING),
        (EKF_POSITION + "vision: {low_pass_cutoff_hz: 5.0}\n", ["simulate"],
         "vision.low_pass_cutoff_hz has no effect here: with position_source: ekf"),
        (EKF_POSITION, ["sweep", "--param", "vision.smoothing=none,low_pass", "--seeds", "1"],
         f"--param vision.smoothing=none: {NO_SMOOTHING}"),
        (EKF_POSITION, ["sweep", "--param", "vision.moving_average_order=3,11", "--seeds", "1"],
         "--param vision.moving_average_order=3: vision.moving_average_order has no effect here"),
        (EKF_POSITION, ["envelope", "--smoothing", "none,low_pass", *ENVELOPE], f"--smoothing none: {NO_SMOOTHING}"),
        (EKF_LOW_PASS, ["sweep", "--param", "position_source=ekf", "--seeds", "1"],
         "--param position_source=ekf: vision.smoothing (set in the scenario file) has no effect here"),
        (EKF_LOW_PASS, ["envelope", "--param", "position_source=ekf", *ENVELOPE],
         "--param position_source=ekf: vision.smoothing (set in the scenario file) has no effect here"),
        ("simulation: {duration_s: 3600, log_rate_hz: 100000}\n", ["simulate"],
         "simulation.log_rate_hz: 100000 over duration_s 3600.0 makes 3.6e+08 log samples; at most 1,000,000"),
    ],
)  # fmt: skip
def test_a_field_that_would_do_nothing_is_one_line_before_anything_runs(
    tmp_path, capsys, text, argv, expected
):
    """The review's reproducers: a file's field a study value switches off, the
    accelerometer with only the gyro wired, an integrator limit with no I term, a log of
    3.6e8 samples: one line, exit 2, nothing written."""
    command, *options = argv
    out = tmp_path / "out"
    err, _ = one_line([command, write(tmp_path, text), *options, "--out", out], capsys)
    assert expected in err
    assert not out.exists() or not any(out.iterdir())


def test_the_envelope_of_a_scenario_on_the_ekf_position_takes_its_smoothing_as_it_is(tmp_path):
    """Without --smoothing the envelope keeps the scenario's own smoothing: with
    position_source: ekf, where a --smoothing is refused, the grid is still built (each
    cell's smoothing the scenario's), and with position_source: vision it acts as given."""
    from hsvs_drake.studies.envelope_grid import make_grid

    s = load_scenario(write(tmp_path, EKF_POSITION))
    grid = make_grid(s, ["120", "350"], ["0.002"])
    assert grid.smoothings == ["moving_average"] and len(grid.cells) == 2
    assert all(c.vision.smoothing == "moving_average" for c in grid.scenarios.values())
    with pytest.raises(ConfigError, match=rf"^--smoothing moving_average: {NO_SMOOTHING}"):
        make_grid(s, ["120"], ["0.002"], ["moving_average"])
    vision = load_scenario(write(tmp_path, EKF_LOW_PASS, "v.yaml"))
    grid = make_grid(vision, ["120"], ["0.002"], ["none", "low_pass"])
    assert [c.vision.smoothing for c in grid.scenarios.values()] == ["none", "low_pass"]


@pytest.mark.parametrize("char", ["\x00", "\x07", "\t", "\n", "\x1b", "\x7f", "\x85"])
def test_a_name_with_a_control_character_is_refused_in_one_line(tmp_path, capsys, char):
    """`name: "a\\x00b"` ran, and matplotlib warned "Glyph 0 missing" on stderr: a control
    character (Unicode Cc) has no glyph, and a line break or ESC breaks a printed line."""
    quoted = '"a' + char.encode("unicode_escape").decode() + 'b"'
    f, out = write(tmp_path, f"name: {quoted}\n" + SHORT_TRUTH), tmp_path / "out"
    err, _ = one_line(["simulate", f, "--out", out], capsys)
    assert f"name: {'a' + char + 'b'!r} is not allowed; must be text without control characters" in err
    assert not out.exists()
    if char not in "\x00\n":  # an argument can hold neither a NUL nor (here) a line break
        good = write(tmp_path, SHORT_TRUTH, "good.yaml")
        sweep = ["sweep", good, "--param", f"name=a{char}b", "--seeds", "1", "--out", out]
        assert "is not allowed; must be text without control characters" in one_line(sweep, capsys)[0]
    assert load_scenario(write(tmp_path, 'name: "é — $x^2$ 10 µs"\n', "text.yaml")).name == "é — $x^2$ 10 µs"


ABSURD = [
    "ekf.target_accel_noise",
    "ekf.position_noise_m",
    "ekf.yaw_noise_rad",
    "ekf.tilt_noise_rad",
    "ekf.initial_gyro_bias_sigma",
    "ekf.initial_position_sigma_m",
    "imu.accel_noise_density",
    "imu.gyro_bias_random_walk",
    "vehicle.arm_length_m",
    "vehicle.motor_time_constant_s",
    # the re-review's: a plate heading, a velocity limit (the camera's below)
    "target.yaw_deg",
    "controller.max_velocity_down_mps",
]


@pytest.mark.parametrize("field", ABSURD)
def test_an_absurd_noise_or_vehicle_value_is_refused_alike_in_every_command(tmp_path, capsys, field):
    """1e300 gave OverflowError / math domain error tracebacks (ekf, imu) or an "ok" run that
    never moved (vehicle); now the field's own bound, in every command alike."""
    section, name = field.split(".")
    base = "feedback: vision_ekf\ncamera: {mode: features}\n" + SHORT
    bad = write(tmp_path, base + f"{section}: {{{name}: 1e300}}\n", "bad.yaml")
    expected = f"{field}: 1e+300 is not allowed; must be in "
    for argv in (
        ["simulate", bad, "--out", tmp_path / "o"],
        ["metrics", bad],
        ["margins", bad, "--out", tmp_path / "m"],
    ):
        assert expected in one_line(argv, capsys)[0]
    sweep = [
        "sweep",
        write(tmp_path, base),
        "--param",
        f"{field}=1e300",
        "--seeds",
        "1",
        "--out",
        tmp_path / "w",
    ]
    assert f"--param {field}=1e300: {expected}" in one_line(sweep, capsys)[0]


@pytest.mark.slow
def test_noises_at_their_bounds_run_without_a_warning(tmp_path):
    """Each bounded IMU and EKF noise at its largest allowed value: a run, no traceback and
    no numpy RuntimeWarning on stderr (1e300 leaked 'overflow encountered in square')."""
    import warnings

    from hsvs_drake.sim.simulate import run

    largest = {
        "imu.accel_noise_density": 1.0,
        "imu.gyro_noise_density": 0.1,
        "imu.accel_bias_random_walk": 1.0,
        "imu.gyro_bias_random_walk": 0.1,
        "imu.accel_turn_on_bias": 10.0,
        "imu.gyro_turn_on_bias": 1.0,
        "ekf.target_accel_noise": 10.0,
        "ekf.position_noise_m": 10.0,
        "ekf.yaw_noise_rad": np.pi,
        "ekf.tilt_noise_rad": np.pi,
        "ekf.innovation_gate_sigma": 100.0,
        "ekf.initial_position_sigma_m": 100.0,
        "ekf.initial_velocity_sigma_mps": 100.0,
        "ekf.initial_attitude_sigma_rad": np.pi,
        "ekf.initial_accel_bias_sigma": 10.0,
        "ekf.initial_gyro_bias_sigma": 1.0,
    }
    for field, value in largest.items():
        section, name = field.split(".")
        s = load_scenario(write(tmp_path, "feedback: vision_ekf\ncamera: {mode: features}\n" + SHORT))
        setattr(getattr(s, section), name, float(value))
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            status = run(s).metrics["status"]
        assert status in ("ok", "diverged", "target_lost"), (field, status)


@pytest.mark.parametrize(
    "field, value",
    [
        ("controller.max_velocity_down_mps", "1e-300"),
        ("camera.focal_length_mm", "1e-300"),
        ("camera.pixel_pitch_um", "1e+300"),
    ],
)
def test_a_vanishing_limit_or_lens_is_refused(field, value):
    """A vehicle that can never descend, a lens that images nothing: refused up front."""
    with pytest.raises(
        ConfigError, match=rf"{re.escape(field)}: {re.escape(value)} is not allowed; must be in"
    ):
        apply_value(load_scenario(DIAGRAMS / "position_hold.yaml"), field, value)


# --- a study's size is counted before any of its values is checked ---------------------


def _counting_checks(monkeypatch) -> list:
    """Record each value a sweep or an envelope checks (`normalize_value`), checking it as before."""
    import hsvs_drake.config.overrides as overrides
    import hsvs_drake.studies.envelope_grid as grid

    checked, normalize = [], overrides.normalize_value

    def counting(scenario, path, value):
        checked.append(value)
        return normalize(scenario, path, value)

    monkeypatch.setattr(overrides, "normalize_value", counting)
    monkeypatch.setattr(grid, "normalize_value", counting)
    return checked


FEATURES = "feedback: vision\ncamera: {mode: features}\n" + SHORT
MARGIN = ["--require", "phase_margin_deg>=30"]


def test_a_study_past_the_run_limit_is_refused_before_any_value_is_checked(tmp_path, capsys, monkeypatch):
    """20000 values × 6 seeds: every value was checked (45 s) before the 100000-run limit
    refused them; 1000 rates × 100 latencies built the scenario of each of the 100000 cells
    first (over 2 minutes, 360 MB). Now the count comes first: one line, exit 2."""
    checked = _counting_checks(monkeypatch)
    f, out = write(tmp_path, FEATURES), tmp_path / "out"
    values = "camera.rate_hz=" + ",".join(str(k) for k in range(1, 20001))
    err, _ = one_line(["sweep", f, "--param", values, "--seeds", "6", "--out", out], capsys)
    assert err == (
        "hsvs: --seeds 6: 6 × 20000 (values of --param camera.rate_hz) = 120000 runs, at most 100000"
        " in one study; split it\n"
    )
    rates = ",".join(str(k) for k in range(1, 1001))
    latencies = ",".join(f"{0.001 * k:.3f}" for k in range(1, 101))
    grid = ["envelope", f, "--rates", rates, "--latencies", latencies, "--seeds", "3", *MARGIN]
    err, _ = one_line([*grid, "--out", out], capsys)
    assert err.startswith(
        "hsvs: --seeds 3: 3 × 100000 (grid cells: 1000 --rates × 100 --latencies × 1 --smoothing"
        " × 1 --plate-scale) = 300000 runs, at most 100000 in one study"
    )
    assert checked == [] and not out.exists()


def test_a_value_given_many_times_is_checked_once(tmp_path, capsys, monkeypatch):
    """20000 copies of one value make one run per seed, within the limit, but each copy was
    checked as if it were another value."""
    checked = _counting_checks(monkeypatch)
    f, out = write(tmp_path, FEATURES), tmp_path / "out"
    many = "60," * 20000 + "abc"
    err, _ = one_line(["sweep", f, "--param", f"camera.rate_hz={many}", "--seeds", "1", "--out", out], capsys)
    assert err.startswith("hsvs: --param camera.rate_hz=abc: ") and checked == ["60", "abc"]
    checked.clear()
    err, _ = one_line(["envelope", f, "--rates", many, "--latencies", "0.002", *MARGIN, "--out", out], capsys)
    assert err.startswith("hsvs: --rates abc: ") and checked == ["60", "abc"]
    assert not out.exists()
