"""Real-time factor of the truth-feedback position hold (issue: aim >= 20x on one core).

Prints the simulated time over wall time of `diagrams/position_hold_truth.yaml`, for a
few repeats (the machines are noisy: the best and the median are both shown), and the
share of each Python controller in the run measured with cProfile in a separate run.

    .venv/bin/python benchmarks/realtime_truth.py [--repeats 5] [--scenario FILE]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import sys
from pathlib import Path

from hsvs_drake.config import load_scenario
from hsvs_drake.sim.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "diagrams" / "position_hold_truth.yaml"))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--profile", action="store_true", help="also print a cProfile breakdown")
    args = ap.parse_args()
    scenario = load_scenario(args.scenario)
    sim_s = scenario.simulation.duration_s
    rtf = []
    for _ in range(args.repeats):
        _, simulator, wall, _ = simulate(scenario)
        rtf.append(sim_s / wall)
    steps = simulator.get_num_steps_taken()
    print(f"scenario: {scenario.name}, {sim_s:.1f} s simulated, {steps} integrator steps per run")
    print(
        f"real-time factor: best {max(rtf):.1f}x, median {statistics.median(rtf):.1f}x "
        f"over {len(rtf)} runs ({', '.join(f'{r:.1f}' for r in rtf)})"
    )
    if args.profile:
        prof = cProfile.Profile()
        prof.enable()
        simulate(scenario)
        prof.disable()
        stats = pstats.Stats(prof, stream=sys.stdout)
        stats.sort_stats("cumulative").print_stats(r"hsvs_drake.*_update|AdvanceTo", 8)
    return 0


if __name__ == "__main__":
    sys.exit(main())
