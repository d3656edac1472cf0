"""The hand-kept model of the position loop that `hsvs_drake.studies.margins` used before
its margins were derived from the diagram's own blocks, kept as a test oracle.

The plant (rigid body, propellers, motor lag) is linearized at hover with Drake's
`Linearize`; the cascade is restated by hand in the frequency domain, with every stage's
zero-order hold, its rate, the hop between stages that update at the same tick, the
smoothing filter (the moving average's FIR response, or the low-pass's first-order one),
the D-term filter as a continuous first-order low-pass, ideal velocity feedback, and the
latencies as exact e^{-jωτ} factors. Measured against the whole nonlinear diagram it
agreed to 0.34 dB / 1.9° on position_hold (issue 18).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.primitives import Linearize

from hsvs_drake.config import Scenario
from hsvs_drake.geometry.frames import GRAVITY
from hsvs_drake.studies.loop_model import zoh
from hsvs_drake.world.plant import (
    STATE_P_WB,
    STATE_Q_WB,
    WRENCH,
    allocation_matrix,
    make_plant_diagram,
    set_hover_context,
)

AXES = ("x", "y", "z")
_X, _Z = 0, 2  # entries of a position
_QY = 2  # entry y of a quaternion [w, x, y, z]


def delay(s: np.ndarray, seconds: float) -> np.ndarray:
    """Pure delay e^{-sτ}.

    Parameters
    ----------
    s : (K,) ndarray of complex
        Laplace variable, 1/s (s = jω with ω in rad/s).
    seconds : float
        The delay τ, s.

    Returns
    -------
    (K,) ndarray of complex
        e^{-sτ} at `s`, dimensionless.
    """
    return np.exp(-s * seconds)


def moving_average_response(s: np.ndarray, order: int, period: float) -> np.ndarray:
    """Eq 5 as an FIR filter at the camera rate: mean of e^{-sjT}, j = 0..m.

    Parameters
    ----------
    s : (K,) ndarray of complex
        Laplace variable, 1/s (s = jω with ω in rad/s).
    order : int
        m of eq 5 (the mean is over m + 1 samples).
    period : float
        Camera period T, s.

    Returns
    -------
    (K,) ndarray of complex
        The filter's response at `s`, dimensionless.
    """
    return np.mean([np.exp(-s * j * period) for j in range(order + 1)], axis=0)


def low_pass_response(s: np.ndarray, cutoff_hz: float, period: float) -> np.ndarray:
    """The smoothing filter's first-order low-pass at the camera rate, as the system runs
    it: y_k = y_{k-1} + a (x_k - y_{k-1}), a = 1 - e^{-2π f_c T}, so a / (1 - (1 - a) z⁻¹).

    Parameters
    ----------
    s : (K,) ndarray of complex
        Laplace variable, 1/s (s = jω with ω in rad/s).
    cutoff_hz : float
        Cutoff frequency f_c, Hz.
    period : float
        Camera period T, s.

    Returns
    -------
    (K,) ndarray of complex
        The filter's response at `s`, dimensionless.
    """
    a = 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * period)
    return a / (1.0 - (1.0 - a) * np.exp(-s * period))


def smoothing_response(s: np.ndarray, scenario: Scenario) -> np.ndarray:
    """The frequency response of the scenario's `vision.smoothing` at the camera rate.

    Parameters
    ----------
    s : (K,) ndarray of complex
        Laplace variable, 1/s (s = jω with ω in rad/s).
    scenario : Scenario
        Its `vision` smoothing settings and `camera.rate_hz` (Hz).

    Returns
    -------
    (K,) ndarray of complex
        The response at `s`, dimensionless (ones for "none").
    """
    vi, T_cam = scenario.vision, 1.0 / scenario.camera.rate_hz
    if vi.smoothing == "moving_average":
        return moving_average_response(s, vi.moving_average_order, T_cam)
    if vi.smoothing == "low_pass":
        return low_pass_response(s, vi.low_pass_cutoff_hz, T_cam)
    return np.ones_like(s)


@dataclass
class LinearPlant:
    """Frequency responses of the hovering plant from Drake's linearization."""

    pitch_from_torque: control.StateSpace  # τ_y → θ (rad per N·m)
    x_from_torque: control.StateSpace  # τ_y → p_x
    z_from_thrust: control.StateSpace  # collective thrust → p_z


