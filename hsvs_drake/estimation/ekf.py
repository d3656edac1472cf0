"""Error-state EKF in the servo frame T: the math, as plain numpy functions.

Nominal state x = [p_TB (3, m), v_TB (3, m/s), q_TB (4, w x y z), b_a (3, m/s²),
b_g (3, rad/s)]; error state δx = [δp, δv, δθ (body-frame), δb_a, δb_g] (15). T is
treated as inertial (its acceleration is a disturbance the loop rejects). The IMU gives
specific force f_B and body rate ω_B; noise is white with the densities of `ImuConfig`
plus bias random walks. Vision fuses position, yaw and (from PnP's rotation) tilt, in
one stacked update (`ekf_update_vision`; the one-part updates are its references).
Updates use the Joseph form and keep P symmetric. The per-tick paths are written in
floats with few numpy calls: at 15 states numpy's per-call cost, not its arithmetic,
is what the filter pays.

`DelayedEkf` adds PX4 EKF2's fused-horizon scheme: the filter runs `horizon` IMU
samples in the past, measurements (with their capture times) are fused when the delayed
filter reaches their time, and the current state is predicted forward through the
buffered IMU samples (state only). With a zero horizon it fuses as measurements arrive.
"""

from __future__ import annotations

import dataclasses as dc
import functools
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg.lapack import dposv as _dposv

from hsvs_drake.config import EkfConfig, ImuConfig
from hsvs_drake.geometry.frames import GRAVITY, rotation_floats, wrap_angle, yaw_of_quat
from hsvs_drake.geometry.frames import quat_multiply as quat_mul
from hsvs_drake.geometry.frames import quat_to_matrix as quat_R

P_, V_, Q_, BA_, BG_ = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13), slice(13, 16)
PV_ = slice(0, 6)  # position and velocity together (the NEES's 6 dof)
DP, DV, DTH, DBA, DBG = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
DPV = slice(0, 6)
NOMINAL_SIZE, ERROR_SIZE = 16, 15
G_T = np.array([0.0, 0.0, -GRAVITY])


def skew(w: np.ndarray) -> np.ndarray:
    """Skew-symmetric cross-product matrix [w]× of a 3-vector, so that skew(w) @ v = w × v.

    Parameters
    ----------
    w : (3,) array_like
        The vector (any unit; in the EKF a specific force in m/s² or a rate in rad/s).

    Returns
    -------
    (3, 3) ndarray
        [[0, -w_z, w_y], [w_z, 0, -w_x], [-w_y, w_x, 0]], in the units of w.
    """
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def quat_exp(theta: np.ndarray) -> np.ndarray:
    """Unit quaternion of the rotation vector theta (rad).

    Parameters
    ----------
    theta : (3,) ndarray
        Rotation vector (axis times angle), rad.

    Returns
    -------
    (4,) ndarray
        Quaternion [w, x, y, z] of the rotation; below 1e-12 rad the first-order
        [1, θ/2] (not renormalised).
    """
    a = float(np.linalg.norm(theta))
    if a < 1e-12:
        return np.array([1.0, 0.5 * theta[0], 0.5 * theta[1], 0.5 * theta[2]])
    s = math.sin(0.5 * a) / a
    return np.array([math.cos(0.5 * a), s * theta[0], s * theta[1], s * theta[2]])


@dataclass(frozen=True)
class EkfNoise:
    """Continuous-time noise densities (SI) and measurement sigmas."""

    accel: float  # m/s²/√Hz
    target_accel: float  # m/s²/√Hz, the target's acceleration unseen by the IMU
    gyro: float  # rad/s/√Hz
    accel_bias: float  # m/s³/√Hz
    gyro_bias: float  # rad/s²/√Hz
    position: float  # m
    yaw: float  # rad
    gate_sigma: float
    reset_after: int = 10  # consecutive gated position samples before a reset
    tilt: float = 0.0  # rad, per axis of the measured up vector; 0: tilt is not fused
    bias_learning_max_accel: float = 0.0  # m/s², own acceleration above which b_a is not learned; 0: always

    @staticmethod
    def from_config(imu: ImuConfig, ekf: EkfConfig) -> EkfNoise:
        return EkfNoise(
            imu.accel_noise_density,
            ekf.target_accel_noise,
            imu.gyro_noise_density,
            imu.accel_bias_random_walk,
            imu.gyro_bias_random_walk,
            ekf.position_noise_m,
            ekf.yaw_noise_rad,
            ekf.innovation_gate_sigma,
            ekf.reset_after_rejections,
            ekf.tilt_noise_rad,
            ekf.bias_learning_max_accel_mps2,
        )


