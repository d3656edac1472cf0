"""More of issue 19's fresh-clone review: absurd controller gains refused at load or
reported as a divergence (never numpy warnings and a "failed" run); a run table of
junk read in bounded memory."""

import random
import signal
import tracemalloc
import warnings

import numpy as np
import pytest

from hsvs_drake.cli import main
from hsvs_drake.config import ConfigError, Scenario, load_scenario, validate
from hsvs_drake.config.overrides import apply_value
from hsvs_drake.sim.simulate import run
from hsvs_drake.studies.margins import AxisMargins
from hsvs_drake.studies.sweep import COLUMNS, RESULTS_FILE, load_results
from hsvs_drake.studies.table import LINE_LIMIT, append_row, load_table, rejected_path

from conftest import DIAGRAMS

# gain, the rate field it is sampled at, the bound's order (1: 2 f; 2: 4 f²)
SAMPLED_GAINS = [
    ("kp_position", "position_rate_hz", 1),
    ("kp_velocity", "position_rate_hz", 1),
    ("ki_velocity", "position_rate_hz", 2),
    ("kp_attitude", "attitude_rate_hz", 1),
    ("kp_rate", "rate_rate_hz", 1),
    ("ki_rate", "rate_rate_hz", 2),
]


@pytest.mark.parametrize("gain, rate, order", SAMPLED_GAINS)
def test_a_gain_at_its_sampled_loops_bound_is_refused_and_just_below_is_not(gain, rate, order):
    s = load_scenario(DIAGRAMS / "position_hold.yaml")
    f = getattr(s.controller, rate)
    bound = 2.0 * f if order == 1 else 4.0 * f * f
    # The bound is where a sampled loop on an integrator stops holding: the error's
    # factor per tick 1 - k/f (order 1) reaches -1.
    if order == 1:
        assert abs(1.0 - bound / f) == pytest.approx(1.0)
    setattr(s.controller, gain, [1.0, bound * (1 - 1e-9), 1.0])
    validate(s)
    setattr(s.controller, gain, [1.0, bound, 1.0])
    with pytest.raises(ConfigError, match=rf"controller\.{gain}: .*{rate}"):
        validate(s)


