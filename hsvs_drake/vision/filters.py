"""Smoothing of the vision samples (eq 5 moving average, first-order low-pass) and the
alpha-beta velocity filter of `feedback: vision`, as plain numpy functions."""

from __future__ import annotations

import math

import numpy as np

from hsvs_drake.frames import wrap_angle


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


def low_pass_alpha(cutoff_hz: float, dt: float) -> float:
    """Step gain of a first-order low-pass of `cutoff_hz` (Hz) sampled `dt` (s) apart:
    1 - exp(-2π f_c dt), the exact discretisation of 1/(1 + s/(2π f_c))."""
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * max(dt, 0.0))


def low_pass_step(y: np.ndarray, x: np.ndarray, alpha: float, yaw_column: int | None = None) -> np.ndarray:
    """One first-order low-pass step y + alpha (x - y); a yaw column, if given, moves along
    the shorter way round the circle and stays in [-π, π)."""
    out = np.asarray(y, dtype=float) + alpha * (np.asarray(x, dtype=float) - y)
    if yaw_column is not None:
        out[yaw_column] = wrap_angle(y[yaw_column] + alpha * wrap_angle(x[yaw_column] - y[yaw_column]))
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
