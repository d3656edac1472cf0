"""Real-time factor of the paper's full loop (vision + link + IMU + EKF + cascade).

Runs `diagrams/position_hold.yaml` at 350 Hz with rendered images and with the
feature-level camera, a few times each, and prints the best and median real-time
factor, and beside it the ratio of the loop's time to both floors (`benchmarks/floor.py`:
the event-schedule floor, the same events and C++ plant with no Python work, and the
dispatch floor, Python no-op ticks in the same places), all measured in this one run.
Then, for the feature-level loop, a table of each Python system's µs per call and share
of a simulated second (`hsvs_drake.sim.profile`: each callback timed, not under a
profiler), so the next person sees where the time goes, and what is left for Python at
the target of 2.5x the dispatch floor's time once Drake's own share is paid.

    .venv/bin/python benchmarks/realtime_loop.py [--repeats 3] [--duration 10] [--no-table]
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from hsvs_drake.config import load_scenario
from hsvs_drake.sim.profile import system_times
from hsvs_drake.sim.simulate import simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from floor import floor_factor  # noqa: E402  (a sibling script, not a package)

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--no-table", action="store_true", help="skip the per-system table")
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
        rtf = [args.duration / simulate(s).wall_s for _ in range(args.repeats)]
        median = statistics.median(rtf)
        print(
            f"vision+EKF loop, camera {s.camera.rate_hz} Hz, {mode:8s}: best {max(rtf):.2f}x, "
            f"median {median:.2f}x real time ({', '.join(f'{r:.2f}' for r in rtf)}); "
            f"{floor / median:.1f}x the floor's time, {dispatch / median:.1f}x the dispatch floor's"
        )
    if not args.no_table:
        print_table(args.duration, dispatch)
    return 0


# The Done-when figure of the speed issue: the feature-level loop within this many times
# the dispatch floor's time.
TARGET = 2.5


def print_table(duration: float, dispatch: float) -> None:
    """Each Python system's µs per call and share of a simulated second, feature level,
    and what the target leaves for Python after Drake's own time (`dispatch`: the
    dispatch floor's real-time factor, this run's)."""
    s = load_scenario(ROOT / "diagrams" / "position_hold.yaml")
    s.camera.mode, s.simulation.duration_s = "features", duration
    rows, wall, sim = system_times(s)
    print(f"\nfeature-level loop, each callback timed: {wall / sim * 1e3:.0f} ms per simulated second")
    print(f"{'system':24s} {'calls/sim s':>11s} {'µs/call':>8s} {'share':>6s}")
    # Calls are callbacks: a system with two (the smoothing filter takes a frame in, and
    # computes its output when read) counts both.
    for r in rows:
        print(
            f"{r.name:24s} {r.calls / sim:11.0f} {1e6 * r.seconds / max(r.calls, 1):8.0f} {r.seconds / wall:6.1%}"
        )
    python = sum(r.seconds for r in rows)
    print(f"{'AdvanceTo and C++ (rest)':24s} {'':11s} {'':8s} {(wall - python) / wall:6.1%}")
    per_s = 1e3 / sim  # s of this run -> ms per simulated second
    floor_ms, drake_ms = 1e3 / dispatch, (wall - python) * per_s
    calls = sum(r.calls for r in rows) / sim
    left_ms = TARGET * floor_ms - drake_ms
    print(
        f"Drake's own time: {drake_ms:.0f} ms per simulated second, {drake_ms / floor_ms:.2f}x the dispatch "
        f"floor's {floor_ms:.0f} ms; at {TARGET}x the dispatch floor's time, Python would have {left_ms:.0f} ms "
        f"for {calls:.0f} callbacks: {max(left_ms, 0.0) * 1e3 / calls:.0f} µs each on average, against "
        f"{python * per_s * 1e3 / calls:.0f} µs today"
    )
    print(
        "(the table is one run, timed apart from the loops above: it moves with the machine as they do, "
        "~1.4x between runs here; its per-call timing costs about a microsecond a call)"
    )


if __name__ == "__main__":
    sys.exit(main())
