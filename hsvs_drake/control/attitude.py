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
from hsvs_drake.frames import (
    REL_Q_TB,
    RELATIVE_STATE_SIZE,
    quat_conjugate,
    quat_from_two_vectors,
    quat_multiply,
    quat_to_matrix,
)


@dataclass(frozen=True)
class AttitudeGains:
    kp: np.ndarray  # 1/s, [roll, pitch, yaw], yaw already divided by yaw_weight
    yaw_weight: float  # -
    rate_limit: np.ndarray  # rad/s

    @staticmethod
    def from_config(c: ControllerConfig) -> AttitudeGains:
        kp = np.array(c.kp_attitude, dtype=float)
        if c.yaw_weight > 1e-4:
            kp[2] /= c.yaw_weight
        return AttitudeGains(kp, c.yaw_weight, np.radians(c.max_rate_deg_s))


def _canonical(q: np.ndarray) -> np.ndarray:
    return -q if q[0] < 0 else q


def attitude_control(q: np.ndarray, q_sp: np.ndarray, g: AttitudeGains) -> np.ndarray:
    """Body-rate setpoint (rad/s, in B) that turns attitude q towards q_sp."""
    e_z = quat_to_matrix(q)[:, 2]
    e_z_d = quat_to_matrix(q_sp)[:, 2]
    q_red = quat_from_two_vectors(e_z, e_z_d)
    if abs(q_red[1]) > 1 - 1e-5 or abs(q_red[2]) > 1 - 1e-5:
        q_red = q_sp  # thrust exactly reversed: full attitude control gives no yaw anyway
    else:
        q_red = quat_multiply(q_red, q)
    q_mix = _canonical(quat_multiply(quat_conjugate(q_red), q_sp))
    w = min(max(q_mix[0], -1.0), 1.0)
    z = min(max(q_mix[3], -1.0), 1.0)
    yw = g.yaw_weight
    q_d = quat_multiply(q_red, np.array([math.cos(yw * math.acos(w)), 0.0, 0.0, math.sin(yw * math.asin(z))]))
    q_e = _canonical(quat_multiply(quat_conjugate(q), q_d))
    rate_sp = 2.0 * q_e[1:4] * g.kp
    return np.clip(rate_sp, -g.rate_limit, g.rate_limit)


class AttitudeController(LeafSystem):
    """Attitude P at `attitude_rate_hz`.

    .. pydrake_system::

        name: AttitudeController
        input_ports:
        - attitude_setpoint
        - relative_state
        output_ports:
        - rate_setpoint

    ``attitude_setpoint`` is [q_TB_sp (w, x, y, z), thrust (N)]; the attitude is read
    from ``relative_state`` (13-vector). ``rate_setpoint`` is [body rates (rad/s),
    collective thrust (N)], held between ticks.
    """

    def __init__(self, controller: ControllerConfig, hover_thrust: float):
        super().__init__()
        self._gains = AttitudeGains.from_config(controller)
        self._attitude_setpoint = self.DeclareVectorInputPort("attitude_setpoint", 5)
        self._relative_state = self.DeclareVectorInputPort("relative_state", RELATIVE_STATE_SIZE)
        self._rate_sp = self.DeclareDiscreteState(np.array([0.0, 0.0, 0.0, hover_thrust]))
        self.DeclareStateOutputPort("rate_setpoint", self._rate_sp)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / controller.attitude_rate_hz, 0.0, self._update)

    def _update(self, context, discrete_state) -> None:
        sp = self._attitude_setpoint.Eval(context)
        q = self._relative_state.Eval(context)[REL_Q_TB]
        out = np.empty(4)
        out[0:3] = attitude_control(q, sp[0:4], self._gains)
        out[3] = sp[4]
        discrete_state.set_value(self._rate_sp, out)
