"""`feedback: vision`: position and yaw from the vision chain, velocity from an alpha-beta
filter on it (until the EKF issue lands); tilt and body rates from the truth hold, which
stands in for the flight controller's IMU attitude estimate."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from hsvs_drake.frames import REL_P_BT, REL_Q_TB, REL_V_TB, RELATIVE_STATE_SIZE
from hsvs_drake.vision.estimator import MEAS_P, MEAS_P_RAW, MEAS_SEQ, MEAS_TIME, MEAS_YAW, MEASUREMENT_SIZE
from hsvs_drake.vision.filters import alpha_beta_update, critically_damped_gains


def replace_yaw(q: np.ndarray, yaw: float) -> np.ndarray:
    """The attitude q (w, x, y, z) with its yaw replaced: q_z(yaw - yaw(q)) ⊗ q."""
    w, x, y, z = q
    current = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    h = 0.5 * (yaw - current)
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
        self._measurement = self.DeclareVectorInputPort("measurement", MEASUREMENT_SIZE)
        self._truth = self.DeclareVectorInputPort("truth_state", RELATIVE_STATE_SIZE)
        initial = np.zeros(RELATIVE_STATE_SIZE)
        initial[6] = 1.0
        self._output = self.DeclareDiscreteState(initial)
        # [p_BT filter (3), d/dt p_BT (3), last sequence, last capture time]
        self._memory = self.DeclareDiscreteState(np.array([0, 0, 0, 0, 0, 0, 0.0, -1.0]))
        # [target lost (0/1), arrival time of the last measurement, its sequence number]
        self._lost = self.DeclareDiscreteState(3)
        self.DeclareStateOutputPort("relative_state", self._output)
        self.DeclareStateOutputPort("target_lost", self._lost)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)

    def _update(self, context, discrete_state) -> None:
        meas = self._measurement.Eval(context)
        truth = self._truth.Eval(context)
        out = discrete_state.get_mutable_value(self._output)
        mem = discrete_state.get_mutable_value(self._memory)
        lost = discrete_state.get_mutable_value(self._lost)
        t = context.get_time()
        if meas[MEAS_SEQ] != lost[2]:
            lost[1], lost[2] = t, meas[MEAS_SEQ]
        lost[0] = 1.0 if t - lost[1] > self._timeout else 0.0
        if meas[MEAS_SEQ] < 1:
            out[:] = truth
            return
        if meas[MEAS_SEQ] != mem[6]:
            # Velocity from the unsmoothed positions: the moving average's delay
            # ((m/2) frames, 117 ms at 30 Hz) would otherwise add to the filter's lag.
            z = meas[MEAS_P_RAW]
            if mem[6] < 1:
                mem[0:3], mem[3:6] = z, 0.0
            else:
                dt = max(meas[MEAS_TIME] - mem[7], 1e-6)
                alpha, beta = critically_damped_gains(self._bandwidth, dt)
                mem[0:3], mem[3:6] = alpha_beta_update(mem[0:3], mem[3:6], z, dt, alpha, beta)
            mem[6], mem[7] = meas[MEAS_SEQ], meas[MEAS_TIME]
        out[:] = truth
        out[REL_P_BT] = meas[MEAS_P]
        out[REL_V_TB] = 0.0 if lost[0] else -mem[3:6]  # v_TB = -d/dt p_BT: T treated as inertial
        out[REL_Q_TB] = replace_yaw(truth[REL_Q_TB], float(meas[MEAS_YAW]))
