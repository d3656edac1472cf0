"""The EKF as a Drake system (the math is in `ekf`).

`EkfSystem` predicts at the IMU rate and fuses vision position and yaw by capture time
on a delayed horizon. Its vision measurement noise is that of one *unsmoothed* frame:
the moving average's outputs overlap (consecutive ones share m of their m + 1 frames),
so their errors are strongly correlated in time; fusing them as independent samples
with variance σ²/(m + 1) would count each frame's information up to m + 1 times and
make the filter overconfident — the inconsistency the paper met above the IMU rate.
The per-frame PnP estimates are independent from frame to frame, so fusing them with
the single-frame variance keeps the filter consistent at any vision rate.

"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from hsvs_drake.config import BaroConfig, EkfConfig, ImuConfig
from hsvs_drake.estimation.ekf import (
    BA_,
    NOMINAL_SIZE,
    Q_,
    DelayedEkf,
    EkfNoise,
    VisionSample,
    initial_covariance,
    structured_copy,
)
from hsvs_drake.geometry.frames import (
    GRAVITY,
    rotation_floats,
)
from hsvs_drake.geometry.vectors import VectorLayout
from hsvs_drake.sensors.baro import complementary_height_step
from hsvs_drake.sensors.imu import IMU
from hsvs_drake.vision.smoothing import MEASUREMENT

EKF_STATS = VectorLayout("ekf_stats", fused=1, gated=1, last_d2=1, delayed_time_s=1, resets=1)


@dataclass
class FilterState:
    """The EKF's abstract state in the Context: the filter and the last vision sequence
    number it has seen. Copied structurally (arrays and buffers, not their immutable
    items) by `structured_copy`, which Drake's context copies call."""

    filt: DelayedEkf | None = None
    last_seq: float = 0.0

    def __deepcopy__(self, memo):
        return structured_copy(self)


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
        - velocity_W

    ``imu`` is [f_B, w_B]; ``vision`` the smoothing filter's `MEASUREMENT` vector (as the
    link delivers it). ``estimate`` is the current nominal state [p_TB, v_TB, q_TB, b_a,
    b_g] (predicted through the horizon); ``covariance_diagonal`` the 15 error variances
    of the delayed filter; ``stats`` follows `EKF_STATS`; ``velocity_W`` is the vehicle's
    own velocity (m/s, in T's axes), the IMU integrated from rest, for the target-lost
    failsafe (the relative velocity keeps the target's last velocity). The filter starts, at the
    simulator's initialization, from the ``estimate`` state the context holds then
    (`set_initial_state` sets it; the default is at rest at T's origin).
    """

    def __init__(
        self, imu: ImuConfig, ekf: EkfConfig, horizon_s: float | None = None, baro: BaroConfig | None = None
    ):
        """`horizon_s` overrides `ekf.delay_horizon_s` (the diagram passes the resolved
        automatic value). With `baro` (rate > 0) a ``baro`` input port (height, m) corrects
        the vertical component of ``velocity_W`` (`complementary_height_step`)."""
        super().__init__()
        self._dt = 1.0 / imu.rate_hz
        self._noise = EkfNoise.from_config(imu, ekf)
        self._P0 = initial_covariance(ekf)
        h = ekf.delay_horizon_s if horizon_s is None else horizon_s
        self._horizon = int(math.ceil(max(h, 0.0) * imu.rate_hz - 1e-9))
        self._imu = self.DeclareVectorInputPort("imu", IMU.size)
        self._vision = self.DeclareVectorInputPort("vision", MEASUREMENT.size)
        self._filter = self.DeclareAbstractState(AbstractValue.Make(FilterState()))
        x0 = np.zeros(NOMINAL_SIZE)
        x0[Q_.start] = 1.0
        self._estimate = self.DeclareDiscreteState(x0)
        self._cov = self.DeclareDiscreteState(np.diag(self._P0).copy())
        self._stats = self.DeclareDiscreteState(EKF_STATS.size)
        # The vehicle's own (inertial) velocity, T's axes: the IMU integrated from rest.
        self._velocity_W = self.DeclareDiscreteState(3)
        self._baro = None
        if baro is not None and baro.rate_hz > 0:
            self._bandwidth = baro.bandwidth_rad_s
            self._baro = self.DeclareVectorInputPort("baro", 1)
            # [height (m), vertical accel bias (m/s²), primed]
            self._height = self.DeclareDiscreteState(3)
        self.DeclareStateOutputPort("estimate", self._estimate)
        self.DeclareStateOutputPort("covariance_diagonal", self._cov)
        self.DeclareStateOutputPort("stats", self._stats)
        self.DeclareStateOutputPort("velocity_W", self._velocity_W)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._start)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._dt, 0.0, self._update)

    def set_initial_state(self, context, x0: np.ndarray) -> None:
        """Start the filter at x0 (the hand-over state) with the configured covariance;
        `context` is this system's or the root's."""
        mine = self.GetMyMutableContextFromRoot(context)
        mine.get_mutable_discrete_state(self._estimate).SetFromVector(x0)

    def _start(self, context, state) -> None:
        x0 = context.get_discrete_state(self._estimate).value().copy()
        filt = DelayedEkf(x0, self._P0.copy(), self._noise, self._horizon)
        state.get_mutable_abstract_state(int(self._filter)).set_value(FilterState(filt))

    def _update(self, context, state) -> None:
        # `state` already holds Drake's copy of the filter (via FilterState.__deepcopy__):
        # update that one in place.
        box: FilterState = state.get_mutable_abstract_state(int(self._filter)).get_value()
        filt = box.filt
        t = context.get_time()
        meas = self._vision.Eval(context)
        # A new sequence number is a newly accepted frame, whose estimate the measurement
        # carries even when a later frame (caught by the link's hold) was rejected.
        if meas[MEASUREMENT.seq] != box.last_seq and meas[MEASUREMENT.seq] >= 1:
            filt.push_vision(
                VisionSample(
                    float(meas[MEASUREMENT.time]),
                    -meas[MEASUREMENT.p_BT_raw],
                    float(meas[MEASUREMENT.yaw_raw]),
                    meas[MEASUREMENT.up_B_raw].copy(),
                )
            )
        box.last_seq = float(meas[MEASUREMENT.seq])
        imu = self._imu.Eval(context)
        f_B = imu[IMU.f_B].copy()
        filt.push_imu(t, f_B, imu[IMU.w_B].copy(), self._dt)
        current = filt.current(self._dt)
        state.get_mutable_discrete_state(self._estimate).SetFromVector(current)
        # Inertial velocity: the bias-corrected specific force, rotated by the estimated
        # attitude, plus gravity. T is levelled and does not rotate, so this is the world
        # velocity in T's axes. It is kept outside the filter: in the filter it would be
        # tied to the relative velocity, and the target's unseen acceleration would leak in.
        r = rotation_floats(current[Q_])
        fx, fy, fz = (f - b for f, b in zip(f_B.tolist(), current[BA_].tolist()))
        a_T = (
            r[0] * fx + r[1] * fy + r[2] * fz,
            r[3] * fx + r[4] * fy + r[5] * fz,
            r[6] * fx + r[7] * fy + r[8] * fz - GRAVITY,
        )
        v_W = state.get_mutable_discrete_state(self._velocity_W).get_mutable_value()
        dt = self._dt
        if self._baro is None:
            v_W += (a_T[0] * dt, a_T[1] * dt, a_T[2] * dt)
        else:
            # Vertically, the barometer bounds the IMU integral's drift (the turn-on bias
            # the filter cannot learn while the target accelerates): T's z is W's.
            v_W[0:2] += (a_T[0] * dt, a_T[1] * dt)
            h = state.get_mutable_discrete_state(self._height).get_mutable_value()
            baro = float(self._baro.Eval(context)[0])
            if h[2] == 0.0:
                h[:] = (baro, 0.0, 1.0)
            h[0], v_W[2], h[1] = complementary_height_step(
                float(h[0]), float(v_W[2]), float(h[1]), a_T[2], baro, self._bandwidth, dt
            )
        state.get_mutable_discrete_state(self._cov).SetFromVector(filt.P.diagonal())
        state.get_mutable_discrete_state(self._stats).SetFromVector(
            [filt.accepted, filt.rejected, filt.last_d2, filt.time, filt.resets]
        )
