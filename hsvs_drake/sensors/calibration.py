"""Camera calibration files: read and write a `CameraModel` as OpenCV's calibration tools
and ROS's camera_calibration store it.

The file is OpenCV `cv::FileStorage` YAML with ``camera_matrix``, ``distortion_coefficients``,
``image_width`` and ``image_height``; the matrices as ``!!opencv-matrix`` nodes or as ROS
camera_info's plain ``{rows, cols, data}`` maps. `hsvs track` reads one for footage, and
`hsvs simulate --video` writes the camera's nominal intrinsics as one beside its video. A
file that cannot be used raises `CalibrationError`, one line naming the file and what is
wrong with it.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from hsvs_drake.config import ConfigError
from hsvs_drake.sensors.camera_model import CameraModel

DISTORTION_LENGTHS = (4, 5, 8, 12, 14)  # what OpenCV accepts


class CalibrationError(ConfigError):
    """A calibration file that cannot be read or is not a camera calibration.

    The message is one line, ``"<path>: <problem>"``; `path` and `problem` are kept apart
    so that a caller can say how the file was given (the CLI prefixes its option).
    """

    what = "calibration"

    def __init__(self, path: Path, problem: str):
        self.subject, self.problem = path, problem
        super().__init__(f"{path}: {problem}")


def _file_storage(path: Path) -> cv2.FileStorage:
    if not path.is_file():
        raise CalibrationError(path, "no such file")
    head = path.read_bytes()[:4096]
    if b"\0" in head:
        raise CalibrationError(path, "not a text file (expected OpenCV FileStorage YAML)")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError):  # OpenCV raises SystemError on some truncated files
        fs = None
    if fs is None or not fs.isOpened():
        raise CalibrationError(path, "not an OpenCV FileStorage file (YAML starting with %YAML:1.0)")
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

    Raises
    ------
    CalibrationError
        If the file is missing, not FileStorage YAML, or lacks or misstates a field.
    """
    path = Path(path)
    fs = _file_storage(path)
    try:
        return _read_calibration(fs, path)
    except (cv2.error, SystemError) as e:
        text = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
        reason = text.split("error: ", 1)[-1][:100]
        raise CalibrationError(path, f"OpenCV cannot read it ({reason})") from None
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
        raise CalibrationError(path, "no camera_matrix (a 3x3 !!opencv-matrix)")
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise CalibrationError(path, f"camera_matrix is {K.shape}, must be a finite 3x3 matrix")
    # The model has fx, fy, cx, cy only: a skew or another bottom row would be dropped.
    if K[0, 1] != 0 or K[1, 0] != 0 or list(K[2]) != [0.0, 0.0, 1.0]:
        bad = (
            f"a skew of {K[0, 1]:g}"
            if K[0, 1] != 0
            else f"row 2 [{', '.join(f'{v:g}' for v in K[1])}]"
            if K[1, 0] != 0
            else f"row 3 [{', '.join(f'{v:g}' for v in K[2])}]"
        )
        raise CalibrationError(
            path, f"camera_matrix has {bad}; must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)"
        )
    model = fs.getNode("distortion_model")
    if model.isString() and model.string() not in ("plumb_bob", "rational_polynomial"):
        raise CalibrationError(
            path,
            f"distortion_model {model.string()!r}; OpenCV's model takes plumb_bob"
            " or rational_polynomial (for fisheye lenses, calibrate with OpenCV's standard model)",
        )
    dist = _matrix(fs, "distortion_coefficients")
    if dist is None:
        raise CalibrationError(path, "no distortion_coefficients (an !!opencv-matrix)")
    dist = dist.ravel()
    if len(dist) not in DISTORTION_LENGTHS or not np.all(np.isfinite(dist)):
        raise CalibrationError(
            path,
            f"distortion_coefficients has {len(dist)} numbers;"
            f" OpenCV takes {', '.join(map(str, DISTORTION_LENGTHS))} finite numbers",
        )
    size = []
    for name in ("image_width", "image_height"):
        node = fs.getNode(name)
        value = node.real() if node.isReal() or node.isInt() else None
        if value is None or not math.isfinite(value) or value != int(value) or not 8 <= value <= 8192:
            raise CalibrationError(path, f"{name} must be an integer pixel count, 8..8192")
        size.append(int(value))
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not (fx > 0 and fy > 0):
        raise CalibrationError(path, f"camera_matrix focal lengths must be > 0 (got {fx}, {fy})")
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
