"""Smoothing of the vision samples (eq 5 moving average, first-order low-pass) and the
alpha-beta velocity filter of `feedback: vision`, as plain numpy functions."""

from __future__ import annotations

import math

import numpy as np

from hsvs_drake.geometry.frames import wrap_angle


def moving_average(samples: np.ndarray, yaw_column: int | None = None) -> np.ndarray:
    """Eq 5: the mean of the last m + 1 samples (rows), oldest first.

    A yaw column, if given, is averaged on the circle (mean of sin and cos), so a window
    straddling ±180° does not average to 0.

    Parameters
    ----------
    samples : (m + 1, n) array_like
        The samples, one per row, oldest first (a (n,) array is a single sample). In the
        smoothing filter n = 4: [p_BT (m, in T), yaw (rad)].
    yaw_column : int, optional
        Index of the column holding an angle (rad), averaged on the circle.

    Returns
    -------
    (n,) ndarray
        The column means, in the samples' units; the yaw column's in [-π, π] (rad).
    """
    samples = np.atleast_2d(np.asarray(samples, dtype=float))
    out = samples.mean(axis=0)
    if yaw_column is not None:
        yaw = samples[:, yaw_column]
        out[yaw_column] = math.atan2(np.sin(yaw).mean(), np.cos(yaw).mean())
    return out


def low_pass_alpha(cutoff_hz: float, dt: float) -> float:
    """Step gain of a first-order low-pass of `cutoff_hz` (Hz) sampled `dt` (s) apart:
    1 - exp(-2π f_c dt), the exact discretisation of 1/(1 + s/(2π f_c)).

    Parameters
    ----------
    cutoff_hz : float
        Cutoff frequency f_c, Hz.
    dt : float
        Time since the previous sample, s (a negative dt counts as 0).

    Returns
    -------
    float
        The gain alpha, dimensionless, in [0, 1).
    """
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * max(dt, 0.0))


def low_pass_step(y: np.ndarray, x: np.ndarray, alpha: float, yaw_column: int | None = None) -> np.ndarray:
    """One first-order low-pass step y + alpha (x - y); a yaw column, if given, moves along
    the shorter way round the circle and stays in [-π, π).

    Parameters
    ----------
    y : (n,) ndarray
        The filter's previous output.
    x : (n,) ndarray
        The new sample, in the units of `y` (the yaw column in rad).
    alpha : float
        Step gain, dimensionless (see `low_pass_alpha`).
    yaw_column : int, optional
        Index of the column holding an angle (rad).

    Returns
    -------
    (n,) ndarray
        The new output, in the units of `y`.
    """
    out = np.asarray(y, dtype=float) + alpha * (np.asarray(x, dtype=float) - y)
    if yaw_column is not None:
        out[yaw_column] = wrap_angle(y[yaw_column] + alpha * wrap_angle(x[yaw_column] - y[yaw_column]))
    return out


def alpha_beta_update(
    x: np.ndarray, xdot: np.ndarray, z: np.ndarray, dt: float, alpha: float, beta: float
) -> tuple[np.ndarray, np.ndarray]:
    """One alpha-beta (g-h) step: predict by dt, correct with measurement z.

    Parameters
    ----------
    x : (n,) ndarray
        The previous estimate (in `feedback: vision`, p_BT in T, m; n = 3).
    xdot : (n,) ndarray
        Its rate of change, units of x per s (there m/s).
    z : (n,) ndarray
        The new measurement, units of x.
    dt : float
        Time since the previous measurement, s (> 0: beta is divided by it).
    alpha, beta : float
        The filter gains, dimensionless (see `critically_damped_gains`).

    Returns
    -------
    x : (n,) ndarray
        The corrected estimate, units of x.
    xdot : (n,) ndarray
        The corrected rate, units of x per s.
    """
    x_pred = x + xdot * dt
    r = z - x_pred
    return x_pred + alpha * r, xdot + (beta / dt) * r


def critically_damped_gains(bandwidth_hz: float, dt: float) -> tuple[float, float]:
    """Alpha and beta of a critically damped alpha-beta filter (both poles at
    theta = exp(-2 pi f dt)): alpha = 1 - theta², beta = (1 - theta)².

    Parameters
    ----------
    bandwidth_hz : float
        The filter's bandwidth f, Hz.
    dt : float
        Sample interval, s.

    Returns
    -------
    alpha : float
        Position gain, dimensionless.
    beta : float
        Rate gain, dimensionless (`alpha_beta_update` divides it by dt).
    """
    theta = math.exp(-2.0 * math.pi * bandwidth_hz * dt)
    return 1.0 - theta * theta, (1.0 - theta) ** 2
