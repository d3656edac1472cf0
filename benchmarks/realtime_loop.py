"""Real-time factor of the paper's full loop (vision + link + IMU + EKF + cascade).

Runs `diagrams/position_hold.yaml` at 350 Hz with rendered images and with the
feature-level camera, a few times each, and prints the best and median real-time
factor, and beside it the event-schedule floor (`benchmarks/floor.py`: the same events
and C++ plant with no Python work) and the ratio of the loop's time to the floor's,
all measured in this one run (goals: >= 3x with images, >= 10x with features, within 2x
of the floor; one core).

    .venv/bin/python benchmarks/realtime_loop.py [--repeats 3] [--duration 10]
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from hsvs_drake.config import load_scenario
from hsvs_drake.sim.simulate import simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from floor import floor_factor  # noqa: E402  (a sibling script, not a package)

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args()
    floor = floor_factor(args.duration, args.repeats)
    print(f"event-schedule floor (C++ plant, same events, no Python work): {floor:.1f}x real time")
    dispatch = floor_factor(args.duration, args.repeats, python=True)
    print(
        f"dispatch floor (Python no-op ticks in the same places): {dispatch:.1f}x real time; "
        f"{floor / dispatch:.2f}x the floor's time"
    )
    for mode in ("image", "features"):
        s = load_scenario(ROOT / "diagrams" / "position_hold.yaml")
        s.camera.mode = mode
        s.simulation.duration_s = args.duration
        rtf = [args.duration / simulate(s)[2] for _ in range(args.repeats)]
        median = statistics.median(rtf)
        print(
            f"vision+EKF loop, camera {s.camera.rate_hz} Hz, {mode:8s}: best {max(rtf):.2f}x, "
            f"median {median:.2f}x real time ({', '.join(f'{r:.2f}' for r in rtf)}); "
            f"{floor / median:.1f}x the floor's time"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
