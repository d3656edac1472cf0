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
from hsvs_drake.feedback.target_lost import TARGET_LOST
from hsvs_drake.geometry.frames import GRAVITY, REL_P_BT, REL_V_TB, RELATIVE_STATE_SIZE, quat_from_columns
from hsvs_drake.geometry.vectors import VectorLayout, as_floats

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
    A zero thrust gives the level attitude at that yaw. Floats: runs at 250 Hz.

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
    xx, xy, xz, yx, yy, yz, zx, zy, zz = _attitude_columns(*(float(v) for v in thrust), float(yaw))
    return np.array([[xx, yx, zx], [xy, yy, zy], [xz, yz, zz]])


def _attitude_columns(tx: float, ty: float, tz: float, yaw: float) -> tuple[float, ...]:
    """`attitude_from_thrust` as the 9 floats x_B, y_B, z_B (for the 250 Hz loop)."""
    n = math.sqrt(tx * tx + ty * ty + tz * tz)
    zx, zy, zz = (tx / n, ty / n, tz / n) if n > 1e-9 else (0.0, 0.0, 1.0)
    cy, sy = math.cos(yaw), math.sin(yaw)
    # x_B = y_C × z_B with y_C = [-sin yaw, cos yaw, 0]
    xx, xy, xz = cy * zz, sy * zz, -sy * zy - cy * zx
    nx = math.sqrt(xx * xx + xy * xy + xz * xz)
    if nx < 1e-9:
        # Thrust along y_C (horizontal, sideways): keep body x horizontal at the yaw.
        d = cy * zx + sy * zy
        xx, xy, xz = cy - d * zx, sy - d * zy, -d * zz
        nx = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / nx, xy / nx, xz / nx
    if zz < 0.0:
        # Upside-down thrust: PX4 flips x so the vehicle does not yaw by 180°.
        xx, xy, xz = -xx, -xy, -xz
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
    return xx, xy, xz, yx, yy, yz, zx, zy, zz


@dataclass(frozen=True)
class PositionGains:
    """Numeric form of the position/velocity part of ControllerConfig, SI units."""

    mass: float  # kg
    kp_position: tuple[float, float, float]  # 1/s
    kp_velocity: tuple[float, float, float]  # 1/s
    ki_velocity: tuple[float, float, float]  # 1/s²
    kd_velocity: tuple[float, float, float]  # -
    derivative_alpha: float  # -, low-pass coefficient of the velocity derivative
    max_velocity_xy: float  # m/s
    max_velocity_up: float  # m/s
    max_velocity_down: float  # m/s
    max_tilt: float  # rad
    tan_max_tilt: float  # -
    thrust_min: float  # N, collective
    thrust_max: float  # N, collective

    @staticmethod
    def from_config(c: ControllerConfig, v: VehicleConfig) -> PositionGains:
        dt = 1.0 / c.position_rate_hz
        rc = 1.0 / (2.0 * math.pi * c.velocity_derivative_cutoff_hz)
        full = 4.0 * v.thrust_max_per_rotor_n
        return PositionGains(
            mass=v.mass_kg,
            kp_position=tuple(c.kp_position),
            kp_velocity=tuple(c.kp_velocity),
            ki_velocity=tuple(c.ki_velocity),
            kd_velocity=tuple(c.kd_velocity),
            derivative_alpha=dt / (dt + rc),
            max_velocity_xy=c.max_velocity_xy_mps,
            max_velocity_up=c.max_velocity_up_mps,
            max_velocity_down=c.max_velocity_down_mps,
            max_tilt=math.radians(c.max_tilt_deg),
            tan_max_tilt=math.tan(math.radians(c.max_tilt_deg)),
            thrust_min=c.thrust_min_fraction * full,
            thrust_max=c.thrust_max_fraction * full,
        )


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
    return np.array(_velocity_setpoint(list(p_TB), list(p_TB_sp), g))


def _velocity_setpoint(p: list[float], p_sp: list[float], g: PositionGains) -> list[float]:
    kp = g.kp_position
    vx, vy, vz = (kp[i] * (p_sp[i] - p[i]) for i in range(3))
    n = math.hypot(vx, vy)
    if n > g.max_velocity_xy:
        vx, vy = vx * g.max_velocity_xy / n, vy * g.max_velocity_xy / n
    return [vx, vy, min(max(vz, -g.max_velocity_down), g.max_velocity_up)]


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
    return np.array(_thrust_from_acceleration(list(acc_sp), g))


