"""Position P and velocity PID (paper eq 6-8, PX4 MulticopterPositionControl) in T.

The position controller works on the UAV's position in T, p_TB = -p_BT, and outputs a
thrust vector in T (N); `attitude_from_thrust` (eq 9-12) turns it and the yaw setpoint
into the attitude setpoint the attitude controller tracks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from hsvs_drake.config import ControllerConfig, VehicleConfig
from hsvs_drake.frames import GRAVITY, REL_P_BT, REL_V_TB, RELATIVE_STATE_SIZE, quat_from_matrix


def attitude_from_thrust(thrust: np.ndarray, yaw: float) -> np.ndarray:
    """Desired body orientation (3×3, z-up frame) for a thrust vector and a yaw.

    Body z points along the thrust; body x lies in the vertical plane of the yaw
    direction [cos yaw, sin yaw, 0] (PX4 ``bodyzToAttitude``, paper eq 9-12 in z-up).
    A zero thrust gives the level attitude at that yaw.
    """
    thrust = np.asarray(thrust, dtype=float)
    n = float(np.linalg.norm(thrust))
    z_B = thrust / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])
    y_C = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    x_B = np.cross(y_C, z_B)
    nx = np.linalg.norm(x_B)
    if nx < 1e-9:
        # Thrust along y_C (horizontal, sideways): keep body x horizontal at the yaw.
        x_B = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        x_B -= np.dot(x_B, z_B) * z_B
        nx = np.linalg.norm(x_B)
    x_B /= nx
    if z_B[2] < 0.0:
        # Upside-down thrust: PX4 flips x so the vehicle does not yaw by 180°.
        x_B = -x_B
    y_B = np.cross(z_B, x_B)
    return np.column_stack([x_B, y_B, z_B])


@dataclass(frozen=True)
class PositionGains:
    """Numeric form of the position/velocity part of ControllerConfig, SI units."""

    mass: float  # kg
    kp_position: np.ndarray  # 1/s
    kp_velocity: np.ndarray  # 1/s
    ki_velocity: np.ndarray  # 1/s²
    kd_velocity: np.ndarray  # -
    derivative_alpha: float  # -, low-pass coefficient of the velocity derivative
    max_velocity_xy: float  # m/s
    max_velocity_up: float  # m/s
    max_velocity_down: float  # m/s
    max_tilt: float  # rad
    thrust_min: float  # N, collective
    thrust_max: float  # N, collective

    @staticmethod
    def from_config(c: ControllerConfig, v: VehicleConfig) -> PositionGains:
        dt = 1.0 / c.position_rate_hz
        rc = 1.0 / (2.0 * math.pi * c.velocity_derivative_cutoff_hz)
        full = 4.0 * v.thrust_max_per_rotor_n
        return PositionGains(
            mass=v.mass_kg,
            kp_position=np.array(c.kp_position),
            kp_velocity=np.array(c.kp_velocity),
            ki_velocity=np.array(c.ki_velocity),
            kd_velocity=np.array(c.kd_velocity),
            derivative_alpha=dt / (dt + rc),
            max_velocity_xy=c.max_velocity_xy_mps,
            max_velocity_up=c.max_velocity_up_mps,
            max_velocity_down=c.max_velocity_down_mps,
            max_tilt=math.radians(c.max_tilt_deg),
            thrust_min=c.thrust_min_fraction * full,
            thrust_max=c.thrust_max_fraction * full,
        )


def velocity_setpoint(p_TB: np.ndarray, p_TB_sp: np.ndarray, g: PositionGains) -> np.ndarray:
    """Eq 6 with PX4's speed limits: horizontal norm and separate up/down limits."""
    v_sp = g.kp_position * (p_TB_sp - p_TB)
    n = math.hypot(v_sp[0], v_sp[1])
    if n > g.max_velocity_xy:
        v_sp[:2] *= g.max_velocity_xy / n
    v_sp[2] = min(max(v_sp[2], -g.max_velocity_down), g.max_velocity_up)
    return v_sp


def thrust_from_acceleration(acc_sp: np.ndarray, g: PositionGains) -> np.ndarray:
    """Thrust vector (N, z-up) for an acceleration setpoint, vertical first.

    The vertical component is clamped to the collective limits; what is left of the
    maximum thrust, and the tilt limit, bound the horizontal part (PX4 order).
    """
    t_z = min(max(g.mass * (acc_sp[2] + GRAVITY), g.thrust_min), g.thrust_max)
    t_xy = g.mass * acc_sp[:2]
    xy_max = min(t_z * math.tan(g.max_tilt), math.sqrt(max(g.thrust_max**2 - t_z**2, 0.0)))
    n = math.hypot(t_xy[0], t_xy[1])
    if n > xy_max:
        t_xy = t_xy * (xy_max / n)
    return np.array([t_xy[0], t_xy[1], t_z])


