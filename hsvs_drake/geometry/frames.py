"""Frames and rotation helpers: the target frames O and T, quaternions, relative state.

Quaternions are [w, x, y, z] (Drake's order), Hamilton convention, active rotations:
`q_AB` rotates vectors expressed in B into A. W and T are z-up; B is FLU.
"""

from __future__ import annotations

import math

import numpy as np

GRAVITY = 9.81  # m/s², Drake's MultibodyPlant default magnitude

# T axes expressed in O: T_x = O_z (into the plate), T_y = -O_x (left), T_z = -O_y (up).
R_OT = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
R_TO = R_OT.T

# Layout of the relative-state vector shared by truth feedback and the controllers.
REL_P_BT = slice(0, 3)  # m, LED 1 (T origin) from B, in T
REL_V_TB = slice(3, 6)  # m/s, velocity of B relative to T, in T
REL_Q_TB = slice(6, 10)  # attitude of B in T, [w, x, y, z]
REL_W_B = slice(10, 13)  # rad/s, body rates, in B
RELATIVE_STATE_SIZE = 13


def rot_z(yaw: float) -> np.ndarray:
    """Rotation matrix of a rotation by `yaw` about the z axis.

    Parameters
    ----------
    yaw : float
        Rotation angle, rad (positive counter-clockwise seen from +z).

    Returns
    -------
    (3, 3) ndarray
        R_AB for a frame B yawed by `yaw` about A_z.
    """
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def R_WO_from_yaw(yaw_WT: float) -> np.ndarray:
    """Orientation of an upright plate whose normal O_z points along yaw_WT in W.

    Parameters
    ----------
    yaw_WT : float
        Heading in W of the plate normal O_z (= T_x), rad.

    Returns
    -------
    (3, 3) ndarray
        R_WO = rot_z(yaw_WT) R_TO.
    """
    return rot_z(yaw_WT) @ R_TO


def R_WT_from_R_WO(R_WO: np.ndarray) -> np.ndarray:
    """The gravity-levelled servo frame T: T_x = O_z projected on the horizontal.

    Parameters
    ----------
    R_WO : (3, 3) ndarray
        Orientation of the plate frame O in W.

    Returns
    -------
    (3, 3) ndarray
        R_WT, a pure yaw about W_z.

    Raises
    ------
    ValueError
        If O_z is (within 1e-9) vertical, so has no horizontal heading.
    """
    x = R_WO[:, 2].copy()
    x[2] = 0.0
    n = np.linalg.norm(x)
    if n < 1e-9:
        raise ValueError("the plate faces straight up or down; T is undefined")
    return rot_z(float(np.arctan2(x[1], x[0])))


def wrap_angle(a):
    """Angle(s) wrapped into [-π, π); works on floats and arrays alike.

    Parameters
    ----------
    a : float or ndarray
        Angle(s), rad.

    Returns
    -------
    float or ndarray
        The angle(s) wrapped, rad, same shape as `a`.
    """
    return (a + math.pi) % (2 * math.pi) - math.pi


def yaw_of_quat(q) -> float | np.ndarray:
    """Yaw (rad, about z, z-up frames) of a quaternion [w, x, y, z], or of each row of an
    (N, 4) array: atan2(R_10, R_00).

    Parameters
    ----------
    q : (4,) or (N, 4) array_like
        Quaternion(s) [w, x, y, z] (unit norm assumed: the formula does not normalise).

    Returns
    -------
    float or (N,) ndarray
        Yaw, rad in [-π, π]: a float for one quaternion, an array for rows.
    """
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return float(yaw) if yaw.ndim == 0 else yaw


def yaw_of_rotation(R) -> float | np.ndarray:
    """Yaw (rad, about z, z-up frames) of a rotation matrix (3, 3), or of each of an
    (N, 3, 3) stack: atan2(R_10, R_00), in [-π, π].

    Parameters
    ----------
    R : (3, 3) or (N, 3, 3) array_like
        Rotation matrix R_AB, or a stack of them.

    Returns
    -------
    float or (N,) ndarray
        Yaw of B in A, rad: a float for one matrix, an array for a stack.
    """
    R = np.asarray(R, dtype=float)
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return float(yaw) if yaw.ndim == 0 else yaw


# --- Quaternion algebra. Each formula is written once, on floats (the per-tick paths
# call it directly: Python floats beat numpy on 4-vectors); the numpy functions wrap it.


