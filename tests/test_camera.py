"""The camera system's projection and motion-blur rewind against OpenCV and Drake
(tests/oracles/camera.py), for generic attitudes, plates, mounts and distortion."""

import dataclasses

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hsvs_drake.config import CameraConfig
from hsvs_drake.geometry.frames import R_WO_from_yaw
from hsvs_drake.sensors.camera import Camera, TrueCamera
from hsvs_drake.sensors.camera_model import R_BC, CameraModel, default_plate, led_positions_C
from hsvs_drake.world.plant import PLANT_STATE_SIZE, STATE_P_WB, STATE_Q_WB, STATE_V_WB, STATE_W_WB
from hsvs_drake.world.target import TARGET_STATE, TARGET_STATE_SIZE

from oracles import camera as oracle

SLICES = (STATE_Q_WB, STATE_P_WB, STATE_V_WB, STATE_W_WB, TARGET_STATE.p_WO, TARGET_STATE.v_WO)


def vec(lo, hi, n=3):
    return st.lists(st.floats(lo, hi), min_size=n, max_size=n).map(np.array)


def states(q, p_WB, p_WO, w_WB=(0, 0, 0), v_WB=(0, 0, 0), v_WO=(0, 0, 0)):
    if np.linalg.norm(q) < 0.1:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    x = np.zeros(PLANT_STATE_SIZE)
    x[STATE_Q_WB], x[STATE_P_WB], x[STATE_W_WB], x[STATE_V_WB] = q, p_WB, w_WB, v_WB
    tgt = np.zeros(TARGET_STATE_SIZE)
    tgt[TARGET_STATE.p_WO], tgt[TARGET_STATE.v_WO] = p_WO, v_WO
    return x, tgt


def rotation(rpy):
    from pydrake.math import RollPitchYaw, RotationMatrix

    return RotationMatrix(RollPitchYaw(rpy)).matrix()


@settings(max_examples=300, deadline=None)
@given(
    vec(-1, 1, 4),
    vec(-0.3, 0.3),
    vec(-1, 1),
    st.floats(-3.2, 3.2),
    st.floats(-0.3, 0.3),
    st.floats(-0.3, 0.3),
    vec(-0.1, 0.1),
    st.floats(0.1, 0.5),
    st.floats(0.05, 0.5),
)
def test_camera_projection_is_opencv(q, p_WB, p_WO, plate_yaw, k1, k2, mount_rpy, width, height):
    """Generic attitudes (LEDs leave the image or go behind the camera too), plates and
    mounts: pixels, visibility and the LEDs in C as OpenCV and Drake give them."""
    cfg = CameraConfig(mode="features", distortion_k1=k1, distortion_k2=k2)
    leds_O = np.array([[0, 0, 0], [width, 0, 0], [0, height, 0], [width, height, 0]], float)
    R_BC_mount = rotation(mount_rpy) @ R_BC
    p_BC = np.array([0.08, 0.01, 0.02])
    world = TrueCamera(CameraModel.from_config(cfg), p_BC, R_BC_mount, leds_O)
    R_WO = R_WO_from_yaw(plate_yaw)
    cam = Camera(cfg, R_WO, seed=1, world=world)
    x, tgt = states(q, p_WB, p_WO + [1.0, 0.0, 0.0])
    uv, visible, p_CL = cam._project(0.0, x, tgt)
    ref_uv, ref_visible, ref_p_CL = oracle.project_leds(
        world.model, x[STATE_Q_WB], p_WB, tgt[TARGET_STATE.p_WO], R_WO, leds_O, p_BC, R_BC_mount
    )
    np.testing.assert_allclose(p_CL, ref_p_CL, rtol=1e-12, atol=1e-12)
    # Visibility is decided at the image border and at 5 cm: away from those, equal.
    border = np.isfinite(ref_uv).all(axis=1) & (
        (np.abs(ref_uv[:, 0] - np.clip(ref_uv[:, 0], 0, 647)) < 1e-6)
        | (np.abs(ref_uv[:, 1] - np.clip(ref_uv[:, 1], 0, 487)) < 1e-6)
    )
    np.testing.assert_array_equal(visible[~border], ref_visible[~border])
    # Pixels: far off-axis points reach 1e6 px; 1e-9 relative is far below any noise.
    np.testing.assert_allclose(uv, ref_uv, rtol=1e-9, atol=1e-9)