def linear_plant(scenario: Scenario) -> LinearPlant:
    """Linearize the plant (Drake) at hover and pick the SISO channels the loops use.

    Parameters
    ----------
    scenario : Scenario
        Only its `vehicle` section is used.

    Returns
    -------
    LinearPlant
        State-space channels: τ_y (N·m) → pitch θ (rad), τ_y (N·m) → p_x (m), and
        collective thrust (N) → p_z (m).
    """
    v = scenario.vehicle
    diagram, quad = make_plant_diagram(v)
    context = diagram.CreateDefaultContext()
    set_hover_context(quad, v, context, RigidTransform([0.0, 0.0, 1.5]))
    diagram.get_input_port().FixValue(context, np.full(4, v.hover_thrust_per_rotor_n()))
    lin = Linearize(diagram, context)
    A_inv = np.linalg.inv(allocation_matrix(v.arm_length_m, v.yaw_moment_ratio_m))
    A, B = lin.A(), lin.B()
    n = A.shape[0]
    # Output rows over the diagram's continuous state, which starts with the plant's
    # (the motor lag's follows): pitch ≈ 2 q_y about identity, p_x, p_z.
    C_pitch = np.zeros((1, n))
    C_pitch[0, STATE_Q_WB.start + _QY] = 2.0
    C_x = np.zeros((1, n))
    C_x[0, STATE_P_WB.start + _X] = 1.0
    C_z = np.zeros((1, n))
    C_z[0, STATE_P_WB.start + _Z] = 1.0
    b_tau_y = B @ A_inv[:, [WRENCH.tau_y]]
    b_thrust = B @ A_inv[:, [WRENCH.thrust]]
    return LinearPlant(
        control.ss(A, b_tau_y, C_pitch, 0),
        control.ss(A, b_tau_y, C_x, 0),
        control.ss(A, b_thrust, C_z, 0),
    )


def _response(sys: control.StateSpace, omega: np.ndarray) -> np.ndarray:
    return np.asarray(sys(1j * omega)).reshape(-1)


def loop_latency_response(s: np.ndarray, scenario: Scenario) -> np.ndarray:
    """What sits between the UAV's true position and the position the controller uses:
    the camera's hold, the smoothing filter, the processing, transport and link delays,
    the link's hold (`vision_ekf` only) and the controller-side feedback sampler.

    Parameters
    ----------
    s : (K,) ndarray of complex
        Laplace variable, 1/s (s = jω with ω in rad/s; nonzero).
    scenario : Scenario
        Camera, vision, link, controller rates (Hz) and delays (s), and the feedback mode.

    Returns
    -------
    (K,) ndarray of complex
        The product of those holds, filters and delays at `s`, dimensionless (m per m).
    """
    T_fb = 1.0 / scenario.controller.position_rate_hz
    if scenario.feedback == "truth":
        # No camera: the truth sampler holds the true state, read a tick later. (The
        # model before issue 18 put the vision chain's holds and delays here too.)
        T_truth = 1.0 / scenario.truth_feedback.rate_hz
        return zoh(s, T_truth) * delay(s, T_truth)
    T_cam = 1.0 / scenario.camera.rate_hz
    vi, link = scenario.vision, scenario.link
    through_link = scenario.feedback == "vision_ekf"
    m = zoh(s, T_cam) * smoothing_response(s, scenario)
    m = m * delay(s, vi.processing_delay_s + vi.transport_delay_s + (link.delay_s if through_link else 0.0))
    if through_link and link.rate_hz > 0:
        m = m * zoh(s, 1.0 / link.rate_hz)
    # The feedback sampler holds for a position period, read a tick later.
    return m * zoh(s, T_fb) * delay(s, T_fb)


