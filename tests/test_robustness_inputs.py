"""Hostile input, issue 19 §4-§6: each case through the CLI entry (`hsvs_drake.cli.main`),
one line on stderr and exit 2 (3 when a finished run's outputs could not all be written
where asked), never a traceback; and a fuzz over scenario text that reaches the YAML
reader's limits (nesting depth, huge integers, lone surrogates, non-scalar keys,
recursive aliases): a scenario or one line, in bounded time and memory."""

import csv
import errno
import json
import os
import re
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hsvs_drake.cli import main
from hsvs_drake.config import ConfigError, load_scenario
from hsvs_drake.config.overrides import apply_value

from conftest import DIAGRAMS

SHORT_TRUTH = "feedback: truth\nsimulation: {duration_s: 0.6}\nevaluation: {start_s: 0.2}\n"


def write(tmp_path: Path, text: str, name: str = "s.yaml") -> Path:
    f = tmp_path / name
    f.write_text(text, encoding="utf-8", errors="surrogatepass")
    return f


def one_line(argv: list, capsys, code: int = 2) -> tuple[str, str]:
    """Run the CLI; assert its exit code and a single stderr line without a traceback."""
    assert main([str(a) for a in argv]) == code
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and "Traceback" not in captured.err, captured.err
    return captured.err, captured.out


# --- §4: tracebacks where one line and exit 2 were promised ---------------------------

DEEP_FLOW = "a: " + "[" * 5000 + "]" * 5000 + "\n"
DEEP_BLOCK = "a:\n" + "".join(" " * i + "-\n" for i in range(1, 1200))  # past the bracket look
BAD_SCENARIOS = {
    "recursive_alias": ("camera: &c {occlusions: [*c]}\n", "recursive alias"),
    "recursive_alias_at_the_root": ("&a [*a]\n", "recursive alias"),
    "recursive_alias_in_a_list": ("a: &x [1, [2, *x]]\n", "recursive alias"),
    "deep_flow": (DEEP_FLOW, "nested deeper than 64 levels"),
    "deep_block": (DEEP_BLOCK, "nested too deeply"),
    "deep_below_the_reader": ("a: " + "[" * 40 + "]" * 40 + "\n", "nested deeper than 16 levels"),
    "surrogate_name": ('name: "\\ud800"\n', "lone surrogate"),
    "surrogate_in_a_key": ('camera: {"\\udfff": 1}\n', "a key holds '\\udfff'"),
    "surrogate_in_a_list": ('simulation: {initial_offset_m: [0, "\\udc80", 0]}\n', "lone surrogate"),
    "list_key": ("? [1, 2]\n: 3\n", "a key must be a name, got a list"),
    "mapping_key": ("camera: {? {a: 1} : 3}\n", "a key must be a name, got a mapping"),
    "set_of_lists": ("name: !!set {? [1] }\n", "a key must be a name"),
    "401_digit_duration": ("simulation: {duration_s: " + "9" * 401 + "}\n", "is too large for a number"),
    "5001_digit_seed": ("simulation: {seed: " + "9" * 5001 + "}\n", "more than 4300 digits"),
    "hex_integer_of_5000_digits": (
        "simulation: {seed: 0x" + "f" * 5000 + "}\n",
        "seed: a number of more than 4300",
    ),
    # YAML 1.1's base 60 is text (YAML 1.2, Drake): a 3001-digit one too, refused as text.
    "base_60_integer": ("simulation: {seed: " + "1:" * 3000 + "1}\n", "simulation.seed: got '1:1:1:"),
    "5001_digit_float": ("simulation: {duration_s: " + "9" * 5001 + ".0}\n", "duration_s: inf"),
    "impossible_date": ("name: 2001-02-30\n", "day is out of range"),
    "inertia_far_off": (  # past the moments' own bounds now, before the triangle inequality
        "vehicle: {inertia_kgm2: [1.0e-12, 1.0e3, 1.0e-12]}\n" + SHORT_TRUTH,
        "vehicle.inertia_kgm2[0]: 1e-12 is not allowed; must be in [1e-06, 100.0]",
    ),
    "inertia_far_off_within_bounds": (
        "vehicle: {inertia_kgm2: [1.0e-6, 10.0, 1.0e-6]}\n" + SHORT_TRUTH,
        "vehicle.inertia_kgm2: [1e-06, 10.0, 1e-06] is no rigid body's",
    ),
    "inertia_flat_z": (
        "vehicle: {inertia_kgm2: [0.001, 0.001, 0.01]}\n" + SHORT_TRUTH,
        "(0.01 > 0.001 + 0.001)",
    ),
    "inertia_x": ("vehicle: {inertia_kgm2: [0.02, 0.005, 0.005]}\n" + SHORT_TRUTH, "(0.02 > 0.005 + 0.005)"),
    # §5: a step that never advances time, and a run of too many steps
    "max_step_1e-300": (
        "simulation: {max_step_s: 1.0e-300}\n" + SHORT_TRUTH.split("\n", 1)[0],
        "[1e-06, 1.0]",
    ),
    "max_step_0": ("feedback: truth\nsimulation: {max_step_s: 0}\n", "must be in [1e-06, 1.0]"),
    "too_many_steps": (
        "feedback: truth\nsimulation: {duration_s: 3600, max_step_s: 1.0e-5}\n",
        "makes 3.6e+08 integration steps; at most 10,000,000",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_SCENARIOS))
