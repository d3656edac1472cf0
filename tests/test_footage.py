"""`hsvs track`: the simulation's estimator on footage. End to end (simulate → video →
track → the simulation's truth), the calibration and target files, MAVLink out on
loopback, and every bad input as one line and exit 2."""

import csv
import math
import socket
import subprocess
import sys

import cv2
import numpy as np
import pytest

from hsvs_drake.io.footage import load_target, parse_camera_pose
from hsvs_drake.io.frames import FootageError, frame_times, open_frames
from hsvs_drake.io.mavlink import frd_attitude, frd_position, pose_covariance
from hsvs_drake.sensors.calibration import CalibrationError, load_calibration, write_calibration
from hsvs_drake.sensors.camera_model import CameraModel

SCENARIO_800x600 = """\
name: footage_800x600
feedback: vision
camera:
  mode: image
  width_px: 800
  height_px: 600
  focal_length_mm: 2.0
  distortion_k1: -0.12
  distortion_k2: 0.03
{noise}simulation: {duration_s: 1.0, initial_offset_m: [0.0, 0.0, 0.0], initial_yaw_offset_deg: 0.0}
evaluation: {start_s: 0.5}
"""


def hsvs(*argv, cwd=None, timeout=600):
    return subprocess.run(
        [sys.executable, "-m", "hsvs_drake.cli", *map(str, argv)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
    )


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


CLEAN = "  read_noise_dn: 0.0\n  conversion_gain_e_per_dn: 1.0e12\n"  # no read or shot noise


def _render(d, noise: str):
    (d / "s.yaml").write_text(SCENARIO_800x600.replace("{noise}", noise))
    proc = hsvs("simulate", d / "s.yaml", "--out", d / "run", "--no-replay", "--video", d / "camera.avi")
    assert proc.returncode == 0, proc.stderr
    return d


@pytest.fixture(scope="module")
def footage(tmp_path_factory):
    """One second of the 800×600, distorted camera at 350 Hz, rendered by the simulation
    with its sensor noise while the vehicle holds 0.6 m from the plate."""
    return _render(tmp_path_factory.mktemp("footage"), "")


@pytest.fixture(scope="module")
def clean_footage(tmp_path_factory):
    """The same without read or shot noise: what is left is PnP, the codec and the model."""
    return _render(tmp_path_factory.mktemp("clean"), CLEAN)


def _track(footage):
    proc = hsvs(
        "track",
        footage / "camera.avi",
        "--calibration",
        footage / "camera_calibration.yaml",
        "--timestamps",
        footage / "camera_timestamps.csv",
        "--camera-pose",
        "0.08,0,0.02",
        "--out",
        footage / "track",
    )
    assert proc.returncode == 0, proc.stderr
    return read_csv(footage / "track" / "poses.csv"), read_csv(footage / "camera_truth.csv"), proc.stdout


def _column(rows, name):
    return np.array([float(r[name]) for r in rows])


@pytest.mark.slow
def test_simulate_writes_the_video_and_its_companions(footage):
    capture = cv2.VideoCapture(str(footage / "camera.avi"))
    assert capture.isOpened()
    assert (capture.get(cv2.CAP_PROP_FRAME_WIDTH), capture.get(cv2.CAP_PROP_FRAME_HEIGHT)) == (800, 600)
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == len(read_csv(footage / "camera_truth.csv")) == 350
    model = load_calibration(footage / "camera_calibration.yaml")
    assert (model.width, model.height) == (800, 600)
    np.testing.assert_array_equal(load_target(footage / "camera_target.yaml"), load_target(None))
    assert model.dist_coeffs[0:2].tolist() == [-0.12, 0.03]
    assert model.fx == pytest.approx(2.0e-3 / 7.4e-6)


@pytest.mark.slow
def test_track_recovers_the_simulated_pose_within_2_mm(clean_footage):
    """Clean frames at 0.6 m, an 800×600 camera with distortion: every frame is accepted and
    LED 1 in the camera, and p_BT with the camera pose, are within 2 mm of the truth."""
    poses, truth, stdout = _track(clean_footage)
    assert len(poses) == len(truth) == 350
    assert all(p["valid"] == "1" for p in poses), {p["reason"] for p in poses}
    for name in ("p_CO_{}_m", "p_BT_{}_m"):
        for a in "xyz":
            err = _column(poses, name.format(a)) - _column(truth, name.format(a))
            assert np.abs(err).max() < 0.002, (name, a, np.abs(err).max())
    assert np.abs(_column(poses, "yaw_deg") - _column(truth, "yaw_deg")).max() < 0.2
    assert "350 frames, 350 valid" in stdout


SQUARE = [[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.0, 0.3, 0.0], [0.3, 0.3, 0.0]]


@pytest.mark.slow
def test_footage_records_its_plate_and_track_takes_it(tmp_path):
    """Footage of a 0.30 m square: `camera_target.yaml` beside the video holds the run's
    plate, and `hsvs track` without --target takes it (one line on stderr says so) and
    accepts every frame within 2 mm of the truth. With the paper's plate given instead,
    every frame is rejected, and stderr says that in one line (exit 0)."""
    text = SCENARIO_800x600.replace("{noise}", CLEAN + f"target: {{led_positions_m: {SQUARE}}}\n")
    (tmp_path / "s.yaml").write_text(text.replace("duration_s: 1.0", "duration_s: 0.6"))
    d = tmp_path
    proc = hsvs("simulate", d / "s.yaml", "--out", d / "run", "--no-replay", "--video", d / "camera.avi")
    assert proc.returncode == 0, proc.stderr
    np.testing.assert_array_equal(load_target(d / "camera_target.yaml"), SQUARE)
    base = ["track", d / "camera.avi", "--calibration", d / "camera_calibration.yaml"]
    base += ["--timestamps", d / "camera_timestamps.csv"]
    proc = hsvs(*base, "--out", d / "own")
    assert proc.returncode == 0, proc.stderr
    assert (
        proc.stderr
        == f"hsvs track: used the plate of {d / 'camera_target.yaml'}, found beside FRAMES (--target overrides it)\n"
    )
    poses, truth = read_csv(d / "own" / "poses.csv"), read_csv(d / "camera_truth.csv")
    assert len(poses) == len(truth) > 0 and all(p["valid"] == "1" for p in poses)
    for a in "xyz":
        assert np.abs(_column(poses, f"p_CO_{a}_m") - _column(truth, f"p_CO_{a}_m")).max() < 0.002
    (tmp_path / "paper.yaml").write_text(
        "led_positions_m: [[0, 0, 0], [0.21, 0, 0], [0, 0.15, 0], [0.21, 0.15, 0]]\n"
    )
    proc = hsvs(*base, "--target", tmp_path / "paper.yaml", "--out", d / "paper")
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith(
        "hsvs track: every frame was rejected ("
    ), proc.stderr


@pytest.mark.slow
def test_track_is_as_accurate_as_the_simulation_s_own_estimator(footage):
    """With the sensor's noise, the smoothed p_BT from the footage is as close to the truth
    as the simulation's own vision feedback was (its est_error_rms_mm, same frames)."""
    import json

    poses, truth, _ = _track(footage)
    own = json.loads((footage / "run" / "metrics.json").read_text())["est_error_rms_mm"]
    late = _column(truth, "time_s") >= 0.5  # the evaluation window
    for i, a in enumerate("xyz"):
        err = _column(poses, f"p_BT_smoothed_{a}_m") - _column(truth, f"p_BT_{a}_m")
        rms_mm = 1000 * np.sqrt(np.mean(err[late] ** 2))
        assert rms_mm < 1.5 * own[i] + 0.2, (a, rms_mm, own[i])


@pytest.mark.slow
def test_a_folder_of_frames_and_a_corrupt_one(footage, tmp_path):
    """PNG frames numbered in their names; a damaged file in the middle is counted as
    rejected ("unreadable"), not fatal."""
    capture = cv2.VideoCapture(str(footage / "camera.avi"))
    for k in range(12):
        ok, frame = capture.read()
        assert ok
        cv2.imwrite(str(tmp_path / f"frame_{k:04d}.png"), cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY))
    (tmp_path / "frame_0005.png").write_bytes(b"\x89PNG\r\n\x1a\n not really")
    proc = hsvs(
        "track",
        tmp_path,
        "--calibration",
        footage / "camera_calibration.yaml",
        "--fps",
        350,
        "--out",
        tmp_path / "o",
    )
    assert proc.returncode == 0, proc.stderr
    poses = read_csv(tmp_path / "o" / "poses.csv")
    assert [p["valid"] for p in poses] == ["1"] * 5 + ["0"] + ["1"] * 6
    assert poses[5]["reason"] == "unreadable"
    assert float(poses[7]["time_s"]) == pytest.approx(7 / 350)
    assert "p_BT_x_m" not in poses[0]  # no --camera-pose, no body columns


