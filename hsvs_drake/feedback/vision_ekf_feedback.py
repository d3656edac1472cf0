"""The controllers' relative state in `vision_ekf` mode: position from the vision chain
(or from the EKF with `position_source: ekf`), velocity and attitude from the EKF, and
`target_lost` raised when vision stops arriving."""

from __future__ import annotations

from pydrake.systems.framework import LeafSystem

from hsvs_drake.estimation.ekf import BG_, NOMINAL_SIZE, P_, Q_, V_
from hsvs_drake.feedback.outputs import declare_feedback_outputs
from hsvs_drake.feedback.target_lost import update_target_lost
from hsvs_drake.geometry.frames import REL_P_BT, REL_Q_TB, REL_V_TB, REL_W_B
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

    - ``vision``: the smoothing filter's `MEASUREMENT` as the link delivers it [valid,
      p_BT (m, T), yaw (rad), capture time (s), sequence number, raw p_BT (m), raw yaw
      (rad), raw up_B (unit)].
    - ``estimate``: the EKF's nominal state [p_TB (m, T), v_TB (m/s, T), q_TB (w, x, y,
      z), b_a (m/s², B), b_g (rad/s, B)].
    - ``imu``: `IMU`, [f_B (m/s²), w_B (rad/s)], in B.
    - ``velocity_W``: the vehicle's own velocity (m/s, in T's axes), for the brake.
    - ``relative_state``: the 13-vector of `hsvs_drake.geometry.frames`, [p_BT (m, T),
      v_TB (m/s, T), q_TB (w, x, y, z), w_B (rad/s, B)]; w_B is the gyro less the EKF's
      bias b_g.
    - ``target_lost``: `TARGET_LOST`, [lost (0/1), arrival time of the newest accepted
      measurement (s), its sequence number].

    Runs at the position controller's rate. ``target_lost`` is 1 once no newly
    accepted vision has arrived for `timeout_s`, and 0 again with the next one; while
    lost the position comes from the EKF (its prediction), which the position controller
    ignores as it brakes, and the velocity is ``velocity_W``.
    """

    def __init__(self, rate_hz: int, position_source: str, timeout_s: float):
        super().__init__()
        self._use_vision_position = position_source == "vision"
        self._timeout = timeout_s
        self._vision = self.DeclareVectorInputPort("vision", MEASUREMENT.size)
        self._estimate = self.DeclareVectorInputPort("estimate", NOMINAL_SIZE)
        self._imu = self.DeclareVectorInputPort("imu", IMU.size)
        self._velocity_W = self.DeclareVectorInputPort("velocity_W", 3)
        self._output, self._lost = declare_feedback_outputs(self, rate_hz, self._update)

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
