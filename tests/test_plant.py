"""Quadrotor plant: hover equilibrium, linearization, rotor layout against Drake's forces."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.primitives import Linearize

from hsvs_drake.config import VehicleConfig
from hsvs_drake.geometry.frames import GRAVITY
from hsvs_drake.world.plant import (
    allocation_matrix,
    make_plant_diagram,
    rotor_positions,
    set_hover_context,
)


@pytest.fixture(scope="module")
def hover():
    vehicle = VehicleConfig()
    diagram, quad = make_plant_diagram(vehicle)
    context = diagram.CreateDefaultContext()
    set_hover_context(quad, vehicle, context, RigidTransform([0.0, 0.0, 1.5]))
    diagram.get_input_port().FixValue(context, np.full(4, vehicle.hover_thrust_per_rotor_n()))
    return vehicle, diagram, quad, context


def test_hover_is_an_equilibrium(hover):
    _, diagram, _, context = hover
    xdot = diagram.EvalTimeDerivatives(context).CopyToVector()
    np.testing.assert_allclose(xdot, 0.0, atol=1e-12)


def test_hover_thrust_is_weight():
    v = VehicleConfig()
    assert 4 * v.hover_thrust_per_rotor_n() == pytest.approx(v.mass_kg * GRAVITY)


def test_linearized_eigenvalues(hover):
    """13 rigid-body zeros (quaternion parametrisation) and four motor poles at -1/tau."""
    vehicle, diagram, _, context = hover
    lin = Linearize(diagram, context)
    assert lin.A().shape == (17, 17)
    eig = np.linalg.eigvals(lin.A())
    motor = eig[np.abs(eig) > 1e-6]
    np.testing.assert_allclose(
        np.sort(motor.real), np.full(4, -1.0 / vehicle.motor_time_constant_s), rtol=1e-9
    )
    np.testing.assert_allclose(motor.imag, 0.0, atol=1e-9)
    assert np.sum(np.abs(eig) <= 1e-6) == 13


def test_linearized_input_gains(hover):
    """A collective thrust step accelerates z at 1/m per newton once through the motors."""
    vehicle, diagram, _, context = hover
    lin = Linearize(diagram, context)
    # B acts on the motor states only (the lag); the plant sees them through A.
    B = lin.B()
    np.testing.assert_allclose(B[:13], 0.0, atol=1e-12)
    np.testing.assert_allclose(B[13:], np.eye(4) / vehicle.motor_time_constant_s, rtol=1e-9)
    vz_row = 13 - 1  # v_WB z
    np.testing.assert_allclose(lin.A()[vz_row, 13:], np.full(4, 1.0 / vehicle.mass_kg), rtol=1e-9)


def test_rotor_layout_is_quad_x():
    xy = rotor_positions(0.125)
    np.testing.assert_allclose(np.linalg.norm(xy, axis=1), 0.125)
    # PX4 quad-X: 1 front-right, 2 rear-left, 3 front-left, 4 rear-right (FLU).
    assert xy[0, 0] > 0 > xy[0, 1] and xy[1, 0] < 0 < xy[1, 1]
    assert xy[2, 0] > 0 and xy[2, 1] > 0 and xy[3, 0] < 0 and xy[3, 1] < 0
    # 250 mm motor to motor across the diagonal.
    assert np.linalg.norm(xy[0] - xy[1]) == pytest.approx(0.25)


@pytest.mark.parametrize("f", [[1.0, 2.0, 3.0, 4.0], [2.0, 2.0, 2.0, 2.0], [0.5, 3.0, 1.0, 2.5]])
def test_allocation_matrix_matches_drake_propellers(f):
    """[F, tau] = A f, against the spatial force Drake's Propeller applies to the body."""
    vehicle = VehicleConfig()
    diagram, quad = make_plant_diagram(vehicle)
    context = diagram.CreateDefaultContext()
    lag_context = quad.motor_lag.GetMyMutableContextFromRoot(context)
    quad.motor_lag.set_initial_output_value(lag_context, np.array(f))
    prop_context = quad.propellers.GetMyContextFromRoot(context)
    forces = quad.propellers.get_spatial_forces_output_port().Eval(prop_context)
    total_f = sum(sf.F_Bq_W.translational() for sf in forces)
    # Moments about the body origin: each propeller force acts at its p_BoBq_B.
    total_tau = sum(
        sf.F_Bq_W.rotational() + np.cross(sf.p_BoBq_B, sf.F_Bq_W.translational()) for sf in forces
    )
    A = allocation_matrix(vehicle.arm_length_m, vehicle.yaw_moment_ratio_m)
    wrench = A @ np.array(f)
    np.testing.assert_allclose(total_f, [0.0, 0.0, wrench[0]], atol=1e-12)
    np.testing.assert_allclose(total_tau, wrench[1:], atol=1e-12)
