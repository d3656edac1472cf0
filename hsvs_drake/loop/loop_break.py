"""The loop broken at the position measurement: an excitation added to one axis of p_BT
between the feedback and the cascade, with both sides of the break logged; and the
excitation, a multisine on the FFT grid of its period (`Multisine`, `design_multisine`).

    .. pydrake_system::

        name: LoopBreak
        input_ports:
        - relative_state
        output_ports:
        - relative_state

``relative_state`` in is what the feedback (state estimator or truth sampler) returns,
[p_BT (m), v_TB (m/s), q_TB, w_B (rad/s)]; ``relative_state`` out is the same vector with
the excitation e(t) added to p_BT[axis] (everything else passed through), into the
cascade. All C++ blocks: the excitation (``excitation``, a `TrajectorySource` of a
piecewise-linear e(t)), ``excitation_into_state`` (a `MatrixGain` that puts it on the
axis), ``break_sum`` (an `Adder`), and the two sides of the break picked by `MatrixGain`s
and logged by `VectorLogSink`s at a given period: ``log_returned`` (y = p_BT from the
feedback) and ``log_leaving`` (u = y + e on the axis, what the cascade reads), all three
entries (so an unexcited reference run serves every axis).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import Context, Diagram
from pydrake.systems.primitives import Adder, MatrixGain, TrajectorySource, VectorLogSink
from pydrake.trajectories import PiecewisePolynomial

from hsvs_drake.config import Scenario
from hsvs_drake.geometry.frames import REL_P_BT, RELATIVE_STATE_SIZE
from hsvs_drake.loop.ports import Wiring

OMEGA_RANGE_RAD_S = (0.5, 30.0)  # rad/s, lowest (the record's fundamental) and highest tone
TONES = 28  # log-spaced tones asked for (fewer after rounding onto the FFT grid)
CREST_ITERATIONS, CREST_CLIP = 100, 0.8  # the phases' crest-factor reduction (`low_crest_phases`)


@dataclass(frozen=True)
class Multisine:
    """A multisine on the FFT grid of one period, sampled every `dt`:
    e(t) = Σ_k a cos(k ω₀ t + φ_k), ω₀ = 2π / (N dt), phases from `low_crest_phases`."""

    dt: float  # s, the position controller's period
    period_samples: int  # N
    harmonics: np.ndarray  # k, the excited bins
    amplitude: float  # m, of each tone
    phases: np.ndarray  # rad

    @property
    def period_s(self) -> float:
        """One period, N dt, s."""
        return self.period_samples * self.dt

    @property
    def omega(self) -> np.ndarray:
        """The tones' frequencies k ω₀, rad/s."""
        return self.harmonics * (2.0 * math.pi / self.period_s)

    def values(self, samples: int) -> np.ndarray:
        """e(j dt) for j = 0 .. samples − 1, m."""
        t = np.arange(samples) * self.dt
        return np.cos(np.outer(t, self.omega) + self.phases) @ np.full(len(self.harmonics), self.amplitude)

    def crest_factor(self) -> float:
        """Peak over RMS of one period, -."""
        e = self.values(self.period_samples)
        return float(np.max(np.abs(e)) / np.sqrt(np.mean(e**2)))

    def trajectory(self, samples: int) -> PiecewisePolynomial:
        """e(t) as a piecewise-linear trajectory through the samples (exact at the ticks)."""
        t = np.arange(samples) * self.dt
        return PiecewisePolynomial.FirstOrderHold(t, self.values(samples)[None, :])


def design_multisine(
    scenario: Scenario,
    amplitude_mm: float,
    omega_range: tuple[float, float] = OMEGA_RANGE_RAD_S,
    tones: int = TONES,
) -> Multisine:
    """The excitation for `scenario`: its period the whole number of position-controller
    ticks nearest 2π/ω_lo, its tones log-spaced harmonics up to ω_hi, `amplitude_mm` RMS.

    Parameters
    ----------
    scenario : Scenario
        Its `controller.position_rate_hz` (Hz) sets the sample period.
    amplitude_mm : float
        RMS of the sum, mm.
    omega_range : (float, float)
        Lowest and highest tone, rad/s.
    tones : int
        Log-spaced tones asked for; rounding to whole harmonics merges some at the low end.

    Returns
    -------
    Multisine
        The excitation.
    """
    dt = 1.0 / scenario.controller.position_rate_hz
    n = int(round(2.0 * math.pi / (omega_range[0] * dt)))
    w0 = 2.0 * math.pi / (n * dt)
    k = np.unique(np.round(np.geomspace(1.0, omega_range[1] / w0, tones)).astype(int))
    a = amplitude_mm * 1e-3 * math.sqrt(2.0 / len(k))  # RMS of K tones of amplitude a: a √(K/2)
    return Multisine(dt, n, k, a, low_crest_phases(k, n))


