"""Builds the closed-loop Diagram of a Scenario, every system added by name."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, VectorLogSink

from hsvs_drake.config import Scenario
from hsvs_drake.control import AttitudeController, PositionController, RateController
from hsvs_drake.estimation import TruthFeedback
from hsvs_drake.frames import GRAVITY, R_WT_from_R_WO, rot_z
from hsvs_drake.plant import Quadrotor, add_quadrotor, hover_thrust_per_rotor
from hsvs_drake.target import TargetMotion, target_kinematics


@dataclass
class BuiltDiagram:
    """The diagram and the handles `simulate` needs."""

    diagram: Diagram
    quad: Quadrotor
    target: TargetMotion
    R_WT: np.ndarray
    loggers: dict[str, VectorLogSink]


def build_diagram(scenario: Scenario) -> BuiltDiagram:
    builder = DiagramBuilder()
    quad = add_quadrotor(builder, scenario.vehicle)
    target = builder.AddNamedSystem("target", TargetMotion(scenario.target))
    R_WT = R_WT_from_R_WO(target.R_WO)

    if scenario.feedback != "truth":
        raise ValueError(f"feedback: {scenario.feedback!r} is not built yet; allowed: truth")
    feedback = builder.AddNamedSystem("truth_feedback", TruthFeedback(scenario.truth_feedback.rate_hz, R_WT))
    builder.Connect(quad.plant.get_state_output_port(), feedback.GetInputPort("plant_state"))
    builder.Connect(target.GetOutputPort("target_state"), feedback.GetInputPort("target_state"))
    relative_state = feedback.GetOutputPort("relative_state")

    sp = scenario.setpoint
    setpoint = builder.AddNamedSystem(
        "setpoint", ConstantVectorSource(np.array([*sp.p_BT_m, math.radians(sp.yaw_deg)]))
    )
    k, v = scenario.controller, scenario.vehicle
    position = builder.AddNamedSystem("position_controller", PositionController(k, v))
    attitude = builder.AddNamedSystem("attitude_controller", AttitudeController(k, v.mass_kg * GRAVITY))
    rate = builder.AddNamedSystem("rate_controller", RateController(k, v))
    builder.Connect(relative_state, position.GetInputPort("relative_state"))
    builder.Connect(setpoint.get_output_port(), position.GetInputPort("setpoint"))
    builder.Connect(position.GetOutputPort("attitude_setpoint"), attitude.GetInputPort("attitude_setpoint"))
    builder.Connect(relative_state, attitude.GetInputPort("relative_state"))
    builder.Connect(attitude.GetOutputPort("rate_setpoint"), rate.GetInputPort("rate_setpoint"))
    builder.Connect(quad.gyro.get_measurement_output_port(), rate.GetInputPort("body_rates"))
    builder.Connect(rate.GetOutputPort("rotor_thrust_cmd"), quad.motor_lag.get_input_port())

    period = 1.0 / scenario.simulation.log_rate_hz
    loggers = {}
    for name, port in [
        ("plant_state", quad.plant.get_state_output_port()),
        ("target_state", target.GetOutputPort("target_state")),
        ("feedback", relative_state),
        ("attitude_setpoint", position.GetOutputPort("attitude_setpoint")),
        ("thrust_T", position.GetOutputPort("thrust_T")),
        ("rotor_thrust_cmd", rate.GetOutputPort("rotor_thrust_cmd")),
    ]:
        logger = LogVectorOutput(port, builder, period)
        logger.set_name(f"log_{name}")
        loggers[name] = logger

    diagram = builder.Build()
    diagram.set_name(scenario.name or "hsvs")
    return BuiltDiagram(diagram, quad, target, R_WT, loggers)


def initial_X_WB(scenario: Scenario, R_WT: np.ndarray) -> RigidTransform:
    """The UAV's start pose: the setpoint, offset by the scenario's initial offsets."""
    p_WT = target_kinematics(0.0, scenario.target)[0:3]
    p_TB = -np.asarray(scenario.setpoint.p_BT_m) + np.asarray(scenario.simulation.initial_offset_m)
    yaw = math.radians(scenario.setpoint.yaw_deg + scenario.simulation.initial_yaw_offset_deg)
    return RigidTransform(RotationMatrix(R_WT @ rot_z(yaw)), p_WT + R_WT @ p_TB)


def set_initial_conditions(built: BuiltDiagram, scenario: Scenario, context: Context) -> None:
    """At rest (relative to the target) at the start pose, motors at hover thrust."""
    quad = built.quad
    plant_context = quad.plant.GetMyMutableContextFromRoot(context)
    quad.plant.SetFreeBodyPose(plant_context, quad.body, initial_X_WB(scenario, built.R_WT))
    lag_context = quad.motor_lag.GetMyMutableContextFromRoot(context)
    quad.motor_lag.set_initial_output_value(lag_context, np.full(4, hover_thrust_per_rotor(scenario.vehicle)))
