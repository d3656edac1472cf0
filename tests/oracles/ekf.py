"""EKF oracles: the nominal-state propagation and error injection written plainly with
Drake's rotations (tests/oracles/quaternions.py), and the one-part vision updates
(position, yaw, tilt, fused one after the other) that the package's stacked
`ekf_update_vision` is checked against (tests/test_ekf.py) and benchmarked against
(benchmarks/fast_paths.py).
"""

from __future__ import annotations

import numpy as np

from hsvs_drake.estimation.ekf import (
    BA_,
    BG_,
    DBA,
    DBG,
    DP,
    DTH,
    DV,
    ERROR_SIZE,
    G_T,
    P_,
    Q_,
    V_,
    EkfNoise,
    skew,
)
from hsvs_drake.geometry.frames import wrap_angle

from oracles import quaternions as drake_q


def propagate_state_reference(x: np.ndarray, f_B: np.ndarray, w_B: np.ndarray, dt: float) -> np.ndarray:
    """`propagate_state` in numpy and Drake: with a = R(q)(f_B − b_a) + g and
    ω = ω_B − b_g held over dt, p' = p + v dt + ½ a dt², v' = v + a dt, q' = q ⊗ Exp(ω dt)."""
    out = np.array(x, dtype=float)
    a = drake_q.rotation(x[Q_]) @ (f_B - x[BA_]) + G_T
    out[P_] = x[P_] + x[V_] * dt + 0.5 * a * dt * dt
    out[V_] = x[V_] + a * dt
    out[Q_] = drake_q.times_exp(x[Q_], (w_B - x[BG_]) * dt)
    return out


def inject_reference(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """x ⊕ δx in numpy and Drake: positions, velocities and biases add, q ⊗ Exp(δθ)."""
    out = x.copy()
    out[P_] += dx[DP]
    out[V_] += dx[DV]
    out[Q_] = drake_q.times_exp(x[Q_], dx[DTH])
    out[BA_] += dx[DBA]
    out[BG_] += dx[DBG]
    return out


def _update(x, P, y, H, Rm, gate_sigma, learn_accel_bias=True) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """One gated Joseph-form update: S = H P Hᵀ + R, gate yᵀ S⁻¹ y <= gate² · dim(y),
    K = P Hᵀ S⁻¹, P' = (I − K H) P (I − K H)ᵀ + K R Kᵀ, x' = x ⊕ K y."""
    S = H @ P @ H.T + Rm
    d2 = float(y @ np.linalg.solve(S, y))
    if d2 > gate_sigma**2 * len(y):
        return x, P, d2, False
    K = np.linalg.solve(S, H @ P).T  # P Hᵀ S⁻¹ (S, P symmetric)
    if not learn_accel_bias:
        K[DBA, :] = 0.0  # a "consider" state: the Joseph form keeps P right for this gain
    I_KH = np.eye(ERROR_SIZE) - K @ H
    P = I_KH @ P @ I_KH.T + K @ Rm @ K.T
    return inject_reference(x, K @ y), 0.5 * (P + P.T), d2, True


def ekf_update_position(x, P, p_TB, noise: EkfNoise, learn_accel_bias: bool = True):
    """Fuse a position measurement of p_TB (H = [I 0 ...]); returns (x, P, d², accepted).
    The gate compares d² with gate_sigma² per measured dimension."""
    H = np.zeros((3, ERROR_SIZE))
    H[:, DP] = np.eye(3)
    return _update(x, P, p_TB - x[P_], H, np.eye(3) * noise.position**2, noise.gate_sigma, learn_accel_bias)


def yaw_jacobian(q: np.ndarray) -> np.ndarray:
    """∂yaw/∂δθ (body-frame attitude error) of yaw = atan2(R_10, R_00), a (3,) row."""
    R = drake_q.rotation(q)
    den = R[0, 0] ** 2 + R[1, 0] ** 2
    return np.array(
        [0.0, (R[1, 0] * R[0, 2] - R[0, 0] * R[1, 2]) / den, (R[0, 0] * R[1, 1] - R[1, 0] * R[0, 1]) / den]
    )


def ekf_update_yaw(x, P, yaw: float, noise: EkfNoise, learn_accel_bias: bool = True):
    """Fuse a measurement of the relative yaw of B in T (innovation wrapped into [-π, π));
    returns (x, P, d², accepted)."""
    H = np.zeros((1, ERROR_SIZE))
    H[0, DTH] = yaw_jacobian(x[Q_])
    y = np.array([wrap_angle(yaw - drake_q.yaw(x[Q_]))])
    return _update(x, P, y, H, np.array([[noise.yaw**2]]), noise.gate_sigma, learn_accel_bias)


def tilt_basis(up: np.ndarray) -> np.ndarray:
    """Two unit vectors orthogonal to `up` (and to each other), as the rows of a (2, 3)
    array: the directions in which a unit up vector can change."""
    a = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(up, a)
    e1 /= np.linalg.norm(e1)
    return np.array([e1, np.cross(up, e1)])


def ekf_update_tilt(x, P, up_B, noise: EkfNoise, learn_accel_bias: bool = True):
    """Fuse a measurement of T's up axis in B; returns (x, P, d², accepted).

    The predicted up vector is R(q)ᵀ e_z; with δθ on the right, R(q Exp δθ)ᵀ e_z ≈
    up + [up]× δθ. The residual is taken in the plane orthogonal to the predicted up, so
    the gate is that of a 2-D measurement."""
    up = drake_q.rotation(x[Q_])[2, :]
    E = tilt_basis(up)
    H = np.zeros((2, ERROR_SIZE))
    H[:, DTH] = E @ skew(up)
    y = E @ (np.asarray(up_B, dtype=float) - up)
    return _update(x, P, y, H, np.eye(2) * noise.tilt**2, noise.gate_sigma, learn_accel_bias)
