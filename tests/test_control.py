"""Each controller stage against hand-derived values, as functions and as Drake systems."""

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator

from hsvs_drake.config import ControllerConfig, VehicleConfig
from hsvs_drake.control import (
    AttitudeController,
    AttitudeGains,
    Mixer,
    PositionController,
    PositionGains,
    RateController,
    RateGains,
    attitude_axes,
    attitude_control,
    attitude_from_thrust,
    position_control_step,
    rate_control_step,
    thrust_from_acceleration,
    velocity_setpoint,
)
from hsvs_drake.geometry.frames import GRAVITY, quat_from_columns, quat_from_matrix, quat_to_matrix, rot_z
from hsvs_drake.world.plant import allocation_matrix

C = ControllerConfig()
V = VehicleConfig()
PG = PositionGains.from_config(C, V)
MG = V.mass_kg * GRAVITY


def q_rpy(r, p, y):
    return quat_from_matrix(RotationMatrix(RollPitchYaw(r, p, y)).matrix())


# --- position / velocity ------------------------------------------------------------


def test_velocity_setpoint_is_kp_times_error():
    v = velocity_setpoint(np.zeros(3), np.array([0.1, -0.2, 0.05]), PG)
    np.testing.assert_allclose(v, np.array(C.kp_position) * [0.1, -0.2, 0.05], atol=1e-15)


@pytest.mark.parametrize(
    "p_sp, expected",
    [
        ([10.0, 0.0, 0.0], [C.max_velocity_xy_mps, 0.0, 0.0]),
        ([6.0, 8.0, 0.0], [0.6 * C.max_velocity_xy_mps, 0.8 * C.max_velocity_xy_mps, 0.0]),
        ([0.0, 0.0, 10.0], [0.0, 0.0, C.max_velocity_up_mps]),
        ([0.0, 0.0, -10.0], [0.0, 0.0, -C.max_velocity_down_mps]),
    ],
)
def test_velocity_setpoint_limits(p_sp, expected):
    np.testing.assert_allclose(velocity_setpoint(np.zeros(3), np.array(p_sp), PG), expected, atol=1e-12)


def test_thrust_for_zero_acceleration_is_weight():
    np.testing.assert_allclose(thrust_from_acceleration(np.zeros(3), PG), [0.0, 0.0, MG], atol=1e-12)


def test_thrust_horizontal_is_mass_times_acceleration():
    np.testing.assert_allclose(
        thrust_from_acceleration(np.array([1.0, -0.5, 0.2]), PG),
        [V.mass_kg, -0.5 * V.mass_kg, V.mass_kg * (GRAVITY + 0.2)],
        atol=1e-12,
    )


def test_thrust_tilt_limit():
    t = thrust_from_acceleration(np.array([100.0, 0.0, 0.0]), PG)
    assert math.degrees(math.atan2(t[0], t[2])) == pytest.approx(C.max_tilt_deg)
    assert t[2] == pytest.approx(MG)


def test_thrust_vertical_priority_at_max():
    t = thrust_from_acceleration(np.array([1.0, 0.0, 100.0]), PG)
    assert t[2] == pytest.approx(C.thrust_max_fraction * 4 * V.thrust_max_per_rotor_n)
    assert t[0] == pytest.approx(0.0, abs=1e-9)  # nothing left for horizontal


def test_position_step_hand_values():
    """Position error e, at rest: thrust = m (kv kp e) + m g ẑ; integral += ki kp e dt."""
    e = np.array([0.02, -0.01, 0.03])
    dt = 1.0 / C.position_rate_hz
    integral0 = np.array([0.1, 0.0, -0.2])
    thrust, integral, vdot = position_control_step(
        np.zeros(3), np.zeros(3), e, integral0, np.zeros(3), np.zeros(3), PG, dt
    )
    v_sp = np.array(C.kp_position) * e
    acc = np.array(C.kp_velocity) * v_sp + integral0
    np.testing.assert_allclose(thrust, V.mass_kg * acc + [0, 0, MG], atol=1e-12)
    np.testing.assert_allclose(integral, integral0 + np.array(C.ki_velocity) * v_sp * dt, atol=1e-15)
    np.testing.assert_allclose(vdot, 0.0)


