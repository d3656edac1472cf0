"""Builds the closed-loop Diagram of a Scenario, every system added by name."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.math import SpatialVelocity
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    ConstantVectorSource,
    DiscreteTimeDelay,
    LogVectorOutput,
    TrajectorySource,
    VectorLogSink,
    ZeroOrderHold,
)

from hsvs_drake.camera import Camera
from hsvs_drake.config import Scenario, ekf_horizon_s
from hsvs_drake.control import AttitudeController, PositionController, RateController
from hsvs_drake.estimation import TruthFeedback, add_truth_feedback
from hsvs_drake.estimation.ekf_system import EkfSystem, VisionEkfFeedback
from hsvs_drake.estimation.vision_feedback import VisionFeedback
from hsvs_drake.frames import GRAVITY, R_WT_from_R_WO, relative_state, rot_z
from hsvs_drake.imu import add_imu
from hsvs_drake.plant import Quadrotor, add_quadrotor, hover_thrust_per_rotor
from hsvs_drake.target import TargetPose, add_target, target_kinematics
from hsvs_drake.vision.estimator import MEASUREMENT_SIZE, VisionEstimator

# The transport delay is a C++ DiscreteTimeDelay clocked at 1 kHz: 1 ms resolution.
TRANSPORT_TICK_S = 0.001


@dataclass
class BuiltDiagram:
    """The diagram and the handles `simulate` needs."""

    diagram: Diagram
    quad: Quadrotor
    target: TrajectorySource
    target_pose: TargetPose
    truth: TruthFeedback
    R_WT: np.ndarray
    loggers: dict[str, VectorLogSink]
    camera: Camera | None = None
    estimator: VisionEstimator | None = None
    ekf: EkfSystem | None = None


def build_diagram(scenario: Scenario) -> BuiltDiagram:
    builder = DiagramBuilder()
    quad = add_quadrotor(builder, scenario.vehicle)
    target, target_pose = add_target(builder, scenario.target, scenario.simulation.duration_s)
    R_WT = R_WT_from_R_WO(target_pose.R_WO)

    truth = add_truth_feedback(
        builder,
        quad.plant.get_state_output_port(),
        target.get_output_port(),
        quad.gyro.get_measurement_output_port(),
        R_WT,
        scenario.truth_feedback.rate_hz,
    )
    feedback_port = truth.output
    vision = {}
    if scenario.feedback in ("vision", "vision_ekf"):
        vision = _add_vision(builder, scenario, quad, target, target_pose, truth)
        feedback_port = vision["relative_state"]

    sp = scenario.setpoint
    setpoint = builder.AddNamedSystem(
        "setpoint", ConstantVectorSource(np.array([*sp.p_BT_m, math.radians(sp.yaw_deg)]))
    )
    k, v = scenario.controller, scenario.vehicle
    position = builder.AddNamedSystem("position_controller", PositionController(k, v))
    attitude = builder.AddNamedSystem("attitude_controller", AttitudeController(k, v.mass_kg * GRAVITY))
    rate = builder.AddNamedSystem("rate_controller", RateController(k, v))
    builder.Connect(feedback_port, position.GetInputPort("relative_state"))
    builder.Connect(setpoint.get_output_port(), position.GetInputPort("setpoint"))
    if "target_lost" in vision:
        builder.Connect(vision["target_lost"], position.GetInputPort("target_lost"))
    builder.Connect(position.GetOutputPort("attitude_setpoint"), attitude.GetInputPort("attitude_setpoint"))
    builder.Connect(feedback_port, attitude.GetInputPort("relative_state"))
    builder.Connect(attitude.GetOutputPort("rate_setpoint"), rate.GetInputPort("rate_setpoint"))
    builder.Connect(quad.gyro.get_measurement_output_port(), rate.GetInputPort("body_rates"))
    builder.Connect(rate.GetOutputPort("rotor_thrust_cmd"), quad.motor_lag.get_input_port())

    period = 1.0 / scenario.simulation.log_rate_hz
    loggers = {}
    for name, port in (
        [
            ("plant_state", quad.plant.get_state_output_port()),
            ("target_state", target.get_output_port()),
            ("feedback", feedback_port),
            ("attitude_setpoint", position.GetOutputPort("attitude_setpoint")),
            ("thrust_T", position.GetOutputPort("thrust_T")),
            ("rotor_thrust_cmd", rate.GetOutputPort("rotor_thrust_cmd")),
        ]
        + ([("target_lost", vision["target_lost"])] if "target_lost" in vision else [])
        + ([("ekf_estimate", vision["ekf"].GetOutputPort("estimate"))] if "ekf" in vision else [])
    ):
        logger = LogVectorOutput(port, builder, period)
        logger.set_name(f"log_{name}")
        loggers[name] = logger

    diagram = builder.Build()
    diagram.set_name(scenario.name or "hsvs")
    return BuiltDiagram(
        diagram,
        quad,
        target,
        target_pose,
        truth,
        R_WT,
        loggers,
        vision.get("camera"),
        vision.get("estimator"),
        vision.get("ekf"),
    )


def _delay(builder, name: str, port, delay_s: float):
    """A C++ DiscreteTimeDelay of `delay_s` (1 ms resolution), or the port itself."""
    steps = int(round(delay_s / TRANSPORT_TICK_S))
    if steps == 0:
        return port
    delay = builder.AddNamedSystem(name, DiscreteTimeDelay(TRANSPORT_TICK_S, steps, port.size()))
    builder.Connect(port, delay.get_input_port())
    return delay.get_output_port()


def _add_vision(builder, scenario: Scenario, quad, target, target_pose, truth) -> dict:
    """Camera → VisionEstimator → link → VisionFeedback (vision) or EKF + VisionEkfFeedback."""
    cam_cfg, vis = scenario.camera, scenario.vision
    camera = builder.AddNamedSystem("camera", Camera(cam_cfg, target_pose.R_WO, scenario.simulation.seed))
    builder.Connect(quad.plant.get_state_output_port(), camera.GetInputPort("plant_state"))
    builder.Connect(target.get_output_port(), camera.GetInputPort("target_state"))
    estimator = builder.AddNamedSystem("vision_estimator", VisionEstimator(cam_cfg, vis))
    if cam_cfg.mode == "image":
        builder.Connect(camera.GetOutputPort("image"), estimator.GetInputPort("image"))
    else:
        builder.Connect(camera.GetOutputPort("features"), estimator.GetInputPort("features"))
    builder.Connect(camera.GetOutputPort("frame_info"), estimator.GetInputPort("frame_info"))
    measurement = _delay(
        builder, "transport_delay", estimator.GetOutputPort("measurement"), vis.transport_delay_s
    )
    out = {"camera": camera, "estimator": estimator}
    if scenario.feedback == "vision":
        feedback = builder.AddNamedSystem(
            "vision_feedback",
            VisionFeedback(
                scenario.controller.position_rate_hz, vis.velocity_filter_hz, scenario.target_lost.timeout_s
            ),
        )
        builder.Connect(measurement, feedback.GetInputPort("measurement"))
        builder.Connect(truth.output, feedback.GetInputPort("truth_state"))
        out["relative_state"] = feedback.GetOutputPort("relative_state")
        out["target_lost"] = feedback.GetOutputPort("target_lost")
        return out

    # vision_ekf: the serial link (ZOH at its rate, then its delay), the IMU and the EKF.
    link = scenario.link
    if link.rate_hz > 0:
        hold = builder.AddNamedSystem("link_hold", ZeroOrderHold(1.0 / link.rate_hz, MEASUREMENT_SIZE))
        builder.Connect(measurement, hold.get_input_port())
        measurement = hold.get_output_port()
    measurement = _delay(builder, "link_delay", measurement, link.delay_s)
    imu = add_imu(builder, quad, scenario.imu, scenario.simulation.duration_s, scenario.simulation.seed)
    ekf = builder.AddNamedSystem("ekf", EkfSystem(scenario.imu, scenario.ekf, ekf_horizon_s(scenario)))
    builder.Connect(imu.GetOutputPort("imu"), ekf.GetInputPort("imu"))
    builder.Connect(measurement, ekf.GetInputPort("vision"))
    feedback = builder.AddNamedSystem(
        "vision_ekf_feedback",
        VisionEkfFeedback(
            scenario.controller.position_rate_hz, scenario.position_source, scenario.target_lost.timeout_s
        ),
    )
    builder.Connect(measurement, feedback.GetInputPort("vision"))
    builder.Connect(ekf.GetOutputPort("estimate"), feedback.GetInputPort("estimate"))
    builder.Connect(imu.GetOutputPort("imu"), feedback.GetInputPort("imu"))
    out.update(
        ekf=ekf,
        relative_state=feedback.GetOutputPort("relative_state"),
        target_lost=feedback.GetOutputPort("target_lost"),
    )
    return out


def initial_X_WB(scenario: Scenario, R_WT: np.ndarray) -> RigidTransform:
    """The UAV's start pose: the setpoint, offset by the scenario's initial offsets."""
    p_WT = target_kinematics(0.0, scenario.target)[0:3]
    p_TB = -np.asarray(scenario.setpoint.p_BT_m) + np.asarray(scenario.simulation.initial_offset_m)
    yaw = math.radians(scenario.setpoint.yaw_deg + scenario.simulation.initial_yaw_offset_deg)
    return RigidTransform(RotationMatrix(R_WT @ rot_z(yaw)), p_WT + R_WT @ p_TB)


def set_initial_conditions(built: BuiltDiagram, scenario: Scenario, context: Context) -> None:
    """At rest (relative to the target) at the start pose, motors at hover thrust.

    The truth hold starts holding that state, so the controllers' first tick at t = 0
    (simultaneous with the hold's first sample) does not see zeros.
    """
    quad = built.quad
    plant_context = quad.plant.GetMyMutableContextFromRoot(context)
    X_WB = initial_X_WB(scenario, built.R_WT)
    quad.plant.SetFreeBodyPose(plant_context, quad.body, X_WB)
    tgt = target_kinematics(0.0, scenario.target)
    quad.plant.SetFreeBodySpatialVelocity(plant_context, quad.body, SpatialVelocity(np.zeros(3), tgt[3:6]))
    rel = relative_state(
        X_WB.rotation().ToQuaternion().wxyz(),
        X_WB.translation(),
        np.zeros(3),
        tgt[3:6],
        tgt[0:3],
        tgt[3:6],
        built.R_WT,
    )
    hold_context = built.truth.hold.GetMyMutableContextFromRoot(context)
    built.truth.hold.SetVectorState(hold_context, rel)
    if built.ekf is not None:
        # The EKF takes over at the hand-over state (the paper switches to position hold
        # once the target is in view); its biases start at zero.
        x0 = np.zeros(16)
        x0[0:3], x0[3:6], x0[6:10] = -rel[0:3], rel[3:6], rel[6:10]
        built.ekf.set_initial_state(built.ekf.GetMyMutableContextFromRoot(context), x0)
    lag_context = quad.motor_lag.GetMyMutableContextFromRoot(context)
    quad.motor_lag.set_initial_output_value(lag_context, np.full(4, hover_thrust_per_rotor(scenario.vehicle)))


def _dot_escape(text: str) -> str:
    return "".join("\\" + c if c in '{}|<>"\\' else c for c in text)


def diagram_dot(diagram: Diagram) -> str:
    """A plain Graphviz DOT of the diagram: one record per system (name | type), one edge
    per connection labelled ``output → input``. Unlike Drake's own GetGraphvizString it
    uses no HTML labels, so every Graphviz build (including the WebAssembly one) draws it."""
    systems = diagram.GetSystems()
    ids = {id(s): f"s{i}" for i, s in enumerate(systems)}
    lines = [
        f'digraph "{_dot_escape(diagram.get_name())}" {{',
        "rankdir=LR; node [shape=record, fontsize=11, fontname=Helvetica]; edge [fontsize=8, fontname=Helvetica];",
    ]
    for s in systems:
        style = ", color=grey60, fontcolor=grey40" if s.get_name().startswith("log_") else ""
        label = f"{_dot_escape(s.get_name())}|{_dot_escape(type(s).__name__)}"
        lines.append(f'{ids[id(s)]} [label="{label}"{style}];')
    for (dst, dst_port), (src, src_port) in diagram.connection_map().items():
        out_name = src.get_output_port(int(src_port)).get_name()
        in_name = dst.get_input_port(int(dst_port)).get_name()
        label = _dot_escape(f"{out_name} → {in_name}")
        lines.append(f'{ids[id(src)]} -> {ids[id(dst)]} [label="{label}"];')
    lines.append("}")
    return "\n".join(lines) + "\n"
