"""The pinhole camera model and the plate seen from it: intrinsics, projection, LEDs in C.

`CameraModel` holds the intrinsics and OpenCV's distortion; its `project` is the one
projection formula of the product (the radial k1, k2 model on floats; OpenCV's
`projectPoints` for a whole distortion vector). `camera_points` puts the plate's LEDs in
the camera frame C (the one rigid transform, on floats: the camera system runs it per
frame); `led_positions_C` is the same on arrays. PnP, the footage tools and the renderer
import this module; it imports no system.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from hsvs_drake.config import CameraConfig, TargetConfig

# Forward-looking camera: C_z = B_x (optical axis), C_x = -B_y (right), C_y = -B_z (down).
R_BC = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

# Points this close to the camera plane (m, along C_z) or behind it have no pixel.
MIN_DEPTH_M = 1e-6


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@functools.lru_cache(maxsize=1)
def default_plate() -> np.ndarray:
    """The configuration's default LEDs 1-4 in O (`TargetConfig.led_positions_m`), (4, 3) m,
    read-only: what the tools use when no plate is given.

    Returns
    -------
    (4, 3) ndarray
        The default plate's LED positions in the plate frame O, m.
    """
    return _read_only(np.array(TargetConfig().led_positions_m, dtype=float))


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera with OpenCV's distortion model, SI units.

    The simulation's cameras use the radial k1, k2; a calibration (`hsvs track`) may give
    OpenCV's whole vector (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, τx, τy]]]]), which
    then replaces them.
    """

    width: int  # px
    height: int  # px
    fx: float  # px
    fy: float  # px
    cx: float  # px
    cy: float  # px
    k1: float = 0.0
    k2: float = 0.0
    distortion: tuple[float, ...] = ()  # OpenCV's vector (4, 5, 8, 12 or 14), if given

    @staticmethod
    def from_config(c: CameraConfig) -> CameraModel:
        """The nominal model of a camera section: f = focal length / pixel pitch (px),
        the principal point at the image centre, radial k1, k2."""
        f_px = c.focal_length_mm * 1e-3 / (c.pixel_pitch_um * 1e-6)
        return CameraModel(
            c.width_px,
            c.height_px,
            f_px,
            f_px,
            (c.width_px - 1) / 2.0,
            (c.height_px - 1) / 2.0,
            c.distortion_k1,
            c.distortion_k2,
        )

    # Built once (the model is frozen) and read-only: PnP asks for them at the frame rate.
    @functools.cached_property
    def K(self) -> np.ndarray:
        """The camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], px."""
        return _read_only(np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]]))

    @functools.cached_property
    def dist_coeffs(self) -> np.ndarray:
        """OpenCV's distortion vector: `distortion` if given, else [k1, k2, 0, 0, 0]."""
        if self.distortion:
            return _read_only(np.array(self.distortion, dtype=float))
        return _read_only(np.array([self.k1, self.k2, 0.0, 0.0, 0.0]))

    @property
    def horizontal_fov_deg(self) -> float:
        """Horizontal field of view, deg: 2 atan(width / (2 fx))."""
        return math.degrees(2 * math.atan(self.width / 2 / self.fx))

    def pixel(self, X: float, Y: float, Z: float) -> tuple[float, float]:
        """The radial model's pixel [u, v] of one point (X, Y, Z) in C with Z > 0, px."""
        # x = X/Z, y = Y/Z, r² = x² + y², d = 1 + k1 r² + k2 r⁴; u = fx x d + cx, v = fy y d + cy.
        x, y = X / Z, Y / Z
        r2 = x * x + y * y
        d = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
        return self.fx * x * d + self.cx, self.fy * y * d + self.cy

    def project(self, p_C: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of points (N, 3) in C (z forward); NaN behind the camera.

        Parameters
        ----------
        p_C : (N, 3) or (3,) array_like
            Points expressed in C, m.

        Returns
        -------
        (N, 2) ndarray
            Pixel coordinates [u, v], px, distorted (k1, k2 or the whole `distortion`
            vector); NaN rows for z <= `MIN_DEPTH_M`.
        """
        p = np.atleast_2d(np.asarray(p_C, dtype=float))
        if self.distortion:
            uv, _ = cv2.projectPoints(
                np.ascontiguousarray(p), np.zeros(3), np.zeros(3), self.K, self.dist_coeffs
            )
            uv = uv.reshape(-1, 2)
            uv[p[:, 2] <= MIN_DEPTH_M] = np.nan
            return uv
        nan = (math.nan, math.nan)
        rows = [nan if Z <= MIN_DEPTH_M else self.pixel(X, Y, Z) for X, Y, Z in p.tolist()]
        return np.array(rows, dtype=float).reshape(-1, 2)

    def in_view(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Which pixels (N, 2) lie in the image, `margin` px inside its border; NaN: no."""
        u, v = uv[:, 0], uv[:, 1]
        with np.errstate(invalid="ignore"):
            return (
                (u >= margin)
                & (u <= self.width - 1 - margin)
                & (v >= margin)
                & (v <= self.height - 1 - margin)
            )


@dataclass(frozen=True)
class PlateGeometry:
    """The plate and the camera mount as plain floats, for `camera_points`: the LEDs
    from LED 1 in W (R_WO p_OL), R_BC row by row and p_BC (m, in B)."""

    leds_W: tuple[tuple[float, float, float], ...]
    R_BC: tuple[float, ...]
    p_BC: tuple[float, float, float]

    @staticmethod
    def of(R_WO: np.ndarray, leds_O: np.ndarray, p_BC: np.ndarray, R_BC_mount: np.ndarray) -> PlateGeometry:
        """From the plate's orientation R_WO, its LEDs p_OL (4, 3) m, and the mount."""
        leds_W = np.asarray(leds_O, float) @ np.asarray(R_WO, float).T
        return PlateGeometry(
            tuple(tuple(row) for row in leds_W.tolist()),
            tuple(np.asarray(R_BC_mount, float).ravel().tolist()),
            tuple(np.asarray(p_BC, float).tolist()),
        )


def _matmul3(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, ...]:
    """The product of two 3 × 3 matrices given row by row (9 floats each), row by row."""
    return tuple(
        a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j]
        for i in range(3)
        for j in range(3)
    )


