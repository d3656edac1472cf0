"""The controllers' relative state in `vision_ekf` mode: position from the vision chain
(or from the EKF with `position_source: ekf`), velocity and attitude from the EKF, and
`target_lost` raised when vision stops arriving, with the failsafe's world velocity,
escalation and escalated setpoint (`feedback.failsafe`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import LeafSystem

from hsvs_drake.estimation.ekf import BA_, BG_, NOMINAL_SIZE, P_, Q_, V_
from hsvs_drake.feedback.failsafe import (
    FAILSAFE,
    Drag,
    escalated_velocity_setpoint,
    escalation_due,
    height_step,
    world_velocity_step,
)
from hsvs_drake.feedback.outputs import declare_feedback_outputs
from hsvs_drake.feedback.target_lost import TARGET_LOST, update_target_lost
from hsvs_drake.geometry.frames import REL_P_BT, REL_Q_TB, REL_V_TB, REL_W_B
from hsvs_drake.sensors.imu import IMU
from hsvs_drake.vision.smoothing import MEASUREMENT


@dataclass(frozen=True)
class Escalation:
    """When and how a long loss escalates (`TargetLostConfig`), and the position gains
    and speed limit the escalated setpoint uses (`ControllerConfig`)."""

    after_s: float  # s lost before escalating
    descent_rate: float  # m/s
    safe_height: float  # m, world z
    kp: tuple[float, float, float]  # 1/s
    max_velocity_xy: float  # m/s
    baro_bandwidth: float  # rad/s, the height filter's pull towards the barometer


class VisionEkfFeedback(LeafSystem):
    """The controllers' relative state in `vision_ekf` mode, and the target-lost flag.

    .. pydrake_system::

        name: VisionEkfFeedback
        input_ports:
        - vision
        - estimate
        - imu
        - velocity_W
        - baro (with escalation)
        output_ports:
        - relative_state
        - target_lost

    - ``vision``: the smoothing filter's `MEASUREMENT` as the link delivers it [valid,
      p_BT (m, T), yaw (rad), capture time (s), sequence number, raw p_BT (m), raw yaw
      (rad), raw up_B (unit)].
    - ``estimate``: the EKF's nominal state [p_TB (m, T), v_TB (m/s, T), q_TB (w, x, y,
      z), b_a (m/s², B), b_g (rad/s, B)].
    - ``imu``: `IMU`, [f_B (m/s²), w_B (rad/s)], in B.
    - ``velocity_W``: the EKF's world velocity (m/s, in T's axes); its vertical part
      (barometer-bounded) is the failsafe's.
    - ``baro``: the barometer's height (m), with `escalation` only.
    - ``relative_state``: the 13-vector of `hsvs_drake.geometry.frames`, [p_BT (m, T),
      v_TB (m/s, T), q_TB (w, x, y, z), w_B (rad/s, B)]; w_B is the gyro less the EKF's
      bias b_g.
    - ``target_lost``: `TARGET_LOST` [lost, arrival (s), sequence number, escalated,
      escalation time (s), the failsafe's velocity setpoint (m/s, T's axes)].

    Runs at the position controller's rate. ``target_lost`` is 1 once no newly
    accepted vision has arrived for `timeout_s`, and 0 again with the next one; while
    lost the position comes from the EKF (its prediction), which the position controller
    ignores as it brakes, and the velocity is the failsafe's world velocity
    (`failsafe.world_velocity_step`, kept every tick). With `escalation`, a loss that
    lasts `escalation.after_s` escalates (latched): the setpoint holds the world position
    where it escalated and descends to the safe height (`failsafe.escalated_velocity_setpoint`).
    """

    def __init__(
        self,
        rate_hz: int,
        position_source: str,
        timeout_s: float,
        drag: Drag | None = None,
        escalation: Escalation | None = None,
    ):
        super().__init__()
        self._use_vision_position = position_source == "vision"
        self._timeout = timeout_s
        self._dt = 1.0 / rate_hz
        self._drag = drag
        self._escalation = escalation
        self._vision = self.DeclareVectorInputPort("vision", MEASUREMENT.size)
        self._estimate = self.DeclareVectorInputPort("estimate", NOMINAL_SIZE)
        self._imu = self.DeclareVectorInputPort("imu", IMU.size)
        self._velocity_W = self.DeclareVectorInputPort("velocity_W", 3)
        self._baro = self.DeclareVectorInputPort("baro", 1) if escalation else None
        self._output, self._lost = declare_feedback_outputs(self, rate_hz, self._update)
        self._failsafe = self.DeclareDiscreteState(FAILSAFE.size)

    def _update(self, context, discrete_state) -> None:
        meas = self._vision.Eval(context)
        est = self._estimate.Eval(context)
        imu = self._imu.Eval(context)
        t = context.get_time()
        state = discrete_state.get_mutable_value(self._lost)
        lost = update_target_lost(state, meas[MEASUREMENT.seq], t, self._timeout)
        fs = discrete_state.get_mutable_value(self._failsafe)
        v_W = self._world_velocity(context, fs, est, imu)
        if self._escalation is not None:
            self._escalate(context, state, fs, lost, t)
        out = discrete_state.get_mutable_value(self._output)
        use_vision = self._use_vision_position and meas[MEASUREMENT.seq] > 0 and not lost
        out[REL_P_BT] = meas[MEASUREMENT.p_BT] if use_vision else -est[P_]
        # Lost: the velocity relative to a target that was moving would have the brake
        # follow the target's last velocity; the vehicle's own velocity stops it in the world.
        out[REL_V_TB] = v_W if lost or state[TARGET_LOST.escalated] else est[V_]
        out[REL_Q_TB] = est[Q_]
        out[REL_W_B] = imu[IMU.w_B] - est[BG_]

    def _world_velocity(self, context, fs: np.ndarray, est: np.ndarray, imu: np.ndarray) -> list[float]:
        """Advance the failsafe's world velocity one tick (from rest at t = 0)."""
        v_up = float(self._velocity_W.Eval(context)[2])
        if context.get_time() <= 0.0:
            v = (0.0, 0.0, v_up)
        else:
            v = world_velocity_step(
                fs[FAILSAFE.v_W].tolist(), est[Q_], float(imu[IMU.f_B][2]), float(est[BA_][2]), v_up,
                self._drag, self._dt,
            )  # fmt: skip
        fs[FAILSAFE.v_W] = v
        return list(v)

    def _escalate(self, context, state: np.ndarray, fs: np.ndarray, lost: bool, t: float) -> None:
        """The height, the escalation (latched) and the escalated setpoint."""
        e, F, L = self._escalation, FAILSAFE, TARGET_LOST
        if t > 0.0:  # at t = 0 the barometer is taking its first sample: not yet at its port
            baro = float(self._baro.Eval(context)[0])
            if fs[F.primed]:
                fs[F.height] = height_step(
                    fs[F.height], float(fs[F.v_W][2]), baro, e.baro_bandwidth, self._dt
                )
            else:
                fs[F.height], fs[F.primed] = baro, 1.0
        if not state[L.escalated]:
            if not (lost and escalation_due(t, state[L.arrival_s], self._timeout, e.after_s)):
                state[L.v_sp] = 0.0  # the brake
                return
            state[L.escalated], state[L.escalated_s] = 1.0, t
            fs[F.p_hold] = 0.0
            fs[F.height_target] = min(e.safe_height, fs[F.height])  # never climbs
        else:
            fs[F.p_hold] += fs[F.v_W] * self._dt
        state[L.v_sp] = escalated_velocity_setpoint(
            fs[F.p_hold].tolist(), fs[F.height], fs[F.height_target], e.kp, e.max_velocity_xy, e.descent_rate
        )
