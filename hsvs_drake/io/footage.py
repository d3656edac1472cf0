"""The simulation's estimator on recorded footage: `hsvs track`.

Frames come from a video OpenCV can read or a folder of numbered PNG/JPEG files; the
intrinsics from an OpenCV calibration file (`cv::FileStorage` YAML with camera_matrix,
distortion_coefficients, image_width, image_height, as OpenCV's calibration tools write
it); the LED plate from a target YAML. Each frame goes through the same detector,
`estimator_step` (PnP) and `SmoothingFilter` as in the simulation, and one row of
poses.csv. Bad input raises `FootageError`, whose message is one line.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import re
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from hsvs_drake.config import CameraConfig, ConfigError, VisionConfig
from hsvs_drake.io.files import replace_file
from hsvs_drake.sensors.camera import LED_POSITIONS_O, R_BC, CameraModel
from hsvs_drake.vision.detector import detect_leds
from hsvs_drake.vision.estimator import SAMPLE, EstimatorMemory, estimator_step
from hsvs_drake.vision.pnp import position_jacobian
from hsvs_drake.vision.smoothing import MEASUREMENT, SmoothingFilter

DISTORTION_LENGTHS = (4, 5, 8, 12, 14)  # what OpenCV accepts
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
POSE_COLUMNS = [
    "frame",
    "time_s",
    "valid",
    "reason",
    "p_CO_x_m",
    "p_CO_y_m",
    "p_CO_z_m",
    "yaw_deg",
    "reprojection_rms_px",
]
BODY_COLUMNS = [
    "p_BT_x_m",
    "p_BT_y_m",
    "p_BT_z_m",
    "p_BT_smoothed_x_m",
    "p_BT_smoothed_y_m",
    "p_BT_smoothed_z_m",
]


class FootageError(ConfigError):
    """Bad footage, calibration, target or option: the message is one line (exit 2)."""


@dataclass(frozen=True)
class CameraPose:
    """The camera in the body: p_BC (m, in B) and R_BC (C in B)."""

    p_BC: np.ndarray
    R_BC: np.ndarray

    @staticmethod
    def default() -> CameraPose:
        """The simulation's mount: `CameraConfig().p_BC_m`, looking along B_x."""
        return CameraPose(np.array(CameraConfig().p_BC_m, dtype=float), R_BC.copy())


def parse_camera_pose(text: str) -> CameraPose:
    """`--camera-pose X,Y,Z[,ROLL,PITCH,YAW]`: p_BC in m and the camera's rotation in B
    in degrees (roll, pitch, yaw about B's x, y, z, applied to the forward-looking mount).

    Parameters
    ----------
    text : str
        Three or six comma-separated numbers.

    Returns
    -------
    CameraPose
        p_BC (m) and R_BC.
    """
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) not in (3, 6) or not all(math.isfinite(v) for v in values):
        raise FootageError(
            f"--camera-pose {text!r}: expected X,Y,Z (m) or X,Y,Z,ROLL,PITCH,YAW (m, deg), finite numbers"
        )
    if any(abs(v) > 10.0 for v in values[:3]) or any(abs(v) > 180.0 for v in values[3:]):
        raise FootageError(f"--camera-pose {text!r}: position within ±10 m, angles within ±180 deg")
    R = np.eye(3)
    if len(values) == 6:
        from pydrake.math import RollPitchYaw, RotationMatrix

        R = RotationMatrix(RollPitchYaw(*np.radians(values[3:]))).matrix()
    return CameraPose(np.array(values[:3]), R @ R_BC)


def _file_storage(path: Path) -> cv2.FileStorage:
    if not path.is_file():
        raise FootageError(f"--calibration {path}: no such file")
    head = path.read_bytes()[:4096]
    if b"\0" in head:
        raise FootageError(f"--calibration {path}: not a text file (expected OpenCV FileStorage YAML)")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError):  # OpenCV raises SystemError on some truncated files
        fs = None
    if fs is None or not fs.isOpened():
        raise FootageError(
            f"--calibration {path}: not an OpenCV FileStorage file (YAML starting with %YAML:1.0)"
        )
    return fs


