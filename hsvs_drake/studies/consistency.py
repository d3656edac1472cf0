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
    BA_,
    BG_,
    DBA,
    DBG,
    DP,
    DPV,
    DTH,
    DV,
    ERROR_SIZE,
    G_T,
    NOMINAL_SIZE,
    P_,
    PV_,
    Q_,
    V_,
    DelayedEkf,
    EkfNoise,
    VisionSample,
    initial_covariance,
    nees,
    propagate_state,
    quat_exp,
    quat_mul,
    quat_R,
)
from hsvs_drake.geometry.frames import wrap_angle, yaw_of_quat


@dataclass
class ConsistencyRun:
    times: np.ndarray  # s, delayed-filter times
    nees_pv: np.ndarray  # NEES of [p, v] (6 dof) at those times
    position_error: np.ndarray  # (N, 3) m, of the delayed filter
    current_position_error: np.ndarray  # (N, 3) m, of the state predicted to now (what the controller uses)


def _truth(rng, n: int, dt: float, ekf: EkfConfig) -> tuple[np.ndarray, list]:
    """Hover-like motion integrated with the filter's own model, (n + 1, 16) states and the
    n ideal IMU inputs; the target's acceleration (unseen by the IMU) is white noise of
    the density the filter assumes."""
    x = np.zeros(NOMINAL_SIZE)
    x[P_] = [-0.6, -0.1, -0.1]
    x[Q_.start] = 1.0
    truth = np.empty((n + 1, NOMINAL_SIZE))
    truth[0] = x
    phase = rng.uniform(0, 2 * math.pi, 6)
    inputs = []
    for k in range(n):
        t = (k + 1) * dt
        acc = 0.3 * np.sin(np.array([0.7, 0.9, 1.1]) * t + phase[0:3])
        w = 0.2 * np.sin(np.array([1.3, 0.8, 0.5]) * t + phase[3:6])
        f = quat_R(x[Q_]).T @ (acc - G_T)
        inputs.append((f, w))
        x = propagate_state(x, f, w, dt)
        a_target = ekf.target_accel_noise / math.sqrt(dt) * rng.standard_normal(3)
        x[P_] -= 0.5 * a_target * dt * dt  # relative motion: the target accelerates away
        x[V_] -= a_target * dt
        truth[k + 1] = x
    return truth, inputs


def _perturbed_start(rng, truth0: np.ndarray, P0: np.ndarray, b_a, b_g) -> np.ndarray:
    """The filter's start: the truth (and the IMU's biases) perturbed by P0."""
    x0 = truth0.copy()
    e0 = np.sqrt(np.diag(P0)) * rng.standard_normal(ERROR_SIZE)
    x0[P_] += e0[DP]
    x0[V_] += e0[DV]
    q = quat_mul(x0[Q_], quat_exp(e0[DTH]))
    x0[Q_] = q / np.linalg.norm(q)
    x0[BA_] = b_a + e0[DBA]
    x0[BG_] = b_g + e0[DBG]
    return x0


def _truth_at(truth: np.ndarray, inputs: list, tc: float, dt: float) -> np.ndarray:
    """The truth at a capture time between IMU samples, with the model's own step."""
    n = len(inputs)
    i = min(int(tc / dt), n - 1)
    x_c = propagate_state(truth[i], *inputs[i], tc - i * dt)
    x_c[P_] += (tc - i * dt) / dt * (truth[i + 1, P_] - propagate_state(truth[i], *inputs[i], dt)[P_])
    return x_c


