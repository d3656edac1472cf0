"""The vision estimator as a Drake system: detect → PnP → moving average, at the camera rate.

It runs `processing_delay_s` after each capture (the time the companion computer needs),
so the measurement of frame k is available at t_k + processing delay and carries t_k.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue, Value
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageGrey8U

from hsvs_drake.camera import FEATURES_SIZE, FRAME_INFO_SIZE, CameraModel
from hsvs_drake.config import CameraConfig, VisionConfig
from hsvs_drake.vision.detector import Detection, detect_leds
from hsvs_drake.vision.filters import moving_average
from hsvs_drake.vision.pnp import PnpResult, relative_pose, solve_pnp

# Measurement vector: [valid, p_BT (3, m, in T; moving average), yaw (rad), capture time
# (s), sequence, p_BT of this frame alone (3, m; before the moving average), its yaw].
MEAS_VALID, MEAS_P, MEAS_YAW, MEAS_TIME, MEAS_SEQ, MEAS_P_RAW, MEAS_YAW_RAW = (
    0,
    slice(1, 4),
    4,
    5,
    6,
    slice(7, 10),
    10,
)
MEASUREMENT_SIZE = 11

# Counters: frames processed, rejected (any reason), dropped by the camera, no detection,
# too few points / PnP failure, reprojection too large, frames found by tracking.
COUNTER_NAMES = ("frames", "rejected", "dropped", "no_detection", "pnp_failed", "reprojection", "tracked")
COUNTERS_SIZE = len(COUNTER_NAMES)


@dataclass(frozen=True)
class EstimatorMemory:
    """What the estimator carries from frame to frame; replaced, never mutated."""

    detection: Detection | None = None
    pnp: PnpResult | None = None
    window: tuple = ()  # the moving average's samples [p_BT (3), yaw], oldest first
    last_index: int = -1

    def __deepcopy__(self, memo):
        # Never mutated (each update stores a new one), so copies of the context's
        # abstract state may share it: saves a deep copy per frame.
        return self


def estimate_frame(
    points: np.ndarray,
    camera: CameraModel,
    memory: EstimatorMemory,
    vision: VisionConfig,
    p_BC: np.ndarray,
) -> tuple[np.ndarray | None, PnpResult, str]:
    """PnP of one frame's points: ([p_BT, yaw] or None, PnP result, rejection reason)."""
    result = solve_pnp(points, camera, memory.pnp, vision.reprojection_rms_max_px)
    if not result.ok:
        return None, result, result.reason
    p_BT, yaw, _ = relative_pose(result.R_CO, result.tvec, p_BC)
    return np.array([*p_BT, yaw]), result, ""


class VisionEstimator(LeafSystem):
    """Detect the LEDs, solve PnP, smooth (eq 1-5) once per camera frame.

    .. pydrake_system::

        name: VisionEstimator
        input_ports:
        - image
        - features
        - frame_info
        output_ports:
        - measurement
        - counters

    In camera mode "image" the ``image`` port is used, in "features" the ``features``
    port (the other may stay unconnected). ``measurement`` is [valid, p_BT (m, T),
    yaw (rad), capture time (s), sequence number, unsmoothed p_BT (m)]; ``valid`` says whether the latest
    frame was accepted, the rest hold the latest accepted estimate. ``counters``
    follows COUNTER_NAMES.
    """

    def __init__(self, camera: CameraConfig, vision: VisionConfig):
        super().__init__()
        self._camera = CameraModel.from_config(camera)
        self._vision = vision
        self._p_BC = np.asarray(camera.p_BC_m, dtype=float)
        self._image_mode = camera.mode == "image"
        self._order = vision.moving_average_order
        self._yaw_average = vision.yaw_filter == "average"
        self._image = self.DeclareAbstractInputPort(
            "image", Value(ImageGrey8U(camera.width_px, camera.height_px))
        )
        self._features = self.DeclareVectorInputPort("features", FEATURES_SIZE)
        self._frame_info = self.DeclareVectorInputPort("frame_info", FRAME_INFO_SIZE)
        self._memory = self.DeclareAbstractState(AbstractValue.Make(EstimatorMemory()))
        self._measurement = self.DeclareDiscreteState(MEASUREMENT_SIZE)
        self._counters = self.DeclareDiscreteState(COUNTERS_SIZE)
        self.DeclareStateOutputPort("measurement", self._measurement)
        self.DeclareStateOutputPort("counters", self._counters)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            1.0 / camera.rate_hz, vision.processing_delay_s, self._update
        )

    @property
    def camera_model(self) -> CameraModel:
        return self._camera

    def _update(self, context, state) -> None:
        info = self._frame_info.Eval(context)
        memory: EstimatorMemory = context.get_abstract_state(int(self._memory)).get_value()
        index = int(info[1])
        if index < 0 or index == memory.last_index:
            return  # no new frame (not yet captured, or dropped)
        counters = state.get_mutable_discrete_state(self._counters).get_mutable_value()
        measurement = state.get_mutable_discrete_state(self._measurement).get_mutable_value()
        if memory.last_index >= 0 and index > memory.last_index + 1:
            counters[2] += index - memory.last_index - 1
        counters[0] += 1

        detection = memory.detection
        if self._image_mode:
            image = self._image.Eval(context).data[:, :, 0]
            detection = detect_leds(image, memory.detection, self._vision)
            points = detection.points if detection.valid else None
            if detection.mode == "tracking":
                counters[6] += 1
        else:
            f = self._features.Eval(context)
            points = f[0:8].reshape(4, 2) if np.all(f[8:12] > 0.5) else None

        if points is None:
            counters[1] += 1
            counters[3] += 1
            measurement[MEAS_VALID] = 0.0
            state.get_mutable_abstract_state(int(self._memory)).set_value(
                EstimatorMemory(detection, memory.pnp, memory.window, index)
            )
            return

        sample, result, reason = estimate_frame(points, self._camera, memory, self._vision, self._p_BC)
        if sample is None:
            counters[1] += 1
            counters[4 if reason != "reprojection" else 5] += 1
            measurement[MEAS_VALID] = 0.0
            # A rejected frame does not seed the next PnP or tracking.
            lost = Detection(detection.points, False, detection.centre) if detection is not None else None
            state.get_mutable_abstract_state(int(self._memory)).set_value(
                EstimatorMemory(lost, memory.pnp, memory.window, index)
            )
            return

        window = (*memory.window, sample)[-(self._order + 1) :]
        smoothed = moving_average(np.array(window), 3 if self._yaw_average else None)
        if not self._yaw_average:
            smoothed[3] = sample[3]
        measurement[MEAS_VALID] = 1.0
        measurement[MEAS_P] = smoothed[0:3]
        measurement[MEAS_YAW] = smoothed[3]
        measurement[MEAS_TIME] = info[0]
        measurement[MEAS_SEQ] += 1.0
        measurement[MEAS_P_RAW] = sample[0:3]
        measurement[MEAS_YAW_RAW] = sample[3]
        state.get_mutable_abstract_state(int(self._memory)).set_value(
            EstimatorMemory(detection, result, window, index)
        )


def frames_summary(counters: np.ndarray) -> dict[str, int]:
    return {name: int(round(v)) for name, v in zip(COUNTER_NAMES, counters)}
