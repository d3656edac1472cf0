"""The EKF and the `vision_ekf` feedback as Drake systems (the math is in `ekf`).

`EkfSystem` predicts at the IMU rate and fuses vision position and yaw by capture time
on a delayed horizon. Its vision measurement noise is that of one *unsmoothed* frame:
the moving average's outputs overlap (consecutive ones share m of their m + 1 frames),
so their errors are strongly correlated in time; fusing them as independent samples
with variance σ²/(m + 1) would count each frame's information up to m + 1 times and
make the filter overconfident — the inconsistency the paper met above the IMU rate.
The per-frame PnP estimates are independent from frame to frame, so fusing them with
the single-frame variance keeps the filter consistent at any vision rate.

`VisionEkfFeedback` builds the controllers' relative state as the paper does: position
from the vision chain (or from the EKF with `position_source: ekf`), velocity and
attitude from the EKF, and raises `target_lost` when vision stops arriving.
"""

from __future__ import annotations

import copy
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from hsvs_drake.config import EkfConfig, ImuConfig
from hsvs_drake.estimation.ekf import (
    BG_,
    NOMINAL_SIZE,
    P_,
    Q_,
    V_,
    DelayedEkf,
    EkfNoise,
    VisionSample,
    initial_covariance,
)
from hsvs_drake.frames import REL_P_BT, REL_Q_TB, REL_V_TB, REL_W_B, RELATIVE_STATE_SIZE
from hsvs_drake.imu import IMU_SIZE
from hsvs_drake.vision.estimator import (
    MEAS_P,
    MEAS_P_RAW,
    MEAS_SEQ,
    MEAS_TIME,
    MEAS_VALID,
    MEAS_YAW_RAW,
    MEASUREMENT_SIZE,
)

# Stats output: [vision accepted, rejected by the gate, last Mahalanobis d², delayed time, resets].
EKF_STATS_SIZE = 5


class _FilterBox:
    """Holds the DelayedEkf in the Context; copies are cheap structured copies."""

    def __init__(self, filt: DelayedEkf | None, last_seq: float = 0.0):
        self.filt = filt
        self.last_seq = last_seq

    def __deepcopy__(self, memo):
        if self.filt is None:
            return _FilterBox(None, self.last_seq)
        f = self.filt
        clone = DelayedEkf(f.x.copy(), f.P.copy(), f.noise, f.horizon, f.time)
        clone.imu = copy.copy(f.imu)  # items are tuples of arrays nobody mutates
        clone.pending = list(f.pending)
        clone.accepted, clone.rejected, clone.last_d2 = f.accepted, f.rejected, f.last_d2
        clone.resets, clone.rejected_in_a_row = f.resets, f.rejected_in_a_row
        return _FilterBox(clone, self.last_seq)