def quat_multiply_floats(a, b) -> tuple[float, float, float, float]:
    """Hamilton product a ⊗ b of two [w, x, y, z] sequences, as a tuple of floats.

    Parameters
    ----------
    a : sequence of 4 floats
        Left quaternion [w, x, y, z] (e.g. q_AB).
    b : sequence of 4 floats
        Right quaternion [w, x, y, z] (e.g. q_BC).

    Returns
    -------
    tuple of 4 floats
        a ⊗ b, [w, x, y, z] (q_AC for the examples above); not renormalised.
    """
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b (numpy).

    Parameters
    ----------
    a : (4,) array_like
        Left quaternion [w, x, y, z] (e.g. q_AB).
    b : (4,) array_like
        Right quaternion [w, x, y, z] (e.g. q_BC).

    Returns
    -------
    (4,) ndarray
        a ⊗ b, [w, x, y, z] (q_AC for the examples above); not renormalised.
    """
    return np.array(quat_multiply_floats(a, b))


def quat_exp_floats(tx: float, ty: float, tz: float) -> tuple[float, float, float, float]:
    """Unit quaternion Exp(θ) = [cos(|θ|/2), sin(|θ|/2) θ/|θ|] of a rotation vector θ =
    (tx, ty, tz) (axis times angle, rad), as 4 floats [w, x, y, z]; below |θ| = 1e-12 rad
    the first-order [1, θ/2] (its norm differs from 1 by ~1e-25)."""
    angle = math.sqrt(tx * tx + ty * ty + tz * tz)
    if angle < 1e-12:
        return (1.0, 0.5 * tx, 0.5 * ty, 0.5 * tz)
    k = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), k * tx, k * ty, k * tz)


def quat_exp(theta: np.ndarray) -> np.ndarray:
    """Unit quaternion Exp(θ) of a rotation vector (numpy; `quat_exp_floats`).

    Parameters
    ----------
    theta : (3,) array_like
        Rotation vector (axis times angle), rad.

    Returns
    -------
    (4,) ndarray
        Quaternion [w, x, y, z] of the rotation.
    """
    return np.array(quat_exp_floats(float(theta[0]), float(theta[1]), float(theta[2])))


def quat_times_exp_floats(q, tx: float, ty: float, tz: float) -> tuple[float, float, float, float]:
    """(q ⊗ Exp(θ)) / |q ⊗ Exp(θ)| as 4 floats [w, x, y, z]: q_TB rotated by a rotation
    vector θ = (tx, ty, tz) (rad) expressed in its own frame B, the attitude step of the
    EKF's propagation and error injection."""
    nw, nx, ny, nz = quat_multiply_floats(q, quat_exp_floats(tx, ty, tz))
    n = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    return nw / n, nx / n, ny / n, nz / n


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion [w, x, y, z] (normalised first).

    Parameters
    ----------
    q : (4,) ndarray
        Quaternion q_AB [w, x, y, z], any nonzero norm.

    Returns
    -------
    (3, 3) ndarray
        R_AB.
    """
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(_rotation_entries(w, x, y, z)).reshape(3, 3)


def _rotation_entries(w, x, y, z) -> tuple:
    # R(q) of a unit quaternion, row by row, for floats or arrays of them (element-wise):
    # R = I + 2w[v]× + 2[v]×², v = (x, y, z)
    return (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip


def rotation_floats(q, normalise: bool = True) -> tuple[float, ...]:
    """R(q) of a quaternion [w, x, y, z] as 9 floats, row by row: `quat_to_matrix`
    without the array, for the per-tick paths. `normalise` False: q is taken as unit
    (a state that is kept normalised), and R(q) is not divided by |q|²."""
    w, x, y, z = (float(c) for c in q)
    if normalise:
        n = math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w / n, x / n, y / n, z / n
    return _rotation_entries(w, x, y, z)


def quat_from_columns(xx, xy, xz, yx, yy, yz, zx, zy, zz) -> tuple[float, float, float, float]:
    """Unit quaternion (w >= 0) of the rotation whose columns are x, y and z (Shepperd's
    method, stable for any rotation), as a tuple of floats.

    Parameters
    ----------
    xx, xy, xz : float
        First column of the rotation matrix R_AB (B_x expressed in A).
    yx, yy, yz : float
        Second column (B_y expressed in A).
    zx, zy, zz : float
        Third column (B_z expressed in A).

    Returns
    -------
    tuple of 4 floats
        q_AB [w, x, y, z], unit norm, w >= 0.
    """
    tr = xx + yy + zz
    if tr > 0:
        r = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * r, (yz - zy) / r, (zx - xz) / r, (xy - yx) / r)
    elif xx > yy and xx > zz:
        r = 2.0 * math.sqrt(1.0 + xx - yy - zz)
        q = ((yz - zy) / r, 0.25 * r, (yx + xy) / r, (zx + xz) / r)
    elif yy > zz:
        r = 2.0 * math.sqrt(1.0 + yy - xx - zz)
        q = ((zx - xz) / r, (yx + xy) / r, 0.25 * r, (zy + yz) / r)
    else:
        r = 2.0 * math.sqrt(1.0 + zz - xx - yy)
        q = ((xy - yx) / r, (zx + xz) / r, (zy + yz) / r, 0.25 * r)
    n = math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    sign = 1.0 if q[0] >= 0 else -1.0
    return tuple(sign * c / n for c in q)


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion [w, x, y, z] with w >= 0 of a rotation matrix (numpy).

    Parameters
    ----------
    R : (3, 3) array_like
        Rotation matrix (R_AB gives q_AB).

    Returns
    -------
    (4,) ndarray
        Unit quaternion [w, x, y, z], w >= 0.
    """
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = np.asarray(R, dtype=float).tolist()
    return np.array(quat_from_columns(r00, r10, r20, r01, r11, r21, r02, r12, r22))


