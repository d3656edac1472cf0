"""The paper reproduction: the paper's experiments, our numbers beside theirs, the studies,
in OUT/report.md. This is what `make reproduce` runs:

    python -m analysis.reproduce --out results [--diagrams diagrams] [--workers 2]

It runs position hold, slow and fast tracking at 350 Hz and fast tracking at 30 Hz on the
paper's loop (rendered images → detector → PnP → moving average → 120 Hz link → EKF with
a 250 Hz IMU), the error propagation of eq 16-17, the position-loop margins and their
cross-check against the nonlinear loop, the rate and latency study, the smoothing
filter comparison and the design envelope of fast tracking; every number in the report
comes from this run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from analysis.envelope_study import EnvelopeStudy, tracking_envelope
from analysis.filter_study import filter_rows
from analysis.latency_study import DIAGRAMS, SharedJobs, latency_figure, rate_and_latency_rows
from analysis.paper import EXPERIMENTS, PAPER_DELTA_P_MM
from analysis.realism import REALISTIC_TEMPLATE, realistic_variant, run_budgets
from analysis.report import report_text
from hsvs_drake.commands.common import writable_dir
from hsvs_drake.config import ConfigError, Scenario, load_scenario
from hsvs_drake.studies.crosscheck import growth_ratio, model_against_measured, predicted_critical_link_delay
from hsvs_drake.studies.executor import executor
from hsvs_drake.studies.margins import AxisMargins, margins, plot_margins
from hsvs_drake.studies.measured import measured_margins


@dataclass
class Reproduction:
    """Everything the report states, from one run."""

    metrics: dict[str, dict]  # experiment name -> metrics.json
    propagation: dict
    margin_rows: list[AxisMargins]
    margin_plots: list[Path]
    latency_png: Path
    rate_rows: list[dict]
    delay_rows: list[dict]
    filter_rows: list[dict]
    crosscheck: tuple[float, float, float]  # τ* (s), growth at 0.75 τ*, at 1.25 τ*
    elapsed_s: float
    out: Path
    realistic: dict[str, dict] = field(default_factory=dict)  # experiment name -> metrics, realistic
    budgets: dict[str, tuple[list[dict], Path]] = field(default_factory=dict)  # name -> (rows, figure)
    budget_seeds: int = 0
    model_vs_measured: dict[str, dict] = field(default_factory=dict)  # scenario -> model_against_measured
    measured_wall_s: float = 0.0
    envelope: EnvelopeStudy | None = None  # tracking_fast's design envelope
    parts_s: dict[str, float] = field(default_factory=dict)  # wall time per part of the run, s


def _run_experiment(args: tuple[str, str, bool]) -> tuple[str, dict]:
    """(experiment file, output folder, realistic?) → (name, metrics)."""
    from hsvs_drake.sim.simulate import run

    scenario_file, out, realistic = args
    s = load_scenario(scenario_file)
    if realistic:
        s = realistic_variant(s, load_scenario(Path(scenario_file).parent / REALISTIC_TEMPLATE))
    return Path(scenario_file).stem, run(s, Path(out) / s.name).metrics


def _small_offset_hold(diagrams: Path) -> Scenario:
    s = load_scenario(diagrams / "position_hold.yaml")
    s.simulation.initial_offset_m = [0.05, -0.05, 0.05]
    s.simulation.initial_yaw_offset_deg = 0.0
    return s


def _growth_at(args: tuple[str, float]) -> float:
    diagrams, delay_s = args
    return growth_ratio(_small_offset_hold(Path(diagrams)), delay_s)


def error_propagation(scenario: Scenario) -> dict:
    """Eq 16-17 at the hold pose: predicted position spread for our pixel noise, and the
    pixel noise that would give the paper's Δp."""
    from hsvs_drake.geometry.frames import R_WO_from_yaw
    from hsvs_drake.sensors.camera_model import CameraModel, led_positions_C
    from hsvs_drake.vision import predicted_position_std, solve_pnp

    cam = scenario.camera
    model = CameraModel.from_config(cam)
    p_WO = np.array(scenario.target.p_WO_m)
    p_WB = p_WO - np.array(scenario.setpoint.p_BT_m)
    p_CL = led_positions_C((np.eye(3), p_WB), p_WO, R_WO_from_yaw(0.0), np.array(cam.p_BC_m))
    pnp = solve_pnp(model.project(p_CL), model)
    per_px = predicted_position_std(pnp, model, np.array(cam.p_BC_m), 1.0)  # m per px
    return {
        "pixel_noise_px": cam.feature_noise_px,
        "delta_p_mm": (1000 * per_px * cam.feature_noise_px).tolist(),
        "delta_p_mm_per_px": (1000 * per_px).tolist(),
        "pixel_noise_for_paper_delta_p_px": (np.array(PAPER_DELTA_P_MM) / 1000.0 / per_px).tolist(),
    }


