"""Quaternion and rotation formulas computed by Drake (Eigen's quaternion, AngleAxis and
RotationMatrix), as the independent reference the package's own float formulas
(hsvs_drake/geometry/frames.py) and the EKF oracles are checked against.

All quaternions are [w, x, y, z] arrays, Hamilton convention, as in the package.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis, Quaternion
from pydrake.math import RollPitchYaw, RotationMatrix


def _unit(q) -> Quaternion:
    q = np.asarray(q, dtype=float)
    return Quaternion(q / np.linalg.norm(q))


def exp(theta) -> np.ndarray:
    """Exp(θ): the unit quaternion of the rotation by |θ| about θ/|θ| (Drake's AngleAxis)."""
    theta = np.asarray(theta, dtype=float)
    largest = float(np.max(np.abs(theta)))
    if largest == 0.0:
        return np.array([1.0, 0.0, 0.0, 0.0])
    # Scaled first: of a subnormal θ (5e-324) neither |θ|² nor θ/|θ| is exact.
    u = theta / largest
    norm = float(np.linalg.norm(u))
    return AngleAxis(largest * norm, u / norm).quaternion().wxyz()


def multiply(a, b) -> np.ndarray:
    """a ⊗ b (Drake's Quaternion.multiply), for unit a and b."""
    return _unit(a).multiply(_unit(b)).wxyz()


def times_exp(q, theta) -> np.ndarray:
    """q ⊗ Exp(θ), unit: q rotated by θ expressed in its own (right-hand) frame."""
    return multiply(q, exp(theta))


def rotation(q) -> np.ndarray:
    """R(q), 3×3 (Drake's RotationMatrix of the normalised quaternion)."""
    return RotationMatrix(_unit(q)).matrix()


def log(q) -> np.ndarray:
    """Log(q): the rotation vector (axis times angle, |angle| <= π) of a unit quaternion."""
    aa = RotationMatrix(_unit(q)).ToAngleAxis()
    return aa.angle() * aa.axis()


def yaw(q) -> float:
    """Yaw of R(q) (Drake's RollPitchYaw, z-y-x)."""
    return float(RollPitchYaw(RotationMatrix(_unit(q))).yaw_angle())
