"""Each hand-unrolled per-tick path against its plain numpy reference, for all inputs
(hypothesis), with nonzero body rates. Their speed is in benchmarks/fast_paths.py."""

import dataclasses

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from oracles.control import rate_control_reference

from hsvs_drake.config import CameraConfig, ControllerConfig, EkfConfig, ImuConfig, VehicleConfig
from hsvs_drake.control.rate import RateGains, rate_control_step
from hsvs_drake.estimation.ekf import (
    EkfNoise,
    ekf_predict,
    ekf_predict_reference,
    initial_covariance,
    inject,
    inject_fast,
    propagate_state,
    propagate_state_reference,
)
from hsvs_drake.geometry.frames import R_WO_from_yaw
from hsvs_drake.sensors.camera import Camera
from hsvs_drake.world.plant import PLANT_STATE_SIZE, STATE_P_WB, STATE_Q_WB, STATE_V_WB, STATE_W_WB
from hsvs_drake.world.target import TARGET_STATE, TARGET_STATE_SIZE

C, V = ControllerConfig(), VehicleConfig()
RG = RateGains.from_config(C, V)


def vec(lo, hi, n=3):
    return st.lists(st.floats(lo, hi), min_size=n, max_size=n).map(np.array)


@settings(max_examples=300)
@given(
    vec(-8, 8),
    vec(-8, 8),
    vec(-8, 8),
    vec(-40, 40),
    st.lists(st.sampled_from([-1.0, 0.0, 1.0]), min_size=3, max_size=3),
)
def test_rate_float_path_is_the_numpy_reference(sp, rate, rate_prev, integral, sat):
    torque, new_int = rate_control_step(sp, rate, rate_prev, integral, np.array(sat), RG, 0.001)
    ref_torque, ref_int = rate_control_reference(sp, rate, rate_prev, integral, np.array(sat), RG, 0.001)
    np.testing.assert_allclose(torque, ref_torque, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(new_int, ref_int, rtol=1e-12, atol=1e-12)


@settings(max_examples=300)
@given(
    vec(-1, 1, 4),
    vec(-2, 2),
    vec(-2, 2),
    vec(-20, 20),
    vec(-6, 6),
    vec(-0.5, 0.5),
    vec(-0.05, 0.05),
    st.floats(1e-4, 0.01),
)
def test_ekf_propagation_float_path_is_the_numpy_reference(q, p, v, f, w, b_a, b_g, dt):
    if np.linalg.norm(q) < 0.1:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    x = np.concatenate([p, v, q / np.linalg.norm(q), b_a, b_g])
    np.testing.assert_allclose(
        propagate_state(x, f, w, dt), propagate_state_reference(x, f, w, dt), atol=1e-12
    )


@settings(max_examples=200)
@given(
    vec(-1, 1, 4),
    vec(-20, 20),
    vec(-6, 6),
    vec(-0.5, 0.5),
    vec(-0.05, 0.05),
    st.floats(1e-4, 0.01),
    st.integers(0, 2**32 - 1),
)
def test_ekf_prediction_fast_path_is_the_numpy_reference(q, f, w, b_a, b_g, dt, seed):
    if np.linalg.norm(q) < 0.1:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    x = np.concatenate([np.zeros(6), q / np.linalg.norm(q), b_a, b_g])
    A = np.random.default_rng(seed).normal(size=(15, 15)) * 0.1
    P = A @ A.T + initial_covariance(EkfConfig())
    noise = EkfNoise.from_config(ImuConfig(), EkfConfig())
    xf, Pf = ekf_predict(x, P, f, w, dt, noise)
    xr, Pr = ekf_predict_reference(x, P, f, w, dt, noise)
    np.testing.assert_allclose(xf, xr, rtol=1e-12, atol=1e-12)
    # Entries of P are up to ~1; rounding of the two orders of summation is ~1e-16.
    np.testing.assert_allclose(Pf, Pr, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(Pf, Pf.T)


@settings(max_examples=200)
@given(vec(-1, 1, 4), vec(-1, 1, 15))
def test_ekf_injection_fast_path_is_the_numpy_reference(q, dx):
    if np.linalg.norm(q) < 0.1:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    x = np.concatenate([np.arange(6.0), q / np.linalg.norm(q), np.arange(6.0)])
    np.testing.assert_allclose(inject_fast(x, dx), inject(x, dx), rtol=1e-12, atol=1e-15)


def test_the_references_are_not_trivially_equal_to_the_input():
    """Guard: each reference moves its state for a generic input (so the equalities above mean something)."""
    x = np.array([0.1, 0, 0, 0.2, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0.0])
    assert not np.allclose(
        propagate_state_reference(x, np.array([0, 0, 9.9]), np.array([0.5, -0.3, 0.2]), 0.004), x
    )
    torque, integral = rate_control_reference(
        np.ones(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), RG, 0.001
    )
    assert np.all(torque > 0) and np.all(integral > 0)


@settings(max_examples=300)
@given(
    vec(-1, 1, 4),
    vec(-0.3, 0.3),
    vec(-1, 1),
    st.floats(-3.2, 3.2),
    st.floats(-0.3, 0.3),
    st.floats(-0.3, 0.3),
)
def test_camera_float_projection_is_the_numpy_reference(q, p_WB, p_WO, plate_yaw, k1, k2):
    """Generic attitudes, so LEDs leave the image or go behind the camera too."""
    if np.linalg.norm(q) < 0.1:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    cam = Camera(
        CameraConfig(mode="features", distortion_k1=k1, distortion_k2=k2), R_WO_from_yaw(plate_yaw), seed=1
    )
    x = np.zeros(PLANT_STATE_SIZE)
    x[STATE_Q_WB], x[STATE_P_WB] = q, p_WB
    tgt = np.zeros(TARGET_STATE_SIZE)
    tgt[TARGET_STATE.p_WO] = p_WO + [1.0, 0.0, 0.0]
    uv, visible, p_CL = cam._project(0.0, x, tgt)
    ref_uv, ref_visible, ref_p_CL = cam._project_reference(x, tgt)
    np.testing.assert_allclose(p_CL, ref_p_CL, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(visible, ref_visible)
    # Pixels: far off-axis points reach 1e6 px; 1e-9 relative is far below any noise.
    np.testing.assert_allclose(uv, ref_uv, rtol=1e-9, atol=1e-9)


def test_camera_fast_projection_sees_the_plate():
    """Guard: in the hover the plate is in view, so the equality above covers visible LEDs."""
    cam = Camera(CameraConfig(mode="features"), R_WO_from_yaw(0.0), seed=1)
    x = np.zeros(PLANT_STATE_SIZE)
    x[STATE_Q_WB] = [1.0, 0.0, 0.0, 0.0]
    tgt = np.zeros(TARGET_STATE_SIZE)
    tgt[TARGET_STATE.p_WO] = [0.6, 0.1, 0.1]
    uv, visible, _ = cam._project(0.0, x, tgt)
    assert visible.all() and cam._fast_projection() is not None
    # A replaced model is what the fast path projects with.
    cam.model = dataclasses.replace(cam.model, cx=cam.model.cx + 50.0)
    np.testing.assert_allclose(cam._project(0.0, x, tgt)[0], cam._project_reference(x, tgt)[0], atol=1e-9)


@settings(max_examples=200)
@given(vec(-1, 1, 4), vec(-0.3, 0.3), vec(-20, 20), vec(-5, 5), vec(-5, 5), st.floats(0.0, 0.02))
def test_exposure_start_float_path_is_the_numpy_reference(q, p_WB, w_WB, v_WB, v_WO, exposure):
    """The motion-blur rewind: Rodrigues(-ω dt) R_WB in numpy, a quaternion on floats."""
    if np.linalg.norm(q) < 0.1:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    cam = Camera(CameraConfig(exposure_s=exposure), R_WO_from_yaw(0.3), seed=1)
    x = np.zeros(PLANT_STATE_SIZE)
    x[STATE_Q_WB], x[STATE_P_WB], x[STATE_W_WB], x[STATE_V_WB] = q / np.linalg.norm(q), p_WB, w_WB, v_WB
    tgt = np.zeros(TARGET_STATE_SIZE)
    tgt[TARGET_STATE.p_WO], tgt[TARGET_STATE.v_WO] = [0.6, 0.1, 0.1], v_WO
    np.testing.assert_allclose(
        cam._exposure_start_uv(x, tgt), cam._exposure_start_reference(x, tgt), rtol=1e-9, atol=1e-9
    )
