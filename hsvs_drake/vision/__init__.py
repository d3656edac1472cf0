"""The vision-based state estimator (paper §4): detection, PnP, moving average."""

from hsvs_drake.sensors.camera_model import CameraModel
from hsvs_drake.vision.detector import Detection, detect_leds
from hsvs_drake.vision.filters import moving_average
from hsvs_drake.vision.pnp import (
    PnpResult,
    position_jacobian,
    predicted_position_std,
    relative_pose,
    solve_pnp,
)

__all__ = [
    "CameraModel",
    "Detection",
    "PnpResult",
    "detect_leds",
    "moving_average",
    "position_jacobian",
    "predicted_position_std",
    "relative_pose",
    "solve_pnp",
]