def camera_points(
    plate: PlateGeometry, R_WB: tuple[float, ...], p_WB, p_WO
) -> list[tuple[float, float, float]]:
    """The LEDs expressed in the camera frame, p_CL = R_WCᵀ (p_WO + R_WO p_OL − p_WC), m.

    Parameters
    ----------
    plate : PlateGeometry
        The LEDs from LED 1 in W and the camera mount.
    R_WB : tuple of 9 floats
        Orientation of B in W, row by row (e.g. `rotation_floats(q_WB)`).
    p_WB : (3,) array_like
        Position of B in W, m.
    p_WO : (3,) array_like
        LED 1 (the origin of O) in W, m.

    Returns
    -------
    list of (X, Y, Z)
        One point per LED, in LED order, m in C.
    """
    # R_WC = R_WB R_BC, p_WC = p_WB + R_WB p_BC.
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = _matmul3(R_WB, plate.R_BC)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R_WB
    bx, by, bz = plate.p_BC
    wx, wy, wz = (float(v) for v in p_WB)
    # LED 1 from the camera, in W: p_WO − p_WC.
    ox, oy, oz = (float(v) for v in p_WO)
    ox -= wx + r00 * bx + r01 * by + r02 * bz
    oy -= wy + r10 * bx + r11 * by + r12 * bz
    oz -= wz + r20 * bx + r21 * by + r22 * bz
    points = []
    for lx, ly, lz in plate.leds_W:
        dx, dy, dz = ox + lx, oy + ly, oz + lz
        # R_WCᵀ d
        points.append(
            (c00 * dx + c10 * dy + c20 * dz, c01 * dx + c11 * dy + c21 * dz, c02 * dx + c12 * dy + c22 * dz)
        )
    return points


def led_positions_C(
    X_WB: tuple[np.ndarray, np.ndarray],
    p_WO: np.ndarray,
    R_WO: np.ndarray,
    p_BC: np.ndarray,
    R_BC: np.ndarray = R_BC,
    leds_O: np.ndarray | None = None,
) -> np.ndarray:
    """The LEDs in the camera frame (4, 3), m: `camera_points` on arrays.

    Parameters
    ----------
    X_WB : (R_WB, p_WB)
        Pose of B in W: a (3, 3) rotation matrix and a (3,) position, m.
    p_WO : (3,) ndarray
        LED 1 (the origin of O) in W, m.
    R_WO : (3, 3) ndarray
        Orientation of the plate frame O in W.
    p_BC : (3,) ndarray
        The camera C from B, expressed in B, m.
    R_BC : (3, 3) ndarray, optional
        The camera's mounting (default: the nominal forward-looking one).
    leds_O : (4, 3) ndarray, optional
        The LEDs in O, m (default: `default_plate()`).

    Returns
    -------
    (4, 3) ndarray
        p_CL of LEDs 1-4 (rows), expressed in C, m.
    """
    R_WB, p_WB = X_WB
    plate = PlateGeometry.of(R_WO, default_plate() if leds_O is None else leds_O, p_BC, R_BC)
    return np.array(camera_points(plate, tuple(np.asarray(R_WB, float).ravel().tolist()), p_WB, p_WO))
