"""What the 3-D replay adds to a run: write_replay's time against the simulation's.

.venv/bin/python benchmarks/replay.py [--scenario diagrams/tracking_fast.yaml] [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from hsvs_drake.config import load_scenario
from hsvs_drake.io.replay import write_replay
from hsvs_drake.sim.simulate import run

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "diagrams" / "tracking_fast.yaml"))
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    s = load_scenario(args.scenario)
    start = time.perf_counter()
    result = run(s)
    run_s = time.perf_counter() - start
    times = []
    with tempfile.TemporaryDirectory() as d:
        for _ in range(args.repeat):
            start = time.perf_counter()
            path = write_replay(result, Path(d) / "replay.html")
            times.append(time.perf_counter() - start)
        size = path.stat().st_size
    replay_s = statistics.median(times)
    print(f"{s.name}: {s.simulation.duration_s:.0f} s simulated in {run_s:.1f} s")
    print(f"  replay.html {size / 1e6:.1f} MB in {1000 * replay_s:.0f} ms (median of {args.repeat})")
    print(f"  adds {100 * replay_s / run_s:.1f}% to the run's wall time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
