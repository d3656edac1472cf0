"""EKF consistency on synthetic data: NEES of position and velocity over seeded runs.

The truth is integrated with the filter's own discrete model from a smooth hover-like
input, the IMU adds white noise, turn-on biases and bias random walks, and vision
measures position and yaw at its own rate, with noise and a latency. So a correctly
built filter must be consistent: its run-averaged NEES lies in the chi-square bounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from hsvs_drake.config import EkfConfig, ImuConfig
from hsvs_drake.estimation.ekf import (
    G_T,
    DelayedEkf,
    EkfNoise,
    VisionSample,
    initial_covariance,
    nees,
    propagate_state,
    quat_exp,
    quat_mul,
    quat_R,
    wrap,
    yaw_of_quat,
)


@dataclass
class ConsistencyRun:
    times: np.ndarray  # s, delayed-filter times
    nees_pv: np.ndarray  # NEES of [p, v] (6 dof) at those times
    position_error: np.ndarray  # (N, 3) m, of the delayed filter
    current_position_error: np.ndarray  # (N, 3) m, of the state predicted to now (what the controller uses)


def simulate_run(
    seed: int,
    vision_rate_hz: float,
    duration_s: float = 8.0,
    latency_s: float = 0.0,
    imu: ImuConfig | None = None,
    ekf: EkfConfig | None = None,
    compensate_delay: bool = True,
) -> ConsistencyRun:
    imu = imu or ImuConfig()
    ekf = ekf or EkfConfig()
    rng = np.random.default_rng([seed, 77])
    dt = 1.0 / imu.rate_hz
    n = int(round(duration_s * imu.rate_hz))
    noise = EkfNoise.from_config(imu, ekf)

    # Truth: hover-like motion, integrated with the filter's own model; the target's
    # acceleration (unseen by the IMU) is white noise of the density the filter assumes.
    x = np.zeros(16)
    x[0:3] = [-0.6, -0.1, -0.1]
    x[6] = 1.0
    truth = np.empty((n + 1, 16))
    truth[0] = x
    phase = rng.uniform(0, 2 * math.pi, 6)
    inputs = []
    for k in range(n):
        t = (k + 1) * dt
        acc = 0.3 * np.sin(np.array([0.7, 0.9, 1.1]) * t + phase[0:3])
        w = 0.2 * np.sin(np.array([1.3, 0.8, 0.5]) * t + phase[3:6])
        f = quat_R(x[6:10]).T @ (acc - G_T)
        inputs.append((f, w))
        x = propagate_state(x, f, w, dt)
        a_target = ekf.target_accel_noise / math.sqrt(dt) * rng.standard_normal(3)
        x[0:3] -= 0.5 * a_target * dt * dt  # relative motion: the target accelerates away
        x[3:6] -= a_target * dt
        truth[k + 1] = x

    # IMU: turn-on bias, random walk, white noise (per-sample sigma = density · sqrt(rate)).
    b_a = imu.accel_turn_on_bias * rng.standard_normal(3)
    b_g = imu.gyro_turn_on_bias * rng.standard_normal(3)
    sq = math.sqrt(dt)

    # Filter, started at the truth perturbed by its initial covariance.
    P0 = initial_covariance(ekf)
    x0 = truth[0].copy()
    e0 = np.sqrt(np.diag(P0)) * rng.standard_normal(15)
    x0[0:6] += e0[0:6]
    q = quat_mul(x0[6:10], quat_exp(e0[6:9]))
    x0[6:10] = q / np.linalg.norm(q)
    x0[10:13] = b_a + e0[9:12]
    x0[13:16] = b_g + e0[12:15]
    # Automatic horizon (negative): the latency plus one IMU period, as the diagram does.
    horizon_s = ekf.delay_horizon_s if ekf.delay_horizon_s >= 0 else latency_s + dt
    horizon = int(math.ceil(horizon_s * imu.rate_hz - 1e-9)) if compensate_delay else 0
    filt = DelayedEkf(x0, P0, noise, horizon)

    # Vision: capture times on its own clock, delivered `latency_s` later.
    period = 1.0 / vision_rate_hz
    captures = np.arange(period, duration_s, period)
    arrivals = captures + latency_s
    j = 0
    times, values, perr, cerr = [], [], [], []
    for k in range(n):
        t = (k + 1) * dt
        f, w = inputs[k]
        f_m = f + b_a + imu.accel_noise_density / sq * rng.standard_normal(3)
        w_m = w + b_g + imu.gyro_noise_density / sq * rng.standard_normal(3)
        b_a = b_a + imu.accel_bias_random_walk * sq * rng.standard_normal(3)
        b_g = b_g + imu.gyro_bias_random_walk * sq * rng.standard_normal(3)
        while j < len(captures) and arrivals[j] <= t + 1e-12:
            tc = captures[j]
            i = min(int(tc / dt), n - 1)
            # The truth at the capture time, with the model's own step.
            x_c = propagate_state(truth[i], *inputs[i], tc - i * dt)
            x_c[0:3] += (
                (tc - i * dt) / dt * (truth[i + 1, 0:3] - propagate_state(truth[i], *inputs[i], dt)[0:3])
            )
            p, yaw = x_c[0:3], yaw_of_quat(x_c[6:10])
            filt.push_vision(
                VisionSample(
                    float(tc),
                    p + ekf.position_noise_m * rng.standard_normal(3),
                    wrap(yaw + ekf.yaw_noise_rad * rng.standard_normal()),
                )
            )
            j += 1
        filt.push_imu(t, f_m, w_m, dt)
        k_d = int(round(filt.time / dt))
        err = truth[k_d, 0:6] - filt.x[0:6]
        times.append(filt.time)
        values.append(nees(err, filt.P[0:6, 0:6]))
        perr.append(truth[k_d, 0:3] - filt.x[0:3])
        cerr.append(truth[k + 1, 0:3] - filt.current(dt)[0:3])
    return ConsistencyRun(np.array(times), np.array(values), np.array(perr), np.array(cerr))


def nees_bounds(runs: int, dof: int = 6, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds of the run-averaged NEES of a consistent filter."""
    lo = chi2.ppf((1 - probability) / 2, dof * runs) / runs
    hi = chi2.ppf(1 - (1 - probability) / 2, dof * runs) / runs
    return float(lo), float(hi)