def quat_from_two_vectors_floats(src, dst) -> tuple[float, float, float, float]:
    """Shortest-arc rotation taking unit vector src onto unit vector dst, as floats.

    Uses the half-way vector h = (src + dst)/|src + dst|, q = [src·h, src × h], which stays
    accurate as the two approach antiparallel (1 + src·dst loses all its digits there).

    Parameters
    ----------
    src : sequence of 3 floats
        Unit vector to rotate from.
    dst : sequence of 3 floats
        Unit vector to rotate onto, in the same frame.

    Returns
    -------
    tuple of 4 floats
        Unit quaternion [w, x, y, z] q with R(q) src = dst (exactly antiparallel: a
        half-turn about an axis perpendicular to src).
    """
    sx, sy, sz = src
    hx, hy, hz = sx + dst[0], sy + dst[1], sz + dst[2]
    n = math.sqrt(hx * hx + hy * hy + hz * hz)
    if n < 1e-12:
        # Exactly antiparallel: any perpendicular axis is a shortest arc.
        px, py, pz = 0.0, sz, -sy  # src × x̂
        if px * px + py * py + pz * pz < 1e-12:
            px, py, pz = -sz, 0.0, sx  # src × ŷ
        m = math.sqrt(px * px + py * py + pz * pz)
        return (0.0, px / m, py / m, pz / m)
    hx, hy, hz = hx / n, hy / n, hz / n
    return (sx * hx + sy * hy + sz * hz, sy * hz - sz * hy, sz * hx - sx * hz, sx * hy - sy * hx)


def quat_from_two_vectors(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Shortest-arc rotation taking unit vector src onto unit vector dst (numpy).

    Parameters
    ----------
    src : (3,) array_like
        Unit vector to rotate from.
    dst : (3,) array_like
        Unit vector to rotate onto, in the same frame.

    Returns
    -------
    (4,) ndarray
        Unit quaternion [w, x, y, z] q with R(q) src = dst (exactly antiparallel: a
        half-turn about an axis perpendicular to src).
    """
    return np.array(quat_from_two_vectors_floats(src, dst))


def relative_state(
    q_WB: np.ndarray,
    p_WB: np.ndarray,
    w_WB_W: np.ndarray,
    v_WB_W: np.ndarray,
    p_WT: np.ndarray,
    v_WT: np.ndarray,
    R_WT: np.ndarray,
) -> np.ndarray:
    """The 13-vector [p_BT_T, v_TB_T, q_TB, w_B] of B relative to a translating frame T.

    Parameters
    ----------
    q_WB : (4,) ndarray
        Attitude of B in W, [w, x, y, z].
    p_WB : (3,) ndarray
        Position of B in W, m.
    w_WB_W : (3,) ndarray
        Angular velocity of B in W, expressed in W, rad/s.
    v_WB_W : (3,) ndarray
        Velocity of B in W, expressed in W, m/s.
    p_WT : (3,) ndarray
        Origin of T (LED 1) in W, m.
    v_WT : (3,) ndarray
        Velocity of T's origin in W, expressed in W, m/s.
    R_WT : (3, 3) ndarray
        Orientation of T in W.

    Returns
    -------
    (13,) ndarray
        [p_BT (m, in T), v_TB (m/s, in T), q_TB ([w, x, y, z], w >= 0), w_B (rad/s, in B)],
        laid out as REL_P_BT, REL_V_TB, REL_Q_TB, REL_W_B.
    """
    R_WB = quat_to_matrix(q_WB)
    R_TW = R_WT.T
    out = np.empty(RELATIVE_STATE_SIZE)
    out[REL_P_BT] = R_TW @ (p_WT - p_WB)
    out[REL_V_TB] = R_TW @ (v_WB_W - v_WT)
    out[REL_Q_TB] = quat_from_matrix(R_TW @ R_WB)
    out[REL_W_B] = R_WB.T @ w_WB_W
    return out


def quat_to_matrix_batch(q: np.ndarray) -> np.ndarray:
    """quat_to_matrix for an (N, 4) array, giving (N, 3, 3).

    Parameters
    ----------
    q : (N, 4) ndarray
        Quaternions [w, x, y, z] in rows, any nonzero norms (each is normalised).

    Returns
    -------
    (N, 3, 3) ndarray
        The rotation matrices, R[i] = quat_to_matrix(q[i]).
    """
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(_rotation_entries(w, x, y, z), axis=-1).reshape(len(q), 3, 3)