def test_position_step_derivative_on_measurement():
    dt = 1.0 / C.position_rate_hz
    v_prev, v = np.zeros(3), np.array([0.01, 0.0, 0.0])
    thrust, _, vdot = position_control_step(
        np.zeros(3), v, np.zeros(3), np.zeros(3), v_prev, np.zeros(3), PG, dt
    )
    expected_vdot = PG.derivative_alpha * 0.01 / dt
    assert vdot[0] == pytest.approx(expected_vdot)
    acc_x = C.kp_velocity[0] * (-0.01) - C.kd_velocity[0] * expected_vdot
    assert thrust[0] == pytest.approx(V.mass_kg * acc_x)


def test_position_step_vertical_anti_windup():
    """Saturated at full thrust and still asking for more: the z integral holds."""
    dt = 1.0 / C.position_rate_hz
    _, integral, _ = position_control_step(
        np.zeros(3),
        np.array([0, 0, -2.0]),
        np.array([0, 0, 5.0]),
        np.zeros(3),
        np.array([0, 0, -2.0]),
        np.zeros(3),
        PG,
        dt,
    )
    assert integral[2] == 0.0


def test_position_step_horizontal_tracking_anti_windup():
    """Tilt-limited: the x integral grows less than unsaturated (tracking term subtracts)."""
    dt = 1.0 / C.position_rate_hz
    args = (np.zeros(3), np.array([5.0, 0, 0]), np.zeros(3), np.zeros(3), np.zeros(3), PG, dt)
    _, integral, _ = position_control_step(np.zeros(3), *args)
    unsaturated = C.ki_velocity[0] * C.max_velocity_xy_mps * dt
    assert integral[0] < unsaturated


def test_position_step_tilt_limited_hand_values():
    """PX4's horizontal tracking anti-windup on a hand-worked case: 1 m behind, at rest.

    v_sp = K_p e = 2 m/s, a_sp = K_v v_sp = 10 m/s² asks for more than the 45° tilt
    allows at hover thrust: T_xy = min(m g tan 45°, sqrt(T_max² - (m g)²)), and the
    integrator takes e_v - (2 / K_v) (a_sp - T_xy / m).
    """
    dt = 1.0 / C.position_rate_hz
    thrust, integral, _ = position_control_step(
        np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0]), np.zeros(3), np.zeros(3), np.zeros(3), PG, dt
    )
    assert C.kp_position[0] == 2.0 and C.kp_velocity[0] == 5.0 and C.max_tilt_deg == 45.0
    t_max = C.thrust_max_fraction * 4 * V.thrust_max_per_rotor_n
    t_xy = min(MG, math.sqrt(t_max**2 - MG**2))
    np.testing.assert_allclose(thrust, [t_xy, 0.0, MG], rtol=1e-12)
    e_x = 2.0 - (2.0 / 5.0) * (10.0 - t_xy / V.mass_kg)
    assert integral[0] == pytest.approx(C.ki_velocity[0] * e_x * dt, rel=1e-12)
    assert integral[1] == 0.0 and integral[2] == 0.0


def test_position_step_vertical_saturation_clamps_thrust():
    """Far below the setpoint: T_z = T_max (MPC_THR_MAX), nothing left for the horizontal."""
    dt = 1.0 / C.position_rate_hz
    thrust, _, _ = position_control_step(
        np.zeros(3), np.zeros(3), np.array([0.5, 0.0, 10.0]), np.zeros(3), np.zeros(3), np.zeros(3), PG, dt
    )
    t_max = C.thrust_max_fraction * 4 * V.thrust_max_per_rotor_n
    # v_z,sp = MPC_Z_VEL_MAX_UP, a_z = K_v,z v_z,sp: m (g + a_z) > T_max
    assert V.mass_kg * (GRAVITY + C.kp_velocity[2] * C.max_velocity_up_mps) > t_max
    np.testing.assert_allclose(thrust, [0.0, 0.0, t_max], atol=1e-12)


