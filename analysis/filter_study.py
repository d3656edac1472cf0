"""Study: which smoothing filter (eq 5's moving average, a first-order low-pass, or none)
serves the loop best: fast-tracking error in simulation and the position loop's phase
margin for each. Run from the repository root:

    python -m analysis.filter_study

The same comparison over seeds is a sweep:
`hsvs sweep diagrams/tracking_fast.yaml --param vision.smoothing=none,moving_average,low_pass`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from analysis.latency_study import DIAGRAMS, labelled, smallest_phase_margin, study_point
from analysis.paper import run_script
from hsvs_drake.studies.executor import executor

FILTERS = ["none", "moving_average", "low_pass"]


def filter_rows(scenario_file: Path, pool) -> list[dict]:
    """Per filter: the fast-tracking sweep row plus `phase_margin_deg`, the smallest over
    the axes of the same scenario's position loop with that filter."""
    jobs = [(str(scenario_file), "vision.smoothing", f) for f in FILTERS]
    rows = labelled(list(pool.map(study_point, jobs)), jobs)
    pms = list(pool.map(smallest_phase_margin, jobs))
    for row, pm in zip(rows, pms):
        row["phase_margin_deg"] = pm
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--diagrams", type=Path, default=DIAGRAMS, help="folder of scenario files")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    with executor(args.workers) as pool:
        rows = filter_rows(args.diagrams / "tracking_fast.yaml", pool)
    for r in rows:
        err = " / ".join(f"{float(r.get(f'pos_error_mean_{a}_mm') or 'nan'):.2f}" for a in "xyz")
        print(f"{r['value']:>15}: error x / y / z {err} mm, phase margin {r['phase_margin_deg']:.1f} deg")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_script(main))
