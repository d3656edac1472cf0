"""The quadrotor plant: a Drake MultibodyPlant free body, four Propellers, a motor lag.

Rotor numbering and spin follow PX4's quad-X: 1 front-right CCW, 2 rear-left CCW,
3 front-left CW, 4 rear-right CW (seen from above). The motors are a first-order lag
from commanded to produced thrust; per-rotor limits are applied by the mixer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant, Propeller, PropellerInfo
from pydrake.multibody.tree import RigidBody, RotationalInertia, SpatialInertia
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import FirstOrderLowPassFilter
from pydrake.systems.sensors import Gyroscope

from hsvs_drake.config import VehicleConfig
from hsvs_drake.geometry.vectors import VectorLayout

# Unit vectors (x, y) of the rotors in FLU and their spin (+1 CCW seen from above).
ROTOR_DIRECTIONS = np.array([[1.0, -1.0], [-1.0, 1.0], [1.0, 1.0], [-1.0, -1.0]]) / np.sqrt(2.0)
ROTOR_SPIN = np.array([1.0, 1.0, -1.0, -1.0])

# Layout of the plant's state port for the single free body.
STATE_Q_WB = slice(0, 4)  # [w, x, y, z]
STATE_P_WB = slice(4, 7)  # m
STATE_W_WB = slice(7, 10)  # rad/s, in W
STATE_V_WB = slice(10, 13)  # m/s, in W
PLANT_STATE_SIZE = 13


# The body wrench the allocation matrix gives: [collective thrust (N), torque (N·m) x, y, z].
WRENCH = VectorLayout("wrench", thrust=1, tau_x=1, tau_y=1, tau_z=1)


def rotor_positions(arm_length_m: float) -> np.ndarray:
    """(4, 2) rotor (x, y) in B, m.

    Parameters
    ----------
    arm_length_m : float
        Distance from the centre to each motor axis, m.

    Returns
    -------
    (4, 2) ndarray
        Rotor positions (x, y) in B, m, rotors 1-4 (PX4 quad-X order) in rows.
    """
    return arm_length_m * ROTOR_DIRECTIONS


def allocation_matrix(arm_length_m: float, yaw_moment_ratio_m: float) -> np.ndarray:
    """A with [F, tau_x, tau_y, tau_z] = A @ rotor_thrusts (N, N·m).

    Parameters
    ----------
    arm_length_m : float
        Distance from the centre to each motor axis, m.
    yaw_moment_ratio_m : float
        Rotor drag torque per newton of thrust, m.

    Returns
    -------
    (4, 4) ndarray
        A: rows [F (N), tau_x, tau_y, tau_z (N·m)] in B, columns rotors 1-4 (per N of thrust).
    """
    xy = rotor_positions(arm_length_m)
    return np.vstack(
        [
            np.ones(4),
            xy[:, 1],  # tau_x = y * f
            -xy[:, 0],  # tau_y = -x * f
            -yaw_moment_ratio_m * ROTOR_SPIN,  # a CCW rotor's drag yaws the body CW
        ]
    )


@dataclass
class Quadrotor:
    """Handles to what `add_quadrotor` put in the builder."""

    plant: MultibodyPlant
    body: RigidBody
    propellers: Propeller
    motor_lag: FirstOrderLowPassFilter
    gyro: Gyroscope


def add_quadrotor(builder: DiagramBuilder, vehicle: VehicleConfig, thrust_ratio: float = 1.0) -> Quadrotor:
    """Add plant, propellers, motor lag and an ideal body-rate gyro, all named.

    The input to drive is ``motor_lag`` (commanded thrust per rotor, N). `vehicle` is
    the vehicle as it is (the true world: mass, inertia, motor lag); `thrust_ratio` is
    the thrust (and rotor drag moment) it produces per commanded newton, 1 when the
    controller's model is exact.

    Parameters
    ----------
    builder : DiagramBuilder
        Builder the systems are added to and connected in.
    vehicle : VehicleConfig
        The true vehicle: mass (kg), inertia (kg·m²), arm length (m), yaw moment ratio (m)
        and motor time constant (s).
    thrust_ratio : float, optional
        Thrust produced per commanded newton, N/N (default 1).

    Returns
    -------
    Quadrotor
        Handles to the plant, its body, the propellers, the motor lag (4 inputs, N) and the
        gyro.
    """
    plant = builder.AddNamedSystem("plant", MultibodyPlant(time_step=0.0))
    I = RotationalInertia(*vehicle.inertia_kgm2)
    body = plant.AddRigidBody(
        "quadrotor", SpatialInertia.MakeFromCentralInertia(vehicle.mass_kg, np.zeros(3), I)
    )
    plant.Finalize()

    xy = rotor_positions(vehicle.arm_length_m)
    info = [
        PropellerInfo(
            body.index(),
            RigidTransform([xy[i, 0], xy[i, 1], 0.0]),
            thrust_ratio,  # thrust per unit command: commands are in newtons
            -thrust_ratio * vehicle.yaw_moment_ratio_m * ROTOR_SPIN[i],
        )
        for i in range(4)
    ]
    propellers = builder.AddNamedSystem("propellers", Propeller(info))
    builder.Connect(propellers.get_spatial_forces_output_port(), plant.get_applied_spatial_force_input_port())
    builder.Connect(plant.get_body_poses_output_port(), propellers.get_body_poses_input_port())

    motor_lag = builder.AddNamedSystem("motor_lag", FirstOrderLowPassFilter(vehicle.motor_time_constant_s, 4))
    builder.Connect(motor_lag.get_output_port(), propellers.get_command_input_port())

    gyro = builder.AddNamedSystem("gyro", Gyroscope(body, RigidTransform()))
    builder.Connect(plant.get_body_poses_output_port(), gyro.get_body_poses_input_port())
    builder.Connect(plant.get_body_spatial_velocities_output_port(), gyro.get_body_velocities_input_port())
    return Quadrotor(plant, body, propellers, motor_lag, gyro)


def make_plant_diagram(vehicle: VehicleConfig) -> tuple[Diagram, Quadrotor]:
    """The open-loop plant alone: input rotor thrust commands (4), output the state (13).

    Parameters
    ----------
    vehicle : VehicleConfig
        The vehicle to build.

    Returns
    -------
    diagram : Diagram
        ``quadrotor_plant``: input ``rotor_thrust_cmd`` (4, N, rotors 1-4), output ``state``
        (13: q_WB [w, x, y, z], p_WB (m), w_WB (rad/s, in W), v_WB (m/s, in W)).
    quad : Quadrotor
        Handles to its systems.
    """
    builder = DiagramBuilder()
    quad = add_quadrotor(builder, vehicle)
    builder.ExportInput(quad.motor_lag.get_input_port(), "rotor_thrust_cmd")
    builder.ExportOutput(quad.plant.get_state_output_port(), "state")
    diagram = builder.Build()
    diagram.set_name("quadrotor_plant")
    return diagram, quad


def set_hover_context(quad: Quadrotor, vehicle: VehicleConfig, context, X_WB: RigidTransform) -> None:
    """Put the plant at rest at X_WB with every motor producing hover thrust.

    Parameters
    ----------
    quad : Quadrotor
        Handles from `add_quadrotor`.
    vehicle : VehicleConfig
        The vehicle the plant was built from (its hover thrust).
    context : Context
        The root context of the diagram holding `quad`.
    X_WB : RigidTransform
        The body's pose in W (m).
    """
    hover = vehicle.hover_thrust_per_rotor_n()
    plant_context = quad.plant.GetMyMutableContextFromRoot(context)
    quad.plant.SetFreeBodyPose(plant_context, quad.body, X_WB)
    lag_context = quad.motor_lag.GetMyMutableContextFromRoot(context)
    quad.motor_lag.set_initial_output_value(lag_context, np.full(4, hover))
