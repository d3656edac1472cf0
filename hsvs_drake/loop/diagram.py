"""Builds the closed-loop Diagram of a Scenario, every system added by name."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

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

from hsvs_drake.config import Scenario, ekf_horizon_s
from hsvs_drake.control import AttitudeController, PositionController, RateController
from hsvs_drake.estimation.ekf import NOMINAL_SIZE
from hsvs_drake.estimation.ekf import P_ as EKF_P_TB
from hsvs_drake.estimation.ekf import Q_ as EKF_Q_TB
from hsvs_drake.estimation.ekf import V_ as EKF_V_TB
from hsvs_drake.estimation.ekf_system import EkfSystem
from hsvs_drake.feedback.vision_ekf_feedback import VisionEkfFeedback
from hsvs_drake.feedback.vision_feedback import VisionFeedback
from hsvs_drake.geometry.frames import REL_P_BT, REL_Q_TB, REL_V_TB, R_WT_from_R_WO, relative_state, rot_z
from hsvs_drake.io.video import VideoRecorder
from hsvs_drake.sensors.baro import Barometer
from hsvs_drake.sensors.camera import Camera, TrueCamera
from hsvs_drake.sensors.imu import ImuSampler, add_imu
from hsvs_drake.sensors.truth import TruthFeedback, add_truth_feedback
from hsvs_drake.vision.estimator import VisionEstimator
from hsvs_drake.vision.smoothing import MEASUREMENT, SmoothingFilter
from hsvs_drake.world.plant import Quadrotor, add_quadrotor
from hsvs_drake.world.target import TARGET_STATE, TargetPose, add_target, target_kinematics
from hsvs_drake.world.uncertainty import TrueWorld, has_dispersion, true_world
from hsvs_drake.world.wind import AirframeDrag, WindField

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
    smoothing: SmoothingFilter | None = None
    imu: ImuSampler | None = None
    ekf: EkfSystem | None = None
    baro: Barometer | None = None
    wind: WindField | None = None
    world_seed: int | None = None  # the seed the true world was drawn for (None: no dispersion)
    failure: str | None = None  # why the last simulation stopped early (None: it ran to the end)
    video: VideoRecorder | None = None  # with `build_diagram(..., video=PATH)`


def build_diagram(
    scenario: Scenario, seed: int | None = None, video: str | Path | None = None
) -> BuiltDiagram:
    """The closed loop of `scenario`: plant, target, feedback (truth, vision or vision +
    EKF), the cascade, and a logger per signal of the log, each system added by name.

    Parameters
    ----------
    scenario : Scenario
        The experiment to build (assumed valid: see `hsvs_drake.config.validate`).
    seed : int, optional
        The seed of the true world's draws (default: the scenario's).
    video : str or Path, optional
        Record every camera frame to this .avi (MJPG) or .mp4 file (`camera.mode: image`).

    Returns
    -------
    BuiltDiagram
        The diagram and its handles: plant, target, truth feedback, R_WT (3, 3), the
        loggers by signal name; camera, estimator and smoothing with vision feedback,
        imu and ekf with `vision_ekf` (None otherwise).
    """
    builder = DiagramBuilder()
    seed = scenario.simulation.seed if seed is None else seed
    world = true_world(scenario, seed)
    quad = add_quadrotor(builder, world.vehicle, world.thrust_ratio)
    wind = _add_drag_and_wind(builder, scenario, quad, world)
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
    vision = {"relative_state": truth.output}
    if scenario.feedback in ("vision", "vision_ekf"):
        vision = _add_vision(builder, scenario, quad, target, target_pose, truth, world)
    position, rate = _add_cascade(builder, scenario, quad, vision)
    recorder = None
    if video is not None:
        recorder = builder.AddNamedSystem("video_recorder", VideoRecorder(scenario.camera, R_WT, video))
        for port in ("image", "frame_info", "snapshot"):
            builder.Connect(vision["camera"].GetOutputPort(port), recorder.GetInputPort(port))

    loggers = _add_loggers(builder, scenario, quad, target, vision, position, rate, wind)

    diagram = builder.Build()
    diagram.set_name(scenario.name or "hsvs")
    handles = {k: vision.get(k) for k in ("camera", "estimator", "smoothing", "imu", "ekf", "baro")}
    world_seed = seed if has_dispersion(scenario.uncertainty) else None
    return BuiltDiagram(
        diagram,
        quad,
        target,
        target_pose,
        truth,
        R_WT,
        loggers,
        **handles,
        wind=wind,
        world_seed=world_seed,
        video=recorder,
    )


def _add_loggers(builder, scenario: Scenario, quad, target, vision: dict, position, rate, wind) -> dict:
    """A VectorLogSink per signal of the log, at the scenario's log rate, by signal name."""
    signals = [
        ("plant_state", quad.plant.get_state_output_port()),
        ("target_state", target.get_output_port()),
        ("feedback", vision["relative_state"]),
        ("attitude_setpoint", position.GetOutputPort("attitude_setpoint")),
        ("thrust_T", position.GetOutputPort("thrust_T")),
        ("rotor_thrust_cmd", rate.GetOutputPort("rotor_thrust_cmd")),
    ]
    if "target_lost" in vision:
        signals.append(("target_lost", vision["target_lost"]))
    if "ekf" in vision:
        signals.append(("ekf_estimate", vision["ekf"].GetOutputPort("estimate")))
        signals.append(("ekf_velocity_W", vision["ekf"].GetOutputPort("velocity_W")))
    if wind is not None:
        signals.append(("wind", wind.get_output_port()))
    period = 1.0 / scenario.simulation.log_rate_hz
    loggers = {}
    for name, port in signals:
        loggers[name] = LogVectorOutput(port, builder, period)
        loggers[name].set_name(f"log_{name}")

    return loggers


