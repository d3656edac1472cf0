"""EKF consistency on synthetic data: NEES of position and velocity over seeded runs.

The truth is a hover-like motion whose own acceleration and body rate are constant over
each IMU interval (what an ideal sample-and-hold IMU reports), integrated in closed form
independently of the filter's code: translation by sums of the constant-acceleration
steps, attitude by Drake's quaternions. The IMU adds white noise, turn-on biases and
bias random walks, and vision measures position and yaw at its own rate, with noise and
a latency. So a correctly built filter must be consistent: its run-averaged NEES lies in
the chi-square bounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis, Quaternion
from pydrake.math import RollPitchYaw, RotationMatrix
from scipy.stats import chi2

from hsvs_drake.config import EkfConfig, ImuConfig
from hsvs_drake.estimation.delayed import DelayedEkf, VisionSample, horizon_samples, queue_capacity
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
    NOMINAL_SIZE,
    P_,
    PV_,
    Q_,
    V_,
    EkfNoise,
    initial_covariance,
    nees,
)
from hsvs_drake.geometry.frames import GRAVITY, quat_times_exp_floats, wrap_angle
from hsvs_drake.seeding import stream


@dataclass
class ConsistencyRun:
    times: np.ndarray  # s, delayed-filter times
    nees_pv: np.ndarray  # NEES of [p, v] (6 dof) at those times
    position_error: np.ndarray  # (N, 3) m, of the delayed filter
    current_position_error: np.ndarray  # (N, 3) m, of the state predicted to now (what the controller uses)


def _rotate(q: Quaternion, w: np.ndarray, tau: float) -> Quaternion:
    """q ⊗ Exp(w τ) by Drake: the attitude after a constant body rate w (rad/s) for τ s."""
    angle = float(np.linalg.norm(w)) * tau
    if angle == 0.0:
        return q
    return q.multiply(AngleAxis(angle, w / np.linalg.norm(w)).quaternion())


@dataclass
class _Truth:
    """The true relative motion: states at the IMU times k dt, and the constant
    relative acceleration a_rel (m/s², in T) and body rate w (rad/s, in B) of each
    interval [k dt, (k + 1) dt]; `at` gives the state at any time in between."""

    states: np.ndarray  # (n + 1, 16), biases zero
    a_rel: np.ndarray  # (n, 3)
    w: np.ndarray  # (n, 3)
    q: list  # n + 1 Drake quaternions q_TB
    dt: float

    def at(self, t: float) -> np.ndarray:
        i = min(int(t / self.dt), len(self.w) - 1)
        tau = t - i * self.dt
        x = self.states[i].copy()
        # p(t) = p_i + v_i τ + ½ a τ², v(t) = v_i + a τ, q(t) = q_i ⊗ Exp(w τ)
        x[P_] += x[V_] * tau + 0.5 * self.a_rel[i] * tau * tau
        x[V_] += self.a_rel[i] * tau
        x[Q_] = _rotate(self.q[i], self.w[i], tau).wxyz()
        return x


def _truth(rng, n: int, dt: float, ekf: EkfConfig) -> tuple[_Truth, list]:
    """Hover-like motion in closed form, and the n ideal IMU inputs (f_B, w_B) of its
    intervals. The vehicle's own acceleration and body rate are smooth functions sampled
    at the end of each interval and held over it; the target's acceleration (unseen by
    the IMU) is white noise of the density the filter assumes, held the same way."""
    phase = rng.uniform(0, 2 * math.pi, 6)
    t = dt * np.arange(1, n + 1)
    acc = 0.3 * np.sin(np.outer(t, [0.7, 0.9, 1.1]) + phase[0:3])  # own, in T
    w = 0.2 * np.sin(np.outer(t, [1.3, 0.8, 0.5]) + phase[3:6])  # in B
    a_rel = acc - ekf.target_accel_noise / math.sqrt(dt) * rng.standard_normal((n, 3))
    # Constant acceleration per interval: v_k = v_0 + dt Σ_{j<k} a_j,
    # p_k = p_0 + Σ_{j<k} (v_j dt + ½ a_j dt²).
    v = np.vstack([np.zeros(3), dt * np.cumsum(a_rel, axis=0)])
    steps = v[:-1] * dt + 0.5 * a_rel * dt * dt
    p = np.array([-0.6, -0.1, -0.1]) + np.vstack([np.zeros(3), np.cumsum(steps, axis=0)])
    q = [Quaternion()]
    for k in range(n):
        q.append(_rotate(q[k], w[k], dt))
    states = np.zeros((n + 1, NOMINAL_SIZE))
    states[:, P_], states[:, V_] = p, v
    states[:, Q_] = [qk.wxyz() for qk in q]
    # The accelerometer reads the specific force f_B = R_TBᵀ (a − g), g = [0, 0, −GRAVITY].
    g = np.array([0.0, 0.0, -GRAVITY])
    inputs = [(RotationMatrix(q[k]).inverse().multiply(acc[k] - g), w[k]) for k in range(n)]
    return _Truth(states, a_rel, w, q, dt), inputs


def _perturbed_start(rng, truth0: np.ndarray, P0: np.ndarray, b_a, b_g) -> np.ndarray:
    """The filter's start: the truth (and the IMU's biases) perturbed by P0."""
    x0 = truth0.copy()
    e0 = np.sqrt(np.diag(P0)) * rng.standard_normal(ERROR_SIZE)
    x0[P_] += e0[DP]
    x0[V_] += e0[DV]
    x0[Q_] = quat_times_exp_floats(x0[Q_].tolist(), *e0[DTH].tolist())
    x0[BA_] = b_a + e0[DBA]
    x0[BG_] = b_g + e0[DBG]
    return x0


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
    rng = stream(seed, "consistency")
    dt = 1.0 / imu.rate_hz
    n = int(round(duration_s * imu.rate_hz))
    motion, inputs = _truth(rng, n, dt, ekf)
    truth = motion.states

    # IMU: turn-on bias, random walk, white noise (per-sample sigma = density · sqrt(rate)).
    b_a = imu.accel_turn_on_bias * rng.standard_normal(3)
    b_g = imu.gyro_turn_on_bias * rng.standard_normal(3)
    sq = math.sqrt(dt)
    P0 = initial_covariance(ekf)
    x0 = _perturbed_start(rng, truth[0], P0, b_a, b_g)
    # Automatic horizon (negative): the latency plus one IMU period, as the diagram does.
    horizon_s = ekf.delay_horizon_s if ekf.delay_horizon_s >= 0 else latency_s + dt
    horizon = horizon_samples(horizon_s, imu.rate_hz) if compensate_delay else 0
    per_imu = math.ceil(vision_rate_hz / imu.rate_hz)  # vision samples pushed between IMU samples, at most
    filt = DelayedEkf(x0, P0, EkfNoise.from_config(imu, ekf), horizon, queue_capacity(horizon, per_imu))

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
            x_c = motion.at(captures[j])
            p, yaw = x_c[P_], RollPitchYaw(Quaternion(x_c[Q_])).yaw_angle()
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
