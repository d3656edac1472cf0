"""Attitude P on the quaternion error (paper eq 13-15, PX4 AttitudeControl).

Tilt is prioritised over yaw as PX4 does: the desired attitude is mixed between the
shortest-arc "reduced" attitude (thrust direction only) and the full one by the yaw
weight, and the yaw gain is divided by that weight so a pure yaw error still sees
`kp_attitude[2]`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import LeafSystem

from hsvs_drake.config import ControllerConfig
from hsvs_drake.control.position import ATTITUDE_SETPOINT
from hsvs_drake.control.rate import RATE_SETPOINT
from hsvs_drake.geometry.frames import REL_Q_TB, RELATIVE_STATE_SIZE
from hsvs_drake.geometry.frames import quat_from_two_vectors_floats as _shortest_arc
from hsvs_drake.geometry.frames import quat_multiply_floats as _qmul


@dataclass(frozen=True)
class AttitudeGains:
    """Numeric form of the attitude part of ControllerConfig, per body axis [roll, pitch, yaw]."""

    kp: tuple[float, float, float]  # 1/s, MC_ROLL_P, MC_PITCH_P, MC_YAW_P / MC_YAW_WEIGHT
    yaw_weight: float  # -, MC_YAW_WEIGHT
    rate_limit: tuple[float, float, float]  # rad/s, MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, MC_YAWRATE_MAX

    @staticmethod
    def from_config(c: ControllerConfig) -> AttitudeGains:
        kp = np.array(c.kp_attitude, dtype=float)
        if c.yaw_weight > 1e-4:
            kp[2] /= c.yaw_weight
        return AttitudeGains(tuple(kp.tolist()), c.yaw_weight, tuple(np.radians(c.max_rate_deg_s).tolist()))


def _qconj(q) -> tuple[float, float, float, float]:
    return (q[0], -q[1], -q[2], -q[3])


def _canonical(q) -> tuple[float, float, float, float]:
    return (-q[0], -q[1], -q[2], -q[3]) if q[0] < 0 else tuple(q)


def _z_axis(q) -> tuple[float, float, float]:
    w, x, y, z = q
    return (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))


def attitude_control(q: np.ndarray, q_sp: np.ndarray, g: AttitudeGains) -> np.ndarray:
    """Body-rate setpoint (rad/s, in B) that turns attitude q towards q_sp.

    PX4's algorithm, in floats (250 Hz): reduced attitude from the shortest arc between
    the current and desired thrust axes, mixed with the full one by the yaw weight.

    Parameters
    ----------
    q : (4,) array_like
        Current attitude q_TB, unit quaternion [w, x, y, z].
    q_sp : (4,) array_like
        Desired attitude q_TB_sp, unit quaternion [w, x, y, z].
    g : AttitudeGains
        Gains kp (1/s), yaw weight and rate limits (rad/s).

    Returns
    -------
    (3,) ndarray
        Body-rate setpoint [roll, pitch, yaw] in B, rad/s, each clamped to ±g.rate_limit.
    """
    q = tuple(float(v) for v in q)
    q_sp = tuple(float(v) for v in q_sp)
    # Reduced attitude: q_red = q_arc(z_B, z_B,sp) ⊗ q, the shortest tilt to the thrust axis
    q_red = _shortest_arc(_z_axis(q), _z_axis(q_sp))
    if abs(q_red[1]) > 1 - 1e-5 or abs(q_red[2]) > 1 - 1e-5:
        q_red = q_sp  # thrust exactly reversed: full attitude control gives no yaw anyway
    else:
        q_red = _qmul(q_red, q)
    # q_mix = q_red⁻¹ ⊗ q_sp is a pure yaw; keep the fraction yaw_weight of it (PX4):
    # q_d = q_red ⊗ [cos(w acos q_mix,w), 0, 0, sin(w asin q_mix,z)]
    q_mix = _canonical(_qmul(_qconj(q_red), q_sp))
    w = min(max(q_mix[0], -1.0), 1.0)
    z = min(max(q_mix[3], -1.0), 1.0)
    yw = g.yaw_weight
    q_d = _qmul(q_red, (math.cos(yw * math.acos(w)), 0.0, 0.0, math.sin(yw * math.asin(z))))
    # q_e = q⁻¹ ⊗ q_d (w >= 0); ω_sp = 2 K_p q_e,xyz, clamped to the rate limits (eq 13-15)
    q_e = _canonical(_qmul(_qconj(q), q_d))
    kp, lim = g.kp, g.rate_limit
    return np.array([min(max(2.0 * q_e[i + 1] * kp[i], -lim[i]), lim[i]) for i in range(3)])


class AttitudeController(LeafSystem):
    """Attitude P at `attitude_rate_hz`.

    .. pydrake_system::

        name: AttitudeController
        input_ports:
        - attitude_setpoint
        - relative_state
        output_ports:
        - rate_setpoint

    - ``attitude_setpoint``: `ATTITUDE_SETPOINT`, [q_TB_sp (w, x, y, z), collective
      thrust (N)].
    - ``relative_state``: the 13-vector of `hsvs_drake.geometry.frames`, [p_BT (m, T),
      v_TB (m/s, T), q_TB (w, x, y, z), w_B (rad/s, B)]; only q_TB is used.
    - ``rate_setpoint``: `RATE_SETPOINT`, [body-rate setpoint w_B (rad/s, B), collective
      thrust (N), passed through]; state, held between ticks.
    """

    def __init__(self, controller: ControllerConfig, hover_thrust: float):
        super().__init__()
        self._gains = AttitudeGains.from_config(controller)
        self._attitude_setpoint = self.DeclareVectorInputPort("attitude_setpoint", ATTITUDE_SETPOINT.size)
        self._relative_state = self.DeclareVectorInputPort("relative_state", RELATIVE_STATE_SIZE)
        self._rate_sp = self.DeclareDiscreteState(np.array([0.0, 0.0, 0.0, hover_thrust]))
        self.DeclareStateOutputPort("rate_setpoint", self._rate_sp)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / controller.attitude_rate_hz, 0.0, self._update)

    def _update(self, context, discrete_state) -> None:
        sp = self._attitude_setpoint.Eval(context)
        q = self._relative_state.Eval(context)[REL_Q_TB]
        out = discrete_state.get_mutable_value(self._rate_sp)
        out[RATE_SETPOINT.w_B] = attitude_control(q, sp[ATTITUDE_SETPOINT.q_TB], self._gains)
        out[RATE_SETPOINT.thrust] = sp[ATTITUDE_SETPOINT.thrust]
