"""The vision estimator as a Drake system: detect → PnP, once per camera frame.

It runs `processing_delay_s` after each capture (the time the companion computer needs),
so the sample of frame k is available at t_k + processing delay and carries t_k. The
smoothing of eq 5 is the next system, `hsvs_drake.vision.smoothing.SmoothingFilter`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue, Value
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageGrey8U

from hsvs_drake.config import CameraConfig, VisionConfig
from hsvs_drake.geometry.vectors import VectorLayout
from hsvs_drake.sensors.camera import FEATURES, FRAME_INFO
from hsvs_drake.sensors.camera_model import R_BC, CameraModel, default_plate
from hsvs_drake.vision.detector import Detection, detect_leds
from hsvs_drake.vision.pnp import PnpResult, relative_pose, solve_pnp

# The per-frame sample: [valid (this frame accepted), p_BT (m, in T), yaw (rad), capture
# time (s), sequence number, up_B (T's z axis expressed in B, unit vector: the tilt PnP
# sees)]; all but valid are those of the latest accepted frame and the sequence number
# counts accepted frames.
SAMPLE = VectorLayout("vision_sample", valid=1, p_BT=3, yaw=1, time=1, seq=1, up_B=3)

# Frame counters: processed, rejected (any reason), dropped by the camera, no detection,
# too few points / PnP failure, reprojection too large, found by tracking.
COUNTERS = VectorLayout(
    "vision_counters",
    frames=1,
    rejected=1,
    dropped=1,
    no_detection=1,
    pnp_failed=1,
    reprojection=1,
    tracked=1,
)


@dataclass(frozen=True)
class EstimatorMemory:
    """What the estimator carries from frame to frame; replaced, never mutated."""

    detection: Detection | None = None
    pnp: PnpResult | None = None
    last_index: int = -1

    def __deepcopy__(self, memo):
        # Never mutated (each update stores a new one), so copies of the context's
        # abstract state may share it: saves a deep copy per frame.
        return self


def estimator_step(
    points: np.ndarray | None,
    detection: Detection | None,
    memory: EstimatorMemory,
    index: int,
    camera: CameraModel,
    vision: VisionConfig,
    p_BC: np.ndarray,
    object_points: np.ndarray | None = None,
    R_BC_mount: np.ndarray = R_BC,
) -> tuple[tuple[np.ndarray, float, np.ndarray] | None, PnpResult | None, str, EstimatorMemory]:
    """One frame through the estimator after detection: PnP, the relative pose, and what
    is remembered.

    The same step runs in the simulation (`VisionEstimator`) and on recorded footage
    (`hsvs_drake.io.footage`). A rejected frame seeds neither the next PnP nor tracking.

    Parameters
    ----------
    points : (4, 2) ndarray or None
        The frame's LED points [u, v] (px, order 1-4), or None if not all four were found.
    detection : Detection or None
        The detector's result for this frame (its memory for the next), if any.
    memory : EstimatorMemory
        What the estimator carried from the previous frame: its `pnp` (the last accepted
        solution, if any) starts the iterative solve.
    index : int
        This frame's index.
    camera : CameraModel
        The nominal intrinsics and distortion.
    vision : VisionConfig
        The largest accepted reprojection RMS `reprojection_rms_max_px` (px).
    p_BC : (3,) ndarray
        The camera C from the body B, expressed in B, m (nominal mount).
    object_points : (4, 3) ndarray, optional
        LEDs 1-4 in the plate frame O, m (default: `default_plate()`).
    R_BC_mount : (3, 3) ndarray, optional
        Orientation of C in B (default: the forward-looking mount).

    Returns
    -------
    estimate : ((3,) ndarray, float, (3,) ndarray) or None
        p_BT (LED 1 from B, expressed in T, m), the relative yaw of B in T (rad) and T's
        z axis expressed in B (unit vector, the tilt); None if the frame was rejected.
    result : PnpResult or None
        The PnP solution (``ok`` False when rejected; None when no points were found).
    reason : str
        "" if accepted, "no_detection", or the PnP reason ("too_few_points", "solver",
        "behind" or "reprojection").
    memory : EstimatorMemory
        What to carry to the next frame.
    """
    if points is None:
        return None, None, "no_detection", EstimatorMemory(detection, memory.pnp, index)
    result = solve_pnp(points, camera, memory.pnp, vision.reprojection_rms_max_px, object_points)
    if not result.ok:
        lost = Detection(detection.points, False, detection.centre) if detection is not None else None
        return None, result, result.reason, EstimatorMemory(lost, memory.pnp, index)
    p_BT, yaw, R_TB = relative_pose(result.R_CO, result.tvec, p_BC, R_BC_mount)
    return (p_BT, yaw, R_TB[2, :].copy()), result, "", EstimatorMemory(detection, result, index)


class VisionEstimator(LeafSystem):
    """Detect the LEDs and solve PnP (eq 1-4) once per camera frame.

    .. pydrake_system::

        name: VisionEstimator
        input_ports:
        - image
        - features
        - frame_info
        output_ports:
        - sample
        - counters

    In camera mode "image" the ``image`` port is used, in "features" the ``features``
    port (the other may stay unconnected). ``sample`` follows `SAMPLE`: ``valid`` says
    whether the latest frame was accepted, the rest hold the latest accepted estimate.
    ``counters`` follows `COUNTERS`.
    """

    def __init__(self, camera: CameraConfig, vision: VisionConfig, leds_O: np.ndarray | None = None):
        """`leds_O` (4, 3) m: the plate as designed (the scenario's `target.led_positions_m`;
        default: `default_plate()`), which the detector's sections and PnP assume."""
        super().__init__()
        self._camera = CameraModel.from_config(camera)
        self._leds_O = np.array(default_plate() if leds_O is None else leds_O, dtype=float)
        self._vision = vision
        self._p_BC = np.asarray(camera.p_BC_m, dtype=float)
        self._image_mode = camera.mode == "image"
        self._image = self.DeclareAbstractInputPort(
            "image", Value(ImageGrey8U(camera.width_px, camera.height_px))
        )
        self._features = self.DeclareVectorInputPort("features", FEATURES.size)
        self._frame_info = self.DeclareVectorInputPort("frame_info", FRAME_INFO.size)
        self._memory = self.DeclareAbstractState(AbstractValue.Make(EstimatorMemory()))
        self._sample = self.DeclareDiscreteState(SAMPLE.size)
        self._counters = self.DeclareDiscreteState(COUNTERS.size)
        self.DeclareStateOutputPort("sample", self._sample)
        self.DeclareStateOutputPort("counters", self._counters)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            1.0 / camera.rate_hz, vision.processing_delay_s, self._update
        )

    def _points(
        self, context, memory: EstimatorMemory, counters
    ) -> tuple[np.ndarray | None, Detection | None]:
        """This frame's four points (None if not all seen) and the detector's memory."""
        if self._image_mode:
            image = self._image.Eval(context).data[:, :, 0]
            detection = detect_leds(image, memory.detection, self._vision, self._leds_O)
            if detection.mode == "tracking":
                counters[COUNTERS.tracked] += 1
            return (detection.points if detection.valid else None), detection
        f = self._features.Eval(context)
        seen = np.all(f[FEATURES.visible] > 0.5)
        return (f[FEATURES.uv].reshape(4, 2) if seen else None), memory.detection

    def _update(self, context, state) -> None:
        info = self._frame_info.Eval(context)
        memory: EstimatorMemory = context.get_abstract_state(int(self._memory)).get_value()
        index = int(info[FRAME_INFO.index])
        if index < 0 or index == memory.last_index:
            return  # no new frame (not yet captured, or dropped)
        counters = state.get_mutable_discrete_state(self._counters).get_mutable_value()
        sample = state.get_mutable_discrete_state(self._sample).get_mutable_value()
        if memory.last_index >= 0 and index > memory.last_index + 1:
            counters[COUNTERS.dropped] += index - memory.last_index - 1
        counters[COUNTERS.frames] += 1
        memory_out = state.get_mutable_abstract_state(int(self._memory))

        points, detection = self._points(context, memory, counters)
        estimate, _, reason, memory_next = estimator_step(
            points, detection, memory, index, self._camera, self._vision, self._p_BC, self._leds_O
        )
        memory_out.set_value(memory_next)
        if estimate is None:
            counters[COUNTERS.rejected] += 1
            if reason == "no_detection":
                counters[COUNTERS.no_detection] += 1
            else:
                counters[COUNTERS.reprojection if reason == "reprojection" else COUNTERS.pnp_failed] += 1
            sample[SAMPLE.valid] = 0.0
            return

        sample[SAMPLE.valid] = 1.0
        sample[SAMPLE.p_BT], sample[SAMPLE.yaw], sample[SAMPLE.up_B] = estimate
        sample[SAMPLE.time] = info[FRAME_INFO.time]
        sample[SAMPLE.seq] += 1.0


def frames_summary(counters: np.ndarray) -> dict[str, int]:
    """The counters output as a dict {name: count}.

    Parameters
    ----------
    counters : (7,) ndarray
        The ``counters`` output, laid out as `COUNTERS`.

    Returns
    -------
    dict of str to int
        Count per counter name (frames, rejected, dropped, no_detection, pnp_failed,
        reprojection, tracked), in that order.
    """
    return {name: int(round(counters[getattr(COUNTERS, name)])) for name in COUNTERS.names}
