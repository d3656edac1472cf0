"""The model's margins of an envelope cell, read on fewer frequencies than `hsvs margins`.

`hsvs_drake.studies.margins.margins` reads them on 2000 frequencies (`default_omega`).
The loop's response costs one solve per frequency, and with a long latency the loop is
large (the link's 1 ms delay line and the EKF's fusion horizon grow with it: on
tracking_fast about a second per frequency and axis at 0.1 s), so a grid of cells cannot
afford 6000 of them. Here the response is taken on `COARSE_POINTS` log-spaced frequencies
over the same range, and `REFINE_POINTS` more inside each interval where |L| crosses 1 (a
gain crossover) or L crosses the negative real axis with |L| above `LOUD` (a phase
crossover that can set the gain margin); python-control's margins of that response
(`loop_margins`) are then those of the dense grid to well within the confirmation band
(`tests/test_envelope.py` holds them to 0.01° and 0.1 % of `margins` on a vision loop).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import control
import numpy as np

from hsvs_drake.config import Scenario
from hsvs_drake.studies.margins import AXES, OMEGA_MIN_RAD_S, AxisMargins, loop_margins, loop_response

COARSE_POINTS = 64  # log-spaced over [OMEGA_MIN_RAD_S, 1e3] rad/s: 14 % apart
REFINE_POINTS = 24  # inside each interval holding a crossover
LOUD = 0.01  # |L| (-40 dB) below which a phase crossover cannot be the smallest gain margin
METHOD = f"coarse{COARSE_POINTS}+refine{REFINE_POINTS}"  # part of a cell's margins identity


def crossing_intervals(L: np.ndarray) -> list[int]:
    """Indices i of the intervals [ω_i, ω_i+1] in which |L| crosses 1, or L crosses the
    negative real axis (Im L changes sign, Re L < 0 at an end) with |L| above `LOUD`.

    Parameters
    ----------
    L : (K,) ndarray of complex
        The loop's response on increasing frequencies.

    Returns
    -------
    list of int
        The intervals to refine, increasing.
    """
    mag = np.abs(L)
    gain = np.flatnonzero(np.diff(np.sign(mag - 1.0)) != 0)
    flips = np.diff(np.sign(L.imag)) != 0
    left = (L.real[:-1] < 0) | (L.real[1:] < 0)
    loud = np.maximum(mag[:-1], mag[1:]) > LOUD
    phase = np.flatnonzero(flips & left & loud)
    return sorted(set(gain.tolist()) | set(phase.tolist()))


def refined(omega: np.ndarray, intervals: list[int]) -> np.ndarray:
    """`REFINE_POINTS` log-spaced frequencies inside each interval (ends left out)."""
    inner = [
        np.logspace(math.log10(omega[i]), math.log10(omega[i + 1]), REFINE_POINTS + 2)[1:-1]
        for i in intervals
    ]
    return np.concatenate(inner) if inner else np.empty(0)


def axis_response(
    scenario: Scenario, axis: str, blocks: Mapping | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(ω, L(jω)) of one position loop on the coarse grid refined at its crossovers."""
    omega = np.logspace(math.log10(OMEGA_MIN_RAD_S), 3, COARSE_POINTS)
    L = loop_response(scenario, axis, omega, blocks)
    extra = refined(omega, crossing_intervals(L))
    if extra.size:
        omega = np.concatenate([omega, extra])
        L = np.concatenate([L, loop_response(scenario, axis, extra, blocks)])
        order = np.argsort(omega)
        omega, L = omega[order], L[order]
    return omega, L


def cell_margins(scenario: Scenario, blocks: Mapping | None = None) -> list[AxisMargins]:
    """The model's margins of the x, y and z position loops (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
        The cell's scenario.
    blocks : mapping of str to callable, optional
        The user's own blocks (the loop is derived from the blocks that run).

    Returns
    -------
    list of AxisMargins
        x, y, z.
    """
    out = []
    for axis in AXES:
        omega, L = axis_response(scenario, axis, blocks)
        out.append(loop_margins(control.frd(L, omega), axis))
    return out