def position_loop(scenario: Scenario, axis: str, omega: np.ndarray, plant: LinearPlant | None = None):
    """The open position loop L(jω) of one axis (x, y or z) as a python-control FRD.

    Parameters
    ----------
    scenario : Scenario
        Controller gains and rates, vehicle, vision and link latencies.
    axis : str
        "x", "y" or "z" (of T).
    omega : (K,) ndarray
        Frequencies, rad/s.
    plant : LinearPlant, optional
        The linearized plant (from `linear_plant(scenario)` if not given).

    Returns
    -------
    control.FrequencyResponseData
        L(jω) at `omega`, dimensionless (m per m), broken at the position measurement.
    """
    plant = plant or linear_plant(scenario)
    k, v = scenario.controller, scenario.vehicle
    s = 1j * omega
    i = AXES.index(axis)
    T_pos, T_att, T_rate = 1 / k.position_rate_hz, 1 / k.attitude_rate_hz, 1 / k.rate_rate_hz
    D_pos = zoh(s, T_pos)
    # The D term as control/position.py runs it: a backward difference (1 - z⁻¹)/T of
    # the velocity, low-passed by v̇_f += α (· - v̇_f), α = T / (T + RC), RC = 1/(2π f_c):
    # α (1 - z⁻¹) / (T (1 - (1 - α) z⁻¹)), written as s F_d. (Before issue 18 this was
    # the continuous 1 / (1 + s/ω_c).)
    rc = 1.0 / (2 * math.pi * k.velocity_derivative_cutoff_hz)
    alpha = T_pos / (T_pos + rc)
    z_inv = np.exp(-s * T_pos)
    F_d = alpha * (1 - z_inv) / (T_pos * (1 - (1 - alpha) * z_inv)) / s
    if axis == "z":
        # Collective thrust: position controller → (a tick later) attitude → rate → motors.
        hop = delay(s, T_pos) * zoh(s, T_att) * delay(s, T_rate) * zoh(s, T_rate)
        G_acc = v.mass_kg * _response(plant.z_from_thrust, omega) * s**2 * hop  # a_z / a_sp
    else:
        # Tilt: rate loop (1 kHz), attitude loop (250 Hz), then a = g θ.
        J = v.inertia_kgm2[1 if axis == "x" else 0]
        G_th = _response(plant.pitch_from_torque, omega) * (v.inertia_kgm2[1] / J)
        G_w = s * G_th
        D_rate = zoh(s, T_rate) * delay(s, T_rate)  # the rate loop reads the gyro each tick
        kp_r, ki_r, kd_r = (
            (k.kp_rate[1], k.ki_rate[1], k.kd_rate[1])
            if axis == "x"
            else (k.kp_rate[0], k.ki_rate[0], k.kd_rate[0])
        )
        L_pi = J * D_rate * G_w * (kp_r + ki_r / s)
        T_r = L_pi / (1 + J * D_rate * G_w * (kp_r + ki_r / s + kd_r * s))
        kp_a = k.kp_attitude[1] if axis == "x" else k.kp_attitude[0]
        # The attitude estimate (EKF, 250 Hz) is read a tick late; the setpoint a tick
        # after the position controller wrote it.
        D_att = zoh(s, T_att) * delay(s, T_att)
        T_a = kp_a * D_att * T_r / s / (1 + kp_a * D_att * T_r / s)
        # a_x = g θ and θ_sp = a_sp / g (the linearized attitude_from_thrust), so a / a_sp
        # is T_a; Drake's x/θ (which is g/s²) stands in for the g.
        x_per_theta = _response(plant.x_from_torque, omega) / G_th
        G_acc = T_a * delay(s, T_pos) * x_per_theta * s**2 / GRAVITY
    kv, ki, kd = k.kp_velocity[i], k.ki_velocity[i], k.kd_velocity[i]
    G_vel = D_pos * G_acc / s  # v / a_sp, with the position controller's hold
    T_v = G_vel * (kv + ki / s) / (1 + G_vel * (kv + ki / s + kd * s * F_d))
    latency = loop_latency_response(s, scenario)
    L = k.kp_position[i] * T_v / s * latency
    return control.frd(L, omega)