def simulate_run(
    seed: int,
    vision_rate_hz: float,
    duration_s: float = 8.0,
    latency_s: float = 0.0,
    imu: ImuConfig | None = None,
    ekf: EkfConfig | None = None,
    compensate_delay: bool = True,
) -> ConsistencyRun:
    """One seeded run of the DelayedEkf on synthetic truth, IMU and vision.

    Parameters
    ----------
    seed : int
        Seeds every draw of the run.
    vision_rate_hz : float
        Vision measurement rate, Hz.
    duration_s, latency_s : float
        Run length and vision latency (capture to arrival), s.
    imu, ekf : ImuConfig, EkfConfig, optional
        Noise and filter settings (defaults: the scenario defaults).
    compensate_delay : bool
        Fuse on the delayed horizon (True) or as if every measurement were current.

    Returns
    -------
    ConsistencyRun
        NEES of [p, v] and position errors per IMU sample.
    """
    imu = imu or ImuConfig()
    ekf = ekf or EkfConfig()
    rng = np.random.default_rng([seed, 77])
    dt = 1.0 / imu.rate_hz
    n = int(round(duration_s * imu.rate_hz))
    truth, inputs = _truth(rng, n, dt, ekf)

    # IMU: turn-on bias, random walk, white noise (per-sample sigma = density · sqrt(rate)).
    b_a = imu.accel_turn_on_bias * rng.standard_normal(3)
    b_g = imu.gyro_turn_on_bias * rng.standard_normal(3)
    sq = math.sqrt(dt)
    P0 = initial_covariance(ekf)
    x0 = _perturbed_start(rng, truth[0], P0, b_a, b_g)
    # Automatic horizon (negative): the latency plus one IMU period, as the diagram does.
    horizon_s = ekf.delay_horizon_s if ekf.delay_horizon_s >= 0 else latency_s + dt
    horizon = int(math.ceil(horizon_s * imu.rate_hz - 1e-9)) if compensate_delay else 0
    filt = DelayedEkf(x0, P0, EkfNoise.from_config(imu, ekf), horizon)

    # Vision: capture times on its own clock, delivered `latency_s` later.
    captures = np.arange(1.0 / vision_rate_hz, duration_s, 1.0 / vision_rate_hz)
    arrivals = captures + latency_s
    j = 0
    times, values, perr, cerr = [], [], [], []
    for k in range(n):
        f, w = inputs[k]
        f_m = f + b_a + imu.accel_noise_density / sq * rng.standard_normal(3)
        w_m = w + b_g + imu.gyro_noise_density / sq * rng.standard_normal(3)
        b_a = b_a + imu.accel_bias_random_walk * sq * rng.standard_normal(3)
        b_g = b_g + imu.gyro_bias_random_walk * sq * rng.standard_normal(3)
        while j < len(captures) and arrivals[j] <= (k + 1) * dt + 1e-12:
            x_c = _truth_at(truth, inputs, captures[j], dt)
            p, yaw = x_c[P_], yaw_of_quat(x_c[Q_])
            filt.push_vision(
                VisionSample(
                    float(captures[j]),
                    p + ekf.position_noise_m * rng.standard_normal(3),
                    wrap_angle(yaw + ekf.yaw_noise_rad * rng.standard_normal()),
                )
            )
            j += 1
        filt.push_imu((k + 1) * dt, f_m, w_m, dt)
        k_d = int(round(filt.time / dt))
        times.append(filt.time)
        values.append(nees(truth[k_d, PV_] - filt.x[PV_], filt.P[DPV, DPV]))
        perr.append(truth[k_d, P_] - filt.x[P_])
        cerr.append(truth[k + 1, P_] - filt.current(dt)[P_])
    return ConsistencyRun(np.array(times), np.array(values), np.array(perr), np.array(cerr))


def nees_bounds(runs: int, dof: int = 6, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds of the run-averaged NEES of a consistent filter.

    The sum of `runs` NEES values of `dof` degrees of freedom is chi-square with
    dof · runs degrees of freedom; the bounds are its central `probability` interval / runs.

    Parameters
    ----------
    runs : int
        Number of runs averaged.
    dof : int, optional
        Degrees of freedom of one NEES (6: position and velocity).
    probability : float, optional
        Probability that a consistent filter's average lies inside, in (0, 1).

    Returns
    -------
    lo : float
        Lower bound of the run-averaged NEES, dimensionless.
    hi : float
        Upper bound, dimensionless.
    """
    lo = chi2.ppf((1 - probability) / 2, dof * runs) / runs
    hi = chi2.ppf(1 - (1 - probability) / 2, dof * runs) / runs
    return float(lo), float(hi)
