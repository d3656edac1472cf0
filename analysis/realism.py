"""Study: the error sources of a real flight. Each paper experiment is rerun "realistic"
(the wind, drag, calibration, mounting and model errors of
`diagrams/position_hold_realistic.yaml`), and the error budgets of the realistic hold
and fast tracking say which source does what. Run from the repository root:

    python -m analysis.realism --out results/realism
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

from analysis.latency_study import DIAGRAMS
from analysis.paper import run_script
from hsvs_drake.config import Scenario, load_scenario
from hsvs_drake.studies.budget import budget

REALISTIC_TEMPLATE = "position_hold_realistic.yaml"
BUDGETS = ("position_hold_realistic", "tracking_fast_realistic")


def realistic_variant(scenario: Scenario, template: Scenario) -> Scenario:
    """`scenario` with the template's error sources: its wind, its uncertainty, its
    airframe drag and its rate gyro; the experiment (target, rates, setpoint) unchanged."""
    s = copy.deepcopy(scenario)
    s.wind = copy.deepcopy(template.wind)
    s.uncertainty = copy.deepcopy(template.uncertainty)
    s.vehicle.rotor_drag_per_s = list(template.vehicle.rotor_drag_per_s)
    s.vehicle.body_drag_area_m2 = template.vehicle.body_drag_area_m2
    s.controller.rate_gyro = template.controller.rate_gyro
    s.name = f"{scenario.name}_realistic"
    return s


def budget_scenario(diagrams: Path, name: str) -> Scenario:
    """A budget's scenario, with the feature-level camera (the image pipeline's pixel
    noise at a fraction of the cost: a budget is many runs)."""
    s = load_scenario(diagrams / f"{name}.yaml")
    s.camera.mode = "features"
    return s


def run_budgets(diagrams: Path, out: Path, seeds: int, workers: int) -> dict[str, tuple[list[dict], Path]]:
    """{name: (budget rows, budget.png)} for the realistic hold and fast tracking."""
    done = {}
    for name in BUDGETS:
        rows, _ = budget(budget_scenario(diagrams, name), range(seeds), out / f"budget_{name}", workers)
        done[name] = (rows, out / f"budget_{name}" / "budget.png")
    return done


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--diagrams", type=Path, default=DIAGRAMS, help="folder of scenario files")
    ap.add_argument("--out", type=Path, default=Path("results/realism"))
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    for name, (rows, png) in run_budgets(args.diagrams, args.out, args.seeds, args.workers).items():
        print(f"{name}: {png}")
        for r in rows:
            if "truth_mean_x_mm" in r:
                print(
                    f"  {r['case']:>24}: truth x/y/z "
                    + " / ".join(f"{r[f'truth_mean_{a}_mm']:.2f}" for a in "xyz")
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(run_script(main))
