"""The margins-vs-simulation cross-check: the link delay at which the margins predict
instability, and whether the nonlinear loop's oscillation grows there."""

from __future__ import annotations

import copy
import math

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


# The Done-when of issue 18: the model against the measured loop.
TARGETS = {
    "magnitude_db": 0.5,
    "phase_deg": 3.0,
    "crossover_pct": 5.0,
    "phase_margin_deg": 3.0,
    "delay_margin_pct": 10.0,
}
COHERENCE_MIN = 0.9  # bins with a lower measured coherence are not compared


def model_against_measured(scenario: Scenario, measured: dict, blocks=None) -> dict[str, dict]:
    """The model's loop against the measured one, per axis: the worst |L| and phase gaps
    over the bins within `BAND` × the measured crossover whose coherence exceeds
    `COHERENCE_MIN`, and the gaps in crossover, phase margin and delay margin.

    Parameters
    ----------
    scenario : Scenario
        The scenario measured.
    measured : dict of str to MeasuredAxis
        From `measured.measured_margins` (by axis).
    blocks : mapping of str to callable, optional
        The user's own blocks (as measured).

    Returns
    -------
    dict of str to dict
        By axis: ``bins`` (compared), ``magnitude_db`` and ``phase_deg`` (largest
        |20 log10 |L_meas/L_model|| and |∠(L_meas/L_model)|), ``crossover_pct``
        (100 (ω_c,model/ω_c,meas − 1)), ``phase_margin_deg`` (model − measured),
        ``delay_margin_pct`` (100 (DM_model/DM_meas − 1)), ``min_coherence``, the two
        `AxisMargins` (``model``, ``measured``) and ``ok`` (every gap within `TARGETS`).
    """
    from hsvs_drake.studies.margins import default_omega, loop_margins, loop_response, position_loop
    from hsvs_drake.studies.measured import BAND

    out = {}
    for axis, m in measured.items():
        loop, meas = m.loop, m.margins
        model = loop_margins(position_loop(scenario, axis, default_omega(), blocks), axis)
        wc = meas.crossover_rad_s
        inside = (
            (loop.omega >= BAND[0] * wc) & (loop.omega <= BAND[1] * wc) & (loop.coherence > COHERENCE_MIN)
        )
        ratio = loop.L[inside] / loop_response(scenario, axis, loop.omega[inside], blocks)
        gaps = {
            "magnitude_db": float(np.max(np.abs(20 * np.log10(np.abs(ratio))), initial=0.0)),
            "phase_deg": float(np.max(np.abs(np.degrees(np.angle(ratio))), initial=0.0)),
            "crossover_pct": 100 * (model.crossover_rad_s / wc - 1),
            "phase_margin_deg": model.phase_margin_deg - meas.phase_margin_deg,
            "delay_margin_pct": 100 * (model.delay_margin_s / meas.delay_margin_s - 1)
            if meas.delay_margin_s > 0
            else math.inf,
        }
        ok = bool(inside.sum()) and all(abs(gaps[k]) <= TARGETS[k] for k in TARGETS)
        out[axis] = {
            "bins": int(inside.sum()),
            **gaps,
            "min_coherence": m.min_coherence,
            "model": model,
            "measured": meas,
            "ok": ok,
        }
    return out