def test_calibration_round_trips_opencv_filestorage(tmp_path):
    model = CameraModel(800, 600, 270.3, 271.1, 401.2, 298.7, distortion=(-0.1, 0.02, 1e-4, -2e-4, 0.003))
    back = load_calibration(write_calibration(model, tmp_path / "c.yaml"))
    assert (back.width, back.height, back.fx, back.fy, back.cx, back.cy) == (
        800,
        600,
        270.3,
        271.1,
        401.2,
        298.7,
    )
    np.testing.assert_array_equal(back.dist_coeffs, model.dist_coeffs)
    # The projection of a full OpenCV model is OpenCV's.
    p = np.array([[0.1, -0.05, 0.6], [-0.2, 0.1, 0.8]])
    expected, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), model.K, model.dist_coeffs)
    np.testing.assert_allclose(back.project(p), expected.reshape(-1, 2), atol=1e-9)


def test_calibration_in_ros_camera_info_layout(tmp_path):
    """ROS's camera_calibration writes the same keys as plain {rows, cols, data} maps."""
    path = tmp_path / "ost.yaml"
    path.write_text(
        "image_width: 800\nimage_height: 600\ncamera_name: cam\n"
        "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [410.5, 0, 401.2, 0, 409.8, 298.7, 0, 0, 1]\n"
        "distortion_model: plumb_bob\n"
        "distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.12, 0.03, 0.001, -0.002, 0]\n"
    )
    m = load_calibration(path)
    assert (m.width, m.height) == (800, 600)
    np.testing.assert_allclose([m.fx, m.fy, m.cx, m.cy], [410.5, 409.8, 401.2, 298.7])
    np.testing.assert_allclose(m.distortion, [-0.12, 0.03, 0.001, -0.002, 0.0])