def initial_covariance(ekf: EkfConfig) -> np.ndarray:
    """Diagonal initial error-state covariance from the configured initial sigmas.

    Parameters
    ----------
    ekf : EkfConfig
        Initial sigmas of position (m), velocity (m/s), attitude (rad), accelerometer bias
        (m/s²) and gyro bias (rad/s), the same on each axis.

    Returns
    -------
    (15, 15) ndarray
        diag(σ²) over [δp (m²), δv ((m/s)²), δθ (rad²), δb_a ((m/s²)²), δb_g ((rad/s)²)].
    """
    sig = np.concatenate(
        [
            np.full(3, ekf.initial_position_sigma_m),
            np.full(3, ekf.initial_velocity_sigma_mps),
            np.full(3, ekf.initial_attitude_sigma_rad),
            np.full(3, ekf.initial_accel_bias_sigma),
            np.full(3, ekf.initial_gyro_bias_sigma),
        ]
    )
    return np.diag(sig**2)


def propagate_state(x: np.ndarray, f_B: np.ndarray, w_B: np.ndarray, dt: float) -> np.ndarray:
    """Nominal state through one IMU sample (state only: the output predictor's step).

    Written in floats: it runs horizon + 1 times per IMU tick.

    Parameters
    ----------
    x : (16,) ndarray
        Nominal state [p_TB (m), v_TB (m/s), q_TB ([w, x, y, z]), b_a (m/s²), b_g (rad/s)].
    f_B : (3,) ndarray
        Specific force measured by the accelerometer, in B, m/s².
    w_B : (3,) ndarray
        Body rate measured by the gyro, in B, rad/s.
    dt : float
        Time step, s.

    Returns
    -------
    (16,) ndarray
        The propagated state (q_TB renormalised; the biases unchanged).
    """
    px, py, pz, vx, vy, vz, qw, qx, qy, qz, bax, bay, baz, bgx, bgy, bgz = x.tolist()
    fx, fy, fz = f_B[0] - bax, f_B[1] - bay, f_B[2] - baz
    # a = R(q) f + g
    ax = (1 - 2 * (qy * qy + qz * qz)) * fx + 2 * (qx * qy - qw * qz) * fy + 2 * (qx * qz + qw * qy) * fz
    ay = 2 * (qx * qy + qw * qz) * fx + (1 - 2 * (qx * qx + qz * qz)) * fy + 2 * (qy * qz - qw * qx) * fz
    az = (
        2 * (qx * qz - qw * qy) * fx
        + 2 * (qy * qz + qw * qx) * fy
        + (1 - 2 * (qx * qx + qy * qy)) * fz
        - GRAVITY
    )
    h = 0.5 * dt * dt
    nw, nx, ny, nz = _times_exp(qw, qx, qy, qz, (w_B[0] - bgx) * dt, (w_B[1] - bgy) * dt, (w_B[2] - bgz) * dt)
    return np.array(
        [
            px + vx * dt + h * ax,
            py + vy * dt + h * ay,
            pz + vz * dt + h * az,
            vx + ax * dt,
            vy + ay * dt,
            vz + az * dt,
            nw,
            nx,
            ny,
            nz,
            bax,
            bay,
            baz,
            bgx,
            bgy,
            bgz,
        ]
    )


def _times_exp(qw, qx, qy, qz, tx, ty, tz) -> tuple[float, float, float, float]:
    """q ⊗ exp(θ), renormalised, in floats: the attitude step of the propagation and of
    the error injection (θ a rotation vector, rad; `quat_exp`'s small-angle branch)."""
    angle = math.sqrt(tx * tx + ty * ty + tz * tz)
    if angle < 1e-12:
        ew, k = 1.0, 0.5
    else:
        ew, k = math.cos(0.5 * angle), math.sin(0.5 * angle) / angle
    ex, ey, ez = k * tx, k * ty, k * tz
    nw = qw * ew - qx * ex - qy * ey - qz * ez
    nx = qw * ex + qx * ew + qy * ez - qz * ey
    ny = qw * ey - qx * ez + qy * ew + qz * ex
    nz = qw * ez + qx * ey - qy * ex + qz * ew
    n = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    return nw / n, nx / n, ny / n, nz / n


def propagate_state_reference(x: np.ndarray, f_B: np.ndarray, w_B: np.ndarray, dt: float) -> np.ndarray:
    """`propagate_state` written plainly in numpy: the reference the float path is tested
    (tests/test_fast_paths.py) and benchmarked (benchmarks/fast_paths.py) against.

    Parameters and returns are those of `propagate_state`.
    """
    out = np.array(x, dtype=float)
    a = quat_R(x[Q_]) @ (f_B - x[BA_]) + G_T
    out[P_] = x[P_] + x[V_] * dt + 0.5 * a * dt * dt
    out[V_] = x[V_] + a * dt
    q = quat_mul(x[Q_], quat_exp((w_B - x[BG_]) * dt))
    out[Q_] = q / np.linalg.norm(q)
    return out


def _exp_rotation_floats(tx: float, ty: float, tz: float) -> tuple[float, ...]:
    """quat_to_matrix(quat_exp([tx, ty, tz])) as 9 floats (the same small-angle branch)."""
    a = math.sqrt(tx * tx + ty * ty + tz * tz)
    if a < 1e-12:
        return rotation_floats((1.0, 0.5 * tx, 0.5 * ty, 0.5 * tz))
    k = math.sin(0.5 * a) / a
    return rotation_floats((math.cos(0.5 * a), k * tx, k * ty, k * tz))


