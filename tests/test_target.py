"""Target motion: the arm's trapezoidal profile and its exact C++ trajectory."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hsvs_drake.config import TargetConfig
from hsvs_drake.world.target import (
    arm_offset,
    leg_state,
    target_kinematics,
    target_trajectory,
    trapezoid_leg,
)


def test_fast_leg_takes_1p7_s():
    """0.6 m at 0.5 m/s and 1.0 m/s²: 0.5 s up, 0.7 s cruise, 0.5 s down (paper Fig 18)."""
    leg = trapezoid_leg(0.6, 0.5, 1.0)
    assert leg.duration == pytest.approx(1.7)
    assert leg.t_accel == pytest.approx(0.5)
    assert leg.t_cruise == pytest.approx(0.7)
    assert not leg.triangular
    assert leg_state(leg, leg.duration)[0] == pytest.approx(0.6)


def test_slow_leg_is_triangular_within_limits():
    """At 0.1 m/s² the arm never reaches 0.5 m/s over 0.6 m."""
    leg = trapezoid_leg(0.6, 0.5, 0.1)
    assert leg.triangular
    assert leg.v_peak == pytest.approx(np.sqrt(0.06))
    ts = np.linspace(0.0, leg.duration, 2001)
    s, v, a = np.array([leg_state(leg, t) for t in ts]).T
    assert np.all(np.abs(v) <= 0.5 + 1e-12)
    assert np.all(np.abs(a) <= 0.1 + 1e-12)
    assert s[-1] == pytest.approx(0.6)
    assert leg.duration == pytest.approx(2 * np.sqrt(0.6 / 0.1))


@settings(max_examples=60)
@given(
    st.floats(0.01, 2.0),
    st.floats(0.05, 2.0),
    st.floats(0.05, 5.0),
)
def test_profile_respects_limits_and_is_consistent(distance, v_max, a_max):
    leg = trapezoid_leg(distance, v_max, a_max)
    ts = np.linspace(0.0, leg.duration, 401)
    s, v, a = np.array([leg_state(leg, t) for t in ts]).T
    assert np.all(v <= v_max * (1 + 1e-9)) and np.all(v >= -1e-12)
    assert np.all(np.abs(a) <= a_max * (1 + 1e-9))
    assert s[-1] == pytest.approx(distance, rel=1e-9)
    # Position is the integral of velocity: the trapezoid rule is exact on each linear
    # piece, and each of the (at most 4) kinks costs less than v_max * dt / 2.
    dt = ts[1] - ts[0]
    assert abs(np.trapezoid(v, ts) - distance) <= 2 * v_max * dt


def test_arm_goes_back_and_forth():
    c = TargetConfig(motion="arm", stroke_m=[0.0, 0.36, 0.48], start_s=1.0, dwell_s=0.5)
    leg = trapezoid_leg(0.6, c.v_max_mps, c.a_max_mps2)
    dp, v, _ = arm_offset(1.0 + leg.duration + 0.25, c)  # dwelling at the far end
    np.testing.assert_allclose(dp, c.stroke_m, atol=1e-12)
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    period = 2 * (leg.duration + c.dwell_s)
    dp, v, _ = arm_offset(1.0 + period + 0.01, c)  # starting the second cycle
    assert np.linalg.norm(dp) < 1e-3 and np.dot(v, c.stroke_m) > 0


def test_static_target_does_not_move():
    c = TargetConfig(motion="static")
    for t in (0.0, 5.0, 50.0):
        np.testing.assert_array_equal(target_kinematics(t, c), np.r_[c.p_WO_m, np.zeros(6)])


def test_trajectory_source_is_exact():
    """The C++ TrajectorySource equals the analytic profile (position, velocity, accel)."""
    c = TargetConfig(motion="arm")
    pp = target_trajectory(c, 20.0)
    for t in np.linspace(0.0, 20.0, 1601):
        k = target_kinematics(t, c)
        np.testing.assert_allclose(pp.value(t).ravel(), k[0:3], atol=1e-12)
        np.testing.assert_allclose(pp.EvalDerivative(t, 1).ravel(), k[3:6], atol=1e-12)