def model_vs_measured(hold: Scenario, workers: int) -> tuple[dict[str, dict], float]:
    """The derived model against the measured loop of position_hold (one scenario: the
    measurement simulates about a minute per axis), and the measurement's wall time, s."""
    started = time.perf_counter()
    measured = measured_margins(hold, workers=max(1, workers))
    wall = time.perf_counter() - started
    return {hold.name: model_against_measured(hold, measured)}, wall


class _Parts:
    """Wall time per part of the run, printed as each ends (the report lists them)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def part(self, name: str):
        started = time.perf_counter()
        yield
        self.seconds[name] = time.perf_counter() - started
        print(f"  {name}: {self.seconds[name]:.0f} s", flush=True)


def reproduce(
    out_dir: str | Path, diagrams: str | Path = DIAGRAMS, workers: int = 2, budget_seeds: int = 3
) -> Path:
    """Run everything and write OUT/report.md (and reproduce_metrics.json); returns the
    report's path. Scenario files are read from `diagrams`."""
    out, diagrams = Path(out_dir), Path(diagrams)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    t = _Parts()
    fast = diagrams / "tracking_fast.yaml"
    hold = load_scenario(diagrams / "position_hold.yaml")
    with executor(workers) as pool:
        with t.part("critical link delay (model) and its nonlinear check"):
            tau = predicted_critical_link_delay(_small_offset_hold(diagrams))
            growth = pool.map(_growth_at, [(str(diagrams), 0.75 * tau), (str(diagrams), 1.25 * tau)])
        files = [str(diagrams / f"{n}.yaml") for n, _ in EXPERIMENTS]
        with t.part("paper experiments, rendered images (nominal and realistic)"):
            metrics = dict(pool.map(_run_experiment, [(f, str(out), False) for f in files]))
            realistic = dict(pool.map(_run_experiment, [(f, str(out), True) for f in files]))
        # The three studies of fast tracking share their runs and derivations of one scenario.
        shared = SharedJobs(pool)
        with t.part("rate and latency study"):
            rate_rows, delay_rows = rate_and_latency_rows(fast, shared)
        with t.part("smoothing filters"):
            filters = filter_rows(fast, shared)
        with t.part("margins against rate and latency (model), the latency figure"):
            latency_png = latency_figure(fast, rate_rows, delay_rows, out / "latency.png", shared)
    with t.part("position-loop margins and Bode plots (model)"):
        margin_rows, margin_plots = margins(hold), plot_margins(hold, out / "margins")
    with t.part("error budgets"):
        budgets = run_budgets(diagrams, out, budget_seeds, workers)
    r = Reproduction(
        metrics=metrics,
        propagation=error_propagation(hold),
        margin_rows=margin_rows,
        margin_plots=margin_plots,
        latency_png=latency_png,
        rate_rows=rate_rows,
        delay_rows=delay_rows,
        filter_rows=filters,
        crosscheck=(tau, *growth),
        elapsed_s=0.0,
        out=out,
        realistic=realistic,
        budgets=budgets,
        budget_seeds=budget_seeds,
    )
    with t.part("model against the measured loop"):
        r.model_vs_measured, r.measured_wall_s = model_vs_measured(hold, workers)
    with t.part("design envelope of fast tracking"):
        r.envelope = tracking_envelope(diagrams, out / "envelope", workers)
    r.parts_s = t.seconds
    r.elapsed_s = time.perf_counter() - start
    (out / "reproduce_metrics.json").write_text(
        json.dumps(
            {"experiments": metrics, "error_propagation": r.propagation, "filters": filters},
            indent=2,
            default=str,
        )
        + "\n"
    )
    path = out / "report.md"
    path.write_text(report_text(r))
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="The paper reproduction; writes OUT/report.md.")
    ap.add_argument("--out", type=Path, default=Path("results"), help="output directory (default results/)")
    ap.add_argument("--diagrams", type=Path, default=DIAGRAMS, help="folder of the scenario files")
    ap.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--budget-seeds", type=int, default=3, help="seeds of each error-budget case (default 3)")
    args = ap.parse_args(argv)
    try:
        if args.workers < 1:
            raise ConfigError(f"--workers {args.workers}: must be a positive integer")
        start = time.perf_counter()
        writable_dir(args.out)
        if args.budget_seeds < 1:
            raise ConfigError(f"--budget-seeds {args.budget_seeds}: must be a positive integer")
        path = reproduce(args.out, args.diagrams, args.workers, args.budget_seeds)
    except ConfigError as e:
        print(f"reproduce: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path} ({time.perf_counter() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