_I15 = np.eye(ERROR_SIZE)
_NOISE_DIAG = slice(3 * (ERROR_SIZE + 1), None, ERROR_SIZE + 1)  # flat diagonal from δv on


@functools.lru_cache(maxsize=64)
def _process_noise_density(noise: EkfNoise) -> np.ndarray:
    a = noise.accel**2 + noise.target_accel**2
    return np.repeat([a, noise.gyro**2, noise.accel_bias**2, noise.gyro_bias**2], 3)


def ekf_predict(
    x: np.ndarray, P: np.ndarray, f_B: np.ndarray, w_B: np.ndarray, dt: float, noise: EkfNoise
) -> tuple[np.ndarray, np.ndarray]:
    """Propagate nominal state and error covariance through one IMU sample.

    F is filled element by element into a copy of the identity (a few numpy calls,
    where the block-by-block `ekf_predict_reference` takes some thirty): numpy's per-call
    cost, not its arithmetic, is what a 15-state filter at the IMU rate pays for.

    Parameters
    ----------
    x : (16,) ndarray
        Nominal state [p_TB (m), v_TB (m/s), q_TB ([w, x, y, z]), b_a (m/s²), b_g (rad/s)].
    P : (15, 15) ndarray
        Error-state covariance, over [δp (m), δv (m/s), δθ (rad), δb_a (m/s²), δb_g (rad/s)].
    f_B : (3,) ndarray
        Specific force measured by the accelerometer, in B, m/s².
    w_B : (3,) ndarray
        Body rate measured by the gyro, in B, rad/s.
    dt : float
        Time step, s.
    noise : EkfNoise
        Continuous-time noise densities (process noise added over dt).

    Returns
    -------
    x : (16,) ndarray
        The propagated nominal state.
    P : (15, 15) ndarray
        The propagated covariance (a new, symmetric array).
    """
    xs = x.tolist()
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_floats(xs[6:10])
    fx, fy, fz = float(f_B[0]) - xs[10], float(f_B[1]) - xs[11], float(f_B[2]) - xs[12]
    wx, wy, wz = float(w_B[0]) - xs[13], float(w_B[1]) - xs[14], float(w_B[2]) - xs[15]
    F = _I15.copy()
    Ff = F.reshape(-1)  # a view: single-element writes beat block writes from lists
    Ff[3:36:16] = dt  # δṗ = δv
    Ff[102:135:16] = -dt  # δθ̇ = -δb_g
    # Rows δv (3..5): -(R [f]×) dt over δθ (cols 6..8), then -R dt over δb_a (9..11).
    Ff[51] = -dt * (r01 * fz - r02 * fy)
    Ff[52] = -dt * (r02 * fx - r00 * fz)
    Ff[53] = -dt * (r00 * fy - r01 * fx)
    Ff[54], Ff[55], Ff[56] = -dt * r00, -dt * r01, -dt * r02
    Ff[66] = -dt * (r11 * fz - r12 * fy)
    Ff[67] = -dt * (r12 * fx - r10 * fz)
    Ff[68] = -dt * (r10 * fy - r11 * fx)
    Ff[69], Ff[70], Ff[71] = -dt * r10, -dt * r11, -dt * r12
    Ff[81] = -dt * (r21 * fz - r22 * fy)
    Ff[82] = -dt * (r22 * fx - r20 * fz)
    Ff[83] = -dt * (r20 * fy - r21 * fx)
    Ff[84], Ff[85], Ff[86] = -dt * r20, -dt * r21, -dt * r22
    # δθ rows: R(exp(-ω dt)) over δθ.
    Ff[96], Ff[97], Ff[98], Ff[111], Ff[112], Ff[113], Ff[126], Ff[127], Ff[128] = _exp_rotation_floats(
        -wx * dt, -wy * dt, -wz * dt
    )
    P = F @ P @ F.T
    P.reshape(-1)[_NOISE_DIAG] += _process_noise_density(noise) * dt
    P += P.T
    P *= 0.5
    return propagate_state(x, f_B, w_B, dt), P


def ekf_predict_reference(
    x: np.ndarray, P: np.ndarray, f_B: np.ndarray, w_B: np.ndarray, dt: float, noise: EkfNoise
) -> tuple[np.ndarray, np.ndarray]:
    """`ekf_predict` written plainly in numpy (F built block by block): the reference the
    fast path is tested against (tests/test_fast_paths.py) and benchmarked against
    (benchmarks/fast_paths.py).

    Parameters and returns are those of `ekf_predict`.
    """
    R = quat_R(x[Q_])
    f = f_B - x[BA_]
    w = w_B - x[BG_]
    F = np.eye(ERROR_SIZE)
    F[DP, DV] = np.eye(3) * dt
    F[DV, DTH] = -(R @ skew(f)) * dt
    F[DV, DBA] = -R * dt
    F[DTH, DTH] = quat_R(quat_exp(-w * dt))
    F[DTH, DBG] = -np.eye(3) * dt
    P = F @ P @ F.T
    d = np.einsum("ii->i", P)  # a view of the diagonal
    d[DV] += (noise.accel**2 + noise.target_accel**2) * dt
    d[DTH] += noise.gyro**2 * dt
    d[DBA] += noise.accel_bias**2 * dt
    d[DBG] += noise.gyro_bias**2 * dt
    P += P.T
    P *= 0.5
    return propagate_state(x, f_B, w_B, dt), P