def test_position_step_brake_holds_the_integrator():
    """Target lost: v_sp = 0 whatever the setpoint, so a = K_v (-v) + ∫; ∫ unchanged."""
    dt = 1.0 / C.position_rate_hz
    v, integral0 = np.array([0.2, -0.1, 0.05]), np.array([0.3, -0.2, 0.1])
    thrust, integral, _ = position_control_step(
        np.zeros(3), v, np.array([1.0, 1.0, 1.0]), integral0, v, np.zeros(3), PG, dt, brake=True
    )
    acc = np.array(C.kp_velocity) * -v + integral0
    np.testing.assert_allclose(thrust, V.mass_kg * (acc + [0, 0, GRAVITY]), rtol=1e-12)
    np.testing.assert_array_equal(integral, integral0)


# --- attitude setpoint (eq 9-12) ----------------------------------------------------

finite = st.floats(-50.0, 50.0, allow_nan=False)
angles = st.floats(-math.pi, math.pi, allow_nan=False)


@given(st.tuples(finite, finite, finite), angles)
def test_attitude_from_thrust_is_a_rotation(t, yaw):
    R = attitude_from_thrust(np.array(t), yaw)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)


@given(st.tuples(finite, finite, finite), angles)
def test_attitude_from_thrust_body_z_along_thrust(t, yaw):
    t = np.array(t)
    assume(np.linalg.norm(t) > 1e-3)
    R = attitude_from_thrust(t, yaw)
    np.testing.assert_allclose(R[:, 2], t / np.linalg.norm(t), atol=1e-9)


@given(st.tuples(finite, finite, finite), angles)
def test_attitude_from_thrust_x_in_vertical_plane_of_yaw(t, yaw):
    t = np.array(t)
    assume(np.linalg.norm(t) > 1e-3)
    y_C = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    assume(np.linalg.norm(np.cross(y_C, t / np.linalg.norm(t))) > 1e-3)
    R = attitude_from_thrust(t, yaw)
    assert abs(R[:, 0] @ y_C) < 1e-9


@given(finite, finite, st.floats(0.1, 50.0), angles)
def test_attitude_from_thrust_keeps_yaw_when_upright(tx, ty, tz, yaw):
    R = attitude_from_thrust(np.array([tx, ty, tz]), yaw)
    heading = R[:, 0] * [1, 1, 0]
    assume(np.linalg.norm(heading) > 1e-6)
    assert (
        math.atan2(heading[1], heading[0]) == pytest.approx(yaw, abs=1e-9)
        or abs(abs(math.atan2(heading[1], heading[0]) - yaw) - 2 * math.pi) < 1e-9
    )


@given(angles)
def test_attitude_from_zero_thrust_is_level(yaw):
    np.testing.assert_allclose(attitude_from_thrust(np.zeros(3), yaw), rot_z(yaw), atol=1e-12)


def test_forward_thrust_pitches_nose_down():
    R = attitude_from_thrust(np.array([1.0, 0.0, 8.0]), 0.0)
    assert R[2, 0] < 0  # body x points below the horizon (FLU)
    assert R[0, 2] > 0


@given(st.floats(-1.2, 1.2), st.floats(-1.2, 1.2), angles, st.floats(0.1, 50.0, allow_nan=False))
def test_attitude_from_thrust_is_drakes_roll_pitch_yaw(roll, pitch, yaw, magnitude):
    """Against Drake: R = R_z(ψ) R_y(θ) R_x(φ) has x_B = [cψ cθ, sψ cθ, -sθ], in the vertical
    plane of the yaw, so PX4's attitude for the thrust along its z_B at yaw ψ is that R."""
    R = RotationMatrix(RollPitchYaw(roll, pitch, yaw)).matrix()
    np.testing.assert_allclose(attitude_from_thrust(magnitude * R[:, 2], yaw), R, atol=1e-9)


