"""Hostile input to `hsvs track` and what it reads and talks to (issue 19 §4-§6), through
the CLI entry (`hsvs_drake.cli.main`): a target file with a recursive alias, a video whose
header lies about its length, timestamp outliers and slow frame rates under pacing, an
empty --out (of every command), frames of another size, camera matrices the model cannot
hold, frame times closer than a microsecond, MAVLink peers that are closed, absent or
answering, and a fuzz over its path arguments: a result, or one line and exit 2, never a
traceback, in bounded time and memory."""

import csv
import os
import socket
import struct
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from cli_checks import SHORT_TRUTH, one_line, write
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hsvs_drake.cli import main

from conftest import DIAGRAMS

# --- the tracker's footage and frames -------------------------------------------------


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


def test_a_recursive_alias_in_a_target_file_is_one_line(frames_dir, tmp_path, capsys):
    target = write(tmp_path, "led_positions_m: &p [[0, 0, 0], *p]\n", "plate.yaml")
    argv = ["track", frames_dir["dir"], "--calibration", frames_dir["calibration"], "--fps", "30"]
    err, _ = one_line(argv + ["--target", target, "--out", tmp_path / "o"], capsys)
    assert err.startswith(f"hsvs: --target {target}: ") and "recursive alias" in err
    assert not (tmp_path / "o").exists()


# --- §5: hangs and memory -------------------------------------------------------------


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


def _track_argv(footage: Path) -> list:
    """`hsvs track` of the footage's video at 350 Hz, without --out."""
    return [
        "track",
        footage / "camera.avi",
        "--calibration",
        footage / "camera_calibration.yaml",
        "--fps",
        "350",
    ]


def test_a_closed_udp_port_is_not_reported_as_delivered(footage, tmp_path, capsys):
    port = _free_udp_port()  # nobody listens there
    argv = _track_argv(footage)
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
    argv = _track_argv(footage)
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
    argv = _track_argv(footage)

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


# --- fuzz: the tracker's path arguments ----------------------------------------------


SURROGATES = st.characters(min_codepoint=0xD800, max_codepoint=0xDFFF)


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