def test_poses_keep_microseconds_at_unix_times(tmp_path):
    from hsvs_drake.io.footage import TrackResult, write_poses

    t = 1_765_000_000.123456
    rows = [{"frame": 0, "time_s": t, "valid": 0, "reason": "no_detection"}]
    path = write_poses(TrackResult(rows, {"frames": 1}), tmp_path, with_body=False)[0]
    assert float(read_csv(path)[0]["time_s"]) == pytest.approx(t, abs=1e-6)


def test_heartbeats_go_on_while_no_frame_is_accepted():
    """The 1 Hz HEARTBEAT follows the frames, not the accepted poses: a long target loss
    does not silence the link."""
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    from hsvs_drake.io.mavlink import MavlinkOut

    port = _free_udp_port()
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common")
    out = MavlinkOut(f"udpout:127.0.0.1:{port}", pace=False)
    for k in range(31):  # 3 s of frames at 10 Hz, none accepted
        out.frame(k / 10)
    out.close()
    beats = 0
    while (msg := listener.recv_match(blocking=True, timeout=1.0)) is not None:
        beats += msg.get_type() == "HEARTBEAT"
    listener.close()
    assert beats == 4  # t = 0, 1, 2, 3 s
    assert out.sent == 0


def test_camera_pose_and_target_parse():
    pose = parse_camera_pose("0.1,0,0.02,0,10,0")
    np.testing.assert_allclose(pose.p_BC, [0.1, 0.0, 0.02])
    assert math.degrees(math.acos(pose.R_BC[:, 2] @ [1.0, 0.0, 0.0])) == pytest.approx(10.0)
    assert load_target(None).shape == (4, 3)


