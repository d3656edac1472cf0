"""Error-state EKF in the servo frame T: the math, as plain functions.

Nominal state x = [p_TB (3, m), v_TB (3, m/s), q_TB (4, w x y z), b_a (3, m/s²),
b_g (3, rad/s)]; error state δx = [δp, δv, δθ (body-frame), δb_a, δb_g] (15). T is
treated as inertial (its acceleration is a disturbance the loop rejects). The IMU gives
specific force f_B and body rate ω_B; noise is white with the densities of `ImuConfig`
plus bias random walks. Vision fuses position, yaw and (from PnP's rotation) tilt, in
one stacked update (`ekf_update_vision`; the one-part updates it is checked against are
in tests/oracles/ekf.py). Updates use the Joseph form and keep P symmetric. The state
propagation and the vision update's gates are in floats (they run several times per IMU
tick); the covariance prediction is plain numpy. `delayed` runs this filter in the past.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dposv as _dposv

from hsvs_drake.config import EkfConfig, ImuConfig
from hsvs_drake.geometry.frames import (
    GRAVITY,
    quat_exp,
    quat_times_exp_floats,
    quat_to_matrix,
    rotation_floats,
    wrap_angle,
)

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


def acceleration_T(q_TB, f_B, b_a) -> tuple[float, float, float]:
    """Acceleration of B in T from the accelerometer: a_T = R(q_TB) (f_B − b_a) + g.

    Parameters
    ----------
    q_TB : sequence of 4 floats
        Attitude of B in T, [w, x, y, z], unit (the filter keeps it normalised).
    f_B : sequence of 3 floats
        Specific force measured by the accelerometer, in B, m/s².
    b_a : sequence of 3 floats
        Accelerometer bias, in B, m/s².

    Returns
    -------
    tuple of 3 floats
        a_T, m/s², in T's axes (g = [0, 0, -GRAVITY]: T is z-up).
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_floats(q_TB, normalise=False)
    fx, fy, fz = float(f_B[0]) - b_a[0], float(f_B[1]) - b_a[1], float(f_B[2]) - b_a[2]
    return (
        r00 * fx + r01 * fy + r02 * fz,
        r10 * fx + r11 * fy + r12 * fz,
        r20 * fx + r21 * fy + r22 * fz - GRAVITY,
    )


def propagate_state(x: np.ndarray, f_B: np.ndarray, w_B: np.ndarray, dt: float) -> np.ndarray:
    """Nominal state through one IMU sample (state only: the output predictor's step).

    With a = R(q)(f_B − b_a) + g and ω = ω_B − b_g held over the step:
    p' = p + v dt + ½ a dt², v' = v + a dt, q' = q ⊗ Exp(ω dt) (renormalised); the
    biases are unchanged. In floats: it runs horizon + 1 times per IMU tick.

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
        The propagated state.
    """
    px, py, pz, vx, vy, vz, *q, bax, bay, baz, bgx, bgy, bgz = x.tolist()
    ax, ay, az = acceleration_T(q, f_B, (bax, bay, baz))
    h = 0.5 * dt * dt
    q = quat_times_exp_floats(q, (w_B[0] - bgx) * dt, (w_B[1] - bgy) * dt, (w_B[2] - bgz) * dt)
    return np.array(
        [px + vx * dt + h * ax, py + vy * dt + h * ay, pz + vz * dt + h * az]
        + [vx + ax * dt, vy + ay * dt, vz + az * dt]
        + [*q, bax, bay, baz, bgx, bgy, bgz]
    )


@functools.lru_cache(maxsize=64)
def _process_noise(noise: EkfNoise) -> np.ndarray:
    """diag(G Q Gᵀ) per second: 0 on δp, then the densities² of the accelerometer (plus
    the target's unseen acceleration), gyro and bias walks (G_δv = -R, R σ² I Rᵀ = σ² I)."""
    a = noise.accel**2 + noise.target_accel**2
    return np.repeat([0.0, a, noise.gyro**2, noise.accel_bias**2, noise.gyro_bias**2], 3)


