"""Relative pose from the 4 LED points (paper §4.3, eq 4, §5.2) and its error propagation.

`solve_pnp` refines the previous frame's pose (the first frame: IPPE's, for planar
targets) by Gauss-Newton on the reprojection error (OpenCV's `solvePnPRefineVVS`), then
checks it in floats. `relative_pose` turns
the camera-frame result into what the controller uses: p_BT in T and the relative yaw.
`position_jacobian` is eq 16-17: how the estimated position moves with the image points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from hsvs_drake.geometry.frames import R_TO, yaw_of_rotation
from hsvs_drake.sensors.camera_model import R_BC, CameraModel, default_plate

_ZERO = np.zeros(3)
_ZERO.flags.writeable = False
# Refinement stops when a step moves the pose less than 1e-6 (rad, m: far below
# the noise), or after 10 steps.
_REFINE = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 10, 1e-6)


@dataclass
class PnpResult:
    """X_CO from PnP: ok, rvec/tvec (OpenCV), reprojection RMS (px), why it failed."""

    ok: bool
    rvec: np.ndarray  # (3,) Rodrigues, R_CO
    tvec: np.ndarray  # (3,) m, p_CO in C
    rms_px: float
    reason: str = ""  # "", "too_few_points", "solver", "reprojection", "behind"

    @property
    def R_CO(self) -> np.ndarray:
        return cv2.Rodrigues(self.rvec)[0]


def _object_points(leds_O: np.ndarray | None) -> np.ndarray:
    """The plate's LEDs (4, 3) m as OpenCV takes them; None: `default_plate()`."""
    return np.ascontiguousarray(default_plate() if leds_O is None else leds_O, dtype=np.float64)