def test_kp_position_1e308_is_refused_in_one_line(tmp_path, capsys):
    """1e308 ran with numpy overflow warnings and ended 'failed' on a NaN force."""
    f = tmp_path / "s.yaml"
    f.write_text("feedback: truth\ncontroller: {kp_position: [1.0e308, 2.0, 2.0]}\n")
    assert main(["simulate", str(f), "--out", str(tmp_path / "out"), "--no-replay"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "RuntimeWarning" not in err
    assert "controller.kp_position:" in err and "below 500" in err
    assert not (tmp_path / "out").exists() or not (tmp_path / "out" / "metrics.json").exists()


@pytest.mark.parametrize("gain", ["kd_velocity", "kd_rate"])
def test_an_overflowing_d_gain_is_a_divergence_without_warnings(gain):
    """A D gain has no sampled-loop bound of that kind; 1e308 overflows to NaN commands,
    Drake stops on the NaN force, and the status says the loop diverged."""
    s = load_scenario(DIAGRAMS / "position_hold_truth.yaml")
    s.simulation.duration_s, s.evaluation.start_s = 1.0, 0.5
    setattr(s.controller, gain, [1.0e308] * 3)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = run(s).metrics
    assert [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)] == []
    assert m["status"] == "diverged", m["status_reason"]
    assert "rotor command is not finite" in m["status_reason"]
    assert 0.0 < m["status_time_s"] < 1.0 and np.isfinite(m["status_time_s"])


# --- a huge table of junk is streamed, not held ---------------------------------------------


def _sweep_row(i: int, param: str) -> dict:
    return {
        c: (str(i) if c == "seed" else "0123456789abcdef" if c == "identity" else f"{i}.5") for c in COLUMNS
    } | {
        "param": param,
        "value": "1.0",
        "status": "ok",
        "diverged": "False",
    }


def test_a_table_of_200k_junk_lines_is_read_in_bounded_memory(tmp_path):
    """Two million junk lines made `hsvs sweep` hold ~850 MB: the whole file, its lines
    and every rejected line. Read line by line, the peak Python allocation stays far
    below the file's size (the old loader's peak was several times it)."""
    path = tmp_path / RESULTS_FILE
    append_row(path, _sweep_row(1, "vehicle.mass_kg"), COLUMNS)
    append_row(path, _sweep_row(2, "camera.rate_hz"), COLUMNS)
    rng = random.Random(5)
    with path.open("ab") as f:
        for i in range(200_000):
            f.write(b"junk,%d,%s\n" % (i, bytes(rng.choice(b'abcdef0123,"') for _ in range(24))))
        f.write(b"z" * (3 * LINE_LIMIT) + b"\n")  # a line no row is, read in pieces
    append_row(path, _sweep_row(3, "vehicle.mass_kg"), COLUMNS)
    size = path.stat().st_size
    assert size > 6_000_000
    tracemalloc.start()
    try:
        rows = load_results(path, warn=lambda line: None, param="vehicle.mass_kg")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < size / 10, f"peak {peak} B for a {size} B table"
    assert [r["seed"] for r in rows] == ["1", "3"]  # only the asked parameter's rows
    # Every junk line set aside byte for byte, the other parameter's row kept on disk.
    rejected = rejected_path(path).read_bytes().split(b"\n")
    assert len(rejected) == 200_001 + 1 and rejected[-2] == b"z" * (3 * LINE_LIMIT)
    kept = load_table(path, COLUMNS).rows
    assert [(r["param"], r["seed"]) for r in kept] == [
        ("vehicle.mass_kg", "1"),
        ("camera.rate_hz", "2"),
        ("vehicle.mass_kg", "3"),
    ]


# --- hsvs margins says which value it is computing --------------------------------------------


def test_margins_against_delays_says_on_stderr_which_value_it_computes(tmp_path, capsys, monkeypatch):
    """`--delays 0.1,0.2` was silent for minutes (a long delay line in the model). The
    model is stubbed: what is tested is the command's output, one stderr line per value
    before its margins are computed, the results on stdout as before."""
    import hsvs_drake.studies.margins as study

    computed = []

    def fake_margins(scenario, omega=None, blocks=None):
        computed.append(scenario.link.delay_s)
        err_so_far = capsys.readouterr()
        computed.append(err_so_far.err)
        capsys_out.append(err_so_far.out)
        return [AxisMargins(a, 10.0, 50.0, 3.0, 9.0, 0.1) for a in "xyz"]

    capsys_out: list[str] = []
    monkeypatch.setattr(study, "margins", fake_margins)
    monkeypatch.setattr(study, "plot_margins", lambda *a, **k: [])
    argv = ["margins", str(DIAGRAMS / "position_hold.yaml"), "--delays", "0.1,0.2", "--out", str(tmp_path)]
    assert main(argv) == 0
    # The base scenario first (no line), then each value after its own line.
    assert computed[0] == 0.004 and computed[1] == ""
    assert computed[2] == 0.1 and computed[3].splitlines() == [
        "hsvs margins: link.delay_s=0.1 (1 of 2): computing its model margins..."
    ]
    assert computed[4] == 0.2 and computed[5].splitlines() == [
        "hsvs margins: link.delay_s=0.2 (2 of 2): computing its model margins..."
    ]
    out = "".join(capsys_out) + capsys.readouterr().out
    assert "link.delay_s=0.1: x PM 50.0 deg" in out and "link.delay_s=0.2: x PM 50.0 deg" in out


@pytest.mark.parametrize(
    "text, fed",
    [
        ("feedback: vision_ekf\nposition_source: ekf\n", "ekf position"),
        ("feedback: vision_ekf\nvision: {smoothing: low_pass}\n", "low_pass"),
        ("feedback: truth\n", "true position"),
    ],
)
def test_the_margins_plots_say_what_the_position_loop_is_fed(tmp_path, monkeypatch, text, fed):
    """With position_source: ekf the controllers read the EKF's position (the smoothing is
    not in the loop, its fields are refused there): the plots said "moving_average", the
    default filter, all the same. The model is stubbed: what is tested is the label."""
    import hsvs_drake.studies.margins as study

    titles = []
    monkeypatch.setattr(
        study, "margins", lambda *args, **k: [AxisMargins(a, 10.0, 50.0, 3.0, 9.0, 0.1) for a in "xyz"]
    )
    monkeypatch.setattr(
        study, "loop_response", lambda scenario, axis, omega, blocks=None: np.ones(omega.shape)
    )
    monkeypatch.setattr(study, "plot_loop_responses", lambda title, *a, **k: titles.append(title) or [])
    path = tmp_path / "s.yaml"
    path.write_text(text)
    assert main(["margins", str(path), "--out", str(tmp_path / "out")]) == 0
    assert titles == [f"s: position loop (from the diagram's blocks, {fed})"]


# --- the camera clock offset acts only where a stamp is read against the IMU's clock --------


def _short(name: str, **offset) -> Scenario:
    s = load_scenario(DIAGRAMS / name)
    s.camera.mode = "features"
    s.simulation.duration_s, s.evaluation.start_s = 1.0, 0.2
    for k, v in offset.items():
        setattr(s.uncertainty, k, v)
    return s


def test_the_camera_clock_offset_moves_a_vision_ekf_run_and_only_rounds_a_vision_one():
    """The reference for "acts": vision_ekf fuses each frame at its stamp, so a 20 ms
    clock error moves the flight by millimetres; vision reads only stamp differences,
    which a constant offset changes by rounding alone (the rule refuses it there)."""

    def moved_mm(name):
        a = run(_short(name)).log
        b = run(_short(name, camera_imu_time_offset_ms=20.0)).log
        return 1000 * max(np.abs(a[f"p_BT_{x}"] - b[f"p_BT_{x}"]).max() for x in "xyz")

    assert moved_mm("position_hold.yaml") > 1.0
    assert moved_mm("position_hold_vision.yaml") < 1e-6


@pytest.mark.parametrize("field", ["camera_imu_time_offset_ms", "camera_imu_time_offset_sigma_ms"])
def test_the_camera_clock_offset_is_refused_with_feedback_vision_in_one_line(tmp_path, capsys, field):
    f = tmp_path / "s.yaml"
    f.write_text(f"feedback: vision\nuncertainty: {{{field}: 5.0}}\n")
    assert main(["simulate", str(f), "--out", str(tmp_path / "out"), "--no-replay"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"uncertainty.{field} has no effect here:" in err and "vision.transport_delay_s" in err
    with pytest.raises(ConfigError, match=rf"uncertainty\.{field} has no effect here"):
        apply_value(load_scenario(DIAGRAMS / "position_hold_vision.yaml"), f"uncertainty.{field}", "5")
    # with vision_ekf it acts and is taken
    f.write_text(f"feedback: vision_ekf\nuncertainty: {{{field}: 5.0}}\n")
    assert getattr(load_scenario(f).uncertainty, field) == 5.0


# --- an interrupted study names no table that does not exist --------------------------------


@pytest.mark.parametrize("exists", [False, True])
def test_the_stop_message_names_the_table_only_if_it_exists(tmp_path, capsys, exists):
    from hsvs_drake.commands.studies import _interruptible

    table = tmp_path / RESULTS_FILE
    if exists:
        append_row(table, _sweep_row(1, "vehicle.mass_kg"), COLUMNS)

    def interrupted() -> int:
        raise KeyboardInterrupt

    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    try:  # the command ignores a second signal once stopping: not pytest's afterwards
        assert _interruptible("sweep", lambda: table, {"finished": 0})(interrupted) == 130
    finally:
        for s, handler in saved.items():
            signal.signal(s, handler)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("hsvs: sweep stopped by SIGINT: workers stopped, ")
    if exists:
        assert f"kept in {table} with the earlier ones" in err
    else:
        assert "no run had finished, nothing written" in err and f"kept in {table}" not in err


@pytest.fixture(scope="module")
def truncated_avi(tmp_path_factory):
    """tests/test_footage.py's footage (350 frames), and a copy cut to half its bytes."""
    from test_footage import _render

    d = _render(tmp_path_factory.mktemp("footage"), "")
    (d / "half.avi").write_bytes((d / "camera.avi").read_bytes()[: (d / "camera.avi").stat().st_size // 2])
    return d


def _poses(path) -> list[dict]:
    import csv

    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
@pytest.mark.parametrize("times", ["--fps", "--timestamps"])
def test_a_truncated_avi_is_tracked_as_far_as_it_goes_and_says_it_ended_early(truncated_avi, capsys, times):
    """Cut to half its bytes, the video holds fewer frames than its header's 350: the
    frames it holds are tracked as in the whole file, and one line says it ended early
    (with --fps it said nothing; the timestamps of all 350 frames were refused)."""
    d = truncated_avi
    given = ["--fps", "350"] if times == "--fps" else ["--timestamps", str(d / "camera_timestamps.csv")]
    common = ["--calibration", str(d / "camera_calibration.yaml"), *given]
    assert main(["track", str(d / "camera.avi"), *common, "--out", str(d / f"whole{times}")]) == 0
    capsys.readouterr()
    assert main(["track", str(d / "half.avi"), *common, "--out", str(d / f"half{times}")]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    got, whole = _poses(d / f"half{times}" / "poses.csv"), _poses(d / f"whole{times}" / "poses.csv")
    assert len(whole) == 350 and 0 < len(got) < 350
    assert err == [
        f"hsvs track: FRAMES {d / 'half.avi'}: the file ended early after {len(got)} of the 350 frames"
        f" its header says (truncated?); poses.csv has those {len(got)}"
    ]
    assert got == whole[: len(got)]  # the same frames, times and poses