def test_bad_scenarios_are_one_line_and_exit_2(tmp_path, capsys, case):
    text, expected = BAD_SCENARIOS[case]
    err, _ = one_line(["simulate", write(tmp_path, text), "--out", tmp_path / "out"], capsys)
    assert expected in err and len(err) < 400
    assert not (tmp_path / "out").exists()  # refused before --out is created


def test_the_triangle_inequality_is_the_same_in_every_command(tmp_path, capsys):
    """simulate, margins, metrics and a --param all refuse the same inertia, in one line."""
    f = write(tmp_path, "vehicle: {inertia_kgm2: [0.001, 0.001, 0.01]}\n" + SHORT_TRUTH)
    rule = "each principal moment must be at most the sum of the other two"
    for argv in (
        ["simulate", f, "--out", tmp_path / "o"],
        ["margins", f, "--out", tmp_path / "m"],
        ["metrics", f],
    ):
        assert rule in one_line(argv, capsys)[0]
    ok = write(tmp_path, SHORT_TRUTH, "ok.yaml")
    sweep = ["sweep", ok, "--param", "vehicle.inertia_kgm2[2]=0.01", "--seeds", "1", "--out", tmp_path / "w"]
    assert rule in one_line(sweep, capsys)[0]


def test_a_recursive_alias_in_a_target_file_is_one_line(frames_dir, tmp_path, capsys):
    target = write(tmp_path, "led_positions_m: &p [[0, 0, 0], *p]\n", "plate.yaml")
    argv = ["track", frames_dir["dir"], "--calibration", frames_dir["calibration"], "--fps", "30"]
    err, _ = one_line(argv + ["--target", target, "--out", tmp_path / "o"], capsys)
    assert err.startswith(f"hsvs: --target {target}: ") and "recursive alias" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("where", ["name", "folder"])
def test_out_with_a_300_character_name_is_one_line(tmp_path, capsys, where):
    long = "x" * 300
    out = tmp_path / long if where == "name" else tmp_path / long / "run"
    err, _ = one_line(["simulate", write(tmp_path, SHORT_TRUTH), "--out", out], capsys)
    assert "--out " in err and "a name 300 bytes long; file and folder names are at most 255 bytes" in err


@pytest.mark.parametrize("name", ["z" * 251 + ".dot", "é" * 125 + ".svg", "p" * 251 + ".png"])
def test_a_name_of_the_longest_length_is_written(tmp_path, capsys, name):
    """A 255-byte name is allowed, and its temporary twin (written first, renamed over
    it) must fit too."""
    from hsvs_drake.io.plots import new_figure, save_figure

    assert len(os.fsencode(name)) in (254, 255)
    if name.endswith(".png"):
        fig = new_figure()
        fig.add_subplot().plot([0, 1], [0, 1])
        assert save_figure(fig, tmp_path / name).stat().st_size > 1000
        return
    assert main(["diagram", str(write(tmp_path, SHORT_TRUTH)), "--out", str(tmp_path / name)]) == 0
    assert (tmp_path / name).stat().st_size > 100 and not list(tmp_path.glob(".*"))
    capsys.readouterr()


def test_a_scenario_with_a_300_character_name_is_one_line(tmp_path, capsys):
    err, _ = one_line(["metrics", tmp_path / ("y" * 300 + ".yaml")], capsys)
    assert err.startswith("hsvs: SCENARIO ") and "305 bytes long" in err


