"""The simulation's estimator on recorded footage: the loop of `hsvs track`.

Each frame (from `hsvs_drake.io.frames`) goes through the same detector, `estimator_step`
(PnP) and `SmoothingFilter` as in the simulation, with the intrinsics of a calibration
file (`hsvs_drake.sensors.calibration`), the LED plate of a target YAML (`load_target`;
`write_target` writes one) and the camera's pose in the body (`parse_camera_pose`); `write_poses` writes one row of
poses.csv per frame. Bad input raises `FootageError`, whose message is one line naming
the input (the target file, the camera pose, the frames) and what is wrong with it.
"""

from __future__ import annotations

import csv
import io
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from hsvs_drake.config import CameraConfig, ConfigError, VisionConfig
from hsvs_drake.config.target import check_plate
from hsvs_drake.io.files import replace_file
from hsvs_drake.io.frames import FootageError, FrameSource
from hsvs_drake.sensors.camera_model import R_BC, CameraModel, default_plate
from hsvs_drake.vision.detector import detect_leds
from hsvs_drake.vision.estimator import SAMPLE, EstimatorMemory, estimator_step
from hsvs_drake.vision.pnp import PnpResult, position_jacobian
from hsvs_drake.vision.smoothing import MEASUREMENT, SmoothingFilter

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
    """The camera in the body from ``X,Y,Z[,ROLL,PITCH,YAW]`` (`hsvs track --camera-pose`):
    p_BC in m and the camera's rotation in B in degrees (roll, pitch, yaw about B's x, y,
    z, applied to the forward-looking mount).

    Parameters
    ----------
    text : str
        Three or six comma-separated numbers.

    Returns
    -------
    CameraPose
        p_BC (m) and R_BC.

    Raises
    ------
    FootageError
        ``what == "camera pose"``: not three or six finite numbers, or out of range.
    """
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) not in (3, 6) or not all(math.isfinite(v) for v in values):
        raise FootageError(
            "camera pose", repr(text), "expected X,Y,Z (m) or X,Y,Z,ROLL,PITCH,YAW (m, deg), finite numbers"
        )
    if any(abs(v) > 10.0 for v in values[:3]) or any(abs(v) > 180.0 for v in values[3:]):
        raise FootageError("camera pose", repr(text), "position within ±10 m, angles within ±180 deg")
    R = np.eye(3)
    if len(values) == 6:
        from pydrake.math import RollPitchYaw, RotationMatrix

        R = RotationMatrix(RollPitchYaw(*np.radians(values[3:]))).matrix()
    return CameraPose(np.array(values[:3]), R @ R_BC)


def load_target(path: str | Path | None) -> np.ndarray:
    """LEDs 1-4 in the plate frame O from a target YAML (default: the paper's plate).

    The file holds ``led_positions_m: [[x, y, z], ...]`` (four points, m, in O, the plate
    in O's xy plane: z = 0), as `write_target` writes it; the plate must pass the
    scenario's rule for `target.led_positions_m` (`hsvs_drake.config.target.check_plate`).

    Parameters
    ----------
    path : str or Path, optional
        The target YAML.

    Returns
    -------
    (4, 3) ndarray
        The LED positions, m.

    Raises
    ------
    FootageError
        ``what == "target"``: the file is missing, not YAML, or its plate breaks the rule.
    """
    if path is None:
        return default_plate().copy()
    from hsvs_drake.config import read_yaml

    path = Path(path)
    if not path.is_file():
        raise FootageError("target", path, "no such file")
    try:
        data = read_yaml(path)
    except ConfigError as e:
        raise FootageError("target", path, str(e).removeprefix(f"{path}: ")) from None
    if not isinstance(data, dict) or "led_positions_m" not in data:
        raise FootageError("target", path, "no led_positions_m; give four [x, y, z] points in m")
    extra = sorted(set(data) - {"led_positions_m"})
    if extra:
        raise FootageError("target", path, f"unknown key {extra[0]!r}; the only key is led_positions_m")
    try:
        check_plate(data["led_positions_m"])
    except ConfigError as e:
        raise FootageError("target", path, str(e)) from None
    return np.array(data["led_positions_m"], dtype=float)