def _thrust_from_acceleration(acc: list[float], g: PositionGains) -> list[float]:
    t_z = min(max(g.mass * (acc[2] + GRAVITY), g.thrust_min), g.thrust_max)
    tx, ty = g.mass * acc[0], g.mass * acc[1]
    xy_max = min(t_z * g.tan_max_tilt, math.sqrt(max(g.thrust_max**2 - t_z**2, 0.0)))
    n = math.hypot(tx, ty)
    if n > xy_max:
        tx, ty = tx * xy_max / n, ty * xy_max / n
    return [tx, ty, t_z]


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
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One tick of the position/velocity cascade.

    With `brake` (target lost) the position loop is open: the velocity setpoint is zero
    and the integrators hold, so the vehicle levels out as it stops and keeps its
    setpoint for when the target is seen again.

    Returns (thrust_T [N], new integral [m/s²], new filtered velocity derivative [m/s²]).
    The D term acts on the measured velocity (no derivative kick on setpoint steps);
    anti-windup as PX4: vertical conditional integration, horizontal tracking.
    Floats inside: this runs at the position rate.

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
        Target lost: zero velocity setpoint, integrators held.

    Returns
    -------
    thrust_T : (3,) ndarray
        Thrust vector in T, N.
    integral : (3,) ndarray
        The new integrator, m/s².
    vdot : (3,) ndarray
        The new filtered velocity derivative, m/s².
    """
    thrust, it, vd = _position_floats(
        *(as_floats(x) for x in (p_TB, v_TB, p_TB_sp, integral, v_prev, vdot)), g, dt, brake
    )
    return np.array(thrust), np.array(it), np.array(vd)


def _position_floats(p, v, p_sp, it, vp, vd, g: PositionGains, dt: float, brake: bool):
    """`position_control_step` on lists of floats, returning lists (the 250 Hz path)."""
    v_sp = [0.0, 0.0, 0.0] if brake else _velocity_setpoint(p, p_sp, g)
    alpha = g.derivative_alpha
    vd = [vd[i] + alpha * ((v[i] - vp[i]) / dt - vd[i]) for i in range(3)]
    e_v = [v_sp[i] - v[i] for i in range(3)]
    kp, ki, kd = g.kp_velocity, g.ki_velocity, g.kd_velocity
    acc = [kp[i] * e_v[i] + it[i] - kd[i] * vd[i] for i in range(3)]
    thrust = _thrust_from_acceleration(acc, g)

    if (thrust[2] >= g.thrust_max and e_v[2] > 0) or (thrust[2] <= g.thrust_min and e_v[2] < 0):
        e_v[2] = 0.0
    ax, ay = thrust[0] / g.mass, thrust[1] / g.mass
    if acc[0] ** 2 + acc[1] ** 2 <= ax * ax + ay * ay:
        ax, ay = acc[0], acc[1]
    for i, limited in ((0, ax), (1, ay)):
        arw = 2.0 / kp[i] if kp[i] > 0 else 2.0
        e_v[i] -= arw * (acc[i] - limited)
    if not brake:
        it = [it[i] + ki[i] * e_v[i] * dt for i in range(3)]
    return thrust, it, vd


def position_control_reference(
    p_TB: np.ndarray,
    v_TB: np.ndarray,
    p_TB_sp: np.ndarray,
    integral: np.ndarray,
    v_prev: np.ndarray,
    vdot: np.ndarray,
    g: PositionGains,
    dt: float,
    brake: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`position_control_step` written plainly in numpy: the reference the 250 Hz float
    path is tested against (tests/test_fast_paths.py) and benchmarked against
    (benchmarks/fast_paths.py).

    Parameters and returns are those of `position_control_step`.
    """
    p, v, p_sp, it, vp, vd = (
        np.asarray(x, dtype=float) for x in (p_TB, v_TB, p_TB_sp, integral, v_prev, vdot)
    )
    kp, ki, kd = (np.asarray(k, dtype=float) for k in (g.kp_velocity, g.ki_velocity, g.kd_velocity))
    v_sp = np.zeros(3)
    if not brake:
        v_sp = np.asarray(g.kp_position) * (p_sp - p)
        n = np.linalg.norm(v_sp[0:2])
        if n > g.max_velocity_xy:
            v_sp[0:2] *= g.max_velocity_xy / n
        v_sp[2] = np.clip(v_sp[2], -g.max_velocity_down, g.max_velocity_up)
    vd = vd + g.derivative_alpha * ((v - vp) / dt - vd)
    e_v = v_sp - v
    acc = kp * e_v + it - kd * vd
    t_z = np.clip(g.mass * (acc[2] + GRAVITY), g.thrust_min, g.thrust_max)
    t_xy = g.mass * acc[0:2]
    xy_max = min(t_z * g.tan_max_tilt, np.sqrt(max(g.thrust_max**2 - t_z**2, 0.0)))
    if np.linalg.norm(t_xy) > xy_max:
        t_xy *= xy_max / np.linalg.norm(t_xy)
    thrust = np.array([*t_xy, t_z])
    if (t_z >= g.thrust_max and e_v[2] > 0) or (t_z <= g.thrust_min and e_v[2] < 0):
        e_v[2] = 0.0
    limited = t_xy / g.mass
    if acc[0:2] @ acc[0:2] <= limited @ limited:
        limited = acc[0:2]
    arw = np.where(kp[0:2] > 0, 2.0 / np.where(kp[0:2] > 0, kp[0:2], 1.0), 2.0)
    e_v[0:2] -= arw * (acc[0:2] - limited)
    return thrust, (it if brake else it + ki * e_v * dt), vd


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

    ``relative_state`` is the 13-vector of `hsvs_drake.geometry.frames` (only p_BT and v_TB are
    used); ``setpoint`` is [p_BT_sp (m, in T), yaw_sp (rad)]. ``attitude_setpoint`` is
    [q_TB_sp (w, x, y, z), collective thrust (N)]; ``thrust_T`` the thrust vector (N, T).
    Both are state, held between ticks (a zero-order hold).
    """

    def __init__(self, controller: ControllerConfig, vehicle: VehicleConfig):
        super().__init__()
        self._gains = PositionGains.from_config(controller, vehicle)
        self._dt = 1.0 / controller.position_rate_hz
        hover = vehicle.hover_thrust_n()
        self._relative_state = self.DeclareVectorInputPort("relative_state", RELATIVE_STATE_SIZE)
        self._setpoint = self.DeclareVectorInputPort("setpoint", SETPOINT.size)
        # Optional: `TARGET_LOST` from the vision feedback; unconnected means seen.
        self._target_lost = self.DeclareVectorInputPort("target_lost", TARGET_LOST.size)
        self._att_sp = self.DeclareDiscreteState(np.array([1.0, 0.0, 0.0, 0.0, hover]))
        self._thrust = self.DeclareDiscreteState(np.array([0.0, 0.0, hover]))
        self._memory = self.DeclareDiscreteState(POSITION_MEMORY.size)
        self.DeclareStateOutputPort("attitude_setpoint", self._att_sp)
        self.DeclareStateOutputPort("thrust_T", self._thrust)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)

    def _update(self, context, discrete_state) -> None:
        M = POSITION_MEMORY
        x = self._relative_state.Eval(context).tolist()
        sp = self._setpoint.Eval(context).tolist()
        mem_vector = discrete_state.get_mutable_value(self._memory)
        mem = mem_vector.tolist()
        v_TB = x[REL_V_TB]
        v_prev = mem[M.v_prev] if mem[M.primed] else v_TB
        brake = (
            self._target_lost.HasValue(context) and self._target_lost.Eval(context)[TARGET_LOST.lost] > 0.5
        )
        p_TB = [-c for c in x[REL_P_BT]]
        p_sp = [-c for c in sp[SETPOINT.p_BT]]
        thrust, integral, vdot = _position_floats(
            p_TB, v_TB, p_sp, mem[M.integral], v_prev, mem[M.vdot], self._gains, self._dt, brake
        )
        q = quat_from_columns(*_attitude_columns(thrust[0], thrust[1], thrust[2], sp[SETPOINT.yaw]))
        discrete_state.get_mutable_value(self._att_sp)[:] = (*q, math.sqrt(sum(t * t for t in thrust)))
        discrete_state.get_mutable_value(self._thrust)[:] = thrust
        mem_vector[M.integral] = integral
        mem_vector[M.v_prev] = v_TB
        mem_vector[M.vdot] = vdot
        mem_vector[M.primed] = 1.0