def test_frame_times_from_fps_or_a_file(tmp_path):
    np.testing.assert_allclose(frame_times(3, 100.0, None), [0.0, 0.01, 0.02])
    (tmp_path / "t.csv").write_text("frame,time_s\n0,1.5\n1,1.51\n")
    np.testing.assert_allclose(frame_times(2, None, tmp_path / "t.csv"), [1.5, 1.51])
    with pytest.raises(FootageError, match="increasing"):
        (tmp_path / "bad.csv").write_text("1.0\n0.5\n")
        frame_times(2, None, tmp_path / "bad.csv")


def test_library_errors_name_the_input_not_a_command_line_option(tmp_path):
    """Calibration, frames, times, target and camera pose errors say which input and what
    is wrong with it, in the library's words; no option of the CLI is spelled."""
    cases = [
        (CalibrationError, lambda: load_calibration(tmp_path / "none.yaml"), "calibration", "no such file"),
        (FootageError, lambda: open_frames(tmp_path / "none.avi"), "frames", "no such video file or folder"),
        (FootageError, lambda: frame_times(3, 1e-300, None), "fps", "must be a frame rate in Hz"),
        (FootageError, lambda: frame_times(3, None, tmp_path / "none.csv"), "timestamps", "cannot read it"),
        (FootageError, lambda: load_target(tmp_path / "none.yaml"), "target", "no such file"),
        (FootageError, lambda: parse_camera_pose("1,2"), "camera pose", "expected X,Y,Z"),
    ]
    for kind, call, what, problem in cases:
        with pytest.raises(kind) as info:
            call()
        e = info.value
        assert (e.what, problem in e.problem) == (what, True), str(e)
        assert "--" not in str(e) and "FRAMES" not in str(e), str(e)
    with pytest.raises(FootageError) as info:
        frame_times(3, 1e-300, None)
    assert str(info.value) == "fps 1e-300: must be a frame rate in Hz, 0.01 <= fps <= 100000"


def test_track_names_the_option_that_gave_the_bad_input(tmp_path, capsys):
    """The CLI says the library's error by its option: --calibration, --target,
    --camera-pose, FRAMES, --fps, one line each and exit 2."""
    from hsvs_drake.cli import main

    calib = write_calibration(CameraModel(64, 48, 50.0, 50.0, 32.0, 24.0), tmp_path / "c.yaml")
    (tmp_path / "frames").mkdir()
    cv2.imwrite(str(tmp_path / "frames" / "f_0.png"), np.zeros((48, 64), np.uint8))
    (tmp_path / "line.yaml").write_text(
        "led_positions_m: [[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0]]\n"
    )
    # --calibration is given once per case (a repeated option is refused by the parser)
    base = ["track", str(tmp_path / "frames"), "--out", str(tmp_path / "o")]
    good = ["--calibration", str(calib)]
    cases = [
        (
            ["--calibration", str(tmp_path / "none.yaml"), "--fps", "30"],
            f"--calibration {tmp_path / 'none.yaml'}: no such file",
        ),
        (
            [*good, "--target", str(tmp_path / "line.yaml"), "--fps", "30"],
            f"--target {tmp_path / 'line.yaml'}: led_positions_m: LEDs 1, 2, 3 are (nearly) collinear",
        ),
        ([*good, "--camera-pose=1,2", "--fps", "30"], "--camera-pose '1,2': expected X,Y,Z (m)"),
        ([*good, "--fps", "1e-300"], "--fps 1e-300: must be a frame rate in Hz"),
    ]
    for extra, expect in cases:
        assert main(base + extra) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"hsvs: {expect}") and err.count("\n") == 1, err
    missing = tmp_path / "none.avi"
    assert (
        main(
            ["track", str(missing), "--calibration", str(calib), "--fps", "30", "--out", str(tmp_path / "o")]
        )
        == 2
    )
    assert capsys.readouterr().err == f"hsvs: FRAMES {missing}: no such video file or folder\n"


# --- MAVLink ---------------------------------------------------------------------------


