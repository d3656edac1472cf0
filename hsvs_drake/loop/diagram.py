"""Builds the closed-loop Diagram of a Scenario, every system added by name."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.math import SpatialVelocity
from pydrake.systems.framework import Context, Diagram, System
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource, VectorLogSink, ZeroOrderHold

from hsvs_drake.config import Scenario
from hsvs_drake.estimation.ekf import BG_ as EKF_BG
from hsvs_drake.estimation.ekf import NOMINAL_SIZE
from hsvs_drake.estimation.ekf import P_ as EKF_P_TB
from hsvs_drake.estimation.ekf import Q_ as EKF_Q_TB
from hsvs_drake.estimation.ekf import V_ as EKF_V_TB
from hsvs_drake.geometry.frames import (
    REL_P_BT,
    REL_Q_TB,
    REL_V_TB,
    R_WO_from_yaw,
    R_WT_from_R_WO,
    relative_state,
    rot_z,
)
from hsvs_drake.io.video import VideoRecorder
from hsvs_drake.loop.blocks import BlockFactory, check_block_names
from hsvs_drake.loop.cascade import Cascade
from hsvs_drake.loop.link import SerialLink
from hsvs_drake.loop.ports import Wiring
from hsvs_drake.loop.state_estimator import StateEstimator
from hsvs_drake.loop.vision_chain import VisionChain
from hsvs_drake.seeding import stream
from hsvs_drake.sensors.baro import Barometer
from hsvs_drake.sensors.imu import ImuSampler, add_imu, turn_on_bias
from hsvs_drake.sensors.truth import TruthFeedback, add_truth_feedback
from hsvs_drake.sim.monitor import DivergenceMonitor
from hsvs_drake.world.plant import Quadrotor, add_quadrotor
from hsvs_drake.world.target import TARGET_STATE, target_kinematics, target_trajectory
from hsvs_drake.world.uncertainty import TrueWorld, has_dispersion, true_world
from hsvs_drake.world.wind import AirframeDrag, WindField


@dataclass
class BuiltDiagram:
    """The diagram and the handles of the systems `simulate` reads or sets (handles only:
    a run's outcome lives in its result)."""

    diagram: Diagram
    quad: Quadrotor
    target: TrajectorySource
    truth: TruthFeedback
    R_WT: np.ndarray
    loggers: dict[str, VectorLogSink]
    vision: VisionChain | None = None  # with vision feedback
    link: SerialLink | None = None  # with `vision_ekf`
    state_estimator: StateEstimator | None = None  # with vision feedback
    cascade: Cascade | None = None
    imu: ImuSampler | None = None
    baro: Barometer | None = None
    wind: WindField | None = None
    world_seed: int | None = None  # the seed the true world was drawn for (None: no dispersion)
    video: VideoRecorder | None = None  # with `build_diagram(..., video=PATH)`
    monitor: DivergenceMonitor | None = None  # the run's divergence verdict (`sim.monitor`)
    blocks: Mapping[str, BlockFactory] | None = None  # the user's blocks it was built with

    @property
    def camera(self) -> System | None:
        return self.vision.camera if self.vision else None

    @property
    def estimator(self) -> System | None:
        return self.vision.estimator if self.vision else None

    @property
    def smoothing(self) -> System | None:
        return self.vision.smoothing if self.vision else None

    @property
    def ekf(self) -> System | None:
        return self.state_estimator.ekf if self.state_estimator else None


def build_diagram(
    scenario: Scenario,
    seed: int | None = None,
    video: str | Path | None = None,
    blocks: Mapping[str, BlockFactory] | None = None,
    loop_break: System | None = None,
) -> BuiltDiagram:
    """The closed loop of `scenario` (the paper's Figure 7): plant, target, the vision
    chain, the serial link and the state estimator (with vision feedback; the truth
    sampler otherwise), the cascade, and a logger per signal of the log, each system
    added by name and each connection checked for matching layouts (`loop.ports`).

    Parameters
    ----------
    scenario : Scenario
        The experiment to build (assumed valid: see `hsvs_drake.config.validate`).
    seed : int, optional
        The seed of the true world's draws (default: the scenario's).
    video : str or Path, optional
        Record every camera frame to this .avi (MJPG) or .mp4 file (`camera.mode: image`).
    blocks : mapping of str to callable, optional
        The user's own blocks by name (`hsvs_drake.loop.blocks`).
    loop_break : System, optional
        A system with a ``relative_state`` input and output (`loop.loop_break.LoopBreak`),
        added as ``loop_break`` between the feedback and the cascade: the loop broken at
        the position measurement (the ``feedback`` log stays the feedback's own output).

    Returns
    -------
    BuiltDiagram
        The diagram and its handles.
    """
    check_block_names(blocks, scenario.feedback)
    w = Wiring()
    seed = scenario.simulation.seed if seed is None else seed
    world = true_world(scenario, seed)
    quad = add_quadrotor(w.builder, world.vehicle, world.thrust_ratio)
    wind = _add_drag_and_wind(w, scenario, quad, world)
    R_WO = R_WO_from_yaw(math.radians(scenario.target.yaw_deg))
    R_WT = R_WT_from_R_WO(R_WO)
    target = w.add(
        "target",
        TrajectorySource(
            target_trajectory(scenario.target, scenario.simulation.duration_s), output_derivative_order=2
        ),
    )
    w.declare(target.get_output_port(), "target_state")
    plant_state = quad.plant.get_state_output_port()
    truth = add_truth_feedback(
        w.builder,
        plant_state,
        target.get_output_port(),
        quad.gyro.get_measurement_output_port(),
        R_WT,
        scenario.truth_feedback.rate_hz,
    )
    w.declare(truth.output, "relative_state")  # the truth sampler's hold: [p_BT, v_TB, q_TB, w_B]
    built = BuiltDiagram(None, quad, target, truth, R_WT, {}, wind=wind)
    built.world_seed = seed if has_dispersion(scenario.uncertainty) else None
    built.blocks = dict(blocks) if blocks else None
    feedback, target_lost = truth.output, None
    if scenario.feedback in ("vision", "vision_ekf"):
        feedback, target_lost = _add_vision(w, scenario, built, R_WO, world, blocks)
    if scenario.feedback == "vision" and scenario.controller.rate_gyro == "imu":
        built.imu = _add_imu(w, scenario, quad, world)
    built.cascade = cascade = w.add("cascade", Cascade(scenario, blocks))
    into_cascade = feedback
    if loop_break is not None:
        w.connect(feedback, w.add("loop_break", loop_break).GetInputPort("relative_state"))
        into_cascade = loop_break.GetOutputPort("relative_state")
    w.connect(into_cascade, cascade.GetInputPort("relative_state"))
    if target_lost is not None:
        w.connect(target_lost, cascade.GetInputPort("target_lost"))
    gyro = quad.gyro.get_measurement_output_port()
    if scenario.controller.rate_gyro == "imu" and built.imu is not None:
        gyro = built.imu.GetOutputPort("gyro")
    w.connect(gyro, cascade.GetInputPort("body_rates"))
    w.connect(cascade.GetOutputPort("rotor_thrust_cmd"), quad.motor_lag.get_input_port())
    if video is not None:
        recorder = VideoRecorder(scenario.camera, R_WT, video, scenario.target.led_positions_m)
        built.video = w.add("video_recorder", recorder)
        for port in ("image", "frame_info", "snapshot"):
            w.connect(built.vision.GetOutputPort(port), built.video.GetInputPort(port))
    built.loggers = _add_loggers(w, scenario, built, feedback, target_lost)
    built.monitor = _add_monitor(w, scenario, built, target_lost)
    built.diagram = w.builder.Build()
    # A name that is not Unicode (from the Python API; files refuse it) escaped, as Drake takes only text.
    built.diagram.set_name((scenario.name or "hsvs").encode("utf-8", "backslashreplace").decode())
    return built


def _add_loggers(w: Wiring, scenario: Scenario, built: BuiltDiagram, feedback, target_lost) -> dict:
    """A VectorLogSink per signal of the log, at the scenario's log rate, by signal name."""
    quad, cascade = built.quad, built.cascade
    signals = [
        ("plant_state", quad.plant.get_state_output_port()),
        ("target_state", built.target.get_output_port()),
        ("feedback", feedback),
        ("attitude_setpoint", cascade.GetOutputPort("attitude_setpoint")),
        ("thrust_T", cascade.GetOutputPort("thrust_T")),
        ("rotor_thrust_cmd", cascade.GetOutputPort("rotor_thrust_cmd")),
    ]
    if target_lost is not None:
        signals.append(("target_lost", target_lost))
    if built.ekf is not None:
        signals.append(("ekf_estimate", built.state_estimator.GetOutputPort("estimate")))
        signals.append(("ekf_velocity_W", built.state_estimator.GetOutputPort("velocity_W")))
    if built.wind is not None:
        signals.append(("wind", built.wind.get_output_port()))
    period = 1.0 / scenario.simulation.log_rate_hz
    loggers = {}
    for name, port in signals:
        loggers[name] = LogVectorOutput(port, w.builder, period)
        loggers[name].set_name(f"log_{name}")
    return loggers


def _add_monitor(w: Wiring, scenario: Scenario, built: BuiltDiagram, target_lost) -> DivergenceMonitor:
    """The divergence monitor on the plant's and the target's states and the feedback's
    target-lost flag, at the position controller's rate (it feeds nothing)."""
    monitor = w.add(
        "divergence_monitor",
        DivergenceMonitor(
            scenario.controller.position_rate_hz,
            built.R_WT,
            scenario.setpoint.p_BT_m,
            scenario.target_lost.safe_height_m,
        ),
    )
    w.connect(built.quad.plant.get_state_output_port(), monitor.GetInputPort("plant_state"))
    w.connect(built.target.get_output_port(), monitor.GetInputPort("target_state"))
    if target_lost is not None:
        w.connect(target_lost, monitor.GetInputPort("target_lost"))
    return monitor


def _add_drag_and_wind(w: Wiring, scenario: Scenario, quad: Quadrotor, world: TrueWorld) -> WindField | None:
    """Airframe drag on the plant, in the scenario's wind (none: still air); nothing when
    the vehicle has no drag coefficients (the ideal airframe)."""
    v = scenario.vehicle
    if not v.has_drag():
        return None
    drag = w.add("drag", AirframeDrag(v, world.vehicle.mass_kg, scenario.wind.air_density_kgm3))
    w.connect(quad.plant.get_state_output_port(), drag.GetInputPort("plant_state"))
    # Held at the wind's rate: drag changes over seconds (1/d ≈ 2 s), and the hold spares
    # a Python evaluation at every integrator stage.
    hold = w.add("drag_hold", ZeroOrderHold(1.0 / scenario.wind.rate_hz, 6))
    w.connect(drag.GetOutputPort("generalized_force"), hold.get_input_port())
    w.connect(hold.get_output_port(), quad.plant.get_applied_generalized_force_input_port())
    wind = w.add("wind", WindField(scenario.wind))
    w.connect(wind.get_output_port(), drag.GetInputPort("wind_W"))
    return wind


def _add_imu(w: Wiring, scenario: Scenario, quad: Quadrotor, world: TrueWorld) -> ImuSampler:
    """The IMU (truly mounted): C++ accelerometer and gyroscope, and the noisy sampler."""
    sim = scenario.simulation
    return add_imu(w.builder, quad, scenario.imu, sim.duration_s, sim.seed, world.R_BS_imu, connect=w.connect)


def _add_vision(w: Wiring, scenario: Scenario, built: BuiltDiagram, R_WO, world: TrueWorld, blocks):
    """The vision chain, then the state estimator (with `vision_ekf` behind the serial
    link, with the IMU and barometer); returns the relative-state and target-lost ports."""
    quad = built.quad
    built.vision = vision = w.add("vision_chain", VisionChain(scenario, R_WO, world, blocks))
    w.connect(quad.plant.get_state_output_port(), vision.GetInputPort("plant_state"))
    w.connect(built.target.get_output_port(), vision.GetInputPort("target_state"))
    built.state_estimator = est = w.add("state_estimator", StateEstimator(scenario, blocks))
    if scenario.feedback == "vision":
        w.connect(vision.GetOutputPort("measurement"), est.GetInputPort("measurement"))
        w.connect(built.truth.output, est.GetInputPort("truth_state"))
    else:
        built.link = link = w.add("serial_link", SerialLink(scenario.link))
        w.connect(vision.GetOutputPort("measurement"), link.GetInputPort("measurement"))
        w.connect(link.GetOutputPort("measurement"), est.GetInputPort("vision"))
        built.imu = _add_imu(w, scenario, quad, world)
        w.connect(built.imu.GetOutputPort("imu"), est.GetInputPort("imu"))
        if scenario.baro.rate_hz > 0:
            built.baro = w.add("barometer", Barometer(scenario.baro, scenario.simulation.seed))
            w.connect(quad.plant.get_state_output_port(), built.baro.GetInputPort("plant_state"))
            w.connect(built.baro.GetOutputPort("height"), est.GetInputPort("baro"))
    return est.GetOutputPort("relative_state"), est.GetOutputPort("target_lost")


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
        # once the target is in view), with the gyro bias of the pre-flight calibration
        # (`EkfConfig.initial_gyro_bias_sigma`); its accelerometer bias starts at zero.
        x0 = np.zeros(NOMINAL_SIZE)
        x0[EKF_P_TB], x0[EKF_V_TB], x0[EKF_Q_TB] = -rel[REL_P_BT], rel[REL_V_TB], rel[REL_Q_TB]
        x0[EKF_BG] = _calibrated_gyro_bias(built, scenario, context)
        built.ekf.set_initial_state(context, x0)
    lag_context = quad.motor_lag.GetMyMutableContextFromRoot(context)
    quad.motor_lag.set_initial_output_value(
        lag_context, np.full(4, scenario.vehicle.hover_thrust_per_rotor_n())
    )


def _calibrated_gyro_bias(built: BuiltDiagram, scenario: Scenario, context: Context) -> np.ndarray:
    """The IMU's gyro bias at t = 0 as a calibration at rest measured it: its true turn-on
    bias (the IMU's seed in `context`) plus the calibration's error, σ =
    `initial_gyro_bias_sigma` per axis, drawn from the EKF's own stream (rad/s, (3,))."""
    seed = built.imu.get_seed(built.imu.GetMyContextFromRoot(context))
    true_bias = turn_on_bias(scenario.imu, seed, built.imu.get_name())[3:]
    error = stream(seed, f"{built.ekf.get_name()}/gyro_calibration").standard_normal(3)
    return true_bias + scenario.ekf.initial_gyro_bias_sigma * error


def systems_by_name(diagram: Diagram) -> dict[str, System]:
    """Every system of `diagram` by name, sub-diagrams walked (each block's name is unique
    in the loop: `camera`, `ekf`, `position_controller`, …; a sub-diagram is listed too).

    Parameters
    ----------
    diagram : Diagram
        The built loop (or any diagram).

    Returns
    -------
    dict of str to System
        Name -> system, in the order Drake lists them, depth first.
    """
    out: dict[str, System] = {}
    for s in diagram.GetSystems():
        out[s.get_name()] = s
        if isinstance(s, Diagram):
            out.update(systems_by_name(s))
    return out