def load_calibration(path: str | Path) -> CameraModel:
    """Intrinsics from an OpenCV calibration file.

    Parameters
    ----------
    path : str or Path
        OpenCV FileStorage YAML with ``camera_matrix`` (3×3), ``distortion_coefficients``
        (4, 5, 8, 12 or 14 numbers) and ``image_width``, ``image_height`` (px); the
        matrices as ``!!opencv-matrix`` or as ROS camera_info's ``{rows, cols, data}``.

    Returns
    -------
    CameraModel
        fx, fy, cx, cy (px), the size and the whole distortion vector.
    """
    path = Path(path)
    fs = _file_storage(path)
    try:
        return _read_calibration(fs, path)
    except (cv2.error, SystemError) as e:
        text = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
        reason = text.split("error: ", 1)[-1][:100]
        raise FootageError(f"--calibration {path}: OpenCV cannot read it ({reason})") from None
    finally:
        fs.release()


def _matrix(fs: cv2.FileStorage, name: str) -> np.ndarray | None:
    """An !!opencv-matrix node, or a ROS camera_info style {rows, cols, data} mapping."""
    node = fs.getNode(name)
    if node.empty() or node.isNone():
        return None
    if node.isMap() and not node.getNode("data").empty() and node.getNode("dt").empty():
        rows, cols, data = node.getNode("rows"), node.getNode("cols"), node.getNode("data")
        if not (rows.isInt() and cols.isInt() and data.isSeq() and rows.real() >= 1 and cols.real() >= 1):
            return np.zeros((0, 0))
        values = [
            data.at(i).real() if data.at(i).isReal() or data.at(i).isInt() else math.nan
            for i in range(data.size())
        ]
        if len(values) != int(rows.real()) * int(cols.real()):
            return np.zeros((0, 0))
        return np.array(values, dtype=float).reshape(int(rows.real()), int(cols.real()))
    if not node.isMap():
        return np.zeros((0, 0))  # a number, a string or a plain list: not a matrix
    return node.mat()


def _read_calibration(fs: cv2.FileStorage, path: Path) -> CameraModel:
    K = _matrix(fs, "camera_matrix")
    if K is None:
        raise FootageError(f"--calibration {path}: no camera_matrix (a 3x3 !!opencv-matrix)")
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise FootageError(f"--calibration {path}: camera_matrix is {K.shape}, must be a finite 3x3 matrix")
    model = fs.getNode("distortion_model")
    if model.isString() and model.string() not in ("plumb_bob", "rational_polynomial"):
        raise FootageError(
            f"--calibration {path}: distortion_model {model.string()!r}; OpenCV's model takes plumb_bob"
            " or rational_polynomial (for fisheye lenses, calibrate with OpenCV's standard model)"
        )
    dist = _matrix(fs, "distortion_coefficients")
    if dist is None:
        raise FootageError(f"--calibration {path}: no distortion_coefficients (an !!opencv-matrix)")
    dist = dist.ravel()
    if len(dist) not in DISTORTION_LENGTHS or not np.all(np.isfinite(dist)):
        raise FootageError(
            f"--calibration {path}: distortion_coefficients has {len(dist)} numbers;"
            f" OpenCV takes {', '.join(map(str, DISTORTION_LENGTHS))} finite numbers"
        )
    size = []
    for name in ("image_width", "image_height"):
        node = fs.getNode(name)
        value = node.real() if node.isReal() or node.isInt() else None
        if value is None or not math.isfinite(value) or value != int(value) or not 8 <= value <= 8192:
            raise FootageError(f"--calibration {path}: {name} must be an integer pixel count, 8..8192")
        size.append(int(value))
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not (fx > 0 and fy > 0):
        raise FootageError(f"--calibration {path}: camera_matrix focal lengths must be > 0 (got {fx}, {fy})")
    return CameraModel(
        size[0], size[1], float(fx), float(fy), float(cx), float(cy), distortion=tuple(map(float, dist))
    )