def _add_drag_and_wind(builder, scenario: Scenario, quad: Quadrotor, world: TrueWorld) -> WindField | None:
    """Airframe drag on the plant, in the scenario's wind (none: still air); nothing when
    the vehicle has no drag coefficients (the ideal airframe)."""
    v = scenario.vehicle
    if not v.has_drag():
        return None
    drag = builder.AddNamedSystem(
        "drag", AirframeDrag(v, world.vehicle.mass_kg, scenario.wind.air_density_kgm3)
    )
    builder.Connect(quad.plant.get_state_output_port(), drag.GetInputPort("plant_state"))
    # Held at the wind's rate: drag changes over seconds (1/d ≈ 2 s), and the hold spares
    # a Python evaluation at every integrator stage.
    hold = builder.AddNamedSystem("drag_hold", ZeroOrderHold(1.0 / scenario.wind.rate_hz, 6))
    builder.Connect(drag.GetOutputPort("generalized_force"), hold.get_input_port())
    builder.Connect(hold.get_output_port(), quad.plant.get_applied_generalized_force_input_port())
    wind = builder.AddNamedSystem("wind", WindField(scenario.wind))
    builder.Connect(wind.get_output_port(), drag.GetInputPort("wind_W"))
    return wind


def _add_cascade(builder, scenario: Scenario, quad: Quadrotor, vision: dict):
    """Setpoint, position, attitude and rate controllers on the feedback port."""
    sp = scenario.setpoint
    setpoint = builder.AddNamedSystem(
        "setpoint", ConstantVectorSource(np.array([*sp.p_BT_m, math.radians(sp.yaw_deg)]))
    )
    k, v = scenario.controller, scenario.vehicle
    feedback_port = vision["relative_state"]
    position = builder.AddNamedSystem("position_controller", PositionController(k, v))
    attitude = builder.AddNamedSystem("attitude_controller", AttitudeController(k, v.hover_thrust_n()))
    rate = builder.AddNamedSystem("rate_controller", RateController(k, v))
    gyro = (
        vision["rate_gyro"]
        if k.rate_gyro == "imu" and "rate_gyro" in vision
        else quad.gyro.get_measurement_output_port()
    )
    builder.Connect(feedback_port, position.GetInputPort("relative_state"))
    builder.Connect(setpoint.get_output_port(), position.GetInputPort("setpoint"))
    if "target_lost" in vision:
        builder.Connect(vision["target_lost"], position.GetInputPort("target_lost"))
    builder.Connect(position.GetOutputPort("attitude_setpoint"), attitude.GetInputPort("attitude_setpoint"))
    builder.Connect(feedback_port, attitude.GetInputPort("relative_state"))
    builder.Connect(attitude.GetOutputPort("rate_setpoint"), rate.GetInputPort("rate_setpoint"))
    builder.Connect(gyro, rate.GetInputPort("body_rates"))
    builder.Connect(rate.GetOutputPort("rotor_thrust_cmd"), quad.motor_lag.get_input_port())
    return position, rate


def add_transport_delay(builder, name: str, port, delay_s: float):
    """A C++ DiscreteTimeDelay of `delay_s` (1 ms resolution), or the port itself."""
    steps = int(round(delay_s / TRANSPORT_TICK_S))
    if steps == 0:
        return port
    delay = builder.AddNamedSystem(name, DiscreteTimeDelay(TRANSPORT_TICK_S, steps, port.size()))
    builder.Connect(port, delay.get_input_port())
    return delay.get_output_port()