class EkfSystem(LeafSystem):
    """Error-state EKF at the IMU rate.

    .. pydrake_system::

        name: EkfSystem
        input_ports:
        - imu
        - vision
        output_ports:
        - estimate
        - covariance_diagonal
        - stats

    ``imu`` is [f_B, w_B]; ``vision`` the estimator's measurement vector (as the link
    delivers it). ``estimate`` is the current nominal state [p_TB, v_TB, q_TB, b_a,
    b_g] (predicted through the horizon); ``covariance_diagonal`` the 15 error variances
    of the delayed filter. Call `set_initial_state` before simulating.
    """

    def __init__(self, imu: ImuConfig, ekf: EkfConfig, horizon_s: float | None = None):
        """`horizon_s` overrides `ekf.delay_horizon_s` (the diagram passes the resolved
        automatic value)."""
        super().__init__()
        self._dt = 1.0 / imu.rate_hz
        self._noise = EkfNoise.from_config(imu, ekf)
        self._P0 = initial_covariance(ekf)
        h = ekf.delay_horizon_s if horizon_s is None else horizon_s
        self._horizon = int(math.ceil(max(h, 0.0) * imu.rate_hz - 1e-9))
        self._imu = self.DeclareVectorInputPort("imu", IMU_SIZE)
        self._vision = self.DeclareVectorInputPort("vision", MEASUREMENT_SIZE)
        self._box = self.DeclareAbstractState(AbstractValue.Make(_FilterBox(None)))
        x0 = np.zeros(NOMINAL_SIZE)
        x0[6] = 1.0
        self._estimate = self.DeclareDiscreteState(x0)
        self._cov = self.DeclareDiscreteState(np.diag(self._P0).copy())
        self._stats = self.DeclareDiscreteState(EKF_STATS_SIZE)
        self.DeclareStateOutputPort("estimate", self._estimate)
        self.DeclareStateOutputPort("covariance_diagonal", self._cov)
        self.DeclareStateOutputPort("stats", self._stats)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._dt, 0.0, self._update)

    def set_initial_state(self, context, x0: np.ndarray) -> None:
        """Start the filter at x0 (the hand-over state) with the configured covariance."""
        filt = DelayedEkf(np.array(x0, dtype=float), self._P0.copy(), self._noise, self._horizon)
        context.get_mutable_abstract_state(int(self._box)).set_value(_FilterBox(filt))
        context.get_mutable_discrete_state(self._estimate).SetFromVector(x0)

    def _update(self, context, state) -> None:
        # `state` already holds Drake's copy of the filter (via _FilterBox.__deepcopy__):
        # update that one in place.
        box: _FilterBox = state.get_mutable_abstract_state(int(self._box)).get_value()
        filt = box.filt
        if filt is None:
            return
        t = context.get_time()
        meas = self._vision.Eval(context)
        if meas[MEAS_SEQ] != box.last_seq and meas[MEAS_VALID] > 0.5:
            filt.push_vision(
                VisionSample(float(meas[MEAS_TIME]), -meas[MEAS_P_RAW], float(meas[MEAS_YAW_RAW]))
            )
        box.last_seq = float(meas[MEAS_SEQ])
        imu = self._imu.Eval(context)
        filt.push_imu(t, imu[0:3].copy(), imu[3:6].copy(), self._dt)
        state.get_mutable_discrete_state(self._estimate).SetFromVector(filt.current(self._dt))
        state.get_mutable_discrete_state(self._cov).SetFromVector(np.diag(filt.P))
        state.get_mutable_discrete_state(self._stats).SetFromVector(
            [filt.accepted, filt.rejected, filt.last_d2, filt.time, filt.resets]
        )


class VisionEkfFeedback(LeafSystem):
    """The controllers' relative state in `vision_ekf` mode, and the target-lost flag.

    .. pydrake_system::

        name: VisionEkfFeedback
        input_ports:
        - vision
        - estimate
        - imu
        output_ports:
        - relative_state
        - target_lost

    Runs at the position controller's rate. ``target_lost`` is 1 once no new valid
    vision has arrived for `timeout_s`, and 0 again with the next valid one; while lost
    the position comes from the EKF (its prediction), which the position controller
    ignores as it brakes.
    """

    def __init__(self, rate_hz: int, position_source: str, timeout_s: float):
        super().__init__()
        self._use_vision_position = position_source == "vision"
        self._timeout = timeout_s
        self._vision = self.DeclareVectorInputPort("vision", MEASUREMENT_SIZE)
        self._estimate = self.DeclareVectorInputPort("estimate", NOMINAL_SIZE)
        self._imu = self.DeclareVectorInputPort("imu", IMU_SIZE)
        initial = np.zeros(RELATIVE_STATE_SIZE)
        initial[6] = 1.0
        self._output = self.DeclareDiscreteState(initial)
        # [target lost (0/1), arrival time of the last valid measurement, last sequence seen]
        self._lost = self.DeclareDiscreteState(np.array([0.0, 0.0, 0.0]))
        self.DeclareStateOutputPort("relative_state", self._output)
        self.DeclareStateOutputPort("target_lost", self._lost)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)

    def _update(self, context, discrete_state) -> None:
        t = context.get_time()
        meas = self._vision.Eval(context)
        est = self._estimate.Eval(context)
        lost = discrete_state.get_mutable_value(self._lost)
        if meas[MEAS_SEQ] != lost[2]:
            lost[2] = meas[MEAS_SEQ]
            if meas[MEAS_VALID] > 0.5:
                lost[1] = t  # when it arrived: a long but steady latency is not a loss
        lost[0] = 1.0 if t - lost[1] > self._timeout else 0.0
        out = discrete_state.get_mutable_value(self._output)
        use_vision = self._use_vision_position and meas[MEAS_SEQ] > 0 and not lost[0]
        out[REL_P_BT] = meas[MEAS_P] if use_vision else -est[P_]
        out[REL_V_TB] = est[V_]
        out[REL_Q_TB] = est[Q_]
        out[REL_W_B] = self._imu.Eval(context)[3:6] - est[BG_]
