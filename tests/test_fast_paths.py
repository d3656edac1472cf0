"""Each hand-unrolled per-tick path against its plain numpy reference, for all inputs
(hypothesis), with nonzero body rates. Their speed is in benchmarks/fast_paths.py."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hsvs_drake.config import ControllerConfig, VehicleConfig
from hsvs_drake.control.rate import RateGains, rate_control_step
from hsvs_drake.estimation.ekf import inject, propagate_state

from oracles.control import rate_control_reference
from oracles.ekf import inject_reference, propagate_state_reference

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
def test_ekf_propagation_float_path_is_drakes_rotation_and_product(q, p, v, f, w, b_a, b_g, dt):
    if np.linalg.norm(q) < 0.1:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    x = np.concatenate([p, v, q / np.linalg.norm(q), b_a, b_g])
    np.testing.assert_allclose(
        propagate_state(x, f, w, dt), propagate_state_reference(x, f, w, dt), atol=1e-12
    )


@settings(max_examples=200)
@given(vec(-1, 1, 4), vec(-1, 1, 15))
def test_ekf_injection_float_path_is_drakes_quaternion_product(q, dx):
    if np.linalg.norm(q) < 0.1:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    x = np.concatenate([np.arange(6.0), q / np.linalg.norm(q), np.arange(6.0)])
    np.testing.assert_allclose(inject(x, dx), inject_reference(x, dx), rtol=1e-12, atol=1e-15)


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


# The camera projection and its motion-blur rewind: tests/test_camera.py (against OpenCV and Drake).