def _add_vision_chain(builder, scenario: Scenario, quad, target, target_pose, world: TrueWorld) -> dict:
    """Camera (the true one) → VisionEstimator (the nominal model) → SmoothingFilter →
    transport delay."""
    cam_cfg, vis = scenario.camera, scenario.vision
    true_camera = TrueCamera(
        world.camera_model,
        np.asarray(world.camera.p_BC_m),
        world.R_BC,
        world.led_positions_O,
        world.camera_time_offset_s,
    )
    camera = builder.AddNamedSystem(
        "camera", Camera(cam_cfg, target_pose.R_WO, scenario.simulation.seed, true_camera)
    )
    builder.Connect(quad.plant.get_state_output_port(), camera.GetInputPort("plant_state"))
    builder.Connect(target.get_output_port(), camera.GetInputPort("target_state"))
    estimator = builder.AddNamedSystem("vision_estimator", VisionEstimator(cam_cfg, vis))
    if cam_cfg.mode == "image":
        builder.Connect(camera.GetOutputPort("image"), estimator.GetInputPort("image"))
    else:
        builder.Connect(camera.GetOutputPort("features"), estimator.GetInputPort("features"))
    builder.Connect(camera.GetOutputPort("frame_info"), estimator.GetInputPort("frame_info"))
    smoothing = builder.AddNamedSystem("smoothing_filter", SmoothingFilter(vis, cam_cfg.rate_hz))
    builder.Connect(estimator.GetOutputPort("sample"), smoothing.GetInputPort("sample"))
    measurement = add_transport_delay(
        builder, "transport_delay", smoothing.GetOutputPort("measurement"), vis.transport_delay_s
    )
    return {"camera": camera, "estimator": estimator, "smoothing": smoothing, "measurement": measurement}


def _add_imu_and_rate_gyro(builder, scenario: Scenario, quad, world: TrueWorld, out: dict) -> ImuSampler:
    """The IMU (truly mounted) and, for `controller.rate_gyro: imu`, its gyro for the rate loop."""
    sim = scenario.simulation
    imu = add_imu(builder, quad, scenario.imu, sim.duration_s, sim.seed, world.R_BS_imu)
    out["imu"] = imu
    if scenario.controller.rate_gyro == "imu":
        out["rate_gyro"] = imu.GetOutputPort("gyro")
    return imu


def _add_vision(builder, scenario: Scenario, quad, target, target_pose, truth, world: TrueWorld) -> dict:
    """The vision chain, then VisionFeedback (vision) or link + IMU + EKF + VisionEkfFeedback."""
    out = _add_vision_chain(builder, scenario, quad, target, target_pose, world)
    measurement = out.pop("measurement")
    if scenario.feedback == "vision":
        feedback = builder.AddNamedSystem(
            "vision_feedback",
            VisionFeedback(
                scenario.controller.position_rate_hz,
                scenario.vision.velocity_filter_hz,
                scenario.target_lost.timeout_s,
            ),
        )
        builder.Connect(measurement, feedback.GetInputPort("measurement"))
        builder.Connect(truth.output, feedback.GetInputPort("truth_state"))
        out["relative_state"] = feedback.GetOutputPort("relative_state")
        out["target_lost"] = feedback.GetOutputPort("target_lost")
        if scenario.controller.rate_gyro == "imu":
            _add_imu_and_rate_gyro(builder, scenario, quad, world, out)
        return out

    # vision_ekf: the serial link (ZOH at its rate, then its delay), the IMU and the EKF.
    link = scenario.link
    if link.rate_hz > 0:
        hold = builder.AddNamedSystem("link_hold", ZeroOrderHold(1.0 / link.rate_hz, MEASUREMENT.size))
        builder.Connect(measurement, hold.get_input_port())
        measurement = hold.get_output_port()
    measurement = add_transport_delay(builder, "link_delay", measurement, link.delay_s)
    imu = _add_imu_and_rate_gyro(builder, scenario, quad, world, out)
    ekf = builder.AddNamedSystem(
        "ekf", EkfSystem(scenario.imu, scenario.ekf, ekf_horizon_s(scenario), scenario.baro)
    )
    builder.Connect(imu.GetOutputPort("imu"), ekf.GetInputPort("imu"))
    if scenario.baro.rate_hz > 0:
        baro = builder.AddNamedSystem("barometer", Barometer(scenario.baro, scenario.simulation.seed))
        builder.Connect(quad.plant.get_state_output_port(), baro.GetInputPort("plant_state"))
        builder.Connect(baro.GetOutputPort("height"), ekf.GetInputPort("baro"))
        out["baro"] = baro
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
    builder.Connect(ekf.GetOutputPort("velocity_W"), feedback.GetInputPort("velocity_W"))
    out.update(
        ekf=ekf,
        relative_state=feedback.GetOutputPort("relative_state"),
        target_lost=feedback.GetOutputPort("target_lost"),
    )
    return out


