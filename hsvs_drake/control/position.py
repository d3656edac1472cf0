"""Position P and velocity PID (paper eq 6-8, PX4 MulticopterPositionControl) in T.

The position controller works on the UAV's position in T, p_TB = -p_BT, and outputs a
thrust vector in T (N); `attitude_from_thrust` (eq 9-12) turns it and the yaw setpoint
into the attitude setpoint the attitude controller tracks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import LeafSystem

from hsvs_drake.config import ControllerConfig, VehicleConfig
from hsvs_drake.feedback.target_lost import TARGET_LOST, flies_failsafe
from hsvs_drake.geometry.frames import GRAVITY, REL_P_BT, REL_V_TB, RELATIVE_STATE_SIZE, quat_from_columns
from hsvs_drake.geometry.vectors import VectorLayout

# [q_TB_sp (w, x, y, z), collective thrust (N)]
ATTITUDE_SETPOINT = VectorLayout("attitude_setpoint", q_TB=4, thrust=1)
# [p_BT_sp (m, in T), yaw_sp (rad)]
SETPOINT = VectorLayout("setpoint", p_BT=3, yaw=1)
# [velocity integral (m/s²), previous velocity (m/s), filtered velocity derivative
# (m/s²), primed (1 once the previous velocity is real)]
POSITION_MEMORY = VectorLayout("position_memory", integral=3, v_prev=3, vdot=3, primed=1)


def attitude_from_thrust(thrust: np.ndarray, yaw: float) -> np.ndarray:
    """Desired body orientation (3×3, z-up frame) for a thrust vector and a yaw.

    Body z points along the thrust; body x lies in the vertical plane of the yaw
    direction [cos yaw, sin yaw, 0] (PX4 ``bodyzToAttitude``, paper eq 9-12 in z-up).
    A zero thrust gives the level attitude at that yaw. The matrix form of
    `attitude_axes`, which the 250 Hz loop calls.

    Parameters
    ----------
    thrust : (3,) array_like
        Thrust vector in the z-up frame (T in the controller), N.
    yaw : float
        Yaw setpoint about z, rad.

    Returns
    -------
    (3, 3) ndarray
        The desired orientation (R_TB_sp in the controller): its columns are the body axes
        x_B, y_B, z_B expressed in the z-up frame.
    """
    xx, xy, xz, yx, yy, yz, zx, zy, zz = attitude_axes(*(float(v) for v in thrust), float(yaw))
    return np.array([[xx, yx, zx], [xy, yy, zy], [xz, yz, zz]])


def attitude_axes(tx: float, ty: float, tz: float, yaw: float) -> tuple[float, ...]:
    """The body axes x_B, y_B, z_B of `attitude_from_thrust`, as 9 floats (250 Hz).

    Parameters
    ----------
    tx, ty, tz : float
        Thrust vector in the z-up frame (T), N.
    yaw : float
        Yaw setpoint about z, rad.

    Returns
    -------
    tuple of 9 float
        (x_B, y_B, z_B) expressed in T, each axis as 3 components: the columns of R_TB_sp,
        the order `quat_from_columns` takes.
    """
    n = math.sqrt(tx * tx + ty * ty + tz * tz)
    # z_B = t / |t| (eq 9); level if there is no thrust to follow
    zx, zy, zz = (tx / n, ty / n, tz / n) if n > 1e-9 else (0.0, 0.0, 1.0)
    cy, sy = math.cos(yaw), math.sin(yaw)
    # x_B = y_C × z_B with y_C = [-sin yaw, cos yaw, 0] (eq 10), then normalised
    xx, xy, xz = cy * zz, sy * zz, -sy * zy - cy * zx
    nx = math.sqrt(xx * xx + xy * xy + xz * xz)
    if nx < 1e-9:
        # Thrust along y_C (horizontal, sideways): x_B = x_C - (x_C · z_B) z_B keeps body
        # x horizontal at the yaw.
        d = cy * zx + sy * zy
        xx, xy, xz = cy - d * zx, sy - d * zy, -d * zz
        nx = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / nx, xy / nx, xz / nx
    if zz < 0.0:
        # Upside-down thrust: PX4 flips x so the vehicle does not yaw by 180°.
        xx, xy, xz = -xx, -xy, -xz
    # y_B = z_B × x_B (eq 11); R_TB_sp = [x_B y_B z_B] (eq 12)
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
    return xx, xy, xz, yx, yy, yz, zx, zy, zz


@dataclass(frozen=True)
class PositionGains:
    """Numeric form of the position/velocity part of ControllerConfig, SI units.

    The per-axis gains are [x, y, z] arrays in T (PX4's XY and Z parameters).
    """

    mass: float  # kg
    kp_position: np.ndarray  # 1/s, MPC_XY_P, MPC_Z_P
    kp_velocity: np.ndarray  # 1/s, MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC
    ki_velocity: np.ndarray  # 1/s², MPC_XY_VEL_I_ACC, MPC_Z_VEL_I_ACC
    kd_velocity: np.ndarray  # -, MPC_XY_VEL_D_ACC, MPC_Z_VEL_D_ACC
    derivative_alpha: float  # -, low-pass coefficient of the velocity derivative
    max_velocity_xy: float  # m/s, MPC_XY_VEL_MAX
    max_velocity_up: float  # m/s, MPC_Z_VEL_MAX_UP
    max_velocity_down: float  # m/s, MPC_Z_VEL_MAX_DN
    max_tilt: float  # rad, MPC_TILTMAX_AIR
    tan_max_tilt: float  # -
    thrust_min: float  # N, collective, MPC_THR_MIN × full thrust
    thrust_max: float  # N, collective, MPC_THR_MAX × full thrust

    @staticmethod
    def from_config(c: ControllerConfig, v: VehicleConfig) -> PositionGains:
        dt = 1.0 / c.position_rate_hz
        rc = 1.0 / (2.0 * math.pi * c.velocity_derivative_cutoff_hz)
        full = 4.0 * v.thrust_max_per_rotor_n
        return PositionGains(
            mass=v.mass_kg,
            kp_position=_read_only(c.kp_position),
            kp_velocity=_read_only(c.kp_velocity),
            ki_velocity=_read_only(c.ki_velocity),
            kd_velocity=_read_only(c.kd_velocity),
            derivative_alpha=dt / (dt + rc),  # α = dt / (dt + RC), RC = 1 / (2π f_c)
            max_velocity_xy=c.max_velocity_xy_mps,
            max_velocity_up=c.max_velocity_up_mps,
            max_velocity_down=c.max_velocity_down_mps,
            max_tilt=math.radians(c.max_tilt_deg),
            tan_max_tilt=math.tan(math.radians(c.max_tilt_deg)),
            thrust_min=c.thrust_min_fraction * full,
            thrust_max=c.thrust_max_fraction * full,
        )


def _read_only(values: list[float]) -> np.ndarray:
    out = np.array(values, dtype=float)
    out.flags.writeable = False
    return out


def velocity_setpoint(p_TB: np.ndarray, p_TB_sp: np.ndarray, g: PositionGains) -> np.ndarray:
    """Eq 6 with PX4's speed limits: horizontal norm and separate up/down limits.

    Parameters
    ----------
    p_TB : (3,) array_like
        The UAV's position in T (= -p_BT), m.
    p_TB_sp : (3,) array_like
        Its setpoint, m.
    g : PositionGains
        Position gain kp_position (1/s) and the velocity limits (m/s).

    Returns
    -------
    (3,) ndarray
        Velocity setpoint v_TB_sp in T, m/s.
    """
    v_sp = g.kp_position * (np.asarray(p_TB_sp, dtype=float) - p_TB)  # v_sp = K_p (p_sp - p) (eq 6)
    n = math.hypot(v_sp[0], v_sp[1])
    if n > g.max_velocity_xy:
        v_sp[0:2] = v_sp[0:2] * g.max_velocity_xy / n  # |v_sp,xy| <= MPC_XY_VEL_MAX
    v_sp[2] = min(max(v_sp[2], -g.max_velocity_down), g.max_velocity_up)
    return v_sp


def thrust_from_acceleration(acc_sp: np.ndarray, g: PositionGains) -> np.ndarray:
    """Thrust vector (N, z-up) for an acceleration setpoint, vertical first.

    The vertical component is clamped to the collective limits; what is left of the
    maximum thrust, and the tilt limit, bound the horizontal part (PX4 order).

    Parameters
    ----------
    acc_sp : (3,) array_like
        Acceleration setpoint in T (z-up), m/s², without gravity (g is added to z here).
    g : PositionGains
        Mass (kg), collective thrust limits (N) and tilt limit.

    Returns
    -------
    (3,) ndarray
        Thrust vector in T, N.
    """
    # T_z = m (a_z + g), within [MPC_THR_MIN, MPC_THR_MAX]
    t_z = min(max(g.mass * (float(acc_sp[2]) + GRAVITY), g.thrust_min), g.thrust_max)
    t_x, t_y = g.mass * float(acc_sp[0]), g.mass * float(acc_sp[1])  # T_xy = m a_xy
    # |T_xy| <= min(T_z tan(tilt_max), sqrt(T_max² - T_z²))
    xy_max = min(t_z * g.tan_max_tilt, math.sqrt(max(g.thrust_max**2 - t_z**2, 0.0)))
    n = math.hypot(t_x, t_y)
    if n > xy_max:
        t_x, t_y = t_x * xy_max / n, t_y * xy_max / n
    return np.array([t_x, t_y, t_z])


def position_control_step(
    p_TB: np.ndarray,
    v_TB: np.ndarray,
    p_TB_sp: np.ndarray,
    integral: np.ndarray,
    v_prev: np.ndarray,
    vdot: np.ndarray,
    g: PositionGains,
    dt: float,
    brake: bool = False,
    brake_velocity: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One tick of the position/velocity cascade (the one the 250 Hz loop runs).

    With `brake` (target lost) the position loop is open: the velocity setpoint is
    `brake_velocity` (zero unless the failsafe has escalated) and the integrators hold,
    so the vehicle levels out as it stops and keeps its setpoint for when the target is
    seen again.

    The D term acts on the measured velocity (no derivative kick on setpoint steps);
    anti-windup as PX4: vertical conditional integration, horizontal tracking.

    Parameters
    ----------
    p_TB : (3,) array_like
        The UAV's position in T (= -p_BT), m.
    v_TB : (3,) array_like
        Its velocity relative to T, in T, m/s.
    p_TB_sp : (3,) array_like
        Position setpoint in T, m.
    integral : (3,) array_like
        Velocity-loop integrator, m/s².
    v_prev : (3,) array_like
        v_TB at the previous tick, m/s (for the D term).
    vdot : (3,) array_like
        Previous filtered velocity derivative, m/s².
    g : PositionGains
        Gains and limits.
    dt : float
        Position-loop period, s.
    brake : bool, optional
        Target lost: the velocity setpoint is `brake_velocity`, integrators held.
    brake_velocity : (3,) array_like, optional
        The failsafe's velocity setpoint in T's axes, m/s (default zero: stop).

    Returns
    -------
    thrust_T : (3,) ndarray
        Thrust vector in T, N.
    integral : (3,) ndarray
        The new integrator, m/s².
    vdot : (3,) ndarray
        The new filtered velocity derivative, m/s².
    """
    v, it = np.asarray(v_TB, dtype=float), np.asarray(integral, dtype=float)
    if brake:
        v_sp = np.zeros(3) if brake_velocity is None else np.asarray(brake_velocity, dtype=float)
    else:
        v_sp = velocity_setpoint(np.asarray(p_TB, dtype=float), p_TB_sp, g)
    # v̇_f += α ((v - v_prev) / dt - v̇_f): first-order low-pass of the derivative
    vdot = vdot + g.derivative_alpha * ((v - v_prev) / dt - vdot)
    e_v = v_sp - v
    acc = g.kp_velocity * e_v + it - g.kd_velocity * vdot  # a_sp = K_p e_v + ∫ - K_d v̇_f (eq 7-8)
    thrust = thrust_from_acceleration(acc, g)
    if brake:
        return thrust, it, vdot
    return thrust, it + g.ki_velocity * _anti_windup(e_v, acc, thrust, g) * dt, vdot  # ∫ += K_i e_v dt (eq 8)


def _anti_windup(e_v: np.ndarray, acc: np.ndarray, thrust: np.ndarray, g: PositionGains) -> np.ndarray:
    """The velocity error the integrator takes in, after PX4's anti-windup.

    Vertical: no integration further into a collective thrust limit. Horizontal:
    tracking, e_v,xy -= (2 / K_p) (a_sp,xy - a_xy), with a_xy the acceleration the
    limited thrust gives (the setpoint's own if that is no smaller).
    """
    e_v = e_v.copy()
    if (thrust[2] >= g.thrust_max and e_v[2] > 0) or (thrust[2] <= g.thrust_min and e_v[2] < 0):
        e_v[2] = 0.0
    limited = thrust[0:2] / g.mass
    if acc[0] ** 2 + acc[1] ** 2 <= limited[0] * limited[0] + limited[1] * limited[1]:
        limited = acc[0:2]
    kp = g.kp_velocity[0:2]
    arw = np.divide(2.0, kp, out=np.full(2, 2.0), where=kp > 0)  # 2 / K_p, or 2 if K_p = 0
    e_v[0:2] -= arw * (acc[0:2] - limited)
    return e_v


class PositionController(LeafSystem):
    """Position P → velocity PID → thrust vector → attitude setpoint, at `position_rate_hz`.

    .. pydrake_system::

        name: PositionController
        input_ports:
        - relative_state
        - setpoint
        - target_lost (optional)
        output_ports:
        - attitude_setpoint
        - thrust_T

    - ``relative_state``: the 13-vector of `hsvs_drake.geometry.frames`, [p_BT (m, T),
      v_TB (m/s, T), q_TB (w, x, y, z), w_B (rad/s, B)]; only p_BT and v_TB are used.
    - ``setpoint``: `SETPOINT`, [p_BT_sp (m, T), yaw_sp (rad)].
    - ``target_lost``: `TARGET_LOST`, [lost (0/1), arrival time (s), sequence number,
      escalated (0/1), escalation time (s), the failsafe's velocity setpoint (m/s, T's
      axes)]; unconnected means the target is seen. While lost or escalated the
      controller flies the failsafe's velocity setpoint (zero: it brakes) on the
      feedback's velocity, its integrators held.
    - ``attitude_setpoint``: `ATTITUDE_SETPOINT`, [q_TB_sp (w, x, y, z), collective
      thrust (N)].
    - ``thrust_T``: the thrust vector (N, in T).

    Both outputs are state, held between ticks (a zero-order hold).
    """

    def __init__(self, controller: ControllerConfig, vehicle: VehicleConfig):
        super().__init__()
        self._gains = PositionGains.from_config(controller, vehicle)
        self._dt = 1.0 / controller.position_rate_hz
        hover = vehicle.hover_thrust_n()
        self._relative_state = self.DeclareVectorInputPort("relative_state", RELATIVE_STATE_SIZE)
        self._setpoint = self.DeclareVectorInputPort("setpoint", SETPOINT.size)
        self._target_lost = self.DeclareVectorInputPort("target_lost", TARGET_LOST.size)
        self._att_sp = self.DeclareDiscreteState(np.array([1.0, 0.0, 0.0, 0.0, hover]))
        self._thrust = self.DeclareDiscreteState(np.array([0.0, 0.0, hover]))
        self._memory = self.DeclareDiscreteState(POSITION_MEMORY.size)
        self.DeclareStateOutputPort("attitude_setpoint", self._att_sp)
        self.DeclareStateOutputPort("thrust_T", self._thrust)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)

    def _failsafe(self, context) -> np.ndarray | None:
        """The failsafe's velocity setpoint while it flies the vehicle, else None."""
        port = self._target_lost
        if not port.HasValue(context):
            return None
        state = port.Eval(context)
        return state[TARGET_LOST.v_sp] if flies_failsafe(state) else None

    def _update(self, context, discrete_state) -> None:
        M = POSITION_MEMORY
        failsafe = self._failsafe(context)
        x = self._relative_state.Eval(context)
        sp = self._setpoint.Eval(context)
        memory = discrete_state.get_mutable_value(self._memory)
        v_TB = x[REL_V_TB]
        v_prev = memory[M.v_prev] if memory[M.primed] else v_TB
        thrust, integral, vdot = position_control_step(
            -x[REL_P_BT],  # p_TB = -p_BT
            v_TB,
            -sp[SETPOINT.p_BT],
            memory[M.integral],
            v_prev,
            memory[M.vdot],
            self._gains,
            self._dt,
            failsafe is not None,
            failsafe,
        )
        t = thrust.tolist()
        q = quat_from_columns(*attitude_axes(t[0], t[1], t[2], float(sp[SETPOINT.yaw])))
        discrete_state.get_mutable_value(self._att_sp)[:] = (*q, math.sqrt(sum(c * c for c in t)))
        discrete_state.get_mutable_value(self._thrust)[:] = thrust
        memory[M.integral] = integral
        memory[M.v_prev] = v_TB
        memory[M.vdot] = vdot
        memory[M.primed] = 1.0
