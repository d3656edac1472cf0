"""The smoothing filter of eq 5 as its own Drake system, between the vision estimator
and its consumers: a moving average (the paper's), a first-order low-pass, or none.

The filter output keeps the unsmoothed per-frame sample beside the smoothed one, because
the EKF must fuse the per-frame estimates: consecutive moving-average outputs share m of
their m + 1 frames, so fusing them as independent samples would count each frame's
information up to m + 1 times (see `hsvs_drake.estimation.ekf_system`).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from hsvs_drake.config import VisionConfig
from hsvs_drake.geometry.vectors import VectorLayout
from hsvs_drake.vision.estimator import SAMPLE
from hsvs_drake.vision.filters import low_pass_alpha, low_pass_step, moving_average

# What the filter gives the link, the EKF and the feedback systems: [valid (latest frame
# accepted), p_BT (m, in T; smoothed), yaw (rad; smoothed), capture time (s), sequence
# number of the latest accepted frame, p_BT of that frame alone (m), its yaw (rad), its
# up_B (T's z axis in B, the tilt PnP saw; unit vector)].
MEASUREMENT = VectorLayout(
    "measurement", valid=1, p_BT=3, yaw=1, time=1, seq=1, p_BT_raw=3, yaw_raw=1, up_B_raw=3
)

# Filter memory. Moving average: the last m + 1 accepted samples [p_BT, yaw], oldest
# first, with how many are filled. Low-pass: its output [p_BT, yaw] in the first row.
# Both: the sequence number and capture time of the newest sample taken in.
_YAW = 3  # yaw column of a [p_BT, yaw] sample


def _history_layout(rows: int) -> VectorLayout:
    return VectorLayout("smoothing_history", seq=1, time=1, count=1, rows=4 * rows)


class SmoothingFilter(LeafSystem):
    """Smooths the per-frame vision samples (eq 5) at the camera rate.

    .. pydrake_system::

        name: SmoothingFilter
        input_ports:
        - sample
        output_ports:
        - measurement

    ``sample`` is the vision estimator's `SAMPLE` vector, ``measurement`` the
    `MEASUREMENT` vector. ``vision.smoothing`` picks the filter: ``moving_average``
    (mean of the last m + 1 accepted frames, m = ``vision.moving_average_order``),
    ``low_pass`` (first order, cutoff ``vision.low_pass_cutoff_hz``, the step scaled to
    the time between captures) or ``none``. Yaw is filtered on the circle, or passed
    through with ``vision.yaw_filter: none``.

    The output is direct feedthrough of the newest sample on top of the filter's memory;
    the memory takes the sample in at the next camera tick (the event is simultaneous
    with the estimator's, so it reads the sample the estimator produced a frame ago).
    The result is the filter of every sample up to the newest, with no added lag.
    """

    def __init__(self, vision: VisionConfig, camera_rate_hz: int):
        super().__init__()
        self._kind = vision.smoothing
        self._yaw_column = _YAW if vision.yaw_filter == "average" else None
        self._cutoff_hz = vision.low_pass_cutoff_hz
        self._rows = vision.moving_average_order + 1 if self._kind == "moving_average" else 1
        self._layout = _history_layout(self._rows)
        self._sample = self.DeclareVectorInputPort("sample", SAMPLE.size)
        self._history = self.DeclareDiscreteState(self._layout.size)
        self.DeclareVectorOutputPort(
            "measurement",
            BasicVector(MEASUREMENT.size),
            self._calc,
            {self._sample.ticket(), self.discrete_state_ticket(self._history)},
        )
        self.DeclarePeriodicDiscreteUpdateEvent(
            1.0 / camera_rate_hz, vision.processing_delay_s, self._take_in
        )

    def _take_in(self, context, discrete_state) -> None:
        sample = self._sample.Eval(context)
        history = discrete_state.get_mutable_value(self._history)
        if sample[SAMPLE.seq] >= 1 and sample[SAMPLE.seq] != history[self._layout.seq]:
            history[:] = self.take_in(history, sample)

    def initial_history(self) -> np.ndarray:
        """The filter's memory before any sample (what the Context starts with)."""
        return np.zeros(self._layout.size)

    def take_in(self, history: np.ndarray, sample: np.ndarray) -> np.ndarray:
        """The memory after taking in a new sample (a `SAMPLE` vector); pure, so recorded
        footage (`hsvs_drake.io.footage`) runs the very filter the simulation does."""
        h = self._layout
        out = history.copy()
        x = np.array([*sample[SAMPLE.p_BT], sample[SAMPLE.yaw]])
        rows = out[h.rows].reshape(self._rows, 4)
        count = int(history[h.count])
        if self._kind == "moving_average":
            rows[:-1] = rows[1:]
            rows[-1] = x
            out[h.count] = min(count + 1, self._rows)
        elif self._kind == "low_pass" and count > 0:
            dt = sample[SAMPLE.time] - history[h.time]
            rows[0] = low_pass_step(rows[0], x, low_pass_alpha(self._cutoff_hz, dt), self._yaw_column)
        else:
            rows[0] = x
            out[h.count] = 1
        out[h.rows] = rows.ravel()
        out[h.seq], out[h.time] = sample[SAMPLE.seq], sample[SAMPLE.time]
        return out

    def _calc(self, context, output) -> None:
        sample = self._sample.Eval(context)
        history = context.get_discrete_state(self._history).value()
        output.get_mutable_value()[:] = self.measurement(history, sample)

    def measurement(self, history: np.ndarray, sample: np.ndarray) -> np.ndarray:
        """The ``measurement`` output (`MEASUREMENT`) for a memory and the newest sample.

        Parameters
        ----------
        history : ndarray
            The filter's memory (`initial_history`, then `take_in`'s results).
        sample : ndarray
            The newest `SAMPLE` vector (the newest accepted frame's estimate).

        Returns
        -------
        ndarray
            The `MEASUREMENT` vector: the smoothed p_BT (m, T) and yaw (rad), the newest
            frame's own, its time and sequence number.
        """
        out = np.zeros(MEASUREMENT.size)
        out[MEASUREMENT.valid] = sample[SAMPLE.valid]
        if sample[SAMPLE.seq] < 1:
            return out  # nothing accepted yet
        h = self._layout
        if sample[SAMPLE.seq] != history[h.seq]:
            history = self.take_in(history, sample)
        rows = history[h.rows].reshape(self._rows, 4)
        count = int(history[h.count])
        if self._kind == "moving_average":
            smoothed = moving_average(rows[self._rows - count :], self._yaw_column)
        else:
            smoothed = rows[0].copy()
        if self._yaw_column is None:
            smoothed[_YAW] = sample[SAMPLE.yaw]
        out[MEASUREMENT.p_BT] = smoothed[0:3]
        out[MEASUREMENT.yaw] = smoothed[_YAW]
        out[MEASUREMENT.time] = sample[SAMPLE.time]
        out[MEASUREMENT.seq] = sample[SAMPLE.seq]
        out[MEASUREMENT.p_BT_raw] = sample[SAMPLE.p_BT]
        out[MEASUREMENT.yaw_raw] = sample[SAMPLE.yaw]
        out[MEASUREMENT.up_B_raw] = sample[SAMPLE.up_B]
        return out