def initial_X_WB(scenario: Scenario, R_WT: np.ndarray) -> RigidTransform:
    """The UAV's start pose: the setpoint, offset by the scenario's initial offsets.

    Parameters
    ----------
    scenario : Scenario
        Setpoint (p_BT in T, m; relative yaw, deg), initial offsets (of p_TB in T, m; of the
        yaw, deg) and the target's position at t = 0.
    R_WT : (3, 3) ndarray
        Orientation of the servo frame T in W.

    Returns
    -------
    RigidTransform
        X_WB: R_WB = R_WT rot_z(yaw_sp + yaw offset), p_WB = p_WT + R_WT (-p_BT_sp + offset), m.
    """
    p_WT = target_kinematics(0.0, scenario.target)[TARGET_STATE.p_WO]
    p_TB = -np.asarray(scenario.setpoint.p_BT_m) + np.asarray(scenario.simulation.initial_offset_m)
    yaw = math.radians(scenario.setpoint.yaw_deg + scenario.simulation.initial_yaw_offset_deg)
    return RigidTransform(RotationMatrix(R_WT @ rot_z(yaw)), p_WT + R_WT @ p_TB)


def set_initial_conditions(built: BuiltDiagram, scenario: Scenario, context: Context) -> None:
    """At rest (relative to the target) at the start pose, motors at hover thrust.

    The truth hold starts holding that state, so the controllers' first tick at t = 0
    (simultaneous with the hold's first sample) does not see zeros.

    Parameters
    ----------
    built : BuiltDiagram
        The diagram built from `scenario`.
    scenario : Scenario
        Setpoint, initial offsets, target and vehicle of the start.
    context : Context
        The diagram's root context, modified in place (plant pose and velocity, truth
        hold, EKF start state, motor lag).

    Returns
    -------
    None
    """
    quad = built.quad
    plant_context = quad.plant.GetMyMutableContextFromRoot(context)
    X_WB = initial_X_WB(scenario, built.R_WT)
    quad.plant.SetFreeBodyPose(plant_context, quad.body, X_WB)
    tgt = target_kinematics(0.0, scenario.target)
    p_WT, v_WT = tgt[TARGET_STATE.p_WO], tgt[TARGET_STATE.v_WO]
    quad.plant.SetFreeBodySpatialVelocity(plant_context, quad.body, SpatialVelocity(np.zeros(3), v_WT))
    rel = relative_state(
        X_WB.rotation().ToQuaternion().wxyz(), X_WB.translation(), np.zeros(3), v_WT, p_WT, v_WT, built.R_WT
    )
    hold_context = built.truth.hold.GetMyMutableContextFromRoot(context)
    built.truth.hold.SetVectorState(hold_context, rel)
    if built.ekf is not None:
        # The EKF takes over at the hand-over state (the paper switches to position hold
        # once the target is in view); its biases start at zero.
        x0 = np.zeros(NOMINAL_SIZE)
        x0[EKF_P_TB], x0[EKF_V_TB], x0[EKF_Q_TB] = -rel[REL_P_BT], rel[REL_V_TB], rel[REL_Q_TB]
        built.ekf.set_initial_state(context, x0)
    lag_context = quad.motor_lag.GetMyMutableContextFromRoot(context)
    quad.motor_lag.set_initial_output_value(
        lag_context, np.full(4, scenario.vehicle.hover_thrust_per_rotor_n())
    )


def _dot_escape(text: str) -> str:
    return "".join("\\" + c if c in '{}|<>"\\' else c for c in text)


def diagram_dot(diagram: Diagram) -> str:
    """A plain Graphviz DOT of the diagram: one record per system (name | type), one edge
    per connection labelled ``output → input``. Unlike Drake's own GetGraphvizString it
    uses no HTML labels, so every Graphviz build (including the WebAssembly one) draws it.

    Parameters
    ----------
    diagram : Diagram
        The Drake diagram to draw (its direct subsystems and their connections).

    Returns
    -------
    str
        The DOT source, ending with a newline.
    """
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