def write_calibration(model: CameraModel, path: str | Path) -> Path:
    """Write `model` as OpenCV's calibration tools would (the file `load_calibration` reads).

    Parameters
    ----------
    model : CameraModel
        Intrinsics, size and distortion.
    path : str or Path
        The .yaml file to write.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
    fs.write("image_width", model.width)
    fs.write("image_height", model.height)
    fs.write("camera_matrix", model.K)
    fs.write("distortion_coefficients", model.dist_coeffs.reshape(-1, 1))
    fs.release()
    return path


def load_target(path: str | Path | None) -> np.ndarray:
    """LEDs 1-4 in the plate frame O from a target YAML (default: the paper's plate).

    The file holds ``led_positions_m: [[x, y, z], ...]`` (four points, m, in O: LED 1 the
    origin, the plate in O's xy plane, z = 0).

    Parameters
    ----------
    path : str or Path, optional
        The target YAML.

    Returns
    -------
    (4, 3) ndarray
        The LED positions, m.
    """
    if path is None:
        return LED_POSITIONS_O.copy()
    from hsvs_drake.config import read_yaml

    path = Path(path)
    if not path.is_file():
        raise FootageError(f"--target {path}: no such file")
    try:
        data = read_yaml(path)
    except ConfigError as e:
        raise FootageError(f"--target {e}") from None
    leds = data.get("led_positions_m") if isinstance(data, dict) else None
    extra = sorted(set(data) - {"led_positions_m"}) if isinstance(data, dict) else []
    if extra:
        raise FootageError(f"--target {path}: unknown key {extra[0]!r}; the only key is led_positions_m")
    try:
        p = np.array(leds, dtype=float)
    except (TypeError, ValueError):
        p = np.zeros(0)
    if p.shape != (4, 3) or not np.all(np.isfinite(p)) or np.abs(p).max() > 10.0:
        raise FootageError(f"--target {path}: led_positions_m must be four [x, y, z] points in m (|.| <= 10)")
    if np.abs(p[:, 2]).max() > 1e-9:
        raise FootageError(
            f"--target {path}: the plate is planar: every LED needs z = 0 (in the plate frame O)"
        )
    span = np.linalg.svd(p[:, 0:2] - p[:, 0:2].mean(axis=0), compute_uv=False)
    if span[-1] < 1e-3:
        raise FootageError(f"--target {path}: the four LEDs lie on a line; PnP needs a plate")
    return p


@contextlib.contextmanager
def quiet_native_stderr():
    """Silence what OpenCV's and FFmpeg's C code print to the process's stderr (a damaged
    container or frame makes them print lines no environment variable turns off): a bad
    video is reported once, in our own words."""
    sys.stderr.flush()
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)
    try:
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


@dataclass
class FrameSource:
    """Frames of a video or an image folder, grey, with their decode time."""

    path: Path
    count: int  # frames, as the container or the folder says
    files: list[Path] = field(default_factory=list)
    capture: cv2.VideoCapture | None = None
    decode_s: float = 0.0

    def __iter__(self) -> Iterator[tuple[int, np.ndarray | None]]:
        """(index, grey uint8 frame, or None if that frame cannot be decoded)."""
        for k in range(self.count):
            start = time.perf_counter()
            if self.files:
                with quiet_native_stderr():
                    image = cv2.imread(str(self.files[k]), cv2.IMREAD_GRAYSCALE)
            else:
                with quiet_native_stderr():
                    ok, image = self.capture.read()
                if not ok:
                    image = None
                    # A damaged frame: skip to the next one rather than end the video.
                    self.capture.set(cv2.CAP_PROP_POS_FRAMES, k + 1)
                elif image.ndim == 3:
                    image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
            self.decode_s += time.perf_counter() - start
            yield k, image


def _frame_number(p: Path) -> int:
    numbers = re.findall(r"\d+", p.stem)
    return int(numbers[-1]) if numbers else -1


def open_frames(path: str | Path) -> FrameSource:
    """A video file OpenCV can read, or a folder of numbered PNG/JPEG frames (sorted by
    the last number in their names).

    Parameters
    ----------
    path : str or Path
        The video or the folder.

    Returns
    -------
    FrameSource
        Iterable of (index, frame).
    """
    path = Path(path)
    if path.is_dir():
        files = [p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES]
        if not files:
            raise FootageError(f"FRAMES {path}: a folder with no .png/.jpg/.jpeg frames")
        unnumbered = [p.name for p in files if _frame_number(p) < 0]
        if unnumbered:
            raise FootageError(f"FRAMES {path}: frame {unnumbered[0]!r} has no number in its name")
        files.sort(key=lambda p: (_frame_number(p), p.name))
        return FrameSource(path, len(files), files=files)
    if not path.is_file():
        raise FootageError(f"FRAMES {path}: no such video file or folder")
    with quiet_native_stderr():
        capture = cv2.VideoCapture(str(path))
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) if capture.isOpened() else 0
    if not capture.isOpened() or count <= 0:
        capture.release()
        raise FootageError(
            f"FRAMES {path}: OpenCV cannot read this video (e.g. MJPG .avi, .mp4 it can decode)"
        )
    return FrameSource(path, count, capture=capture)


MAX_TIME_S = 1e10  # s: Unix time until the year 2286


def frame_times(count: int, fps: float | None, timestamps: str | Path | None) -> np.ndarray:
    """Capture time of each frame (s): index / fps, or from a timestamps file.

    Parameters
    ----------
    count : int
        Number of frames.
    fps : float, optional
        Frame rate, Hz.
    timestamps : str or Path, optional
        A CSV with a ``time_s`` column, or one number per line (one row per frame).

    Returns
    -------
    (count,) ndarray
        Times, s, increasing.
    """
    if (fps is None) == (timestamps is None):
        raise FootageError("give the frame times with exactly one of --fps HZ or --timestamps FILE")
    if fps is not None:
        if not (math.isfinite(fps) and 0.01 <= fps <= 100_000):
            raise FootageError(f"--fps {fps}: must be a frame rate in Hz, 0.01 <= fps <= 100000")
        return np.arange(count) / fps
    path = Path(timestamps)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise FootageError(f"--timestamps {path}: cannot read it ({type(e).__name__})") from None
    rows = [r for r in csv.reader(io.StringIO(text)) if r]
    column = 0
    if rows and "time_s" in rows[0]:
        column = rows[0].index("time_s")
        rows = rows[1:]
    try:
        t = np.array([float(r[column]) for r in rows])
    except (ValueError, IndexError):
        raise FootageError(f"--timestamps {path}: every row needs a number (s) in its time column") from None
    if len(t) != count:
        raise FootageError(f"--timestamps {path}: {len(t)} times for {count} frames; need one per frame")
    # MAVLink stamps are unsigned microseconds: times before 0 or past 1e10 s cannot be sent.
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0) or np.any(t < 0) or np.any(t > MAX_TIME_S):
        raise FootageError(
            f"--timestamps {path}: times must be increasing, in 0..{MAX_TIME_S:g} s (e.g. since the first frame, or Unix time)"
        )
    return t


@dataclass
class TrackResult:
    """What `track` found: one row per frame and a summary."""

    rows: list[dict]
    summary: dict


def _sample(estimate, time_s: float, seq: float) -> np.ndarray:
    s = np.zeros(SAMPLE.size)
    s[SAMPLE.valid] = 1.0
    s[SAMPLE.p_BT], s[SAMPLE.yaw], s[SAMPLE.up_B] = estimate
    s[SAMPLE.time], s[SAMPLE.seq] = time_s, seq
    return s


def position_covariance_T(result, camera: CameraModel, pose: CameraPose, leds_O: np.ndarray, sigma_px: float):
    """Eq 17's covariance of p_BT (m², in T) for independent pixel noise sigma_px."""
    J = position_jacobian(result, camera, pose.p_BC, leds_O, pose.R_BC)
    return sigma_px**2 * (J @ J.T)


def track(
    frames: FrameSource,
    camera: CameraModel,
    times: np.ndarray,
    vision: VisionConfig | None = None,
    leds_O: np.ndarray | None = None,
    pose: CameraPose | None = None,
    on_pose=None,
    on_frame=None,
) -> TrackResult:
    """Run the estimator over every frame.

    Parameters
    ----------
    frames : FrameSource
        The footage.
    camera : CameraModel
        Intrinsics from the calibration; every frame must have its size.
    times : (N,) ndarray
        Capture times, s.
    vision : VisionConfig, optional
        Detector, PnP and smoothing settings (default: the simulation's).
    leds_O : (4, 3) ndarray, optional
        The plate (default: the paper's).
    pose : CameraPose, optional
        The camera in the body, for p_BT and the relative yaw (default: the simulation's).
    on_pose : callable, optional
        Called as on_pose(row, result, estimate) for every accepted frame (MAVLink out).
    on_frame : callable, optional
        Called as on_frame(time_s) for every frame, before it is processed (pacing and
        heartbeats).

    Returns
    -------
    TrackResult
        Rows with the poses.csv columns (p_BT columns always; the CLI keeps them only with
        --camera-pose) and the summary (frames, valid, rejected by reason, fps).
    """
    vision = vision or VisionConfig()
    leds_O = LED_POSITIONS_O if leds_O is None else leds_O
    pose = pose or CameraPose.default()
    rate = 1.0 / float(np.median(np.diff(times))) if len(times) > 1 else 1.0
    state = _TrackState(SmoothingFilter(vision, max(1, int(round(rate)))))
    state.history = state.smoother.initial_history()
    rows, rejected = [], {}
    bar = tqdm(total=frames.count, unit="frame", delay=3.0, disable=not sys.stderr.isatty())
    start = time.perf_counter()
    for k, image in frames:
        row = {"frame": k, "time_s": float(times[k]), "valid": 0, "reason": ""}
        if on_frame is not None:
            on_frame(row["time_s"])
        if image is None:
            row["reason"] = "unreadable"
        elif image.shape != (camera.height, camera.width):
            if k == 0:
                raise FootageError(
                    f"FRAMES {frames.path}: frames are {image.shape[1]}x{image.shape[0]} px, the calibration"
                    f" is for {camera.width}x{camera.height}"
                )
            row["reason"] = "size"
        else:
            _track_frame(row, image, state, camera, vision, leds_O, pose, on_pose)
        if not row["valid"]:
            rejected[row["reason"]] = rejected.get(row["reason"], 0) + 1
        rows.append(row)
        bar.update(1)
    bar.close()
    wall = time.perf_counter() - start
    summary = {
        "frames": len(rows),
        "valid": sum(r["valid"] for r in rows),
        "rejected": dict(sorted(rejected.items())),
        "wall_s": wall,
        "decode_s": frames.decode_s,
        "fps": len(rows) / max(wall, 1e-9),
        "fps_without_decode": len(rows) / max(wall - frames.decode_s, 1e-9),
    }
    return TrackResult(rows, summary)


@dataclass
class _TrackState:
    """What `track` carries from frame to frame: the estimator's and the filter's memory."""

    smoother: SmoothingFilter
    history: np.ndarray | None = None
    memory: EstimatorMemory = field(default_factory=EstimatorMemory)
    seq: float = 0.0


def _track_frame(row: dict, image, state: _TrackState, camera, vision, leds_O, pose, on_pose) -> None:
    """Detect, PnP and smooth one frame into `row` (the simulation's steps, in its order)."""
    detection = detect_leds(image, state.memory.detection, vision)
    points = detection.points if detection.valid else None
    estimate, result, reason, state.memory = estimator_step(
        points, detection, state.memory, row["frame"], camera, vision, pose.p_BC, leds_O, pose.R_BC
    )
    row["reason"] = reason
    if estimate is None:
        return
    state.seq += 1.0
    sample = _sample(estimate, row["time_s"], state.seq)
    state.history = state.smoother.take_in(state.history, sample)
    measurement = state.smoother.measurement(state.history, sample)  # taken in: not again
    row.update(
        valid=1,
        p_CO=result.tvec,
        yaw_deg=math.degrees(estimate[1]),
        reprojection_rms_px=result.rms_px,
        p_BT=estimate[0],
        p_BT_smoothed=measurement[MEASUREMENT.p_BT],
    )
    if on_pose is not None:
        on_pose(row, result, estimate)


def _fmt(x) -> str:
    return f"{x:.9g}"


def write_poses(result: TrackResult, out_dir: str | Path, with_body: bool) -> list[Path]:
    """poses.csv and summary.json in `out_dir`; the p_BT columns only `with_body`.

    Parameters
    ----------
    result : TrackResult
        What `track` returned.
    out_dir : str or Path
        Output directory (created if missing).
    with_body : bool
        Include p_BT and its smoothed value (the camera's pose in the body was given).

    Returns
    -------
    list of Path
        poses.csv and summary.json.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    columns = POSE_COLUMNS + (BODY_COLUMNS if with_body else [])
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(columns)
    for r in result.rows:
        # Microseconds at any epoch (Unix times too): 9 significant digits would not do.
        line = [r["frame"], f"{r['time_s']:.6f}", r["valid"], r["reason"]]
        if r["valid"]:
            line += [*map(_fmt, r["p_CO"]), _fmt(r["yaw_deg"]), _fmt(r["reprojection_rms_px"])]
            if with_body:
                line += [*map(_fmt, r["p_BT"]), *map(_fmt, r["p_BT_smoothed"])]
        else:
            line += [""] * (len(columns) - 4)
        writer.writerow(line)
    paths = [out / "poses.csv", out / "summary.json"]
    replace_file(paths[0], buf.getvalue())
    replace_file(paths[1], json.dumps(result.summary, indent=2) + "\n")
    return paths
