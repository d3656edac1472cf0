"""The camera's projection computed by OpenCV and Drake, as the independent reference the
package's float path (hsvs_drake/sensors/camera_model.py `camera_points` +
`CameraModel.project`, run by `Camera`) is checked against.

The LEDs go to W with the plate's rotation, to C with the body pose as a Drake
RigidTransform, and to pixels with cv2.projectPoints; the motion-blur rewind uses Drake's
AngleAxis. No line of the package's projection is reused.
"""

from __future__ import annotations

import cv2
import numpy as np
from pydrake.common.eigen_geometry import AngleAxis, Quaternion
from pydrake.math import RigidTransform, RotationMatrix

from hsvs_drake.sensors.camera_model import CameraModel

MIN_DEPTH_M = 1e-6  # no pixel at or behind this depth (m): what the package promises
MIN_VISIBLE_DEPTH_M = 0.05  # the camera sees LEDs more than 5 cm in front


def leds_in_camera(q_WB, p_WB, p_WO, R_WO, leds_O, p_BC, R_BC) -> np.ndarray:
    """p_CL (4, 3) m by Drake's RigidTransform: X_CW (X_WO p_OL)."""
    q = np.asarray(q_WB, float)
    X_WB = RigidTransform(Quaternion(q / np.linalg.norm(q)), np.asarray(p_WB, float))
    X_WC = X_WB.multiply(RigidTransform(RotationMatrix(np.asarray(R_BC, float)), np.asarray(p_BC, float)))
    X_WO = RigidTransform(RotationMatrix(np.asarray(R_WO, float)), np.asarray(p_WO, float))
    p_WL = X_WO.multiply(np.asarray(leds_O, float).T)  # (3, 4)
    return X_WC.inverse().multiply(p_WL).T


def pixels(model: CameraModel, p_CL: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) by cv2.projectPoints with [k1, k2, 0, 0, 0] (or the whole
    distortion vector); NaN rows at depth <= MIN_DEPTH_M."""
    dist = np.array(model.distortion or (model.k1, model.k2, 0.0, 0.0, 0.0), float)
    K = np.array([[model.fx, 0.0, model.cx], [0.0, model.fy, model.cy], [0.0, 0.0, 1.0]])
    uv, _ = cv2.projectPoints(np.ascontiguousarray(p_CL, float), np.zeros(3), np.zeros(3), K, dist)
    uv = uv.reshape(-1, 2)
    uv[p_CL[:, 2] <= MIN_DEPTH_M] = np.nan
    return uv


def project_leds(model: CameraModel, q_WB, p_WB, p_WO, R_WO, leds_O, p_BC, R_BC):
    """(uv, visible, p_CL) as the camera must give them: pixels, in the image and more than
    5 cm in front, the LEDs in C."""
    p_CL = leds_in_camera(q_WB, p_WB, p_WO, R_WO, leds_O, p_BC, R_BC)
    uv = pixels(model, p_CL)
    with np.errstate(invalid="ignore"):
        inside = (
            (uv[:, 0] >= 0) & (uv[:, 0] <= model.width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= model.height - 1)
        )
    return uv, inside & (p_CL[:, 2] > MIN_VISIBLE_DEPTH_M), p_CL


def exposure_start_pixels(
    model: CameraModel, x_plant, tgt, dt, R_WO, leds_O, p_BC, R_BC, layout
) -> np.ndarray:
    """The LEDs' pixels `dt` before the capture, rewinding at constant velocity: the body
    turned back by the world-frame rate (R_WB(t − dt) = AngleAxis(−|ω| dt, ω̂) R_WB), both
    it and the plate moved back by v dt. `layout` gives the plant-state and target slices
    as (q_WB, p_WB, v_WB, w_WB, p_WO, v_WO)."""
    sq, sp, sv, sw, so, sov = layout
    w = np.asarray(x_plant[sw], float)
    R_WB = RotationMatrix(Quaternion(x_plant[sq] / np.linalg.norm(x_plant[sq])))
    angle = np.linalg.norm(w) * dt
    back = RotationMatrix(AngleAxis(-angle, w / np.linalg.norm(w))) if angle > 0 else RotationMatrix()
    q0 = back.multiply(R_WB).ToQuaternion().wxyz()
    p_WB0 = x_plant[sp] - x_plant[sv] * dt
    p_WO0 = tgt[so] - tgt[sov] * dt
    return pixels(model, leds_in_camera(q0, p_WB0, p_WO0, R_WO, leds_O, p_BC, R_BC))