def test_frames_for_px4_external_vision():
    """T (x to the plate, z up) and B (FLU) to PX4's z-down world and FRD body."""
    np.testing.assert_allclose(frd_position([0.6, 0.1, -0.2]), [0.6, -0.1, 0.2])
    c, s = math.cos(0.3), math.sin(0.3)
    R_TB = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # yaw +0.3 rad (left) in z-up
    roll, pitch, yaw = frd_attitude(R_TB)
    assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert yaw == pytest.approx(-0.3)  # turning left is a negative heading in NED
    roll_R = np.array(
        [[1.0, 0.0, 0.0], [0.0, math.cos(0.2), -math.sin(0.2)], [0.0, math.sin(0.2), math.cos(0.2)]]
    )
    assert frd_attitude(roll_R)[0] == pytest.approx(0.2)  # right wing down stays positive roll
    cov = pose_covariance(np.diag([1e-6, 4e-6, 9e-6]), 0.002)
    assert len(cov) == 21
    assert (cov[0], cov[6], cov[11], cov[15], cov[18], cov[20]) == pytest.approx(
        (1e-6, 4e-6, 9e-6, 4e-6, 4e-6, 4e-6)
    )


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_mavlink_vision_position_estimates_on_loopback(footage, tmp_path):
    """A pymavlink listener on 127.0.0.1 receives one VISION_POSITION_ESTIMATE per accepted
    frame, at least one HEARTBEAT, and the values are the poses in PX4's frame."""
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    port = _free_udp_port()
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hsvs_drake.cli",
            "track",
            str(footage / "camera.avi"),
            "--calibration",
            str(footage / "camera_calibration.yaml"),
            "--fps",
            "350",
            "--camera-pose",
            "0.08,0,0.02",
            "--out",
            str(tmp_path / "o"),
            "--mavlink",
            f"udpout:127.0.0.1:{port}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    received, heartbeats = [], 0
    try:
        while True:
            msg = listener.recv_match(blocking=True, timeout=5.0)
            if msg is None:
                break
            if msg.get_type() == "VISION_POSITION_ESTIMATE":
                received.append(msg)
            elif msg.get_type() == "HEARTBEAT":
                heartbeats += 1
    finally:
        stdout, stderr = proc.communicate(timeout=120)
        listener.close()
    assert proc.returncode == 0, stderr
    poses = read_csv(tmp_path / "o" / "poses.csv")
    valid = [p for p in poses if p["valid"] == "1"]
    assert len(received) == len(valid) == 350
    assert heartbeats >= 1
    for msg, p in zip(received[::50], valid[::50]):
        assert msg.usec == round(float(p["time_s"]) * 1e6)
        p_BT = np.array([float(p[f"p_BT_{a}_m"]) for a in "xyz"])
        np.testing.assert_allclose([msg.x, msg.y, msg.z], frd_position(-p_BT), atol=1e-6)
        assert msg.yaw == pytest.approx(-math.radians(float(p["yaw_deg"])), abs=1e-6)
        assert 0 < msg.covariance[0] < 1e-4 and msg.covariance[20] > 0


# --- bad input: one line, exit 2 -------------------------------------------------------


def _calibration_text(**replace):
    body = {
        "camera_matrix": "!!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 270., 0., 399.5, 0., 270., 299.5, 0., 0., 1. ]",
        "distortion_coefficients": "!!opencv-matrix\n   rows: 5\n   cols: 1\n   dt: d\n   data: [ -0.1, 0.02, 0., 0., 0. ]",
        "image_width": "800",
        "image_height": "600",
    }
    body.update(replace)
    return "%YAML:1.0\n---\n" + "".join(f"{k}: {v}\n" for k, v in body.items() if v is not None)


