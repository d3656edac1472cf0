"""The moving average of eq 5 and the alpha-beta velocity filter used before the EKF."""

from __future__ import annotations

import math

import numpy as np


def moving_average(samples: np.ndarray, yaw_column: int | None = None) -> np.ndarray:
    """Eq 5: the mean of the last m + 1 samples (rows), oldest first.

    A yaw column, if given, is averaged on the circle (mean of sin and cos), so a window
    straddling ±180° does not average to 0.
    """
    samples = np.atleast_2d(np.asarray(samples, dtype=float))
    out = samples.mean(axis=0)
    if yaw_column is not None:
        yaw = samples[:, yaw_column]
        out[yaw_column] = math.atan2(np.sin(yaw).mean(), np.cos(yaw).mean())
    return out


def alpha_beta_update(
    x: np.ndarray, xdot: np.ndarray, z: np.ndarray, dt: float, alpha: float, beta: float
) -> tuple[np.ndarray, np.ndarray]:
    """One alpha-beta (g-h) step: predict by dt, correct with measurement z."""
    x_pred = x + xdot * dt
    r = z - x_pred
    return x_pred + alpha * r, xdot + (beta / dt) * r


def critically_damped_gains(bandwidth_hz: float, dt: float) -> tuple[float, float]:
    """Alpha and beta of a critically damped alpha-beta filter (both poles at
    theta = exp(-2 pi f dt)): alpha = 1 - theta², beta = (1 - theta)²."""
    theta = math.exp(-2.0 * math.pi * bandwidth_hz * dt)
    return 1.0 - theta * theta, (1.0 - theta) ** 2
