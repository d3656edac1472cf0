"""Rotation helpers and the truth relative state, checked against Drake's own math."""

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pydrake.common.eigen_geometry import AngleAxis, Quaternion
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from hsvs_drake.geometry.frames import (
    R_OT,
    R_WO_from_yaw,
    R_WT_from_R_WO,
    quat_exp,
    quat_exp_floats,
    quat_from_matrix,
    quat_from_two_vectors,
    quat_multiply,
    quat_times_exp_floats,
    quat_to_matrix,
    quat_to_matrix_batch,
    relative_state,
    rot_z,
    rotation_floats,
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


rotation_vectors = (
    st.tuples(*[st.floats(-3.0, 3.0)] * 3).map(np.array).filter(lambda t: np.linalg.norm(t) < np.pi)
)


@given(rotation_vectors)
def test_quat_exp_is_drakes_angle_axis(theta):
    angle = np.linalg.norm(theta)
    q = quat_exp(theta)
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=1e-15)
    if angle > 1e-12:
        np.testing.assert_allclose(q, AngleAxis(angle, theta / angle).quaternion().wxyz(), atol=1e-15)
    else:  # below 1e-12 rad: [1, θ/2], Drake's identity to 1e-12
        np.testing.assert_allclose(q, [1.0, *(0.5 * theta)], atol=0)
        np.testing.assert_allclose(q, [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_array_equal(q, quat_exp_floats(*theta))


def test_quat_exp_small_angles_meet_drake_at_the_branch():
    for angle in (1e-13, 1e-12, 1e-11, 1e-6):
        axis = np.array([0.6, -0.8, 0.0])
        np.testing.assert_allclose(
            quat_exp(angle * axis), AngleAxis(angle, axis).quaternion().wxyz(), atol=1e-16
        )


@given(angles, st.floats(-1.4, 1.4), angles, rotation_vectors)
def test_quat_times_exp_rotates_in_the_body_frame_as_drake(r, p, y, theta):
    """q ⊗ Exp(θ) is R(q) R(θ): θ turns the frame about its own axes."""
    q = RotationMatrix(RollPitchYaw(r, p, y)).ToQuaternion()
    angle = np.linalg.norm(theta)
    turn = AngleAxis(angle, theta / angle if angle > 0 else np.array([1.0, 0.0, 0.0]))
    expected = q.multiply(turn.quaternion()).wxyz()
    got = np.array(quat_times_exp_floats(q.wxyz().tolist(), *theta))
    np.testing.assert_allclose(got, expected, atol=1e-15)
    R_expected = RotationMatrix(RollPitchYaw(r, p, y)).matrix() @ RotationMatrix(turn).matrix()
    np.testing.assert_allclose(np.reshape(rotation_floats(got), (3, 3)), R_expected, atol=1e-14)


@given(st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1))
def test_rotation_floats_is_drakes_rotation_matrix(q):
    """Any nonzero norm: normalised first, as RotationMatrix(Quaternion) of the unit q."""
    q = np.array(q)
    expected = RotationMatrix(Quaternion(q / np.linalg.norm(q))).matrix()
    np.testing.assert_allclose(np.reshape(rotation_floats(q), (3, 3)), expected, atol=1e-15)
    np.testing.assert_allclose(quat_to_matrix(q), expected, atol=1e-15)


quaternions = st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1)


@given(st.lists(quaternions, min_size=1, max_size=8))
def test_the_rotation_formula_is_one_bit_for_bit(qs):
    """quat_to_matrix and quat_to_matrix_batch are the float formula (`rotation_floats` of
    the quaternion normalised as they normalise it) to the last bit, and Drake's
    RotationMatrix(Quaternion) to 1e-15."""
    q = np.array(qs)
    unit_rows = q / np.linalg.norm(q, axis=1, keepdims=True)  # as quat_to_matrix_batch normalises
    for row, unit_row, R_batch in zip(q, unit_rows, quat_to_matrix_batch(q)):
        R = quat_to_matrix(row)
        assert np.array_equal(R, np.reshape(rotation_floats(row / np.linalg.norm(row), False), (3, 3)))
        assert np.array_equal(R_batch, np.reshape(rotation_floats(unit_row, False), (3, 3)))
        drake = RotationMatrix(Quaternion(row / np.linalg.norm(row))).matrix()
        np.testing.assert_allclose(R, drake, atol=1e-15)
        np.testing.assert_allclose(R_batch, drake, atol=1e-15)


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
