"""The EKF as a Drake system (the math is in `ekf`, its delayed fusion in `delayed`).

`EkfSystem` predicts at the IMU rate and fuses vision position and yaw by capture time
on a delayed horizon. Its vision measurement noise is that of one *unsmoothed* frame:
the moving average's outputs overlap (consecutive ones share m of their m + 1 frames),
so their errors are strongly correlated in time; fusing them as independent samples
with variance σ²/(m + 1) would count each frame's information up to m + 1 times and
make the filter overconfident — the inconsistency the paper met above the IMU rate.
The per-frame PnP estimates are independent from frame to frame, so fusing them with
the single-frame variance keeps the filter consistent at any vision rate.

All of its memory is discrete state (`EKF_GROUPS`): the outputs, and one ``filter``
group holding the filter's arrays (`delayed.MEMORY`, laid out by the system's
`filter_layout`) and the last vision sequence number. A tick runs a `DelayedEkf` over
views of those; nothing is kept on the system or as an object.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from hsvs_drake.config import BaroConfig, EkfConfig, ImuConfig
from hsvs_drake.estimation.delayed import (
    COUNTERS,
    IMU_ROW,
    MEMORY,
    VISION_ROW,
    DelayedEkf,
    VisionSample,
    horizon_samples,
    queue_capacity,
)
from hsvs_drake.estimation.ekf import (
    BA_,
    ERROR_SIZE,
    NOMINAL_SIZE,
    Q_,
    EkfNoise,
    acceleration_T,
    initial_covariance,
)
from hsvs_drake.estimation.world_velocity import baro_aided_velocity_step, integrate_velocity
from hsvs_drake.geometry.vectors import VectorLayout
from hsvs_drake.sensors.imu import IMU
from hsvs_drake.vision.smoothing import MEASUREMENT

EKF_STATS = VectorLayout("ekf_stats", fused=1, gated=1, last_d2=1, delayed_time_s=1, resets=1)
# The discrete-state groups, by index (``height`` only with a barometer). ``estimate`` is
# the filter's current state (`DelayedEkf.out`); ``filter`` its other arrays and the last
# vision sequence number (`EkfSystem.filter_layout`).
EKF_GROUPS = ("estimate", "covariance_diagonal", "stats", "velocity_W", "filter", "height")
# `EKF_STATS` from the filter's counters.
_STATS_FROM_COUNTERS = np.array(
    [COUNTERS.accepted, COUNTERS.rejected, COUNTERS.last_d2, COUNTERS.time, COUNTERS.resets]
)
# The filter group's blocks holding `DelayedEkf.memory`'s arrays, in `MEMORY` order
# (`out` is the estimate group).
_FILTER_BLOCKS = {"x": "delayed_x", "P": "delayed_P", "imu": "imu_buffer", "pending": "vision_queue"}


class EkfSystem(LeafSystem):
    """Error-state EKF at the IMU rate.

    .. pydrake_system::

        name: EkfSystem
        input_ports:
        - imu
        - vision
        - baro (optional)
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
    failsafe (the relative velocity keeps the target's last velocity; `world_velocity`),
    its vertical part corrected by ``baro`` (the barometer's height, m), which exists only
    when a `BaroConfig` with a positive rate is given. The filter starts, at the
    simulator's initialization, from the ``estimate`` state the context holds then
    (`set_initial_state` sets it; the default is at rest at T's origin).

    The state is the discrete groups of `EKF_GROUPS` (`group` gives an index; the
    ``filter`` group's blocks are `filter_layout`'s: ``delayed_x``, ``delayed_P`` (row
    major), ``imu_buffer`` (`IMU_ROW`s, oldest first), ``vision_queue`` (`VISION_ROW`s),
    ``counters`` (`delayed.COUNTERS`) and ``last_seq``). The tick
    is a periodic *unrestricted* update that writes only those groups: it runs before
    the discrete updates of the same instant, so the feedback system ticking with it
    reads this tick's estimate. The same tick is also a forced discrete update, so
    ``CalcForcedDiscreteVariableUpdate(context)`` gives the next discrete state from
    any context (a numerical linearization perturbs the groups and the inputs).
    """

    def __init__(
        self, imu: ImuConfig, ekf: EkfConfig, horizon_s: float | None = None, baro: BaroConfig | None = None
    ):
        """`horizon_s` overrides `ekf.delay_horizon_s` (the diagram passes the resolved
        automatic value). With `baro` (rate > 0) a ``baro`` input port (height, m) corrects
        the vertical component of ``velocity_W`` (`world_velocity.baro_aided_velocity_step`)."""
        super().__init__()
        self._dt = 1.0 / imu.rate_hz
        self._noise = EkfNoise.from_config(imu, ekf)
        self._P0 = initial_covariance(ekf)
        h = ekf.delay_horizon_s if horizon_s is None else horizon_s
        self._horizon = horizon_samples(h, imu.rate_hz)
        self._imu = self.DeclareVectorInputPort("imu", IMU.size)
        self._vision = self.DeclareVectorInputPort("vision", MEASUREMENT.size)
        x0 = np.zeros(NOMINAL_SIZE)
        x0[Q_.start] = 1.0
        rows = max(self._horizon, 1), queue_capacity(self._horizon)
        self.filter_layout = VectorLayout(
            "ekf_filter",
            delayed_x=NOMINAL_SIZE,
            delayed_P=ERROR_SIZE * ERROR_SIZE,
            imu_buffer=rows[0] * IMU_ROW.size,
            vision_queue=rows[1] * VISION_ROW.size,
            counters=COUNTERS.size,
            last_seq=1,
        )
        # Where each of `DelayedEkf.memory`'s arrays lives in the filter group (None: `out`,
        # the estimate group).
        self._slices = [
            None if name == "out" else getattr(self.filter_layout, _FILTER_BLOCKS.get(name, name))
            for name in MEMORY
        ]
        self._estimate = self.DeclareDiscreteState(x0)
        self._cov = self.DeclareDiscreteState(np.diag(self._P0).copy())
        self._stats = self.DeclareDiscreteState(EKF_STATS.size)
        # The vehicle's own (inertial) velocity, T's axes: the IMU integrated from rest.
        self._velocity_W = self.DeclareDiscreteState(3)
        # A default context already holds a filter at rest (the initialization event
        # restarts it from the context's estimate).
        self._filter = self.DeclareDiscreteState(self._blank_filter(x0))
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
        # The filter's initial memory is set by the initialization event, from the estimate.
        self.DeclareInitializationDiscreteUpdateEvent(self._start)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._tick)

    def group(self, name: str) -> int:
        """The index of the discrete-state group `name` (one of `EKF_GROUPS`).

        Parameters
        ----------
        name : str
            A group's name, e.g. ``"estimate"`` or ``"delayed_x"``.

        Returns
        -------
        int
            Its index in this system's discrete state.
        """
        if name == "height" and self._baro is None:
            raise KeyError("EkfSystem: no height group without a barometer")
        return EKF_GROUPS.index(name)

    def scheduled_discrete_state(self) -> list[tuple[int, slice]]:
        """The entries that schedule the filter's gain rather than carry the loop's
        signals: the covariance (``covariance_diagonal`` and the filter's ``delayed_P``),
        as (group index, slice within the group).

        A numerical linearization holds them at their operating values: the filter is
        then linear at its operating gain, as a Kalman filter's steady-state gain is
        taken for loop analysis (`studies.leaf_linear`). Perturbed, they are no signal:
        one entry of P alone is not a covariance, and P's own map at a fusion tick
        expands on such a perturbation (spectral radius ~2.6 measured).
        """
        return [
            (int(self._cov), slice(0, ERROR_SIZE)),
            (int(self._filter), self.filter_layout.delayed_P),
        ]

    def set_initial_state(self, context, x0: np.ndarray) -> None:
        """Start the filter at x0 (the hand-over state) with the configured covariance;
        `context` is this system's or the root's."""
        mine = self.GetMyMutableContextFromRoot(context)
        mine.get_mutable_discrete_state(self._estimate).SetFromVector(x0)

    def _start(self, context, discrete_state) -> None:
        # A filter at the estimate with the configured covariance, nothing buffered.
        x0 = discrete_state.get_value(self._estimate)
        discrete_state.get_mutable_vector(self._filter).SetFromVector(self._blank_filter(x0))

    def _blank_filter(self, x0: np.ndarray) -> np.ndarray:
        """The filter group of a filter at x0 with the configured covariance, nothing
        buffered, counters and the last sequence number 0."""
        flat = np.zeros(self.filter_layout.size)
        blank = DelayedEkf(x0, self._P0, self._noise, self._horizon).memory()
        for where, value in zip(self._slices, blank, strict=True):
            if where is not None:
                flat[where] = value
        return flat

    def _update(self, context, state) -> None:
        self._tick(context, state.get_mutable_discrete_state())

    def _tick(self, context, xd) -> None:
        # `xd` holds a copy of the context's discrete state: the filter runs on views of it.
        flat = xd.get_mutable_value(self._filter)
        estimate = xd.get_mutable_value(self._estimate)
        memory = [estimate if where is None else flat[where] for where in self._slices]
        filt = DelayedEkf.over(memory, self._noise, self._horizon)
        t = context.get_time()
        meas = self._vision.Eval(context)
        # A new sequence number is a newly accepted frame, whose estimate the measurement
        # carries even when a later frame (caught by the link's hold) was rejected.
        seq, last_seq = meas[MEASUREMENT.seq], flat[self.filter_layout.last_seq]
        if seq % 1.0 or last_seq % 1.0:  # a count (perturbed: not differentiable)
            raise ValueError(f"EkfSystem: vision sequence numbers {seq!r}, {last_seq!r} are not whole")
        if seq != last_seq and seq >= 1:
            filt.push_vision(
                VisionSample(
                    float(meas[MEASUREMENT.time]),
                    -meas[MEASUREMENT.p_BT_raw],
                    float(meas[MEASUREMENT.yaw_raw]),
                    meas[MEASUREMENT.up_B_raw].copy(),
                )
            )
        flat[self.filter_layout.last_seq] = seq
        imu = self._imu.Eval(context)
        f_B = imu[IMU.f_B].copy()
        filt.push_imu(t, f_B, imu[IMU.w_B].copy(), self._dt)
        current = filt.current(self._dt)  # the estimate group itself
        # The vehicle's own velocity in T's axes (T is levelled and does not rotate).
        a_T = acceleration_T(current[Q_], f_B, current[BA_].tolist())
        v_W = xd.get_mutable_value(self._velocity_W)
        if self._baro is None:
            v_W[:] = integrate_velocity(v_W.tolist(), a_T, self._dt)
        else:
            h = xd.get_mutable_value(self._height)
            baro = float(self._baro.Eval(context)[0])
            v, hs = baro_aided_velocity_step(v_W.tolist(), h.tolist(), a_T, baro, self._bandwidth, self._dt)
            v_W[:], h[:] = v, hs
        xd.get_mutable_value(self._cov)[:] = filt.P.diagonal()
        xd.get_mutable_value(self._stats)[:] = filt.counters[_STATS_FROM_COUNTERS]