def low_crest_phases(
    harmonics: np.ndarray, period_samples: int, iterations: int = CREST_ITERATIONS
) -> np.ndarray:
    """Phases of equal tones at `harmonics` with a low crest factor: Schroeder's for an
    arbitrary set of equal-power tones, φ_j = φ_{j−1} − 2π (k_j − k_{j−1}) j / K, then
    clipped and re-phased `iterations` times (Van der Ouderaa, Schoukens, Renneboog, IEEE
    Trans. Instrum. Meas. 1988): clip one period at 80 % of its peak, keep the phases of
    its spectrum at the bins. Deterministic: about 2.1 for the default tones (Schroeder's
    alone 2.8, random phases 3.0 in the median).

    Parameters
    ----------
    harmonics : (K,) ndarray of int
        The excited bins k.
    period_samples : int
        N, samples of one period.
    iterations : int
        Clipping passes.

    Returns
    -------
    (K,) ndarray
        φ_k, rad, of cos(k ω₀ t + φ_k).
    """
    K = len(harmonics)
    phases = np.zeros(K)
    for j in range(1, K):
        phases[j] = phases[j - 1] - 2.0 * math.pi * (harmonics[j] - harmonics[j - 1]) * j / K
    spectrum = np.zeros(period_samples // 2 + 1, dtype=complex)
    for _ in range(iterations):
        spectrum[harmonics] = np.exp(1j * phases)
        x = np.fft.irfft(spectrum, period_samples)  # one period of Σ cos(2π k n / N + φ_k)
        peak = CREST_CLIP * np.max(np.abs(x))
        phases = np.angle(np.fft.rfft(np.clip(x, -peak, peak))[harmonics])
    return phases


class LoopBreak(Diagram):
    """Adds `excitation` (a scalar trajectory, m) to p_BT[axis] of the relative state and
    logs both sides of the break every `log_period_s` (see the module docstring).

    Parameters
    ----------
    excitation : PiecewisePolynomial
        e(t), m, one row.
    axis : int
        0, 1 or 2: the entry of p_BT (in T) the excitation is added to.
    log_period_s : float
        Period of the two logs, s (the position controller's, so each logged sample is
        what the controller reads at its tick).
    """

    def __init__(self, excitation: PiecewisePolynomial, axis: int, log_period_s: float):
        super().__init__()
        w = Wiring()
        entry = REL_P_BT.start + axis
        onto_axis = np.zeros((RELATIVE_STATE_SIZE, 1))
        onto_axis[entry, 0] = 1.0
        pick = np.eye(RELATIVE_STATE_SIZE)[REL_P_BT]
        source = w.add("excitation", TrajectorySource(excitation))
        into_state = w.add("excitation_into_state", MatrixGain(onto_axis))
        total = w.add("break_sum", Adder(2, RELATIVE_STATE_SIZE))
        returned = w.add("pick_returned", MatrixGain(pick))
        leaving = w.add("pick_leaving", MatrixGain(pick))
        self.returned_log = w.add("log_returned", VectorLogSink(3, log_period_s))
        self.leaving_log = w.add("log_leaving", VectorLogSink(3, log_period_s))
        w.connect(source.get_output_port(), into_state.get_input_port())
        w.connect(into_state.get_output_port(), total.get_input_port(1))
        w.export_input(total.get_input_port(0), "relative_state")
        w.builder.ConnectInput("relative_state", returned.get_input_port())
        w.connect(total.get_output_port(), leaving.get_input_port())
        w.connect(returned.get_output_port(), self.returned_log.get_input_port())
        w.connect(leaving.get_output_port(), self.leaving_log.get_input_port())
        w.export_output(total.get_output_port(), "relative_state")
        w.build_into(self)

    def logged(self, root_context: Context) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The two sides of the break as logged.

        Parameters
        ----------
        root_context : Context
            The context of the diagram the break is in, after a simulation.

        Returns
        -------
        t : (N,) ndarray
            Sample times, s.
        returned : (3, N) ndarray
            y, p_BT from the feedback, m.
        leaving : (3, N) ndarray
            u, p_BT into the cascade (y + e on the axis), m.
        """
        y_log = self.returned_log.FindLog(root_context)
        u_log = self.leaving_log.FindLog(root_context)
        return y_log.sample_times(), y_log.data(), u_log.data()