# --- attitude P (eq 13-15) ----------------------------------------------------------

AG = AttitudeGains.from_config(C)


def test_attitude_zero_error():
    q = q_rpy(0.1, -0.2, 0.3)
    np.testing.assert_allclose(attitude_control(q, q, AG), 0.0, atol=1e-12)


@pytest.mark.parametrize("axis", [0, 1])
def test_attitude_tilt_error_exact(axis):
    angle = 0.05
    rpy = [0.0, 0.0, 0.0]
    rpy[axis] = angle
    rate = attitude_control(np.array([1.0, 0, 0, 0]), q_rpy(*rpy), AG)
    expected = np.zeros(3)
    expected[axis] = 2 * math.sin(angle / 2) * C.kp_attitude[axis]
    np.testing.assert_allclose(rate, expected, atol=1e-12)


def test_attitude_pure_yaw_error_sees_yaw_gain():
    """PX4's yaw weight w: q_e is yaw by wψ, and kp_yaw/w restores the gain."""
    psi, w = 0.1, C.yaw_weight
    rate = attitude_control(np.array([1.0, 0, 0, 0]), q_rpy(0, 0, psi), AG)
    expected = C.kp_attitude[2] / w * 2 * math.sin(w * psi / 2)
    np.testing.assert_allclose(rate, [0, 0, expected], atol=1e-12)
    assert expected == pytest.approx(C.kp_attitude[2] * psi, rel=1e-3)


def test_attitude_rate_limit():
    rate = attitude_control(np.array([1.0, 0, 0, 0]), q_rpy(1.5, 0, 0), AG)
    assert rate[0] == pytest.approx(math.radians(C.max_rate_deg_s[0]))


def test_attitude_tilt_first():
    """With tilt and yaw errors together, the yaw part is scaled down by the yaw weight."""
    full = attitude_control(np.array([1.0, 0, 0, 0]), q_rpy(0.0, 0.0, 0.3), AG)
    both = attitude_control(np.array([1.0, 0, 0, 0]), q_rpy(0.2, 0.0, 0.3), AG)
    assert abs(both[0]) > 0.1
    assert abs(both[2]) <= abs(full[2]) + 1e-12


# --- rate PID and mixer -------------------------------------------------------------

RG = RateGains.from_config(C, V)
MX = Mixer.from_vehicle(V)
DT = 1.0 / C.rate_rate_hz


def test_rate_step_p_and_i():
    e = np.array([0.1, -0.2, 0.3])
    integral0 = np.array([1.0, -2.0, 0.5])
    torque, integral = rate_control_step(e, np.zeros(3), np.zeros(3), integral0, np.zeros(3), RG, DT)
    acc = np.array(C.kp_rate) * e + integral0
    np.testing.assert_allclose(torque, np.array(V.inertia_kgm2) * acc, atol=1e-15)
    i_factor = 1 - (e / math.radians(400)) ** 2
    np.testing.assert_allclose(integral, integral0 + i_factor * np.array(C.ki_rate) * e * DT, atol=1e-15)


def test_rate_step_d_on_measurement():
    rate = np.array([0.01, 0.0, 0.0])
    torque, _ = rate_control_step(rate, rate, np.zeros(3), np.zeros(3), np.zeros(3), RG, DT)
    assert torque[0] == pytest.approx(V.inertia_kgm2[0] * (-C.kd_rate[0] * 0.01 / DT))


def test_rate_step_integrator_limit_and_saturation():
    big = np.array([10.0, 10.0, 10.0])
    lim = np.array(C.rate_integrator_limit)
    _, integral = rate_control_step(big * 0.5, np.zeros(3), np.zeros(3), lim - 1e-6, np.zeros(3), RG, DT)
    np.testing.assert_allclose(integral, lim)
    _, held = rate_control_step(
        np.array([0.1, -0.1, 0.1]), np.zeros(3), np.zeros(3), np.zeros(3), np.array([1.0, -1.0, 0.0]), RG, DT
    )
    assert held[0] == 0.0 and held[1] == 0.0 and held[2] > 0.0