@pytest.mark.slow
@pytest.mark.parametrize(
    "case, expect",
    [
        ("unreadable_video", "cannot read this video"),
        ("no_camera_matrix", "no camera_matrix"),
        ("distortion_length", "distortion_coefficients has 3 numbers"),
        ("size_mismatch", "the calibration is for 640x480"),
        ("bad_mavlink", "--mavlink"),
        ("binary_calibration", "not a text file"),
        ("missing_frames", "no such video file or folder"),
        ("no_times", "--fps"),
        ("nan_width", "image_width must be an integer"),
        ("inf_width", "image_width must be an integer"),
        ("empty_calibration", "not an OpenCV FileStorage file"),
        ("truncated_calibration", "OpenCV cannot read it"),
        ("string_matrix", "camera_matrix is (0, 0)"),
        ("list_matrix", "camera_matrix is (0, 0)"),
        ("negative_timestamps", "times must be increasing, in 0.."),
        ("tiny_fps", "0.01 <= fps"),
        ("empty_mavlink", "--mavlink: empty"),
        ("ros_negative_rows", "camera_matrix is (0, 0)"),
        ("fisheye_model", "distortion_model 'equidistant'"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(case, expect, footage, tmp_path):
    video, calib = footage / "camera.avi", tmp_path / "c.yaml"
    calib.write_text(_calibration_text())
    times = ["--fps", "350"]
    extra = []
    if case == "unreadable_video":
        video = tmp_path / "v.avi"
        video.write_bytes(b"RIFF....AVI not a video at all")
    elif case == "no_camera_matrix":
        calib.write_text(_calibration_text(camera_matrix=None))
    elif case == "distortion_length":
        calib.write_text(
            _calibration_text(
                distortion_coefficients="!!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ -0.1, 0.02, 0. ]"
            )
        )
    elif case == "size_mismatch":
        calib.write_text(_calibration_text(image_width="640", image_height="480"))
    elif case == "bad_mavlink":
        extra = ["--mavlink", "udpout:256.1.1.1:14550"]
    elif case == "binary_calibration":
        calib.write_bytes(b"\x00\x01\x02binary")
    elif case == "missing_frames":
        video = tmp_path / "nothing_here.avi"
    elif case == "no_times":
        times = []
    elif case in ("nan_width", "inf_width"):
        calib.write_text(_calibration_text(image_width=".nan" if case == "nan_width" else ".inf"))
    elif case == "empty_calibration":
        calib.write_text("")
    elif case == "truncated_calibration":
        calib.write_text(_calibration_text().split("   dt: d")[0])  # cut inside camera_matrix
    elif case in ("string_matrix", "list_matrix"):
        calib.write_text(
            _calibration_text(camera_matrix='"hello"' if case == "string_matrix" else "[1, 2, 3]")
        )
    elif case == "negative_timestamps":
        stamps = tmp_path / "t.csv"
        stamps.write_text("time_s\n" + "".join(f"{-1.0 + k / 350:.6f}\n" for k in range(350)))
        times = ["--timestamps", str(stamps)]
    elif case == "tiny_fps":
        times = ["--fps", "1e-300"]
    elif case == "empty_mavlink":
        extra = ["--mavlink", ""]
    elif case in ("ros_negative_rows", "fisheye_model"):
        rows = "-3" if case == "ros_negative_rows" else "3"
        model = "equidistant" if case == "fisheye_model" else "plumb_bob"
        calib.write_text(
            f"image_width: 648\nimage_height: 488\ndistortion_model: {model}\n"
            f"camera_matrix: {{rows: {rows}, cols: {rows}, data: [230, 0, 323.5, 0, 230, 243.5, 0, 0, 1]}}\n"
            "distortion_coefficients: {rows: 1, cols: 4, data: [0, 0, 0, 0]}\n"
        )
    proc = hsvs("track", video, "--calibration", calib, *times, "--out", tmp_path / "o", *extra)
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and expect in proc.stderr, proc.stderr


def test_simulate_video_needs_rendered_frames(tmp_path):
    (tmp_path / "s.yaml").write_text(
        "feedback: vision\ncamera: {mode: features}\nsimulation: {duration_s: 0.5}\nevaluation: {start_s: 0.2}\n"
    )
    proc = hsvs("simulate", tmp_path / "s.yaml", "--out", tmp_path / "o", "--video", tmp_path / "v.avi")
    assert proc.returncode == 2 and "camera.mode: image" in proc.stderr
    proc = hsvs("simulate", tmp_path / "s.yaml", "--out", tmp_path / "o", "--video", tmp_path / "v.gif")
    assert proc.returncode == 2 and ".avi or .mp4" in proc.stderr
    (tmp_path / "t.yaml").write_text(
        "feedback: truth\nsimulation: {duration_s: 0.5}\nevaluation: {start_s: 0.2}\n"
    )
    proc = hsvs("simulate", tmp_path / "t.yaml", "--out", tmp_path / "o", "--video", tmp_path / "v.avi")
    assert proc.returncode == 2 and "no camera in the loop" in proc.stderr
