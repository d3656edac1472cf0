"""Synthetic footage: every rendered camera frame of a run to a video, with its truth.

`hsvs simulate ... --video DIR/camera.avi` adds a `VideoRecorder` to the diagram. Beside
the video it writes what `hsvs track` needs and what to compare with: the camera's
nominal intrinsics as an OpenCV calibration file (`<stem>_calibration.yaml`), the plate
the run used (`<stem>_target.yaml`, the `--target` format, which `hsvs track` takes when
it finds it beside the video), the frame times (`<stem>_timestamps.csv`) and the truth of
each frame (`<stem>_truth.csv`: the plate frame O's origin in the camera, p_BT in T, the
relative yaw, as `hsvs track` writes them).
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import cv2
import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageGrey8U

from hsvs_drake.config import CameraConfig
from hsvs_drake.geometry.frames import quat_to_matrix, yaw_of_rotation
from hsvs_drake.io.files import replace_file
from hsvs_drake.io.footage import time_text, write_target
from hsvs_drake.sensors.calibration import write_calibration
from hsvs_drake.sensors.camera import FRAME_INFO, SNAPSHOT
from hsvs_drake.sensors.camera_model import CameraModel, default_plate
from hsvs_drake.world.plant import STATE_P_WB, STATE_Q_WB
from hsvs_drake.world.target import TARGET_STATE

CODECS = {".avi": "MJPG", ".mp4": "mp4v"}
TRUTH_COLUMNS = [
    "frame",
    "time_s",
    "p_CO_x_m",
    "p_CO_y_m",
    "p_CO_z_m",
    "yaw_deg",
    "p_BT_x_m",
    "p_BT_y_m",
    "p_BT_z_m",
]


COMPANIONS = (("calibration", "yaml"), ("target", "yaml"), ("timestamps", "csv"), ("truth", "csv"))


def companion_paths(video: Path) -> dict[str, Path]:
    """The files written beside `video` (or a folder of frames): calibration, target,
    timestamps and truth, ``<stem>_<kind>.<ext>``."""
    return {kind: video.with_name(f"{video.stem}_{kind}.{ext}") for kind, ext in COMPANIONS}


def origin_weights(leds_O: np.ndarray) -> tuple[float, float, float]:
    """The plate frame O's origin as an affine mean of LEDs 1-3: λ with Σ λᵢ = 1 and
    Σ λᵢ Lᵢ = 0 (barycentric coordinates in their triangle), so that p_CO = Σ λᵢ p_CLᵢ
    under any rigid motion; (1, 0, 0) exactly when LED 1 is the origin."""
    (x1, y1), (x2, y2), (x3, y3) = (p[:2] for p in np.asarray(leds_O, dtype=float).tolist()[:3])
    # λ₂ = A(1, O, 3) / A(1, 2, 3), λ₃ = A(1, 2, O) / A(1, 2, 3), A the doubled signed area
    area = (x2 - x1) * (y3 - y1) - (y2 - y1) * (x3 - x1)
    l2 = ((0.0 - x1) * (y3 - y1) - (0.0 - y1) * (x3 - x1)) / area
    l3 = ((x2 - x1) * (0.0 - y1) - (y2 - y1) * (0.0 - x1)) / area
    return 1.0 - l2 - l3, l2, l3


class VideoRecorder(LeafSystem):
    """Writes each new camera frame to a video file (an output device, like Drake's
    `pydrake.visualization.VideoWriter`): the open file and the rows written so far are
    the recorder's, not simulation state, so one recorder serves one run.

    .. pydrake_system::

        name: VideoRecorder
        input_ports:
        - image
        - frame_info
        - snapshot

    ``image`` is the camera's ImageGrey8U, ``frame_info`` its `FRAME_INFO` and
    ``snapshot`` its `SNAPSHOT` (the states at the capture, the LEDs in C). It publishes
    at the camera rate, at the capture ticks, after the capture update.
    """

    def __init__(
        self, camera: CameraConfig, R_WT: np.ndarray, path: str | Path, leds_O: np.ndarray | None = None
    ):
        super().__init__()
        self._path = Path(path)
        self._config = camera
        self._R_WT = np.asarray(R_WT, dtype=float)
        self._leds_O = np.array(default_plate() if leds_O is None else leds_O, dtype=float)
        self._origin = origin_weights(self._leds_O)
        self._image = self.DeclareAbstractInputPort(
            "image", Value(ImageGrey8U(camera.width_px, camera.height_px))
        )
        self._info = self.DeclareVectorInputPort("frame_info", FRAME_INFO.size)
        self._snapshot = self.DeclareVectorInputPort("snapshot", SNAPSHOT.size)
        self._writer: cv2.VideoWriter | None = None
        self._last_index = -1
        self._truth: list[list] = []
        self.DeclarePeriodicPublishEvent(1.0 / camera.rate_hz, 0.0, self._record)

    def _open(self) -> cv2.VideoWriter:
        c = self._config
        writer = cv2.VideoWriter(
            str(self._path),
            cv2.VideoWriter_fourcc(*CODECS[self._path.suffix.lower()]),
            float(c.rate_hz),
            (c.width_px, c.height_px),
            False,
        )
        if not writer.isOpened():
            raise RuntimeError(f"OpenCV cannot write {self._path}")
        writer.set(cv2.VIDEOWRITER_PROP_QUALITY, 100)
        return writer

    def _record(self, context) -> None:
        info = self._info.Eval(context)
        index = int(info[FRAME_INFO.index])
        if index < 0 or index == self._last_index or info[FRAME_INFO.new] < 0.5:
            return
        self._last_index = index
        if self._writer is None:
            self._writer = self._open()
        self._writer.write(np.ascontiguousarray(self._image.Eval(context).data[:, :, 0]))
        snap = self._snapshot.Eval(context)
        x, tgt = snap[SNAPSHOT.plant_state], snap[SNAPSHOT.target_state]
        R_TB = self._R_WT.T @ quat_to_matrix(x[STATE_Q_WB])
        p_BT = self._R_WT.T @ (tgt[TARGET_STATE.p_WO] - x[STATE_P_WB])
        p_CL = snap[SNAPSHOT.p_CL]
        l1, l2, l3 = self._origin
        p_CO = l1 * p_CL[0:3] + l2 * p_CL[3:6] + l3 * p_CL[6:9]
        self._truth.append(
            [len(self._truth), info[FRAME_INFO.time], *p_CO, math.degrees(yaw_of_rotation(R_TB)), *p_BT]
        )

    def close(self, model: CameraModel) -> list[Path]:
        """Finish the video; write the calibration, target, timestamps and truth beside it.

        Parameters
        ----------
        model : CameraModel
            The nominal intrinsics (what the estimator assumes), for the calibration file.

        Returns
        -------
        list of Path
            The video and its four companions.
        """
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        extra = companion_paths(self._path)
        write_calibration(model, extra["calibration"])
        write_target(self._leds_O, extra["target"])
        buf = io.StringIO()
        csv.writer(buf).writerows([["frame", "time_s"], *([r[0], time_text(r[1])] for r in self._truth)])
        replace_file(extra["timestamps"], buf.getvalue())
        buf = io.StringIO()
        writer = csv.writer(buf)
        writer.writerow(TRUTH_COLUMNS)
        writer.writerows([r[0], time_text(r[1]), *(f"{v:.9g}" for v in r[2:])] for r in self._truth)
        replace_file(extra["truth"], buf.getvalue())
        return [self._path, *extra.values()]
