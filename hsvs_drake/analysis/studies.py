"""Design studies: margins against rate and latency, and the margins-vs-simulation check."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np

from hsvs_drake.analysis.margins import margins
from hsvs_drake.config import Scenario


def margins_against(scenario: Scenario, field: str, values: list[float]) -> list[float]:
    """Smallest phase margin over the axes (deg) for each value of camera.rate_hz or link.delay_s."""
    out = []
    for v in values:
        s = copy.deepcopy(scenario)
        section, name = field.split(".")
        setattr(getattr(s, section), name, type(getattr(getattr(s, section), name))(v))
        out.append(min(m.phase_margin_deg for m in margins(s)))
    return out


def predicted_critical_link_delay(scenario: Scenario) -> float:
    """The link delay (s) at which the margins predict instability: today's plus the
    smallest delay margin over the axes."""
    return scenario.link.delay_s + min(m.delay_margin_s for m in margins(scenario))


def growth_ratio(scenario: Scenario, link_delay_s: float, duration_s: float = 20.0) -> float:
    """Largest over the axes of (peak |error| in the last 6 s) / (peak |error| in 4-10 s):
    above 1 the oscillation grows (unstable), below it decays. Feature-level camera, the
    EKF's horizon automatic (it covers the delay, so velocity stays compensated)."""
    from hsvs_drake.simulate import run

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


def latency_figure(scenario: Scenario, rate_rows: list[dict], delay_rows: list[dict], path: Path) -> Path:
    """Tracking error and phase margin against recognition rate and against latency."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rates = [float(r["value"]) for r in rate_rows]
    delays = [float(r["value"]) for r in delay_rows]
    pm_rate = margins_against(scenario, "camera.rate_hz", rates)
    pm_delay = margins_against(scenario, "link.delay_s", delays)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    for ax, rows, xs in ((axes[0, 0], rate_rows, rates), (axes[0, 1], delay_rows, delays)):
        for a in "xyz":
            ax.plot(xs, [float(r.get(f"pos_error_mean_{a}_mm") or np.nan) for r in rows], "o-", label=a)
        ax.set_ylabel("fast tracking mean |error| [mm]")
        ax.grid(True, alpha=0.3)
        ax.legend()
    axes[0, 0].set_xscale("log")
    axes[1, 0].set_xscale("log")
    axes[1, 0].plot(rates, pm_rate, "s-k")
    axes[1, 1].plot(delays, pm_delay, "s-k")
    for ax in axes[1]:
        ax.set_ylabel("smallest phase margin [deg]")
        ax.grid(True, alpha=0.3)
    axes[1, 0].set_xlabel("recognition rate [Hz]")
    axes[1, 1].set_xlabel("link delay [s]")
    axes[0, 0].set_title("against recognition rate")
    axes[0, 1].set_title("against latency")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