def position_control_step(
    p_TB: np.ndarray,
    v_TB: np.ndarray,
    p_TB_sp: np.ndarray,
    integral: np.ndarray,
    v_prev: np.ndarray,
    vdot: np.ndarray,
    g: PositionGains,
    dt: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One tick of the position/velocity cascade.

    Returns (thrust_T [N], new integral [m/s²], new filtered velocity derivative [m/s²]).
    The D term acts on the measured velocity (no derivative kick on setpoint steps);
    anti-windup as PX4: vertical conditional integration, horizontal tracking.
    """
    v_sp = velocity_setpoint(p_TB, p_TB_sp, g)
    vdot = vdot + g.derivative_alpha * ((v_TB - v_prev) / dt - vdot)
    e_v = v_sp - v_TB
    acc_sp = g.kp_velocity * e_v + integral - g.kd_velocity * vdot
    thrust = thrust_from_acceleration(acc_sp, g)

    e_int = e_v.copy()
    if (thrust[2] >= g.thrust_max and e_int[2] > 0) or (thrust[2] <= g.thrust_min and e_int[2] < 0):
        e_int[2] = 0.0
    acc_xy = acc_sp[:2]
    acc_xy_produced = thrust[:2] / g.mass
    acc_xy_limited = acc_xy_produced if acc_xy @ acc_xy > acc_xy_produced @ acc_xy_produced else acc_xy
    kp_xy = np.where(g.kp_velocity[:2] > 0, g.kp_velocity[:2], 1.0)
    e_int[:2] -= (2.0 / kp_xy) * (acc_xy - acc_xy_limited)
    integral = integral + g.ki_velocity * e_int * dt
    return thrust, integral, vdot


class PositionController(LeafSystem):
    """Position P → velocity PID → thrust vector → attitude setpoint, at `position_rate_hz`.

    .. pydrake_system::

        name: PositionController
        input_ports:
        - relative_state
        - setpoint
        output_ports:
        - attitude_setpoint
        - thrust_T

    ``relative_state`` is the 13-vector of `hsvs_drake.frames` (only p_BT and v_TB are
    used); ``setpoint`` is [p_BT_sp (m, in T), yaw_sp (rad)]. ``attitude_setpoint`` is
    [q_TB_sp (w, x, y, z), collective thrust (N)]; ``thrust_T`` the thrust vector (N, T).
    Both are state, held between ticks (a zero-order hold).
    """

    def __init__(self, controller: ControllerConfig, vehicle: VehicleConfig):
        super().__init__()
        self._gains = PositionGains.from_config(controller, vehicle)
        self._dt = 1.0 / controller.position_rate_hz
        hover = vehicle.mass_kg * GRAVITY
        self._relative_state = self.DeclareVectorInputPort("relative_state", RELATIVE_STATE_SIZE)
        self._setpoint = self.DeclareVectorInputPort("setpoint", 4)
        self._att_sp = self.DeclareDiscreteState(np.array([1.0, 0.0, 0.0, 0.0, hover]))
        self._thrust = self.DeclareDiscreteState(np.array([0.0, 0.0, hover]))
        # [integral (3), previous velocity (3), filtered velocity derivative (3), primed]
        self._memory = self.DeclareDiscreteState(10)
        self.DeclareStateOutputPort("attitude_setpoint", self._att_sp)
        self.DeclareStateOutputPort("thrust_T", self._thrust)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)

    def _update(self, context, discrete_state) -> None:
        x = self._relative_state.Eval(context)
        sp = self._setpoint.Eval(context)
        mem = context.get_discrete_state(self._memory).value()
        v_TB = x[REL_V_TB]
        v_prev = mem[3:6] if mem[9] else v_TB
        thrust, integral, vdot = position_control_step(
            -x[REL_P_BT], v_TB, -sp[0:3], mem[0:3], v_prev, mem[6:9], self._gains, self._dt
        )
        R_sp = attitude_from_thrust(thrust, sp[3])
        att = np.empty(5)
        att[0:4] = quat_from_matrix(R_sp)
        att[4] = float(np.linalg.norm(thrust))
        discrete_state.set_value(self._att_sp, att)
        discrete_state.set_value(self._thrust, thrust)
        discrete_state.set_value(self._memory, np.concatenate([integral, v_TB, vdot, [1.0]]))
