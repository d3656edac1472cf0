"""The controllers' relative state in `vision_ekf` mode: position from the vision chain
(or from the EKF with `position_source: ekf`), velocity and attitude from the EKF, and
`target_lost` raised when vision stops arriving."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from hsvs_drake.estimation.ekf import BG_, NOMINAL_SIZE, P_, Q_, V_
from hsvs_drake.feedback.target_lost import TARGET_LOST, update_target_lost
from hsvs_drake.geometry.frames import REL_P_BT, REL_Q_TB, REL_V_TB, REL_W_B, RELATIVE_STATE_SIZE
from hsvs_drake.sensors.imu import IMU
from hsvs_drake.vision.smoothing import MEASUREMENT


class VisionEkfFeedback(LeafSystem):
    """The controllers' relative state in `vision_ekf` mode, and the target-lost flag.

    .. pydrake_system::

        name: VisionEkfFeedback
        input_ports:
        - vision
        - estimate
        - imu
        - velocity_W
        output_ports:
        - relative_state
        - target_lost

    Runs at the position controller's rate. ``target_lost`` (`TARGET_LOST`) is 1 once
    no newly accepted vision has arrived for `timeout_s`, and 0 again with the next one;
    while lost the position comes from the EKF (its prediction), which the position
    controller ignores as it brakes.
    """

    def __init__(self, rate_hz: int, position_source: str, timeout_s: float):
        super().__init__()
        self._use_vision_position = position_source == "vision"
        self._timeout = timeout_s
        self._vision = self.DeclareVectorInputPort("vision", MEASUREMENT.size)
        self._estimate = self.DeclareVectorInputPort("estimate", NOMINAL_SIZE)
        self._imu = self.DeclareVectorInputPort("imu", IMU.size)
        self._velocity_W = self.DeclareVectorInputPort("velocity_W", 3)
        initial = np.zeros(RELATIVE_STATE_SIZE)
        initial[REL_Q_TB.start] = 1.0
        self._output = self.DeclareDiscreteState(initial)
        self._lost = self.DeclareDiscreteState(TARGET_LOST.size)
        self.DeclareStateOutputPort("relative_state", self._output)
        self.DeclareStateOutputPort("target_lost", self._lost)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)

    def _update(self, context, discrete_state) -> None:
        meas = self._vision.Eval(context)
        est = self._estimate.Eval(context)
        lost = update_target_lost(
            discrete_state.get_mutable_value(self._lost),
            meas[MEASUREMENT.seq],
            context.get_time(),
            self._timeout,
        )
        out = discrete_state.get_mutable_value(self._output)
        use_vision = self._use_vision_position and meas[MEASUREMENT.seq] > 0 and not lost
        out[REL_P_BT] = meas[MEASUREMENT.p_BT] if use_vision else -est[P_]
        # Lost: the velocity relative to a target that was moving would have the brake
        # follow the target's last velocity; the vehicle's own velocity stops it in the world.
        out[REL_V_TB] = self._velocity_W.Eval(context) if lost else est[V_]
        out[REL_Q_TB] = est[Q_]
        out[REL_W_B] = self._imu.Eval(context)[IMU.w_B] - est[BG_]