def test_camera_projection_sees_the_plate_and_follows_a_replaced_model():
    """Guard: in the hover the plate is in view, so the equality above covers visible LEDs."""
    cam = Camera(CameraConfig(mode="features"), R_WO_from_yaw(0.0), seed=1)
    x, tgt = states(np.array([1.0, 0, 0, 0]), np.zeros(3), [0.6, 0.1, 0.1])
    uv, visible, _ = cam._project(0.0, x, tgt)
    assert visible.all()
    cam.model = dataclasses.replace(cam.model, cx=cam.model.cx + 50.0)
    np.testing.assert_allclose(cam._project(0.0, x, tgt)[0][:, 0], uv[:, 0] + 50.0, atol=1e-9)


def test_full_distortion_vector_is_projected_by_opencv():
    """A calibrated camera with OpenCV's whole vector (tangential terms, k3)."""
    model = CameraModel(648, 488, 230.0, 231.0, 320.0, 250.0, distortion=(-0.2, 0.05, 1e-3, -2e-3, 0.01))
    world = TrueCamera(model, np.zeros(3), R_BC, default_plate())
    cam = Camera(CameraConfig(mode="features"), R_WO_from_yaw(0.2), seed=1, world=world)
    x, tgt = states(np.array([1.0, 0.02, -0.03, 0.1]), np.zeros(3), [0.6, 0.1, 0.1])
    uv, visible, _ = cam._project(0.0, x, tgt)
    ref_uv, ref_visible, _ = oracle.project_leds(
        model, x[STATE_Q_WB], x[STATE_P_WB], tgt[TARGET_STATE.p_WO], R_WO_from_yaw(0.2), default_plate(),
        np.zeros(3), R_BC,
    )  # fmt: skip
    assert visible.all() and ref_visible.all()
    np.testing.assert_allclose(uv, ref_uv, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(vec(-1, 1, 4), vec(-0.3, 0.3), vec(-20, 20), vec(-5, 5), vec(-5, 5), st.floats(0.0, 0.02))
def test_exposure_start_is_the_drake_rewind(q, p_WB, w_WB, v_WB, v_WO, exposure):
    """The motion-blur rewind: a quaternion on floats against Drake's AngleAxis."""
    cfg = CameraConfig(exposure_s=exposure)
    cam = Camera(cfg, R_WO_from_yaw(0.3), seed=1)
    x, tgt = states(q, p_WB, [0.6, 0.1, 0.1], w_WB, v_WB, v_WO)
    x[STATE_Q_WB] /= np.linalg.norm(x[STATE_Q_WB])
    expected = oracle.exposure_start_pixels(
        cam.model, x, tgt, exposure, R_WO_from_yaw(0.3), default_plate(), np.array(cfg.p_BC_m), R_BC, SLICES
    )
    np.testing.assert_allclose(cam._exposure_start_uv(x, tgt), expected, rtol=1e-9, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(vec(-1, 1, 4), vec(-0.3, 0.3), st.floats(-3.2, 3.2))
def test_led_positions_C_is_drake(q, p_WB, plate_yaw):
    """The array form the tools use, against Drake's RigidTransform."""
    if np.linalg.norm(q) < 0.1:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    from pydrake.common.eigen_geometry import Quaternion
    from pydrake.math import RotationMatrix

    R_WB = RotationMatrix(Quaternion(q / np.linalg.norm(q))).matrix()
    p_WO, p_BC = np.array([1.0, 0.2, 0.1]), np.array([0.08, 0.0, 0.02])
    got = led_positions_C((R_WB, p_WB), p_WO, R_WO_from_yaw(plate_yaw), p_BC)
    want = oracle.leds_in_camera(q, p_WB, p_WO, R_WO_from_yaw(plate_yaw), default_plate(), p_BC, R_BC)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
