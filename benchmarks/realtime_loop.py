"""Real-time factor of the paper's full loop (vision + link + IMU + EKF + cascade).

Runs `diagrams/position_hold.yaml` at 350 Hz with rendered images and with the
feature-level camera, a few times each, and prints the best and median real-time
factor (issue goals: >= 3x with images, >= 30x with features, one core).

    .venv/bin/python benchmarks/realtime_loop.py [--repeats 3] [--duration 10]
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from hsvs_drake.config import load_scenario
from hsvs_drake.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args()
    for mode in ("image", "features"):
        s = load_scenario(ROOT / "diagrams" / "position_hold.yaml")
        s.camera.mode = mode
        s.simulation.duration_s = args.duration
        rtf = [args.duration / simulate(s)[2] for _ in range(args.repeats)]
        print(
            f"vision+EKF loop, camera {s.camera.rate_hz} Hz, {mode:8s}: best {max(rtf):.2f}x, "
            f"median {statistics.median(rtf):.2f}x real time ({', '.join(f'{r:.2f}' for r in rtf)})"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
