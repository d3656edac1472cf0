"""Per-tick cost of each hand-unrolled float path against its plain numpy reference.

A fast path stays only if it gains at least 20% on its reference (issue: "float fast
paths pay their way"). Each figure is the median over repeats of the mean per call,
both measured in this one run:

    python benchmarks/fast_paths.py
"""

from __future__ import annotations

import statistics
import sys
import timeit
from pathlib import Path

import numpy as np

from hsvs_drake.config import ControllerConfig, EkfConfig, ImuConfig, Scenario, VehicleConfig, ekf_horizon_s
from hsvs_drake.control.attitude import AttitudeGains, attitude_control
from hsvs_drake.control.position import PositionGains, position_control_step
from hsvs_drake.control.rate import RateGains, rate_control_step
from hsvs_drake.estimation.delayed import horizon_samples
from hsvs_drake.estimation.ekf import (
    BA_,
    BG_,
    G_T,
    P_,
    Q_,
    V_,
    EkfNoise,
    ekf_predict,
    ekf_update_vision,
    initial_covariance,
    propagate_state,
)
from hsvs_drake.geometry.frames import quat_exp, quat_multiply, quat_to_matrix, yaw_of_quat

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the tests' oracles
from oracles.control import rate_control_reference  # noqa: E402
from oracles.ekf import ekf_update_position, ekf_update_tilt, ekf_update_yaw  # noqa: E402

# s, wall time of one simulated second of the feature-level loop (the figure)
SIMULATED_SECOND_S = 0.320
C, V = ControllerConfig(), VehicleConfig()
PG, RG = PositionGains.from_config(C, V), RateGains.from_config(C, V)
rng = np.random.default_rng(0)
P = [rng.standard_normal(3) for _ in range(6)]
R = [rng.standard_normal(3) for _ in range(4)] + [np.array([0.0, 1.0, 0.0])]
X = np.concatenate([rng.standard_normal(6), [0.99, 0.1, 0.05, 0.0], 0.01 * rng.standard_normal(6)])
F, W = np.array([0.1, -0.2, 9.9]), np.array([0.3, -0.2, 0.1])
NOISE = EkfNoise.from_config(ImuConfig(), EkfConfig(tilt_noise_rad=0.002))
COV = initial_covariance(EkfConfig()) * 0.01
X[6:10] /= np.linalg.norm(X[6:10])
# A vision sample a little off the state: position, yaw and tilt all pass their gates.
P_TB, YAW = X[0:3] + 0.002, yaw_of_quat(X[6:10]) + 0.003
UP = quat_to_matrix(X[6:10])[2] + [0.002, -0.001, 0.0]
UP /= np.linalg.norm(UP)


def sequential_vision_update():
    x, P, _, _ = ekf_update_position(X, COV, P_TB, NOISE)
    x, P, _, _ = ekf_update_yaw(x, P, YAW, NOISE)
    return ekf_update_tilt(x, P, UP, NOISE)


def propagate_state_numpy(x: np.ndarray, f_B: np.ndarray, w_B: np.ndarray, dt: float) -> np.ndarray:
    """`propagate_state` in plain numpy, the form its float path must beat."""
    out = np.array(x, dtype=float)
    a = quat_to_matrix(x[Q_]) @ (f_B - x[BA_]) + G_T
    out[P_] = x[P_] + x[V_] * dt + 0.5 * a * dt * dt
    out[V_] = x[V_] + a * dt
    q = quat_multiply(x[Q_], quat_exp((w_B - x[BG_]) * dt))
    out[Q_] = q / np.linalg.norm(q)
    return out


def per_call_us(fn, number: int = 2000, repeat: int = 7) -> float:
    return 1e6 * statistics.median(timeit.repeat(fn, number=number, repeat=repeat)) / number


def main() -> None:
    cases = {
        "rate PID (1 kHz)": (
            lambda: rate_control_step(*R, RG, 0.001),
            lambda: rate_control_reference(*R, RG, 0.001),
        ),
        "EKF propagate_state (×(horizon + 1) at 250 Hz)": (
            lambda: propagate_state(X, F, W, 0.004),
            lambda: propagate_state_numpy(X, F, W, 0.004),
        ),
        "EKF vision update, stacked vs 3 sequential oracles": (
            lambda: ekf_update_vision(X, COV, P_TB, YAW, UP, NOISE),
            sequential_vision_update,
        ),
    }
    print(f"{'path':<48} {'float [µs]':>11} {'numpy [µs]':>11} {'gain':>7}")
    for name, (fast, ref) in cases.items():
        f, r = per_call_us(fast), per_call_us(ref)
        verdict = "keeps its place" if r / f >= 1.2 else "gains < 20%: go back to the readable form"
        print(f"{name:<48} {f:>11.2f} {r:>11.2f} {r / f:>6.1f}×  {verdict}")
    q, q_sp = np.array([0.99, 0.1, 0.05, 0.0]), np.array([1.0, 0.0, 0.0, 0.0])
    a = AttitudeGains.from_config(C)
    print(
        f"{'attitude_control (250 Hz, floats; no numpy twin)':<48} {per_call_us(lambda: attitude_control(q, q_sp, a)):>11.2f}"
    )
    print(
        f"{'EKF predict, state and covariance (250 Hz, numpy; no twin)':<48} {per_call_us(lambda: ekf_predict(X, COV, F, W, 0.004, NOISE)):>11.2f}"
    )
    scenario = Scenario()
    calls = 250 * (horizon_samples(ekf_horizon_s(scenario), scenario.imu.rate_hz) + 1)
    saved = per_call_us(lambda: propagate_state_numpy(X, F, W, 0.004)) - per_call_us(
        lambda: propagate_state(X, F, W, 0.004)
    )
    print(
        f"EKF propagate_state float path saves {100 * saved * 1e-6 * calls / SIMULATED_SECOND_S:.1f}% of a simulated "
        f"second ({calls} calls at the default horizon; a float path stays only if >= 3%)"
    )
    print(
        f"{'position_control_step (250 Hz, numpy; no twin)':<48} {per_call_us(lambda: position_control_step(*P, PG, 0.004)):>11.2f}"
    )
    rate_float = per_call_us(lambda: rate_control_step(*R, RG, 0.001))
    rate_numpy = per_call_us(lambda: rate_control_reference(*R, RG, 0.001))
    share = (rate_numpy - rate_float) * 1e-6 * 1000.0 / SIMULATED_SECOND_S
    print(
        f"rate PID float path saves {100 * share:.1f}% of a simulated second "
        f"(1000 calls; a float path stays only if >= 3%)"
    )


if __name__ == "__main__":
    main()