def _read_only_after_the_run(monkeypatch, out: Path, refuse=None) -> None:
    """Make `out` refuse new files once the simulation has run, as `chmod a-w` does for an
    unprivileged user (root ignores modes, so its temporary files are refused too); with
    `refuse(prefix)`, only the files it picks (a disk full half-way) and no chmod."""
    import hsvs_drake.sim.simulate as sim

    run, mkstemp = sim.run, tempfile.mkstemp

    def refusing_mkstemp(*args, dir=None, prefix=None, **kwargs):
        if (
            dir is not None
            and Path(dir).resolve() == out.resolve()
            and (refuse is None or refuse(prefix or ""))
        ):
            raise PermissionError(errno.EACCES, "Permission denied", str(dir))
        return mkstemp(*args, dir=dir, prefix=prefix, **kwargs)

    def run_then_lock(*args, **kwargs):
        result = run(*args, **kwargs)
        if refuse is None:
            out.chmod(0o555)
        monkeypatch.setattr(tempfile, "mkstemp", refusing_mkstemp)
        return result

    monkeypatch.setattr(sim, "run", run_then_lock)


def test_an_output_folder_made_read_only_mid_run_loses_nothing(tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    _read_only_after_the_run(monkeypatch, out)
    try:
        err, stdout = one_line(
            ["simulate", write(tmp_path, SHORT_TRUTH), "--out", out, "--no-replay"], capsys, 3
        )
    finally:
        out.chmod(0o755)
    assert "metrics.json, log.csv, trajectory.png, relative_error.png could not be written there" in err
    rescue = Path(err.rsplit("every output is in ", 1)[1].split(" instead")[0])
    assert json.loads((rescue / "metrics.json").read_text())["status"] == "ok"
    assert (rescue / "log.csv").read_text().startswith("time,") and (rescue / "trajectory.png").is_file()
    assert f"wrote {rescue / 'log.csv'}" in stdout
    assert not list(out.iterdir())
    shutil.rmtree(rescue)


def test_what_could_be_written_stays_and_only_the_rest_is_named(tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    _read_only_after_the_run(monkeypatch, out, refuse=lambda prefix: prefix.startswith(".relative_error"))
    err, _ = one_line(["simulate", write(tmp_path, SHORT_TRUTH), "--out", out, "--no-replay"], capsys, 3)
    assert "--out " in err and ": relative_error.png could not be written there (Permission denied)" in err
    assert (out / "metrics.json").is_file() and (out / "trajectory.png").is_file()
    rescue = Path(err.rsplit("every output is in ", 1)[1].split(" instead")[0])
    assert (rescue / "relative_error.png").is_file()
    shutil.rmtree(rescue)


def test_margins_made_read_only_after_computing_writes_elsewhere(tmp_path, capsys, monkeypatch):
    import hsvs_drake.studies.margins as study

    out, compute, mkstemp = tmp_path / "m", study.margins, tempfile.mkstemp

    def refusing_mkstemp(*args, dir=None, **kwargs):
        if dir is not None and Path(dir).resolve() == out.resolve():
            raise PermissionError(errno.EACCES, "Permission denied", str(dir))
        return mkstemp(*args, dir=dir, **kwargs)

    def compute_then_lock(*args, **kwargs):
        result = compute(*args, **kwargs)
        monkeypatch.setattr(tempfile, "mkstemp", refusing_mkstemp)
        return result

    monkeypatch.setattr(study, "margins", compute_then_lock)
    err, stdout = one_line(["margins", DIAGRAMS / "position_hold_truth.yaml", "--out", out], capsys, 3)
    assert "margins.json, bode.png, nyquist.png could not be written there (Permission denied)" in err
    rescue = Path(err.rsplit("every output is in ", 1)[1].split(" instead")[0])
    assert json.loads((rescue / "margins.json").read_text())["model"]["x"]["phase_margin_deg"] > 0
    assert "phase margin" in stdout and not list(out.iterdir())
    shutil.rmtree(rescue)


# --- §5: hangs and memory -------------------------------------------------------------


@pytest.fixture(scope="module")
def footage(tmp_path_factory):
    """0.3 s of position_hold's rendered camera (350 Hz, 648x488, MJPG) and its companions."""
    d = tmp_path_factory.mktemp("footage")
    text = (DIAGRAMS / "position_hold.yaml").read_text()
    text = text.replace("duration_s: 15.0", "duration_s: 0.3").replace("start_s: 3.0", "start_s: 0.1")
    (d / "s.yaml").write_text(text)
    assert (
        main(
            [
                "simulate",
                str(d / "s.yaml"),
                "--out",
                str(d / "run"),
                "--no-replay",
                "--video",
                str(d / "camera.avi"),
            ]
        )
        == 0
    )
    return d


@pytest.fixture(scope="module")
def frames_dir(tmp_path_factory):
    """Three dark 64x48 PNG frames and a calibration for them (nothing to detect)."""
    from hsvs_drake.sensors.calibration import write_calibration
    from hsvs_drake.sensors.camera_model import CameraModel

    d = tmp_path_factory.mktemp("frames")
    (d / "frames").mkdir()
    for k in range(3):
        cv2.imwrite(str(d / "frames" / f"f{k:03d}.png"), np.zeros((48, 64), np.uint8))
    calibration = write_calibration(CameraModel(64, 48, 60.0, 60.0, 31.5, 23.5), d / "calibration.yaml")
    return {"dir": d / "frames", "calibration": calibration}


def _claiming(video: Path, path: Path, frames: int) -> Path:
    """A copy of an AVI whose headers (avih dwTotalFrames, strh dwLength) claim `frames`."""
    data = bytearray(video.read_bytes())
    struct.pack_into("<I", data, data.find(b"avih") + 8 + 16, frames)
    struct.pack_into("<I", data, data.find(b"strh") + 8 + 32, frames)
    path.write_bytes(bytes(data))
    return path


def test_a_video_header_claiming_2147483647_frames_is_not_believed(footage, tmp_path, capsys):
    from hsvs_drake.io.frames import open_frames

    real = open_frames(footage / "camera.avi").count
    liar = _claiming(footage / "camera.avi", tmp_path / "liar.avi", 2**31 - 1)
    assert cv2.VideoCapture(str(liar)).get(cv2.CAP_PROP_FRAME_COUNT) == 2**31 - 1  # the claim
    assert open_frames(liar).count == real  # checked first: a believed count would allocate 16 GiB next
    argv = ["track", liar, "--calibration", footage / "camera_calibration.yaml", "--fps", "350"]
    assert main([str(a) for a in argv] + ["--out", str(tmp_path / "o")]) == 0
    with open(tmp_path / "o" / "poses.csv", newline="") as f:
        assert len(list(csv.DictReader(f))) == real
    capsys.readouterr()


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _no_long_sleep(monkeypatch) -> list:
    """Pacing may wait, but a wait of a minute or more fails the test instead of hanging it."""
    import hsvs_drake.io.mavlink as mavlink

    waits = []

    def sleep(seconds):
        assert seconds < 60, f"asked to sleep {seconds} s"
        waits.append(seconds)

    monkeypatch.setattr(mavlink.time, "sleep", sleep)
    return waits


@pytest.mark.parametrize("outlier", ["last", "middle_then_back"])
def test_a_timestamp_outlier_under_pacing_is_refused_up_front(
    frames_dir, tmp_path, capsys, monkeypatch, outlier
):
    _no_long_sleep(monkeypatch)
    times = [0.0, 0.1, 1e9] if outlier == "last" else [0.0, 1e9, 0.2]
    stamps = tmp_path / "t.csv"
    stamps.write_text("time_s\n" + "".join(f"{t!r}\n" for t in times))
    argv = ["track", frames_dir["dir"], "--calibration", frames_dir["calibration"], "--timestamps", stamps]
    argv += ["--mavlink", f"udpout:127.0.0.1:{_free_udp_port()}", "--out", tmp_path / "o"]
    err, _ = one_line(argv, capsys)
    expected = "between frames 1 and 2" if outlier == "last" else "times must be increasing"
    assert err.startswith(f"hsvs: --timestamps {stamps}: ") and expected in err
    assert not (tmp_path / "o").exists()


def test_a_slow_frame_rate_under_pacing_is_refused_and_no_pace_sends_at_once(
    frames_dir, tmp_path, capsys, monkeypatch
):
    waits = _no_long_sleep(monkeypatch)
    argv = ["track", frames_dir["dir"], "--calibration", frames_dir["calibration"], "--fps", "0.05"]
    argv += ["--mavlink", f"udpout:127.0.0.1:{_free_udp_port()}"]
    err, _ = one_line(argv + ["--out", tmp_path / "o"], capsys)
    assert err.startswith("hsvs: --fps 0.05: 20 s between frames")
    assert main([str(a) for a in argv] + ["--no-pace", "--out", str(tmp_path / "o")]) == 0
    assert waits == []
    capsys.readouterr()


# --- §6: the rest ---------------------------------------------------------------------


@pytest.mark.parametrize("command", ["simulate", "margins", "sweep", "budget", "track", "diagram"])
@pytest.mark.parametrize("empty", ["", "  "])
def test_an_empty_out_is_refused_and_nothing_lands_in_the_current_folder(
    tmp_path, capsys, monkeypatch, frames_dir, command, empty
):
    monkeypatch.chdir(tmp_path)
    f = write(tmp_path, SHORT_TRUTH)
    argv = {
        "track": ["track", frames_dir["dir"], "--calibration", frames_dir["calibration"], "--fps", "30"],
        "sweep": ["sweep", f, "--param", "vehicle.mass_kg=0.9", "--seeds", "1"],
    }.get(command, [command, f])
    err, _ = one_line(argv + ["--out", empty], capsys)
    assert "--out: empty" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.yaml"]


@pytest.mark.parametrize("suffix", [".dot", ".svg"])
def test_diagram_replaces_a_link_and_leaves_its_target(tmp_path, capsys, suffix):
    target = tmp_path / "precious.txt"
    target.write_text("keep me\n")
    link = tmp_path / f"d{suffix}"
    link.symlink_to(target)
    assert main(["diagram", str(write(tmp_path, SHORT_TRUTH)), "--out", str(link)]) == 0
    assert target.read_text() == "keep me\n"
    assert not link.is_symlink()
    assert ("digraph" if suffix == ".dot" else "<svg") in link.read_text()
    capsys.readouterr()


@pytest.mark.parametrize(
    "option, value", [("--rates", "abc"), ("--rates", "120,abc"), ("--delays", "0.004,-1")]
)
def test_margins_checks_every_argument_before_computing(tmp_path, capsys, option, value):
    out = tmp_path / "m"
    err, stdout = one_line(["margins", DIAGRAMS / "position_hold.yaml", option, value, "--out", out], capsys)
    assert err.startswith(f"hsvs: {option} ") and stdout == ""  # no margin printed before
    assert not out.exists()


def test_track_with_frames_of_another_size_is_exit_2_even_when_frame_0_is_damaged(
    frames_dir, tmp_path, capsys
):
    from hsvs_drake.sensors.calibration import write_calibration
    from hsvs_drake.sensors.camera_model import CameraModel

    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "f000.png").write_bytes(b"not a png")
    for k in (1, 2):
        cv2.imwrite(str(frames / f"f{k:03d}.png"), np.zeros((48, 64), np.uint8))
    calibration = write_calibration(CameraModel(640, 480, 600.0, 600.0, 319.5, 239.5), tmp_path / "c.yaml")
    argv = ["track", frames, "--calibration", calibration, "--fps", "30", "--out", tmp_path / "o"]
    err, _ = one_line(argv, capsys)
    assert "frames are 64x48 px, the calibration is for 640x480" in err
    assert not (tmp_path / "o").exists()


def _calibration(tmp_path: Path, K: str) -> Path:
    f = tmp_path / "c.yaml"
    f.write_text(
        "%YAML:1.0\n---\nimage_width: 64\nimage_height: 48\n"
        f"camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ {K} ]\n"
        "distortion_coefficients: !!opencv-matrix\n   rows: 5\n   cols: 1\n   dt: d\n   data: [ 0., 0., 0., 0., 0. ]\n"
    )
    return f


@pytest.mark.parametrize(
    "K, expected",
    [
        ("60., 0.5, 31.5, 0., 60., 23.5, 0., 0., 1.", "camera_matrix has a skew of 0.5"),
        ("60., 0., 31.5, 0., 60., 23.5, 0., 0., 2.", "camera_matrix has row 3 [0, 0, 2]"),
        ("60., 0., 31.5, 0., 60., 23.5, 0.001, 0., 1.", "camera_matrix has row 3 [0.001, 0, 1]"),
        ("60., 0., 31.5, 1., 60., 23.5, 0., 0., 1.", "camera_matrix has row 2 [1, 60, 23.5]"),
    ],
)
def test_a_camera_matrix_the_model_cannot_hold_is_refused(frames_dir, tmp_path, capsys, K, expected):
    argv = ["track", frames_dir["dir"], "--calibration", _calibration(tmp_path, K), "--fps", "30"]
    err, _ = one_line(argv + ["--out", tmp_path / "o"], capsys)
    assert err.startswith("hsvs: --calibration ") and expected in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("base", [100.0, 1_765_000_000.0])
def test_frame_times_closer_than_a_microsecond_stay_apart(frames_dir, tmp_path, capsys, base):
    step = 2e-7 if base < 1e6 else 4.8e-7  # a few doubles apart at a Unix time
    times = [base, base + step, base + 2 * step]
    assert len(set(times)) == 3
    stamps = tmp_path / "t.csv"
    stamps.write_text("time_s\n" + "".join(f"{t!r}\n" for t in times))
    argv = ["track", frames_dir["dir"], "--calibration", frames_dir["calibration"], "--timestamps", stamps]
    main([str(a) for a in argv] + ["--out", str(tmp_path / "o")])
    capsys.readouterr()
    with open(tmp_path / "o" / "poses.csv", newline="") as f:
        assert [float(r["time_s"]) for r in csv.DictReader(f)] == times


def test_the_rendered_frame_times_keep_every_digit(footage):
    """camera_timestamps.csv holds the frame times as the doubles they were: 350 Hz ticks
    to a part in 1e14 (9 significant digits were off by up to 5e-12 s)."""
    with open(footage / "camera_timestamps.csv", newline="") as f:
        written = [r["time_s"] for r in csv.DictReader(f)]
    assert [repr(float(t)) for t in written] == written  # every digit a double needs, no more
    t = np.array([float(v) for v in written])
    np.testing.assert_allclose(np.diff(t), 1.0 / 350.0, rtol=0, atol=1e-14)


@pytest.mark.parametrize(
    "bad, change",
    [
        ("calibration", {"--calibration": "none.yaml"}),
        ("fps", {"--fps": "-1"}),
        ("target", {"--target": "none.yaml"}),
        ("camera_pose", {"--camera-pose": "1,2"}),
        ("pixel_sigma", {"--pixel-sigma": "0"}),
        ("frames", {"FRAMES": "none"}),
        ("mavlink", {"--mavlink": "udpout:256.0.0.1:14550"}),
        ("timestamps", {"--timestamps": "none.csv", "--fps": None}),
    ],
)
def test_track_creates_no_out_folder_for_bad_input(frames_dir, tmp_path, capsys, bad, change):
    args = {"FRAMES": str(frames_dir["dir"]), "--calibration": str(frames_dir["calibration"]), "--fps": "30"}
    args.update({k: (str(tmp_path / v) if v and v.startswith("none") else v) for k, v in change.items()})
    argv = ["track", args.pop("FRAMES")] + [a for k, v in args.items() if v is not None for a in (k, v)]
    one_line(argv + ["--out", tmp_path / "o" / "deep"], capsys)
    assert not (tmp_path / "o").exists()


def test_a_closed_udp_port_is_not_reported_as_delivered(footage, tmp_path, capsys):
    port = _free_udp_port()  # nobody listens there
    argv = [
        "track",
        footage / "camera.avi",
        "--calibration",
        footage / "camera_calibration.yaml",
        "--fps",
        "350",
    ]
    assert (
        main(
            [str(a) for a in argv]
            + ["--mavlink", f"udpout:127.0.0.1:{port}", "--no-pace", "--out", str(tmp_path / "o")]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "MAVLink poses sent to udpout:" in out
    assert "nothing came back, and UDP cannot tell whether anyone received them" in out


def test_udpin_with_no_peer_says_it_sent_nothing(footage, tmp_path, capsys):
    argv = [
        "track",
        footage / "camera.avi",
        "--calibration",
        footage / "camera_calibration.yaml",
        "--fps",
        "350",
    ]
    port = _free_udp_port()
    assert (
        main(
            [str(a) for a in argv]
            + ["--mavlink", f"udpin:127.0.0.1:{port}", "--no-pace", "--out", str(tmp_path / "o")]
        )
        == 0
    )
    assert (
        f"no MAVLink pose sent to udpin:127.0.0.1:{port}: nobody connected to it" in capsys.readouterr().out
    )


def test_a_peer_that_answers_is_heard(footage, tmp_path, capsys):
    """The other side of "nothing came back": a listener that sends a HEARTBEAT back."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    port = _free_udp_port()
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common")
    argv = [
        "track",
        footage / "camera.avi",
        "--calibration",
        footage / "camera_calibration.yaml",
        "--fps",
        "350",
    ]

    def answer():
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and listener.recv_match(blocking=True, timeout=0.5) is None:
            pass
        for _ in range(20):
            listener.mav.heartbeat_send(6, 8, 0, 0, 0)
            time.sleep(0.01)

    t = threading.Thread(target=answer)
    t.start()
    try:
        code = main(
            [str(a) for a in argv] + ["--mavlink", f"udpout:127.0.0.1:{port}", "--out", str(tmp_path / "o")]
        )
    finally:
        t.join()
        listener.close()
    assert code == 0
    assert "MAVLink messages came back)" in capsys.readouterr().out


LOST_FOR_GOOD = (
    "feedback: vision_ekf\ncamera:\n  mode: features\n  occlusions:\n"
    + "".join(f"    - {{led: {i}, start_s: 0.5, end_s: 9.0}}\n" for i in (1, 2, 3, 4))
    + "target_lost: {timeout_s: 0.1}\nsimulation: {duration_s: 1.0}\nevaluation: {start_s: 0.2}\n"
)


@pytest.mark.parametrize("command", ["simulate", "metrics"])
def test_a_run_that_ends_with_the_target_lost_says_so_in_one_line(tmp_path, capsys, command):
    argv = [command, str(write(tmp_path, LOST_FOR_GOOD))] + (
        ["--out", str(tmp_path / "o"), "--no-replay"] if command == "simulate" else []
    )
    code = main(argv)
    captured = capsys.readouterr()
    assert code in (0, 3)  # the exit code of a lost target is the run status' to decide
    assert captured.err.count("\n") == 1 and "Traceback" not in captured.err, captured.err
    assert captured.err.startswith("hsvs: s: target_lost at t = ")


# --- fuzz: the YAML reader's limits ---------------------------------------------------

SURROGATES = st.characters(min_codepoint=0xD800, max_codepoint=0xDFFF)
SCALARS = st.one_of(
    st.integers(1, 6000).map(lambda n: "-" * (n % 2) + "9" * n),  # huge integers, past 4300 digits
    st.text(SURROGATES, min_size=1, max_size=3).map(lambda s: json.dumps(s)),  # "\udXXX" escapes
    st.floats(allow_nan=True).map(repr),
    st.sampled_from(["1", "0.5", "true", "null", "x", "2001-02-30", "1e400", "*a"]),
)


@st.composite
def hostile_documents(draw) -> str:
    """Scenario text: a section and a field at a nesting depth, a key that is a value or a
    list or mapping, a value that is huge, a surrogate or an alias (possibly recursive)."""
    section = draw(st.sampled_from(["camera", "simulation", "vehicle", "name", "bogus"]))
    field = draw(st.sampled_from(["rate_hz", "duration_s", "seed", "inertia_kgm2", "occlusions"]))
    key = draw(st.sampled_from([field, "[1, 2]", "{a: 1}", json.dumps("\udc80"), "? [x]"]))
    depth = draw(st.one_of(st.integers(0, 20), st.integers(20, 6000)))
    flow = draw(st.booleans())
    value = draw(SCALARS)
    inner = ("[" * depth + value + "]" * depth) if flow else ("{k: " * depth + value + "}" * depth)
    anchor = draw(st.sampled_from(["", "&a "]))
    return f"{section}: {anchor}{{{key}: {inner}}}\n"


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(hostile_documents())
def test_fuzz_hostile_yaml_loads_or_fails_in_one_line_in_bounded_time_and_memory(tmp_path, text):
    f = write(tmp_path, text)
    tracemalloc.start()
    start = time.perf_counter()
    try:
        load_scenario(f)
    except ConfigError as e:
        assert "\n" not in str(e) and len(str(e)) < 1000
        str(e).encode("utf-8")  # printable: no lone surrogate in the message itself
    finally:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert time.perf_counter() - start < 5.0
    assert peak < 200e6, f"{peak / 1e6:.0f} MB"


PATHS = st.one_of(
    st.text(max_size=8),
    st.text(SURROGATES, min_size=1, max_size=2),
    st.integers(250, 5000).map(lambda n: "p" * n),
    st.sampled_from(["", " ", "/dev/null/x", "/proc/x", "a\x00b", "~", ".", "..", "/"]),
)


def _printable(text: str) -> bool:
    """Whether pytest's capture can print `text` (it refuses lone surrogates that a real
    terminal's stdout prints as the bytes given; `test_a_name_that_is_not_utf8_...`)."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _file_name(text: str) -> bool:
    try:
        os.fsencode(text)
    except UnicodeEncodeError:
        return False
    return True


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(["--out", "--calibration", "--timestamps", "--target", "FRAMES"]), PATHS)
def test_fuzz_path_arguments_exit_0_2_or_3_in_one_line(
    frames_dir, tmp_path, capsys, monkeypatch, option, path
):
    """Any text as a path of `hsvs track`: it runs or says in one line why not."""
    monkeypatch.chdir(tmp_path)  # relative names land here
    args = {"FRAMES": str(frames_dir["dir"]), "--calibration": str(frames_dir["calibration"]), "--fps": "30"}
    args["--out"] = str(tmp_path / "o")
    if option == "--timestamps":
        del args["--fps"]
    if option == "--out" and not _printable(path) and _file_name(path):
        path = path.encode("utf-8", "replace").decode("utf-8")  # a folder whose name is printed
    args[option] = path
    argv = ["track", args.pop("FRAMES")] + [a for k, v in args.items() for a in (k, v)]
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's own refusal ("-:" reads as an option): exit 2
        code = e.code
    err = capsys.readouterr().err
    assert code in (0, 2, 3) and "Traceback" not in err, (argv, err)
    if code:
        assert err.count("\n") == 1, err


def test_a_name_that_is_not_utf8_is_written_and_printed_as_given(tmp_path):
    """`--out $'o\\xff'` from a shell: Python holds the byte as a lone surrogate; the
    folder gets the byte and stdout prints it, under a strict UTF-8 stdout too."""
    f = write(tmp_path, SHORT_TRUTH)
    out = os.fsdecode(bytes(tmp_path) + b"/o\xff")
    env = dict(os.environ, PYTHONIOENCODING="utf-8")
    cmd = [sys.executable, "-m", "hsvs_drake.cli", "simulate", str(f), "--out", out, "--no-replay"]
    proc = subprocess.run(cmd, capture_output=True, env=env, timeout=300)
    assert proc.returncode == 0 and b"Traceback" not in proc.stderr, proc.stderr
    assert (bytes(tmp_path) + b"/o\xff/metrics.json") in proc.stdout
    assert os.path.isfile(os.fsencode(out) + b"/metrics.json")


@pytest.mark.parametrize("command", ["sweep", "budget"])
def test_workers_beyond_the_bound_are_refused_before_anything_runs(tmp_path, capsys, command):
    """--workers 100000 was accepted: a 1000-seed study would start 1000 processes."""
    out = tmp_path / "out"
    argv = [command, str(DIAGRAMS / "position_hold_truth.yaml"), "--workers", "100000", "--out", str(out)]
    if command == "sweep":
        argv[2:2] = ["--param", "simulation.duration_s=10"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "[1, 64]" in err
    assert not out.exists()


def test_argparse_refusals_are_one_line_and_escape_names_that_are_not_unicode(capsys):
    """`hsvs track -:` and an unknown argument that is not UTF-8: argparse's own
    refusal, exit 2 in one line (found by the path fuzz in CI)."""
    for argv in (["track", "-:"], ["simulate", "diagrams/position_hold.yaml", "\udcf3"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        err = capsys.readouterr().err
        assert e.value.code == 2 and err.count("\n") == 1 and "Traceback" not in err, err


@pytest.mark.parametrize("option", ["--delays", "--rates"])
@pytest.mark.parametrize("text", ["", ",", "0.01,,0.02"])
def test_margins_refuses_an_empty_value_in_one_line(tmp_path, capsys, option, text):
    """`--delays ""` ran a plain margins run, `0.01,,0.02` dropped the empty item
    (found by the fresh-clone review of issue 18)."""
    code = main(["margins", "diagrams/position_hold.yaml", option, text, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "empty value" in err, err
    assert not (tmp_path / "o").exists()


# --- the fresh-clone review of issue 19: fields that do nothing, absurd numbers --------

SHORT = "simulation: {duration_s: 0.6}\nevaluation: {start_s: 0.2}\n"
EKF_LINK = "feedback: vision_ekf\ncamera: {mode: features}\nlink: {delay_s: 0.01}\n" + SHORT
VISION_ORDER = "feedback: vision\ncamera: {mode: features}\nvision: {moving_average_order: 7}\n" + SHORT
VISION_GYRO = "feedback: vision\ncamera: {mode: features}\ncontroller: {rate_gyro: imu}\n" + SHORT
ENVELOPE = ["--rates", "350", "--latencies", "0.002", "--require", "pos_error_mean_mm<=1000"]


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
