"""The EKF on a delayed time horizon: PX4 EKF2's fused-horizon scheme.

The filter (`ekf`) runs `horizon` IMU samples in the past; measurements, with their
capture times, are queued and fused when the delayed filter reaches their time, and the
current state is predicted forward through the buffered IMU samples (state only). With
a zero horizon a measurement is fused as it arrives.

All of the filter's memory is a handful of fixed-size float arrays (`DelayedEkf.memory`):
the delayed nominal state and covariance, the current state, the IMU samples not yet
used (`IMU_ROW`s, oldest first), the queued vision samples (`VISION_ROW`s, by capture
time) and the `COUNTERS`. `EkfSystem` keeps them as discrete-state groups of its
Context and runs a `DelayedEkf` over views of them (`DelayedEkf.over`), so a tick
copies nothing but the arrays the math returns, and every number the filter remembers
can be read, set or perturbed through the Context.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hsvs_drake.estimation.ekf import (
    BA_,
    DP,
    DV,
    ERROR_SIZE,
    NOMINAL_SIZE,
    P_,
    Q_,
    EkfNoise,
    acceleration_T,
    ekf_predict,
    ekf_update_vision,
    propagate_state,
)
from hsvs_drake.geometry.vectors import VectorLayout

# One buffered IMU sample: its time (the end of the interval it covers), f_B, w_B.
IMU_ROW = VectorLayout("imu_row", t=1, f_B=3, w_B=3)
# One queued vision sample; a flag 0 stands for a `VisionSample` field that is None.
VISION_ROW = VectorLayout("vision_row", time=1, has_p_TB=1, p_TB=3, yaw=1, has_up_B=1, up_B=3)
# The filter's scalars: delayed time (s), position gate counts, the last position d², the
# acceleration at the delayed time (m/s²), whether `out` is the current state, and how
# many rows of the IMU buffer and vision queue are in use.
COUNTERS = VectorLayout(
    "delayed_ekf_counters",
    time=1,
    accepted=1,
    rejected=1,
    resets=1,
    rejected_in_a_row=1,
    last_d2=1,
    accel=1,
    out_valid=1,
    imu_count=1,
    pending_count=1,
)
# The counters that count (or flag): whole numbers, refused otherwise (a perturbed one is
# bookkeeping, not a signal: a numerical linearization reads the refusal as "not
# differentiable"; `DelayedEkf.over`).
_WHOLE = (
    COUNTERS.accepted,
    COUNTERS.rejected,
    COUNTERS.resets,
    COUNTERS.rejected_in_a_row,
    COUNTERS.out_valid,
    COUNTERS.imu_count,
    COUNTERS.pending_count,
)
# The names of the arrays of `DelayedEkf.memory`, in order.
MEMORY = ("x", "P", "out", "imu", "pending", "counters")


def horizon_samples(horizon_s: float, rate_hz: float) -> int:
    """The fusion horizon in IMU samples: ⌈horizon_s · rate_hz⌉ (negative: 0).

    Parameters
    ----------
    horizon_s : float
        How far in the past the filter runs, s.
    rate_hz : float
        IMU rate, Hz.

    Returns
    -------
    int
        The smallest whole number of IMU samples covering `horizon_s` (1e-9 of a sample
        of rounding is forgiven, so 0.024 s at 250 Hz is 6, not 7).
    """
    return int(math.ceil(max(horizon_s, 0.0) * rate_hz - 1e-9))


def queue_capacity(horizon: int, samples_per_imu: int = 1) -> int:
    """Rows of the vision queue a filter `horizon` samples behind needs.

    A sample is pushed no later than it is captured plus the latency the horizon covers,
    and fused once the delayed filter reaches its capture time, at most `horizon` IMU
    samples later: with up to `samples_per_imu` pushes between IMU samples, at most
    (horizon + 1) · samples_per_imu wait at once; one more IMU sample's worth is spare.

    Parameters
    ----------
    horizon : int
        The fusion horizon, IMU samples.
    samples_per_imu : int
        The most vision samples pushed between two IMU samples (`EkfSystem`: 1).

    Returns
    -------
    int
        (horizon + 2) · samples_per_imu.
    """
    return (horizon + 2) * samples_per_imu


@dataclass
class VisionSample:
    """One vision measurement for the EKF: UAV position in T, yaw, when it was captured,
    and T's up axis seen in B (None: no tilt measured)."""

    time: float  # s, capture time
    p_TB: np.ndarray | None  # m (None: no position, only yaw and tilt)
    yaw: float  # rad
    up_B: np.ndarray | None = None  # unit vector