def transition_matrix(x: np.ndarray, f_B: np.ndarray, w_B: np.ndarray, dt: float) -> np.ndarray:
    """The error-state transition F of one IMU sample, to first order in dt.

    Parameters
    ----------
    x, f_B, w_B, dt
        Nominal state, specific force, body rate and time step, as in `propagate_state`.

    Returns
    -------
    (15, 15) ndarray
        F = ∂δx'/∂δx over [δp, δv, δθ, δb_a, δb_g], in the units each block pairs.
    """
    R = quat_to_matrix(x[Q_])
    f = f_B - x[BA_]
    w = w_B - x[BG_]
    #   δp' = δp + δv dt
    #   δv' = δv − R [f]× δθ dt − R δb_a dt
    #   δθ' = R(Exp(−ω dt)) δθ − δb_g dt        (δθ in B)
    #   δb_a' = δb_a, δb_g' = δb_g
    F = np.eye(ERROR_SIZE)
    F[DP, DV] = np.eye(3) * dt
    F[DV, DTH] = -(R @ skew(f)) * dt
    F[DV, DBA] = -R * dt
    F[DTH, DTH] = quat_to_matrix(quat_exp(-w * dt))
    F[DTH, DBG] = -np.eye(3) * dt
    return F


def ekf_predict(
    x: np.ndarray, P: np.ndarray, f_B: np.ndarray, w_B: np.ndarray, dt: float, noise: EkfNoise
) -> tuple[np.ndarray, np.ndarray]:
    """Propagate nominal state and error covariance through one IMU sample.

    Parameters
    ----------
    x, f_B, w_B, dt
        Nominal state, specific force, body rate and time step, as in `propagate_state`.
    P : (15, 15) ndarray
        Error-state covariance, over [δp (m), δv (m/s), δθ (rad), δb_a (m/s²), δb_g (rad/s)].
    noise : EkfNoise
        Continuous-time noise densities (process noise added over dt).

    Returns
    -------
    x : (16,) ndarray
        The propagated nominal state (`propagate_state`).
    P : (15, 15) ndarray
        The propagated covariance (a new, symmetric array).
    """
    F = transition_matrix(x, f_B, w_B, dt)
    # P' = F P Fᵀ + G Q Gᵀ dt, kept symmetric.
    P = F @ P @ F.T + np.diag(_process_noise(noise) * dt)
    return propagate_state(x, f_B, w_B, dt), 0.5 * (P + P.T)


def inject(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """The nominal state corrected by an error state, x ⊕ δx: p + δp, v + δv,
    q ⊗ Exp(δθ) (δθ applied on the right, in B; renormalised), b_a + δb_a, b_g + δb_g.

    Parameters
    ----------
    x : (16,) ndarray
        Nominal state [p_TB (m), v_TB (m/s), q_TB ([w, x, y, z]), b_a (m/s²), b_g (rad/s)].
    dx : (15,) ndarray
        Error state [δp (m), δv (m/s), δθ (rad, body frame), δb_a (m/s²), δb_g (rad/s)].

    Returns
    -------
    (16,) ndarray
        The corrected state, a new array.
    """
    out = x.copy()
    out[PV_] += dx[DPV]
    out[Q_] = quat_times_exp_floats(x[Q_].tolist(), *dx[DTH].tolist())
    out[BA_] += dx[DBA]
    out[BG_] += dx[DBG]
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

    The same measurement models, sigmas and gates as the one-part updates (position, yaw,
    tilt: tests/oracles/ekf.py), stacked: each part is gated on its own block of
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
    directions (the oracles' `ekf_update_yaw`, `ekf_update_tilt`), all in floats."""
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
    I_KH = np.eye(ERROR_SIZE) - K @ H
    P = I_KH @ P @ I_KH.T + (K * var) @ K.T
    P += P.T
    P *= 0.5
    return inject(x, K @ np.array(ys)), P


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
