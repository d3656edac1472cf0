"""`feedback: vision`: position and yaw from the vision chain, velocity from an alpha-beta
filter on it; tilt and body rates from the truth hold, which stands in for the flight
controller's IMU attitude estimate (this mode has no EKF)."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from hsvs_drake.feedback.outputs import declare_feedback_outputs
from hsvs_drake.feedback.target_lost import update_target_lost
from hsvs_drake.geometry.frames import REL_P_BT, REL_Q_TB, REL_V_TB, RELATIVE_STATE_SIZE, yaw_of_quat
from hsvs_drake.geometry.vectors import VectorLayout
from hsvs_drake.vision.filters import alpha_beta_update, critically_damped_gains
from hsvs_drake.vision.smoothing import MEASUREMENT

# The velocity filter's memory: [p_BT estimate (m), d/dt p_BT (m/s), sequence number and
# capture time (s) of the last measurement taken in].
VELOCITY_FILTER = VectorLayout("velocity_filter", p_BT=3, pdot_BT=3, seq=1, time=1)


def replace_yaw(q: np.ndarray, yaw: float) -> np.ndarray:
    """The attitude q (w, x, y, z) with its yaw replaced: q_z(yaw - yaw(q)) ⊗ q.

    Parameters
    ----------
    q : (4,) ndarray
        Attitude q_TB [w, x, y, z] (unit norm).
    yaw : float
        The yaw to give it, rad.

    Returns
    -------
    (4,) ndarray
        q_TB [w, x, y, z] with the same tilt and yaw `yaw`.
    """
    w, x, y, z = q
    h = 0.5 * (yaw - yaw_of_quat(q))
    cw, sz = math.cos(h), math.sin(h)
    return np.array([cw * w - sz * z, cw * x - sz * y, cw * y + sz * x, cw * z + sz * w])


class VisionFeedback(LeafSystem):
    """Builds the controllers' relative state from vision measurements.

    .. pydrake_system::

        name: VisionFeedback
        input_ports:
        - measurement
        - truth_state
        output_ports:
        - relative_state
        - target_lost

    - ``measurement``: the smoothing filter's `MEASUREMENT` [valid, p_BT (m, T), yaw
      (rad), capture time (s), sequence number, raw p_BT (m), raw yaw (rad), raw up_B
      (unit)].
    - ``truth_state``: the true relative state (13-vector, as ``relative_state``), for
      the tilt and body rates.
    - ``relative_state``: the 13-vector of `hsvs_drake.geometry.frames`, [p_BT (m, T),
      v_TB (m/s, T), q_TB (w, x, y, z), w_B (rad/s, B)].
    - ``target_lost``: `TARGET_LOST`, [lost (0/1), arrival time of the newest accepted
      measurement (s), its sequence number, then the failsafe's escalation entries, all
      0 here: without an IMU and a barometer there is no world position to hold, and a
      loss never escalates].

    Runs at `rate_hz` (the position controller's rate). A new measurement (its sequence
    number changed) updates a critically damped alpha-beta filter of bandwidth
    `velocity_filter_hz` with the time between captures;
    until the first one arrives the truth state is passed through (the take-off phase
    the paper flies by hand). With no new measurement for `timeout_s`, ``target_lost``
    goes to 1 and the velocity is reported as 0: without an EKF nothing knows it, so the
    braking position controller just holds a level hover until vision returns.
    """

    def __init__(self, rate_hz: int, velocity_filter_hz: float, timeout_s: float = 0.1):
        super().__init__()
        self._bandwidth = velocity_filter_hz
        self._timeout = timeout_s
        self._measurement = self.DeclareVectorInputPort("measurement", MEASUREMENT.size)
        self._truth = self.DeclareVectorInputPort("truth_state", RELATIVE_STATE_SIZE)
        self._output, self._lost = declare_feedback_outputs(self, rate_hz, self._update)
        memory = np.zeros(VELOCITY_FILTER.size)
        memory[VELOCITY_FILTER.time] = -1.0  # no measurement taken in yet
        self._memory = self.DeclareDiscreteState(memory)

    def _update(self, context, discrete_state) -> None:
        meas = self._measurement.Eval(context)
        truth = self._truth.Eval(context)
        out = discrete_state.get_mutable_value(self._output)
        mem = discrete_state.get_mutable_value(self._memory)
        lost = update_target_lost(
            discrete_state.get_mutable_value(self._lost),
            meas[MEASUREMENT.seq],
            context.get_time(),
            self._timeout,
        )
        if meas[MEASUREMENT.seq] < 1:
            out[:] = truth
            return
        F = VELOCITY_FILTER
        if meas[MEASUREMENT.seq] != mem[F.seq]:
            # Velocity from the unsmoothed positions: the moving average's delay
            # ((m/2) frames, 117 ms at 30 Hz) would otherwise add to the filter's lag.
            z = meas[MEASUREMENT.p_BT_raw]
            if mem[F.seq] < 1:
                mem[F.p_BT], mem[F.pdot_BT] = z, 0.0
            else:
                dt = max(meas[MEASUREMENT.time] - mem[F.time], 1e-6)
                alpha, beta = critically_damped_gains(self._bandwidth, dt)
                mem[F.p_BT], mem[F.pdot_BT] = alpha_beta_update(
                    mem[F.p_BT], mem[F.pdot_BT], z, dt, alpha, beta
                )
            mem[F.seq], mem[F.time] = meas[MEASUREMENT.seq], meas[MEASUREMENT.time]
        out[:] = truth
        out[REL_P_BT] = meas[MEASUREMENT.p_BT]
        out[REL_V_TB] = 0.0 if lost else -mem[F.pdot_BT]  # v_TB = -d/dt p_BT: T treated as inertial
        out[REL_Q_TB] = replace_yaw(truth[REL_Q_TB], float(meas[MEASUREMENT.yaw]))
