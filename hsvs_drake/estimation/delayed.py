"""The EKF on a delayed time horizon: PX4 EKF2's fused-horizon scheme.

The filter (`ekf`) runs `horizon` IMU samples in the past; measurements, with their
capture times, are queued and fused when the delayed filter reaches their time, and the
current state is predicted forward through the buffered IMU samples (state only). With
a zero horizon a measurement is fused as it arrives.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from hsvs_drake.estimation.ekf import (
    BA_,
    DP,
    DV,
    P_,
    Q_,
    EkfNoise,
    acceleration_T,
    ekf_predict,
    ekf_update_vision,
    propagate_state,
)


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


@dataclass
class VisionSample:
    """One vision measurement for the EKF: UAV position in T, yaw, when it was captured,
    and T's up axis seen in B (None: no tilt measured)."""

    time: float  # s, capture time
    p_TB: np.ndarray | None  # m (None: no position, only yaw and tilt)
    yaw: float  # rad
    up_B: np.ndarray | None = None  # unit vector


@dataclass
class DelayedEkf:
    """The EKF on a delayed time horizon with an IMU buffer and a measurement queue."""

    x: np.ndarray  # nominal state at the delayed time
    P: np.ndarray
    noise: EkfNoise
    horizon: int  # IMU samples the filter runs behind
    time: float = 0.0  # s, delayed time
    imu: deque = field(default_factory=deque)  # (t, f_B, w_B) not yet used by the filter
    pending: list = field(default_factory=list)  # VisionSample, by capture time
    accepted: int = 0
    rejected: int = 0
    resets: int = 0
    rejected_in_a_row: int = 0
    last_d2: float = 0.0
    accel: float = 0.0  # m/s², the vehicle's own acceleration at the delayed time
    # The current state (None: to be predicted afresh). Kept by push_imu and cleared by
    # every fusion; whoever changes x, P or imu from outside must set it to None.
    out: np.ndarray | None = None

    def copy(self) -> DelayedEkf:
        """An independent copy (Drake copies the filter, in the Context's abstract state,
        twice per IMU tick): the arrays and the two buffers are copied; their items (IMU
        tuples, `VisionSample`s) are never mutated and the noise model is frozen, so
        those are shared. A new field must be added here (tests/test_ekf.py checks)."""
        return DelayedEkf(
            x=self.x.copy(),
            P=self.P.copy(),
            noise=self.noise,
            horizon=self.horizon,
            time=self.time,
            imu=self.imu.copy(),
            pending=self.pending.copy(),
            accepted=self.accepted,
            rejected=self.rejected,
            resets=self.resets,
            rejected_in_a_row=self.rejected_in_a_row,
            last_d2=self.last_d2,
            accel=self.accel,
            out=None if self.out is None else self.out.copy(),
        )

    def push_imu(self, t: float, f_B: np.ndarray, w_B: np.ndarray, dt: float) -> None:
        """A new IMU sample at time t (it covers the interval ending at t): advance the
        delayed filter once it has `horizon` newer samples buffered. A measurement
        captured inside an interval is fused at its capture time: the step is split
        there (the IMU sample holds over the interval), so nothing is fused early or late.
        """
        self.imu.append((t, f_B, w_B))
        while len(self.imu) > self.horizon:
            t_k, f_k, w_k = self.imu.popleft()
            start = t_k - dt
            if self.horizon > 0:
                while self.pending and self.pending[0].time <= t_k + 1e-9:
                    s = self.pending.pop(0)
                    # Older than the horizon: fused late (at the interval's start).
                    split = min(max(s.time - start, 0.0), dt)
                    if split > 1e-9:
                        self.x, self.P = ekf_predict(self.x, self.P, f_k, w_k, split, self.noise)
                        start += split
                    self._fuse(s)
            if t_k - start > 1e-9:
                self.x, self.P = ekf_predict(self.x, self.P, f_k, w_k, t_k - start, self.noise)
            ax, ay, az = acceleration_T(self.x[Q_], f_k, self.x[BA_].tolist())
            self.accel = math.sqrt(ax**2 + ay**2 + az**2)  # |a_T|
            self.time = t_k
        # Without a fusion the delayed filter moved by the same state-only steps as the
        # output predictor: the current state is the last one taken one sample further.
        if self.out is not None:
            self.out = propagate_state(self.out, f_B, w_B, dt)

    def push_vision(self, sample: VisionSample) -> None:
        """Queue a vision sample until the delayed filter reaches its capture time (with
        a zero horizon: fuse it now, as if it had been captured now)."""
        if self.horizon == 0:
            self._fuse(sample)
            return
        self.pending.append(sample)
        self.pending.sort(key=lambda s: s.time)

    def _fuse(self, s: VisionSample) -> None:
        # While the vehicle accelerates (in tracking, with a target whose acceleration the
        # filter cannot see) the accelerometer bias is not learned (PX4 EKF2_ABL_ACCLIM).
        limit = self.noise.bias_learning_max_accel
        learn = limit <= 0.0 or self.accel <= limit
        self.x, self.P, d2, ok = ekf_update_vision(self.x, self.P, s.p_TB, s.yaw, s.up_B, self.noise, learn)
        if s.p_TB is not None:  # the position's gate counts (and resets) only when one was measured
            self.last_d2 = d2
            self.accepted += ok
            self.rejected += not ok
            self.rejected_in_a_row = 0 if ok else self.rejected_in_a_row + 1
            if self.rejected_in_a_row >= self.noise.reset_after:
                self._reset_to(s)
        self.out = None  # the current state is predicted afresh from the corrected one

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
        self.resets += 1
        self.rejected_in_a_row = 0

    def current(self, dt: float) -> np.ndarray:
        """The state now: the delayed state predicted through the buffered IMU samples
        (kept up to date one sample per `push_imu`, predicted afresh after a fusion)."""
        if self.out is None:
            x = self.x
            for _, f_k, w_k in self.imu:
                x = propagate_state(x, f_k, w_k, dt)
            self.out = x
        return self.out