A = allocation_matrix(V.arm_length_m, V.yaw_moment_ratio_m)


def allocate(thrust, torque):
    """`Mixer.allocate` (what the rate controller calls) with numpy in and out."""
    f, sat = MX.allocate(float(thrust), *(float(t) for t in torque))
    return np.array(f), np.array(sat)


def test_mix_unsaturated_is_exact_inverse():
    f, sat = allocate(MG, np.array([0.02, -0.01, 0.005]))
    np.testing.assert_allclose(A @ f, [MG, 0.02, -0.01, 0.005], atol=1e-12)
    np.testing.assert_array_equal(sat, 0.0)


def test_mix_high_thrust_keeps_roll_pitch():
    """Near full thrust a roll demand is met by giving up collective thrust."""
    demand = np.array([0.3, -0.2, 0.0])
    f, sat = allocate(4 * V.thrust_max_per_rotor_n - 0.1, demand)
    assert f.max() <= V.thrust_max_per_rotor_n + 1e-12
    np.testing.assert_allclose((A @ f)[1:], demand, atol=1e-12)
    assert (A @ f)[0] < 4 * V.thrust_max_per_rotor_n - 0.1
    np.testing.assert_array_equal(sat, 0.0)


def test_mix_yaw_has_lowest_priority():
    demand = np.array([0.3, 0.0, 0.3])
    f, sat = allocate(4 * V.thrust_max_per_rotor_n - 0.1, demand)
    achieved = A @ f
    assert achieved[1] == pytest.approx(0.3)
    assert 0 <= achieved[3] < 0.3
    assert sat[2] == 1.0 and sat[0] == 0.0


def test_mix_spread_too_large_scales_roll_pitch():
    demand = np.array([5.0, 0.0, 0.0])
    f, sat = allocate(MG, demand)
    assert f.min() >= V.thrust_min_per_rotor_n - 1e-12 and f.max() <= V.thrust_max_per_rotor_n + 1e-12
    achieved = A @ f
    assert 0 < achieved[1] < 5.0
    assert sat[0] == 1.0


@given(st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4))
def test_mix_of_a_feasible_demand_is_the_least_squares_solve(u):
    """A demand [F, τ] = A f* made from rotor thrusts f* within the limits is met exactly:
    the mixer returns numpy.linalg.lstsq's (here unique) solution of A f = [F, τ]."""
    f_min, f_max = V.thrust_min_per_rotor_n, V.thrust_max_per_rotor_n
    f_true = f_min + 1e-6 + np.array(u) * (f_max - f_min - 2e-6)
    demand = A @ f_true
    f, sat = allocate(demand[0], demand[1:])
    f_lstsq, *_ = np.linalg.lstsq(A, demand, rcond=None)
    np.testing.assert_allclose(f, f_lstsq, rtol=0, atol=1e-9)
    np.testing.assert_allclose(f, f_true, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(sat, 0.0)


@given(st.floats(0.0, 30.0), st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-0.5, 0.5))
def test_mix_always_within_limits(thrust, tx, ty, tz):
    f, _ = allocate(thrust, np.array([tx, ty, tz]))
    assert np.all(f >= V.thrust_min_per_rotor_n - 1e-9) and np.all(f <= V.thrust_max_per_rotor_n + 1e-9)


# --- the LeafSystems: FixValue the inputs, one tick, read the held output ------------


def tick(system, context, n=1):
    sim = Simulator(system, context)
    dt = {
        PositionController: 1 / C.position_rate_hz,
        AttitudeController: 1 / C.attitude_rate_hz,
        RateController: 1 / C.rate_rate_hz,
    }[type(system)]
    sim.AdvanceTo((n - 0.5) * dt)


def relative(p_BT=(0.6, 0.1, 0.1), v=(0, 0, 0), q=(1, 0, 0, 0), w=(0, 0, 0)):
    return np.array([*p_BT, *v, *q, *w], dtype=float)