def _rms(a: list[float], b: list[float]) -> float:
    """RMS over the points of the distance between two flat [u1, v1, ...] lists, px."""
    return math.sqrt(sum((x - y) * (x - y) for x, y in zip(a, b)) / (len(a) // 2))


def solve_pnp(
    points: np.ndarray,
    camera: CameraModel,
    guess: PnpResult | None = None,
    max_rms_px: float = math.inf,
    object_points: np.ndarray | None = None,
) -> PnpResult:
    """Pose of the LED plate in the camera from the 4 points (LED order 1-4, px).

    Fewer than 4 finite points, a failed solve, a plate behind the camera, or a
    reprojection RMS above `max_rms_px` give ``ok=False`` with the reason.

    Parameters
    ----------
    points : (4, 2) array_like
        Image points [u, v] (px) of LEDs 1-4 (anything that reshapes to (4, 2), e.g. (8,)
        [u1, v1, ..., u4, v4]); a NaN, or another number of points, gives "too_few_points".
    camera : CameraModel
        Intrinsics K and distortion coefficients.
    guess : PnpResult, optional
        The previous frame's result; if ``ok``, the iterative solve starts from its
        rvec/tvec instead of from IPPE.
    max_rms_px : float, optional
        Largest accepted reprojection RMS, px (default: no limit).
    object_points : (4, 3) ndarray, optional
        LEDs 1-4 in the plate frame O (planar, z = 0), m (default: `default_plate()`).

    Returns
    -------
    PnpResult
        ``ok``; ``rvec`` (3,) Rodrigues vector of R_CO (rad); ``tvec`` (3,) p_CO in C (m);
        ``rms_px`` (px, inf when not computed); ``reason`` ("" when ok, else
        "too_few_points", "solver", "behind" or "reprojection"). rvec and tvec are zeros
        for "too_few_points" and "solver".
    """
    pts = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 2))
    flat = pts.ravel().tolist()
    if len(flat) != 8 or not all(math.isfinite(v) for v in flat):
        return PnpResult(False, _ZERO, _ZERO, math.inf, "too_few_points")
    K, dist = camera.K, camera.dist_coeffs
    obj = _object_points(object_points)
    if guess is not None and guess.ok:
        rvec, tvec = guess.rvec.reshape(3, 1).copy(), guess.tvec.reshape(3, 1).copy()
    else:
        ok, rvec, tvec = cv2.solvePnP(obj, pts, K, dist, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            return PnpResult(False, _ZERO, _ZERO, math.inf, "solver")
    # Gauss-Newton on the reprojection error (OpenCV's virtual visual servoing) from IPPE
    # or from the last frame's pose: near the optimum, it converges in a few steps, at a
    # third of the cost of solvePnP's Levenberg-Marquardt (benchmarks/estimator.py). It
    # stops short of LM's minimum (the 10-step, 1e-6 limit): within half of eq 17's
    # spread in position, its RMS up to ~10% above LM's (tests/test_pnp.py).
    rvec, tvec = cv2.solvePnPRefineVVS(obj, pts, K, dist, rvec, tvec, criteria=_REFINE)
    rvec, tvec = rvec.ravel(), tvec.ravel()
    r, t = rvec.tolist(), tvec.tolist()
    if not all(math.isfinite(v) for v in r + t):
        return PnpResult(False, _ZERO, _ZERO, math.inf, "solver")
    if t[2] <= 0:
        return PnpResult(False, rvec, tvec, math.inf, "behind")
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = _rms(proj.ravel().tolist(), flat)
    if rms > max_rms_px:
        return PnpResult(False, rvec, tvec, rms, "reprojection")
    return PnpResult(True, rvec, tvec, rms)


def relative_pose(
    R_CO: np.ndarray, p_CO: np.ndarray, p_BC: np.ndarray, R_BC_mount: np.ndarray = R_BC
) -> tuple[np.ndarray, float, np.ndarray]:
    """(p_BT in T [m], relative yaw [rad], R_TB) from X_CO and the camera mount.

    T has LED 1 as origin and, the plate hanging upright, T = O rotated by R_OT; so
    R_TB = R_TO R_OB and p_BT_T = R_TB p_BO_B.

    Parameters
    ----------
    R_CO : (3, 3) ndarray
        Orientation of the plate frame O in the camera frame C (from PnP).
    p_CO : (3,) ndarray
        LED 1 (the origin of O) from C, expressed in C, m (PnP's tvec).
    p_BC : (3,) ndarray
        The camera C from the body B, expressed in B, m (the camera mount).
    R_BC_mount : (3, 3) ndarray, optional
        Orientation of C in B (default: the forward-looking mount `R_BC`).

    Returns
    -------
    p_BT : (3,) ndarray
        LED 1 (the origin of T) from B, expressed in T, m.
    yaw : float
        Relative yaw of B in T, atan2(R_TB[1, 0], R_TB[0, 0]), rad in [-π, π].
    R_TB : (3, 3) ndarray
        Orientation of B in T.
    """
    R_BO = R_BC_mount @ R_CO
    p_BO = np.asarray(p_BC) + R_BC_mount @ np.asarray(p_CO)
    R_TB = R_TO @ R_BO.T
    p_BT = R_TB @ p_BO
    return p_BT, yaw_of_rotation(R_TB), R_TB


def _pose_to_position(theta: np.ndarray, p_BC: np.ndarray, R_BC_mount: np.ndarray) -> np.ndarray:
    R_CO = cv2.Rodrigues(theta[0:3])[0]
    return relative_pose(R_CO, theta[3:6], p_BC, R_BC_mount)[0]


def position_jacobian(
    result: PnpResult,
    camera: CameraModel,
    p_BC: np.ndarray,
    object_points: np.ndarray | None = None,
    R_BC_mount: np.ndarray = R_BC,
) -> np.ndarray:
    """Eq 17: ∂p_BT/∂(u1, v1, ..., u4, v4), a (3, 8) matrix at a PnP solution.

    The least-squares pose moves with the points as δθ = (JᵀJ)⁻¹Jᵀ δu, J = ∂u/∂θ from
    OpenCV's projectPoints; p_BT(θ) is differentiated numerically (it is closed form).

    Parameters
    ----------
    result : PnpResult
        The PnP solution to linearise at (its rvec, rad, and tvec, m, are used).
    camera : CameraModel
        Intrinsics and distortion of the projection.
    p_BC : (3,) ndarray
        The camera C from the body B, expressed in B, m.
    object_points : (4, 3) ndarray, optional
        LEDs 1-4 in O, m (default: `default_plate()`).
    R_BC_mount : (3, 3) ndarray, optional
        Orientation of C in B (default: the forward-looking mount).

    Returns
    -------
    (3, 8) ndarray
        ∂p_BT/∂(u1, v1, ..., u4, v4), m/px: rows are p_BT's x, y, z in T, columns the
        image coordinates of LEDs 1-4 in order.
    """
    obj = _object_points(object_points)
    _, dproj = cv2.projectPoints(obj, result.rvec, result.tvec, camera.K, camera.dist_coeffs)
    J = dproj[:, 0:6]  # (8, 6): d(u, v)/d(rvec, tvec)
    dtheta_du = np.linalg.solve(J.T @ J, J.T)  # (6, 8)
    theta = np.concatenate([result.rvec, result.tvec])
    G = np.zeros((3, 6))
    h = 1e-7
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        G[:, k] = (
            _pose_to_position(theta + e, p_BC, R_BC_mount) - _pose_to_position(theta - e, p_BC, R_BC_mount)
        ) / (2 * h)
    return G @ dtheta_du


def predicted_position_std(
    result: PnpResult,
    camera: CameraModel,
    p_BC: np.ndarray,
    sigma_px: float,
    object_points: np.ndarray | None = None,
) -> np.ndarray:
    """Per-axis std (m) of p_BT for independent pixel noise of std sigma_px on every coordinate.

    Parameters
    ----------
    result : PnpResult
        The PnP solution the noise is propagated through (see `position_jacobian`).
    camera : CameraModel
        Intrinsics and distortion of the projection.
    p_BC : (3,) ndarray
        The camera C from the body B, expressed in B, m.
    sigma_px : float
        Standard deviation of the noise on each of the 8 image coordinates, px.
    object_points : (4, 3) ndarray, optional
        LEDs 1-4 in O, m (default: `default_plate()`).

    Returns
    -------
    (3,) ndarray
        Standard deviation of p_BT's x, y, z in T, m.
    """
    Jp = position_jacobian(result, camera, p_BC, object_points)
    return sigma_px * np.sqrt(np.diag(Jp @ Jp.T))


__all__ = [
    "R_BC",
    "PnpResult",
    "position_jacobian",
    "predicted_position_std",
    "relative_pose",
    "solve_pnp",
]
