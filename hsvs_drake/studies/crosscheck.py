"""The margins-vs-simulation cross-check: the link delay at which the margins predict
instability, and whether the nonlinear loop's oscillation grows there."""

from __future__ import annotations

import copy

import numpy as np

from hsvs_drake.config import Scenario
from hsvs_drake.studies.margins import margins


def predicted_critical_link_delay(scenario: Scenario) -> float:
    """The link delay (s) at which the margins predict instability: today's plus the
    smallest delay margin over the axes.

    Parameters
    ----------
    scenario : Scenario
        The scenario whose position loops' margins are computed (`margins`).

    Returns
    -------
    float
        scenario.link.delay_s plus the smallest delay margin over x, y, z, s.
    """
    return scenario.link.delay_s + min(m.delay_margin_s for m in margins(scenario))


def growth_ratio(scenario: Scenario, link_delay_s: float, duration_s: float = 20.0) -> float:
    """Largest over the axes of (peak |error| in the last 6 s) / (peak |error| in 4-10 s):
    above 1 the oscillation grows (unstable), below it decays. Feature-level camera, the
    EKF's horizon automatic (it covers the delay, so velocity stays compensated).

    Parameters
    ----------
    scenario : Scenario
        The base scenario (not modified; the run uses a copy).
    link_delay_s : float
        The link delay to run with, s.
    duration_s : float, optional
        Simulated duration, s (at least 16 s, so the two windows do not overlap).

    Returns
    -------
    float
        The largest ratio over x, y, z of the peak |p_BT - p_BT_sp| (in T) in the last 6 s
        to that in 4-10 s (the early peak floored at 1e-6 m), dimensionless.
    """
    from hsvs_drake.sim.simulate import run

    s = copy.deepcopy(scenario)
    s.camera.mode = "features"
    s.link.delay_s = link_delay_s
    s.ekf.delay_horizon_s = -1.0
    s.simulation.duration_s = duration_s
    s.evaluation.start_s = 4.0
    s.target_lost.timeout_s = max(s.target_lost.timeout_s, 0.2)
    log = run(s).log
    t = log["time"]
    err = np.abs(np.column_stack([log[f"p_BT_{a}"] - log[f"p_BT_sp_{a}"] for a in "xyz"]))
    early = err[(t >= 4.0) & (t < 10.0)].max(axis=0)
    late = err[t >= duration_s - 6.0].max(axis=0)
    return float(np.max(late / np.maximum(early, 1e-6)))
