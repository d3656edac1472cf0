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
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def R_WO_from_yaw(yaw_WT: float) -> np.ndarray:
    """Orientation of an upright plate whose normal O_z points along yaw_WT in W."""
    return rot_z(yaw_WT) @ R_TO


def R_WT_from_R_WO(R_WO: np.ndarray) -> np.ndarray:
    """The gravity-levelled servo frame T: T_x = O_z projected on the horizontal."""
    x = R_WO[:, 2].copy()
    x[2] = 0.0
    n = np.linalg.norm(x)
    if n < 1e-9:
        raise ValueError("the plate faces straight up or down; T is undefined")
    return rot_z(float(np.arctan2(x[1], x[0])))


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for 3-vectors; np.cross costs ~20 µs of axis handling, this ~1 µs."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion with w >= 0 (Shepperd's method, stable for any rotation)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quat_from_two_vectors(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Shortest-arc rotation taking unit vector src onto unit vector dst.

    Uses the half-way vector h = (src + dst)/|src + dst|, q = [src·h, src × h], which stays
    accurate as the two approach antiparallel (1 + src·dst loses all its digits there).
    """
    h = np.asarray(src, dtype=float) + dst
    n = math.sqrt(h @ h)
    if n < 1e-12:
        # Exactly antiparallel: any perpendicular axis is a shortest arc.
        perp = cross3(src, [1.0, 0.0, 0.0])
        if perp @ perp < 1e-12:
            perp = cross3(src, [0.0, 1.0, 0.0])
        return np.array([0.0, *(perp / math.sqrt(perp @ perp))])
    h /= n
    return np.array([float(np.dot(src, h)), *cross3(src, h)])


def relative_state(
    q_WB: np.ndarray,
    p_WB: np.ndarray,
    w_WB_W: np.ndarray,
    v_WB_W: np.ndarray,
    p_WT: np.ndarray,
    v_WT: np.ndarray,
    R_WT: np.ndarray,
) -> np.ndarray:
    """The 13-vector [p_BT_T, v_TB_T, q_TB, w_B] of B relative to a translating frame T."""
    R_WB = quat_to_matrix(q_WB)
    R_TW = R_WT.T
    out = np.empty(RELATIVE_STATE_SIZE)
    out[REL_P_BT] = R_TW @ (p_WT - p_WB)
    out[REL_V_TB] = R_TW @ (v_WB_W - v_WT)
    out[REL_Q_TB] = quat_from_matrix(R_TW @ R_WB)
    out[REL_W_B] = R_WB.T @ w_WB_W
    return out


def quat_to_matrix_batch(q: np.ndarray) -> np.ndarray:
    """quat_to_matrix for an (N, 4) array, giving (N, 3, 3)."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R
