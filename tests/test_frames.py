"""Rotation helpers and the truth relative state, checked against Drake's own math."""

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from hsvs_drake.geometry.frames import (
    R_OT,
    R_WO_from_yaw,
    R_WT_from_R_WO,
    quat_from_matrix,
    quat_from_two_vectors,
    quat_multiply,
    quat_to_matrix,
    relative_state,
    rot_z,
)
from hsvs_drake.sensors.truth import truth_feedback_matrix

angles = st.floats(-np.pi, np.pi, allow_nan=False)
coords = st.floats(-3.0, 3.0, allow_nan=False)
vec3 = st.tuples(coords, coords, coords).map(np.array)


def rotation(r, p, y):
    return RotationMatrix(RollPitchYaw(r, p, y)).matrix()


def test_T_axes_in_O():
    # T_x = O_z, T_y = -O_x, T_z = -O_y (DESIGN §2).
    np.testing.assert_array_equal(R_OT[:, 0], [0, 0, 1])
    np.testing.assert_array_equal(R_OT[:, 1], [-1, 0, 0])
    np.testing.assert_array_equal(R_OT[:, 2], [0, -1, 0])
    assert np.isclose(np.linalg.det(R_OT), 1.0)


@given(angles)
def test_levelled_T_from_upright_plate(yaw):
    R_WT = R_WT_from_R_WO(R_WO_from_yaw(yaw))
    np.testing.assert_allclose(R_WT, rot_z(yaw), atol=1e-12)


@given(angles, st.floats(-1.4, 1.4), angles)
def test_quaternion_roundtrip_matches_drake(r, p, y):
    R = rotation(r, p, y)
    q = quat_from_matrix(R)
    q_drake = RotationMatrix(R).ToQuaternion().wxyz()
    np.testing.assert_allclose(q, q_drake * np.sign(q_drake[0] or 1.0), atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(q), R, atol=1e-12)


@given(angles, angles, angles, angles, angles, angles)
def test_quat_multiply_composes_rotations(a, b, c, d, e, f):
    Ra, Rb = rotation(a, b, c), rotation(d, e, f)
    q = quat_multiply(quat_from_matrix(Ra), quat_from_matrix(Rb))
    np.testing.assert_allclose(quat_to_matrix(q), Ra @ Rb, atol=1e-12)
    expected = (Quaternion(quat_from_matrix(Ra)).multiply(Quaternion(quat_from_matrix(Rb)))).wxyz()
    np.testing.assert_allclose(q, expected, atol=1e-12)


@given(vec3, vec3)
def test_shortest_arc(a, b):
    assume(np.linalg.norm(a) >= 1e-3 and np.linalg.norm(b) >= 1e-3)
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    q = quat_from_two_vectors(a, b)
    # Near antiparallel the inputs' own rounding (~1e-16) is amplified by 1/|a + b|.
    atol = 1e-12 + 1e-15 / max(np.linalg.norm(a + b), 1e-12)
    np.testing.assert_allclose(quat_to_matrix(q) @ a, b, atol=atol)


@settings(max_examples=50)
@given(angles, st.floats(-1.0, 1.0), angles, vec3, vec3, vec3, vec3, vec3, angles)
def test_relative_state_against_drake(r, p, y, p_WB, w_W, v_W, p_WT, v_WT, yaw_T):
    R_WB = rotation(r, p, y)
    R_WT = rot_z(yaw_T)
    rel = relative_state(quat_from_matrix(R_WB), p_WB, w_W, v_W, p_WT, v_WT, R_WT)
    X_WT = RigidTransform(RotationMatrix(R_WT), p_WT)
    X_WB = RigidTransform(RotationMatrix(R_WB), p_WB)
    X_TB = X_WT.inverse() @ X_WB
    np.testing.assert_allclose(rel[0:3], -X_TB.translation(), atol=1e-12)  # p_BT in T
    np.testing.assert_allclose(rel[3:6], R_WT.T @ (v_W - v_WT), atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(rel[6:10]), X_TB.rotation().matrix(), atol=1e-12)
    np.testing.assert_allclose(rel[10:13], R_WB.T @ w_W, atol=1e-12)


@settings(max_examples=50)
@given(angles, st.floats(-1.0, 1.0), angles, vec3, vec3, vec3, vec3, vec3, angles)
def test_truth_matrix_is_the_relative_state(r, p, y, p_WB, w_W, v_W, p_WT, v_WT, yaw_T):
    """The C++ MatrixGain form equals the nonlinear relative state (T does not rotate)."""
    R_WB = rotation(r, p, y)
    R_WT = rot_z(yaw_T)
    q_WB = quat_from_matrix(R_WB)
    plant = np.concatenate([q_WB, p_WB, w_W, v_W])
    target = np.concatenate([p_WT, v_WT, np.zeros(3)])
    gyro = R_WB.T @ w_W
    rel = truth_feedback_matrix(R_WT) @ np.concatenate([plant, target, gyro])
    expected = relative_state(q_WB, p_WB, w_W, v_W, p_WT, v_WT, R_WT)
    np.testing.assert_allclose(rel[0:6], expected[0:6], atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(rel[6:10]), quat_to_matrix(expected[6:10]), atol=1e-12)
    np.testing.assert_allclose(rel[10:13], expected[10:13], atol=1e-12)