def write_target(leds_O: np.ndarray, path: str | Path) -> Path:
    """A target YAML that `load_target` reads back exactly (every float in full).

    Parameters
    ----------
    leds_O : (4, 3) array_like
        LEDs 1-4 in the plate frame O, m.
    path : str or Path
        The file to write (replaced whole).

    Returns
    -------
    Path
        `path`.
    """
    rows = "".join(f"  - [{', '.join(repr(float(c)) for c in p)}]\n" for p in np.asarray(leds_O).tolist())
    text = "# LEDs 1-4 in the plate frame O, m (hsvs track --target)\nled_positions_m:\n" + rows
    replace_file(Path(path), text)
    return Path(path)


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


def position_covariance_T(
    result: PnpResult, camera: CameraModel, pose: CameraPose, leds_O: np.ndarray, sigma_px: float
) -> np.ndarray:
    """Eq 17's covariance of p_BT (m², in T) for independent pixel noise sigma_px.

    Parameters
    ----------
    result : PnpResult
        The frame's PnP solution.
    camera : CameraModel
        The intrinsics it was solved with.
    pose : CameraPose
        The camera in the body.
    leds_O : (4, 3) ndarray
        The plate, m.
    sigma_px : float
        Pixel noise of each LED coordinate, px.

    Returns
    -------
    (3, 3) ndarray
        Cov(p_BT) = sigma_px² J Jᵀ, m², J = d p_BT / d(pixels) (eq 17).
    """
    J = position_jacobian(result, camera, pose.p_BC, leds_O, pose.R_BC)
    return sigma_px**2 * (J @ J.T)


def claimed_frame_count(frames: FrameSource) -> int | None:
    """The frame count a video's container header claims: a claim, not a fact
    (`open_frames` counts the packets themselves; fewer is a file that ends early, a
    truncated copy, say). None for a folder of frames or a header that gives no count.

    Parameters
    ----------
    frames : FrameSource
        From `open_frames`.

    Returns
    -------
    int or None
        The header's count, frames.
    """
    if frames.capture is None:
        return None
    claimed = frames.capture.get(cv2.CAP_PROP_FRAME_COUNT)
    return int(claimed) if math.isfinite(claimed) and claimed >= 1 else None


def track(
    frames: FrameSource,
    camera: CameraModel,
    times: np.ndarray,
    vision: VisionConfig | None = None,
    leds_O: np.ndarray | None = None,
    pose: CameraPose | None = None,
    on_pose: Callable[[dict, PnpResult, tuple], None] | None = None,
    on_frame: Callable[[float], None] | None = None,
) -> TrackResult:
    """Run the estimator over every frame.

    Parameters
    ----------
    frames : FrameSource
        The footage.
    camera : CameraModel
        Intrinsics from the calibration; every frame must have its size (a frame whose
        header gives another is rejected as "size" without being decoded).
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
    leds_O = default_plate() if leds_O is None else leds_O
    pose = pose or CameraPose.default()
    rate = 1.0 / float(np.median(np.diff(times))) if len(times) > 1 else 1.0
    state = _TrackState(SmoothingFilter(vision, max(1, int(round(rate)))))
    state.history = state.smoother.initial_history()
    rows, rejected = [], {}
    bar = tqdm(total=frames.count, unit="frame", delay=3.0, disable=not sys.stderr.isatty())
    start = time.perf_counter()
    sized = False  # whether a frame has been read: the first one read must have the calibration's size
    for k, image in frames.read((camera.width, camera.height)):
        row = {"frame": k, "time_s": float(times[k]), "valid": 0, "reason": ""}
        if on_frame is not None:
            on_frame(row["time_s"])
        if image is None:
            row["reason"] = "unreadable"
        elif image.shape != (camera.height, camera.width):
            if not sized:
                raise FootageError(
                    "frames",
                    frames.path,
                    f"frames are {image.shape[1]}x{image.shape[0]} px (frame {k}), the calibration"
                    f" is for {camera.width}x{camera.height}",
                )
            row["reason"] = "size"
        else:
            _track_frame(row, image, state, camera, vision, leds_O, pose, on_pose)
        sized = sized or image is not None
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
    detection = detect_leds(image, state.memory.detection, vision, leds_O)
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


def time_text(t: float) -> str:
    """A time (s) as the shortest text that reads back to the same double: frames less
    than a microsecond apart stay apart, at Unix times too (9 digits would not do)."""
    return repr(float(t))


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
        line = [r["frame"], time_text(r["time_s"]), r["valid"], r["reason"]]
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