def test_position_controller_system():
    ctrl = PositionController(C, V)
    ctx = ctrl.CreateDefaultContext()
    ctrl.GetInputPort("relative_state").FixValue(ctx, relative(p_BT=(0.62, 0.1, 0.1)))
    ctrl.GetInputPort("setpoint").FixValue(ctx, [0.6, 0.1, 0.1, 0.0])
    tick(ctrl, ctx)
    thrust = ctrl.GetOutputPort("thrust_T").Eval(ctx)
    # UAV 0.02 m too far back (p_TB_x = -0.62 vs -0.60): push forward.
    v_sp = C.kp_position[0] * 0.02
    np.testing.assert_allclose(thrust, [V.mass_kg * C.kp_velocity[0] * v_sp, 0.0, MG], atol=1e-12)
    att = ctrl.GetOutputPort("attitude_setpoint").Eval(ctx)
    np.testing.assert_allclose(quat_to_matrix(att[0:4]), attitude_from_thrust(thrust, 0.0), atol=1e-12)
    assert att[4] == pytest.approx(np.linalg.norm(thrust))


def test_controller_state_lives_in_the_context():
    """A fresh context starts from the defaults whatever another context went through."""
    ctrl = PositionController(C, V)
    ctx = ctrl.CreateDefaultContext()
    ctrl.GetInputPort("relative_state").FixValue(ctx, relative(p_BT=(0.7, 0.0, 0.0)))
    ctrl.GetInputPort("setpoint").FixValue(ctx, [0.6, 0.1, 0.1, 0.0])
    tick(ctrl, ctx, n=20)
    assert np.any(ctx.get_discrete_state(2).value()[0:3] != 0)  # the integral moved
    fresh = ctrl.CreateDefaultContext()
    np.testing.assert_array_equal(fresh.get_discrete_state(2).value(), 0.0)
    np.testing.assert_allclose(ctrl.GetOutputPort("thrust_T").Eval(fresh), [0, 0, MG])


def test_attitude_controller_system():
    ctrl = AttitudeController(C, MG)
    ctx = ctrl.CreateDefaultContext()
    ctrl.GetInputPort("attitude_setpoint").FixValue(ctx, [*q_rpy(0.05, 0, 0), 9.0])
    ctrl.GetInputPort("relative_state").FixValue(ctx, relative())
    tick(ctrl, ctx)
    out = ctrl.GetOutputPort("rate_setpoint").Eval(ctx)
    np.testing.assert_allclose(out, [2 * math.sin(0.025) * C.kp_attitude[0], 0, 0, 9.0], atol=1e-12)


def test_rate_controller_system():
    ctrl = RateController(C, V)
    ctx = ctrl.CreateDefaultContext()
    ctrl.GetInputPort("rate_setpoint").FixValue(ctx, [0.1, 0.0, 0.0, MG])
    ctrl.GetInputPort("body_rates").FixValue(ctx, np.zeros(3))
    tick(ctrl, ctx)
    f = ctrl.GetOutputPort("rotor_thrust_cmd").Eval(ctx)
    tau_x = V.inertia_kgm2[0] * C.kp_rate[0] * 0.1
    np.testing.assert_allclose(A @ f, [MG, tau_x, 0.0, 0.0], atol=1e-12)


@given(st.tuples(finite, finite, finite), angles)
def test_float_quaternion_of_attitude_matches_drake(t, yaw):
    """The 250 Hz path's quaternion of the attitude setpoint against Drake's own
    RotationMatrix → Quaternion (an independent implementation), sign made w >= 0."""
    q = np.array(quat_from_columns(*attitude_axes(*t, yaw)))
    ref = RotationMatrix(attitude_from_thrust(np.array(t), yaw)).ToQuaternion().wxyz()
    ref = ref if ref[0] >= 0 else -ref
    np.testing.assert_allclose(q, ref, atol=1e-12)