class DelayedEkf:
    """The EKF on a delayed time horizon with an IMU buffer and a measurement queue.

    ``DelayedEkf(x, P, noise, horizon)`` starts a filter at (x, P) in arrays of its own;
    `DelayedEkf.over` runs one on arrays it is given (views of a Context's discrete
    state), changing them in place. Its attributes are those arrays: ``x`` (16,) and
    ``P`` (15, 15) at the delayed time, ``out`` (16,) the current state when
    ``counters[COUNTERS.out_valid]`` is 1, ``imu`` (max(horizon, 1), `IMU_ROW`) the
    samples not yet used by the filter, oldest first, ``pending`` (capacity,
    `VISION_ROW`) the queued vision samples by capture time, ``counters`` (`COUNTERS`);
    the counters also read as properties (``time``, ``accepted``, ...).
    """

    def __init__(
        self, x: np.ndarray, P: np.ndarray, noise: EkfNoise, horizon: int, pending_capacity: int | None = None
    ):
        """A filter at (x, P) (copied), nothing buffered; `pending_capacity` vision rows
        (default `queue_capacity(horizon)`)."""
        capacity = queue_capacity(horizon) if pending_capacity is None else pending_capacity
        self._bind(
            [
                np.array(x, dtype=float),
                np.array(P, dtype=float).reshape(-1),
                np.array(x, dtype=float),
                np.zeros(max(horizon, 1) * IMU_ROW.size),
                np.zeros(capacity * VISION_ROW.size),
                np.zeros(COUNTERS.size),
            ],
            noise,
            horizon,
        )

    @classmethod
    def over(cls, memory: list[np.ndarray], noise: EkfNoise, horizon: int) -> DelayedEkf:
        """The filter whose memory is `memory` (flat arrays in `MEMORY` order, as `memory`
        returns them), used in place: nothing is copied.

        Parameters
        ----------
        memory : list of 6 float ndarrays
            x (16), P (225, row-major), out (16), the IMU buffer (a multiple of
            `IMU_ROW.size`), the vision queue (a multiple of `VISION_ROW.size`), counters.
        noise : EkfNoise
            The filter's noise model.
        horizon : int
            IMU samples the filter runs behind (the IMU buffer holds at least that many).

        Returns
        -------
        DelayedEkf
            A filter whose every change lands in `memory`.
        """
        filt = cls.__new__(cls)
        filt._bind(memory, noise, horizon)
        return filt

    def _bind(self, memory: list[np.ndarray], noise: EkfNoise, horizon: int) -> None:
        x, P, out, imu, pending, counters = memory
        self.x, self.out, self.counters = x, out, counters
        self.P = P.reshape(ERROR_SIZE, ERROR_SIZE)
        self.imu = imu.reshape(-1, IMU_ROW.size)
        self.pending = pending.reshape(-1, VISION_ROW.size)
        self.noise, self.horizon = noise, horizon
        if x.size != NOMINAL_SIZE or len(self.imu) < max(horizon, 1):
            raise ValueError(f"DelayedEkf: a state of {x.size} or an IMU buffer of {len(self.imu)} rows")
        for i in _WHOLE:
            if counters[i] % 1.0:
                raise ValueError(f"DelayedEkf: counter {COUNTERS.names[i]} = {counters[i]!r} is not whole")

    def memory(self) -> list[np.ndarray]:
        """The filter's memory, flat arrays in `MEMORY` order (views: `over` takes them).

        Returns
        -------
        list of 6 float ndarrays
            x, P (row-major), out, the IMU buffer, the vision queue, the counters.
        """
        return [
            self.x,
            self.P.reshape(-1),
            self.out,
            self.imu.reshape(-1),
            self.pending.reshape(-1),
            self.counters,
        ]

    time = property(lambda self: float(self.counters[COUNTERS.time]), doc="Delayed time, s.")
    accepted = property(lambda self: int(self.counters[COUNTERS.accepted]), doc="Positions fused.")
    rejected = property(lambda self: int(self.counters[COUNTERS.rejected]), doc="Positions gated out.")
    resets = property(lambda self: int(self.counters[COUNTERS.resets]), doc="Resets to vision.")
    last_d2 = property(lambda self: float(self.counters[COUNTERS.last_d2]), doc="Last position d².")
    accel = property(lambda self: float(self.counters[COUNTERS.accel]), doc="|a_T| at the delayed time.")

    def push_imu(self, t: float, f_B: np.ndarray, w_B: np.ndarray, dt: float) -> None:
        """A new IMU sample at time t (it covers the interval ending at t): advance the
        delayed filter once it has `horizon` newer samples buffered. A measurement
        captured inside an interval is fused at its capture time: the step is split
        there (the IMU sample holds over the interval), so nothing is fused early or late.
        """
        c = self.counters
        n = int(c[COUNTERS.imu_count])
        if self.horizon == 0:
            self._advance(t, f_B, w_B, dt)
        elif n < self.horizon:  # still filling: nothing to advance yet
            self._store_imu(n, t, f_B, w_B)
            c[COUNTERS.imu_count] = n + 1
        else:  # full: the oldest sample leaves the buffer for the filter
            oldest = self.imu[0].copy()
            self.imu[: n - 1] = self.imu[1:n]
            self._store_imu(n - 1, t, f_B, w_B)
            self._advance(float(oldest[IMU_ROW.t]), oldest[IMU_ROW.f_B], oldest[IMU_ROW.w_B], dt)
        # Without a fusion the delayed filter moved by the same state-only steps as the
        # output predictor: the current state is the last one taken one sample further.
        if c[COUNTERS.out_valid]:
            self.out[:] = propagate_state(self.out, f_B, w_B, dt)

    def _store_imu(self, row: int, t: float, f_B: np.ndarray, w_B: np.ndarray) -> None:
        r = self.imu[row]
        r[IMU_ROW.t], r[IMU_ROW.f_B], r[IMU_ROW.w_B] = t, f_B, w_B

    def _advance(self, t_k: float, f_k: np.ndarray, w_k: np.ndarray, dt: float) -> None:
        """The delayed filter through the IMU sample (t_k, f_k, w_k), fusing the queued
        measurements captured within it at their capture times."""
        start = t_k - dt
        if self.horizon > 0:
            while self.counters[COUNTERS.pending_count] and self.pending[0, VISION_ROW.time] <= t_k + 1e-9:
                s = self._pop_vision()
                # Older than the horizon: fused late (at the interval's start).
                split = min(max(s.time - start, 0.0), dt)
                if split > 1e-9:
                    self._set(*ekf_predict(self.x, self.P, f_k, w_k, split, self.noise))
                    start += split
                self._fuse(s)
        if t_k - start > 1e-9:
            self._set(*ekf_predict(self.x, self.P, f_k, w_k, t_k - start, self.noise))
        ax, ay, az = acceleration_T(self.x[Q_], f_k, self.x[BA_].tolist())
        self.counters[COUNTERS.accel] = math.sqrt(ax**2 + ay**2 + az**2)  # |a_T|
        self.counters[COUNTERS.time] = t_k

    def _set(self, x: np.ndarray, P: np.ndarray) -> None:
        self.x[:] = x
        self.P[:] = P

    def push_vision(self, sample: VisionSample) -> None:
        """Queue a vision sample until the delayed filter reaches its capture time (with
        a zero horizon: fuse it now, as if it had been captured now). Among samples of
        one capture time the later pushed is fused later."""
        if self.horizon == 0:
            self._fuse(sample)
            return
        n = int(self.counters[COUNTERS.pending_count])
        if n == len(self.pending):
            raise RuntimeError(f"DelayedEkf: the vision queue's {n} rows are full (see queue_capacity)")
        at = n  # after every sample captured no later (the queue is short: a plain search)
        while at > 0 and self.pending[at - 1, VISION_ROW.time] > sample.time:
            at -= 1
        self.pending[at + 1 : n + 1] = self.pending[at:n]
        row = self.pending[at]
        row[:] = 0.0
        row[VISION_ROW.time], row[VISION_ROW.yaw] = sample.time, sample.yaw
        if sample.p_TB is not None:
            row[VISION_ROW.has_p_TB], row[VISION_ROW.p_TB] = 1.0, sample.p_TB
        if sample.up_B is not None:
            row[VISION_ROW.has_up_B], row[VISION_ROW.up_B] = 1.0, sample.up_B
        self.counters[COUNTERS.pending_count] = n + 1

    def _pop_vision(self) -> VisionSample:
        """The earliest queued sample, taken off the queue."""
        n = int(self.counters[COUNTERS.pending_count])
        row = self.pending[0].copy()
        if row[VISION_ROW.has_p_TB] % 1.0 or row[VISION_ROW.has_up_B] % 1.0:
            raise ValueError("DelayedEkf: a queued sample's flags are not 0 or 1")
        self.pending[: n - 1] = self.pending[1:n]
        self.pending[n - 1] = 0.0  # an unused row is zeros: one memory per filter state
        self.counters[COUNTERS.pending_count] = n - 1
        return VisionSample(
            float(row[VISION_ROW.time]),
            row[VISION_ROW.p_TB] if row[VISION_ROW.has_p_TB] else None,
            float(row[VISION_ROW.yaw]),
            row[VISION_ROW.up_B] if row[VISION_ROW.has_up_B] else None,
        )

    def _fuse(self, s: VisionSample) -> None:
        # While the vehicle accelerates (in tracking, with a target whose acceleration the
        # filter cannot see) the accelerometer bias is not learned (PX4 EKF2_ABL_ACCLIM).
        c = self.counters
        limit = self.noise.bias_learning_max_accel
        learn = limit <= 0.0 or c[COUNTERS.accel] <= limit
        x, P, d2, ok = ekf_update_vision(self.x, self.P, s.p_TB, s.yaw, s.up_B, self.noise, learn)
        self._set(x, P)
        if s.p_TB is not None:  # the position's gate counts (and resets) only when one was measured
            c[COUNTERS.last_d2] = d2
            c[COUNTERS.accepted] += ok
            c[COUNTERS.rejected] += not ok
            c[COUNTERS.rejected_in_a_row] = 0 if ok else c[COUNTERS.rejected_in_a_row] + 1
            if c[COUNTERS.rejected_in_a_row] >= self.noise.reset_after:
                self._reset_to(s)
        c[COUNTERS.out_valid] = 0.0  # the current state is predicted afresh from the corrected one

    def _reset_to(self, s: VisionSample) -> None:
        """Vision keeps disagreeing: trust it (PX4 EKF2 resets to external vision too).
        Position jumps to the measurement; position and velocity uncertainty reopen."""
        self.x[P_] = s.p_TB
        self.P[DP, :] = 0.0
        self.P[:, DP] = 0.0
        self.P[DV, :] = 0.0
        self.P[:, DV] = 0.0
        self.P[DP, DP] = np.eye(3) * self.noise.position**2
        self.P[DV, DV] = np.eye(3) * 0.25  # (0.5 m/s)²
        self.counters[COUNTERS.resets] += 1
        self.counters[COUNTERS.rejected_in_a_row] = 0

    def current(self, dt: float) -> np.ndarray:
        """The state now: the delayed state predicted through the buffered IMU samples
        (kept up to date one sample per `push_imu`, predicted afresh after a fusion).
        Returns ``out`` itself (the filter's array: copy it to keep it)."""
        if not self.counters[COUNTERS.out_valid]:
            x = self.x
            for row in self.imu[: int(self.counters[COUNTERS.imu_count])]:
                x = propagate_state(x, row[IMU_ROW.f_B], row[IMU_ROW.w_B], dt)
            self.out[:] = x
            self.counters[COUNTERS.out_valid] = 1.0
        return self.out
