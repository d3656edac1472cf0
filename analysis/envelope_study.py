"""Study: the design envelope of `tracking_fast` for the requirement the paper's 350 Hz
flight met: its z error in the paper's own metric (the onboard estimate − setpoint,
`est_pos_error_mean_mm`: the paper's 129.1 mm) and a 45° phase margin on every axis, at
the paper's latency (the 4 ms link) over recognition rates 30-350 Hz.

It is `hsvs envelope` kept small for the reproduction: the feature-level camera (the image
pipeline's pixel noise at a fraction of the cost), 2 seeds per rate, 8 s runs scored from
3 s (the arm's first two legs). Run from the repository root:

    python -m analysis.envelope_study --out results/envelope

The same with the whole grid:
`hsvs envelope diagrams/tracking_fast.yaml --param camera.mode=features --require ...`.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

from analysis.latency_study import DIAGRAMS
from analysis.paper import PAPER, run_script
from hsvs_drake.config import load_scenario
from hsvs_drake.studies.envelope import FIGURE_FILE, Outcome, envelope
from hsvs_drake.studies.envelope_grid import make_grid
from hsvs_drake.studies.envelope_require import parse_requirement

RATES = ["30", "60", "120", "350"]
LATENCY_S = "0.004"  # the paper's link (tracking_fast's link.delay_s)
SEEDS = 2
DURATION_S, EVALUATION_START_S = 8.0, 3.0
PAPER_Z_MM = PAPER["tracking_fast"][0][2]  # the paper's 350 Hz z error, mm
REQUIREMENT = f"phase_margin_deg>=45,est_pos_error_mean_mm[2]<={PAPER_Z_MM}"  # the figure: the margin


@dataclass
class EnvelopeStudy:
    """The study's outcome, its figure and its cost."""

    outcome: Outcome
    figure: Path
    wall_s: float
    requirement: str = REQUIREMENT


def tracking_envelope(diagrams: Path, out: Path, workers: int) -> EnvelopeStudy:
    """Run the study (resuming what `out` holds) and return it."""
    start = time.perf_counter()
    s = load_scenario(Path(diagrams) / "tracking_fast.yaml")
    s.camera.mode = "features"
    s.simulation.duration_s, s.evaluation.start_s = DURATION_S, EVALUATION_START_S
    grid = make_grid(s, RATES, [LATENCY_S])
    outcome = envelope(s, grid, range(SEEDS), parse_requirement(REQUIREMENT), out, workers=workers)
    return EnvelopeStudy(outcome, Path(out) / FIGURE_FILE, time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--diagrams", type=Path, default=DIAGRAMS, help="folder of scenario files")
    ap.add_argument("--out", type=Path, default=Path("results/envelope"))
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    study = tracking_envelope(args.diagrams, args.out, args.workers)
    a = study.outcome.answers[0]
    print(
        f"{REQUIREMENT} at link.delay_s {LATENCY_S} s: lowest rate {a['by_latency'][0]['lowest_rate_hz']} Hz"
    )
    for c in a["cells"]:
        print(f"  {c['rate_hz']:g} Hz: {c['status']} {'; '.join(c['why'])}")
    print(f"wrote {study.figure} ({study.wall_s:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_script(main))