def inject(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """The nominal state corrected by an error state (δθ applied on the right, in B).

    Parameters
    ----------
    x : (16,) ndarray
        Nominal state [p_TB (m), v_TB (m/s), q_TB ([w, x, y, z]), b_a (m/s²), b_g (rad/s)].
    dx : (15,) ndarray
        Error state [δp (m), δv (m/s), δθ (rad, body frame), δb_a (m/s²), δb_g (rad/s)].

    Returns
    -------
    (16,) ndarray
        The corrected state, a new array (q_TB renormalised).
    """
    out = x.copy()
    out[P_] += dx[DP]
    out[V_] += dx[DV]
    q = quat_mul(x[Q_], quat_exp(dx[DTH]))
    out[Q_] = q / np.linalg.norm(q)
    out[BA_] += dx[DBA]
    out[BG_] += dx[DBG]
    return out


def _update(x, P, y, H, Rm, gate_sigma, learn_accel_bias=True) -> tuple[np.ndarray, np.ndarray, float, bool]:
    S = H @ P @ H.T + Rm
    d2 = float(y @ np.linalg.solve(S, y))
    if d2 > gate_sigma**2 * len(y):
        return x, P, d2, False
    K = np.linalg.solve(S, H @ P).T  # P Hᵀ S⁻¹ (S, P symmetric)
    if not learn_accel_bias:
        K[DBA, :] = 0.0  # a "consider" state: the Joseph form keeps P right for this gain
    I_KH = np.eye(ERROR_SIZE) - K @ H
    P = I_KH @ P @ I_KH.T + K @ Rm @ K.T
    return inject(x, K @ y), 0.5 * (P + P.T), d2, True


def ekf_update_position(
    x: np.ndarray, P: np.ndarray, p_TB: np.ndarray, noise: EkfNoise, learn_accel_bias: bool = True
) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """Fuse a position measurement of p_TB; returns (x, P, Mahalanobis d², accepted).

    The gate compares d² with gate_sigma² per measured dimension, so 5 σ means a 3-D
    innovation as unlikely as a 5 σ scalar one on every axis.

    Parameters
    ----------
    x : (16,) ndarray
        Nominal state [p_TB (m), v_TB (m/s), q_TB ([w, x, y, z]), b_a (m/s²), b_g (rad/s)].
    P : (15, 15) ndarray
        Error-state covariance, over [δp (m), δv (m/s), δθ (rad), δb_a (m/s²), δb_g (rad/s)].
    p_TB : (3,) ndarray
        Measured position of the UAV in T, m.
    noise : EkfNoise
        Measurement sigma `position` (m, per axis) and the gate `gate_sigma`.

    Returns
    -------
    x : (16,) ndarray
        The updated nominal state (the input itself if the measurement is gated out).
    P : (15, 15) ndarray
        The updated covariance (the input itself if gated out).
    d2 : float
        Mahalanobis distance squared of the innovation, dimensionless.
    accepted : bool
        Whether the measurement passed the gate and was fused.
    """
    H = np.zeros((3, ERROR_SIZE))
    H[:, DP] = np.eye(3)
    return _update(x, P, p_TB - x[P_], H, np.eye(3) * noise.position**2, noise.gate_sigma, learn_accel_bias)


def yaw_jacobian(q: np.ndarray) -> np.ndarray:
    """∂yaw/∂δθ (body-frame attitude error), a (3,) row.

    Parameters
    ----------
    q : (4,) ndarray
        Attitude q_TB [w, x, y, z] at which to linearise.

    Returns
    -------
    (3,) ndarray
        ∂yaw/∂δθ, rad/rad: the row of H over the error state's δθ block (its x entry is 0).
    """
    R = quat_R(q)
    den = R[0, 0] ** 2 + R[1, 0] ** 2
    return np.array(
        [0.0, (R[1, 0] * R[0, 2] - R[0, 0] * R[1, 2]) / den, (R[0, 0] * R[1, 1] - R[1, 0] * R[0, 1]) / den]
    )


def ekf_update_yaw(
    x: np.ndarray, P: np.ndarray, yaw: float, noise: EkfNoise, learn_accel_bias: bool = True
) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """Fuse a measurement of the relative yaw of B in T; returns (x, P, Mahalanobis d², accepted).

    The innovation is wrapped into [-π, π); the gate is that of `ekf_update_position`,
    for one dimension.

    Parameters
    ----------
    x : (16,) ndarray
        Nominal state [p_TB (m), v_TB (m/s), q_TB ([w, x, y, z]), b_a (m/s²), b_g (rad/s)].
    P : (15, 15) ndarray
        Error-state covariance, over [δp (m), δv (m/s), δθ (rad), δb_a (m/s²), δb_g (rad/s)].
    yaw : float
        Measured relative yaw of B in T, rad.
    noise : EkfNoise
        Measurement sigma `yaw` (rad) and the gate `gate_sigma`.

    Returns
    -------
    x : (16,) ndarray
        The updated nominal state (the input itself if the measurement is gated out).
    P : (15, 15) ndarray
        The updated covariance (the input itself if gated out).
    d2 : float
        Mahalanobis distance squared of the innovation, dimensionless.
    accepted : bool
        Whether the measurement passed the gate and was fused.
    """
    H = np.zeros((1, ERROR_SIZE))
    H[0, DTH] = yaw_jacobian(x[Q_])
    y = np.array([wrap_angle(yaw - yaw_of_quat(x[Q_]))])
    return _update(x, P, y, H, np.array([[noise.yaw**2]]), noise.gate_sigma, learn_accel_bias)


def tilt_basis(up: np.ndarray) -> np.ndarray:
    """Two unit vectors orthogonal to `up` (and to each other), as the rows of a (2, 3)
    array: the directions in which a unit up vector can change."""
    a = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(up, a)
    e1 /= np.linalg.norm(e1)
    return np.array([e1, np.cross(up, e1)])


def ekf_update_tilt(
    x: np.ndarray, P: np.ndarray, up_B: np.ndarray, noise: EkfNoise, learn_accel_bias: bool = True
) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """Fuse a measurement of T's up axis in B (the tilt of B, from PnP's rotation);
    returns (x, P, Mahalanobis d², accepted).

    The predicted up vector is R(q)ᵀ e_z; with δθ on the right, R(q Exp δθ)ᵀ e_z ≈
    up + [up]× δθ. The residual is taken in the plane orthogonal to the predicted up (a
    unit vector has two degrees of freedom), so the gate is that of a 2-D measurement.

    Parameters
    ----------
    x : (16,) ndarray
        Nominal state [p_TB (m), v_TB (m/s), q_TB ([w, x, y, z]), b_a (m/s²), b_g (rad/s)].
    P : (15, 15) ndarray
        Error-state covariance, over [δp (m), δv (m/s), δθ (rad), δb_a (m/s²), δb_g (rad/s)].
    up_B : (3,) ndarray
        Measured z axis of T expressed in B (unit vector).
    noise : EkfNoise
        Measurement sigma `tilt` (rad per axis) and the gate `gate_sigma`.

    Returns
    -------
    x : (16,) ndarray
        The updated nominal state (the input itself if the measurement is gated out).
    P : (15, 15) ndarray
        The updated covariance (the input itself if gated out).
    d2 : float
        Mahalanobis distance squared of the innovation, dimensionless.
    accepted : bool
        Whether the measurement passed the gate and was fused.
    """
    up = quat_R(x[Q_])[2, :]
    E = tilt_basis(up)
    H = np.zeros((2, ERROR_SIZE))
    H[:, DTH] = E @ skew(up)
    y = E @ (np.asarray(up_B, dtype=float) - up)
    return _update(x, P, y, H, np.eye(2) * noise.tilt**2, noise.gate_sigma, learn_accel_bias)


def inject_fast(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """`inject` with the quaternion product in floats (the per-fusion path); the same
    parameters and result."""
    out = x.copy()
    out[0:6] += dx[0:6]
    out[10:16] += dx[9:15]
    out[6:10] = _times_exp(*x[6:10].tolist(), *dx[6:9].tolist())
    return out


def ekf_update_vision(
    x: np.ndarray,
    P: np.ndarray,
    p_TB: np.ndarray | None,
    yaw: float,
    up_B: np.ndarray | None,
    noise: EkfNoise,
    learn_accel_bias: bool = True,
) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """Fuse one vision sample — position, yaw and (with `noise.tilt` > 0 and `up_B`) tilt —
    in a single update; returns (x, P, position d², position accepted).

    The same measurement models, sigmas and gates as `ekf_update_position`,
    `ekf_update_yaw` and `ekf_update_tilt`, stacked: each part is gated on its own block of
    the joint innovation covariance (for the position, exactly the sequential gate; for
    yaw and tilt the prior's block, where the sequence used the covariance after the
    position update), and the accepted parts are fused together with one gain and one
    Joseph update. With independent measurement noise a stacked update is the sequential
    one; the only difference is that yaw and tilt are linearised at the prior attitude,
    not at the one the position update corrected (second order: tests/test_ekf.py).

    Parameters
    ----------
    x : (16,) ndarray
        Nominal state [p_TB (m), v_TB (m/s), q_TB ([w, x, y, z]), b_a (m/s²), b_g (rad/s)].
    P : (15, 15) ndarray
        Error-state covariance, over [δp (m), δv (m/s), δθ (rad), δb_a (m/s²), δb_g (rad/s)].
    p_TB : (3,) ndarray or None
        Measured position of the UAV in T, m (None: position not fused, d² is 0).
    yaw : float
        Measured relative yaw of B in T, rad.
    up_B : (3,) ndarray or None
        Measured z axis of T in B (unit vector), or None.
    noise : EkfNoise
        Sigmas `position` (m), `yaw` (rad), `tilt` (rad) and the gate `gate_sigma`.
    learn_accel_bias : bool
        False: the gain's accelerometer-bias rows are zeroed (a "consider" state).

    Returns
    -------
    x : (16,) ndarray
        The updated nominal state (the input itself if every part is gated out).
    P : (15, 15) ndarray
        The updated covariance (the input itself if every part is gated out).
    d2 : float
        Mahalanobis distance squared of the position innovation, dimensionless.
    accepted : bool
        Whether the position passed the gate and was fused.
    """
    xs = x.tolist()
    gate = noise.gate_sigma**2
    # The gates, in floats on the covariance's blocks (numpy's per-call cost would be
    # most of the update otherwise).
    d2, use_position = 0.0, False
    if p_TB is not None:
        yp = [float(p_TB[0]) - xs[0], float(p_TB[1]) - xs[1], float(p_TB[2]) - xs[2]]
        (a00, a01, a02), (_, a11, a12), (_, _, a22) = P[0:3, 0:3].tolist()
        r = noise.position**2
        try:
            d2 = _mahalanobis3(a00 + r, a01, a02, a11 + r, a12, a22 + r, *yp)
        except (ValueError, ZeroDivisionError):  # not positive definite: let numpy say so
            d2 = float(np.array(yp) @ np.linalg.solve(P[0:3, 0:3] + r * np.eye(3), yp))
        use_position = d2 <= gate * 3
    rows, ys, var = _attitude_rows(rotation_floats(xs[6:10]), P, yaw, up_B, noise)
    if not (use_position or rows):
        return x, P, d2, False
    if use_position:
        ys = yp + ys
        var = [noise.position**2] * 3 + var
    x, P = _fuse_stacked(x, P, use_position, rows, ys, var, learn_accel_bias)
    return x, P, d2, use_position


def _attitude_rows(R: tuple, P: np.ndarray, yaw: float, up_B, noise: EkfNoise) -> tuple[list, list, list]:
    """The accepted attitude parts of a vision sample, gated on their own blocks: rows of
    H over δθ (3 floats each), innovations and variances — yaw, then the two tilt
    directions (`ekf_update_yaw`, `ekf_update_tilt`), all in floats."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    gate = noise.gate_sigma**2
    (t00, t01, t02), (_, t11, t12), (_, _, t22) = P[6:9, 6:9].tolist()

    def quad(h, g):  # h P_θθ gᵀ
        return (
            h[0] * (t00 * g[0] + t01 * g[1] + t02 * g[2])
            + h[1] * (t01 * g[0] + t11 * g[1] + t12 * g[2])
            + h[2] * (t02 * g[0] + t12 * g[1] + t22 * g[2])
        )

    den = r00 * r00 + r10 * r10
    h_yaw = (0.0, (r10 * r02 - r00 * r12) / den, (r00 * r11 - r10 * r01) / den)
    y_yaw = wrap_angle(yaw - math.atan2(r10, r00))
    rows, ys, var = [], [], []
    if y_yaw * y_yaw <= gate * (quad(h_yaw, h_yaw) + noise.yaw**2):
        rows.append(h_yaw)
        ys.append(y_yaw)
        var.append(noise.yaw**2)
    if noise.tilt > 0.0 and up_B is not None:
        ux, uy, uz = r20, r21, r22  # T's z in B, predicted
        ax, ay, az = (1.0, 0.0, 0.0) if abs(ux) < 0.9 else (0.0, 1.0, 0.0)
        e1 = (uy * az - uz * ay, uz * ax - ux * az, ux * ay - uy * ax)
        n1 = math.sqrt(e1[0] ** 2 + e1[1] ** 2 + e1[2] ** 2)
        e1 = (e1[0] / n1, e1[1] / n1, e1[2] / n1)
        e2 = (uy * e1[2] - uz * e1[1], uz * e1[0] - ux * e1[2], ux * e1[1] - uy * e1[0])
        mx, my, mz = float(up_B[0]) - ux, float(up_B[1]) - uy, float(up_B[2]) - uz
        # Residual e · (up_B - up), row e [up]×.
        y1, y2 = e1[0] * mx + e1[1] * my + e1[2] * mz, e2[0] * mx + e2[1] * my + e2[2] * mz
        h1 = (e1[1] * uz - e1[2] * uy, e1[2] * ux - e1[0] * uz, e1[0] * uy - e1[1] * ux)
        h2 = (e2[1] * uz - e2[2] * uy, e2[2] * ux - e2[0] * uz, e2[0] * uy - e2[1] * ux)
        v = noise.tilt**2
        s11, s12, s22 = quad(h1, h1) + v, quad(h1, h2), quad(h2, h2) + v
        if (s22 * y1 * y1 - 2 * s12 * y1 * y2 + s11 * y2 * y2) / (s11 * s22 - s12 * s12) <= 2 * gate:
            rows += [h1, h2]
            ys += [y1, y2]
            var += [v, v]
    return rows, ys, var


def _fuse_stacked(
    x: np.ndarray, P: np.ndarray, use_position: bool, rows: list, ys: list, var: list, learn_accel_bias: bool
) -> tuple[np.ndarray, np.ndarray]:
    """One Joseph update with the stacked parts: position first (H = [I 0 ...]) if used,
    then the attitude rows over δθ; `ys` and `var` follow the same order."""
    m, off = len(ys), 3 if use_position else 0
    H = np.zeros((m, ERROR_SIZE))
    Hf = H.reshape(-1)
    if use_position:
        Hf[0:33:16] = 1.0
    for i, h in enumerate(rows):
        k = (off + i) * ERROR_SIZE + 6
        Hf[k], Hf[k + 1], Hf[k + 2] = h
    PHt = P @ H.T
    S = H @ PHt
    S.reshape(-1)[:: m + 1] += var
    _, Kt, info = _dposv(S, PHt.T)  # Sᵀ⁻¹ H P = Kᵀ, by Cholesky (S is symmetric positive definite)
    K = Kt.T if info == 0 else np.linalg.solve(S, PHt.T).T
    if not learn_accel_bias:
        K[DBA, :] = 0.0  # a "consider" state: the Joseph form keeps P right for this gain
    I_KH = _I15 - K @ H
    P = I_KH @ P @ I_KH.T + (K * var) @ K.T
    P += P.T
    P *= 0.5
    return inject_fast(x, K @ np.array(ys)), P


def _mahalanobis3(a00, a01, a02, a11, a12, a22, y0, y1, y2) -> float:
    """yᵀ A⁻¹ y for a symmetric positive definite 3×3 A, by Cholesky in floats."""
    l00 = math.sqrt(a00)
    l10, l20 = a01 / l00, a02 / l00
    l11 = math.sqrt(a11 - l10 * l10)
    l21 = (a12 - l20 * l10) / l11
    l22 = math.sqrt(a22 - l20 * l20 - l21 * l21)
    z0 = y0 / l00
    z1 = (y1 - l10 * z0) / l11
    z2 = (y2 - l20 * z0 - l21 * z1) / l22
    return z0 * z0 + z1 * z1 + z2 * z2


@dataclass
class VisionSample:
    """One vision measurement for the EKF: UAV position in T, yaw, when it was captured,
    and T's up axis seen in B (None: no tilt measured)."""

    time: float  # s, capture time
    p_TB: np.ndarray | None  # m (None: no position, only yaw and tilt)
    yaw: float  # rad
    up_B: np.ndarray | None = None  # unit vector


def structured_copy(obj):
    """A copy of a dataclass instance deep enough for the EKF's state: arrays are copied,
    lists and deques are copied one level (their items, IMU tuples and `VisionSample`s,
    are never mutated, so they are shared), nested dataclasses recurse, and the rest
    (numbers, the frozen noise model) is shared. Generic: a new field needs no code here.

    Parameters
    ----------
    obj : dataclass instance
        The object to copy (e.g. a `DelayedEkf`).

    Returns
    -------
    same type as obj
        The copy; mutating its arrays, lists, deques, dicts or nested mutable dataclasses
        leaves `obj` unchanged.
    """
    # Drake copies the EKF's abstract state twice per IMU tick: written on __dict__, not
    # through copy.copy and dataclasses.fields, it costs a third as much.
    clone = object.__new__(type(obj))
    items = clone.__dict__
    for name, value in obj.__dict__.items():
        kind = type(value)
        if kind in _SHARED:
            pass
        elif kind is np.ndarray or kind in _COPIED:
            value = value.copy()
        elif dc.is_dataclass(value) and not kind.__dataclass_params__.frozen:
            value = structured_copy(value)
        items[name] = value
    return clone


_SHARED = frozenset({float, int, bool, type(None), str, EkfNoise})
_COPIED = frozenset({list, deque, dict})


@dataclass
class DelayedEkf:
    """The EKF on a delayed time horizon with an IMU buffer and a measurement queue."""

    x: np.ndarray  # nominal state at the delayed time
    P: np.ndarray
    noise: EkfNoise
    horizon: int  # IMU samples the filter runs behind
    time: float = 0.0  # s, delayed time
    imu: deque = field(default_factory=deque)  # (t, f_B, w_B) not yet used by the filter
    pending: list = field(default_factory=list)  # VisionSample, by capture time
    accepted: int = 0
    rejected: int = 0
    resets: int = 0
    rejected_in_a_row: int = 0
    last_d2: float = 0.0
    accel: float = 0.0  # m/s², the vehicle's own acceleration at the delayed time
    # The current state (None: to be predicted afresh). Kept by push_imu and cleared by
    # every fusion; whoever changes x, P or imu from outside must set it to None.
    out: np.ndarray | None = None

    def push_imu(self, t: float, f_B: np.ndarray, w_B: np.ndarray, dt: float) -> None:
        """A new IMU sample at time t (it covers the interval ending at t): advance the
        delayed filter once it has `horizon` newer samples buffered. A measurement
        captured inside an interval is fused at its capture time: the step is split
        there (the IMU sample holds over the interval), so nothing is fused early or late.
        """
        self.imu.append((t, f_B, w_B))
        while len(self.imu) > self.horizon:
            t_k, f_k, w_k = self.imu.popleft()
            start = t_k - dt
            if self.horizon > 0:
                while self.pending and self.pending[0].time <= t_k + 1e-9:
                    s = self.pending.pop(0)
                    # Older than the horizon: fused late (at the interval's start).
                    split = min(max(s.time - start, 0.0), dt)
                    if split > 1e-9:
                        self.x, self.P = ekf_predict(self.x, self.P, f_k, w_k, split, self.noise)
                        start += split
                    self._fuse(s)
            if t_k - start > 1e-9:
                self.x, self.P = ekf_predict(self.x, self.P, f_k, w_k, t_k - start, self.noise)
            r = rotation_floats(self.x[Q_])
            bx, by, bz = self.x[BA_].tolist()
            fx, fy, fz = float(f_k[0]) - bx, float(f_k[1]) - by, float(f_k[2]) - bz
            self.accel = math.sqrt(
                (r[0] * fx + r[1] * fy + r[2] * fz) ** 2
                + (r[3] * fx + r[4] * fy + r[5] * fz) ** 2
                + (r[6] * fx + r[7] * fy + r[8] * fz - GRAVITY) ** 2
            )
            self.time = t_k
        # Without a fusion the delayed filter moved by the same state-only steps as the
        # output predictor: the current state is the last one taken one sample further.
        if self.out is not None:
            self.out = propagate_state(self.out, f_B, w_B, dt)

    def push_vision(self, sample: VisionSample) -> None:
        if self.horizon == 0:
            self._fuse(sample)  # as if it had been captured now
            return
        self.pending.append(sample)
        self.pending.sort(key=lambda s: s.time)

    def _fuse(self, s: VisionSample) -> None:
        # While the vehicle accelerates (in tracking, with a target whose acceleration the
        # filter cannot see) the accelerometer bias is not learned (PX4 EKF2_ABL_ACCLIM).
        limit = self.noise.bias_learning_max_accel
        learn = limit <= 0.0 or self.accel <= limit
        self.x, self.P, d2, ok = ekf_update_vision(self.x, self.P, s.p_TB, s.yaw, s.up_B, self.noise, learn)
        if s.p_TB is not None:  # the position's gate counts (and resets) only when one was measured
            self.last_d2 = d2
            self.accepted += ok
            self.rejected += not ok
            self.rejected_in_a_row = 0 if ok else self.rejected_in_a_row + 1
            if self.rejected_in_a_row >= self.noise.reset_after:
                self._reset_to(s)
        self.out = None  # the current state is predicted afresh from the corrected one

    def _reset_to(self, s: VisionSample) -> None:
        """Vision keeps disagreeing: trust it (PX4 EKF2 resets to external vision too).
        Position jumps to the measurement; position and velocity uncertainty reopen."""
        self.x[P_] = s.p_TB
        self.P[DP, :] = 0.0
        self.P[:, DP] = 0.0
        self.P[DV, :] = 0.0
        self.P[:, DV] = 0.0
        self.P[DP, DP] = np.eye(3) * self.noise.position**2
        self.P[DV, DV] = np.eye(3) * 0.25  # (0.5 m/s)²
        self.resets += 1
        self.rejected_in_a_row = 0

    def current(self, dt: float) -> np.ndarray:
        """The state now: the delayed state predicted through the buffered IMU samples
        (kept up to date one sample per `push_imu`, predicted afresh after a fusion)."""
        if self.out is None:
            x = self.x
            for _, f_k, w_k in self.imu:
                x = propagate_state(x, f_k, w_k, dt)
            self.out = x
        return self.out


def nees(error: np.ndarray, P: np.ndarray) -> float:
    """Normalised estimation error squared eᵀ P⁻¹ e.

    Parameters
    ----------
    error : (n,) ndarray
        Estimation error e (truth minus estimate; in the consistency study, n = 6:
        position in m and velocity in m/s).
    P : (n, n) ndarray
        The covariance the filter reports for that error, in the units of e squared.

    Returns
    -------
    float
        eᵀ P⁻¹ e, dimensionless.
    """
    return float(error @ np.linalg.solve(P, error))
