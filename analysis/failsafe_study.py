"""Study: the target-lost failsafe over seeds. Fast tracking (the arm moving, feature-level
camera) with every LED hidden for 2 s from mid-leg: how far the vehicle strays in the
world while it brakes, how much its altitude changes, and whether it sees the target
again and servos. One seed is the test (tests/test_robustness.py); the spread over seeds
is what a user should expect. Run from the repository root:

    python -m analysis.failsafe_study [--seeds 1,2,3,4,5] [--mode features|image]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from analysis.latency_study import DIAGRAMS
from analysis.paper import run_script
from hsvs_drake.config import ConfigError, OcclusionConfig, load_scenario
from hsvs_drake.sim.simulate import run
from hsvs_drake.studies.executor import executor

# s: half-way through the first 1.7 s leg, and through the second (coming back)
LOSS_STARTS_S = (3.0 + 0.85, 6.55)
LOSS_S = 2.0


def lost_mid_leg(scenario_file: str, mode: str, seed: int, start_s: float = LOSS_STARTS_S[0]) -> dict:
    """One run: stray (m, in W) and altitude change (m) from the moment the LEDs go dark
    until the target is seen again, reacquisition, status."""
    s = load_scenario(scenario_file)
    s.camera.mode = mode
    s.simulation.seed = seed
    s.simulation.duration_s = start_s + LOSS_S + 4.0
    s.camera.occlusions = [
        OcclusionConfig(led=i, start_s=start_s, end_s=start_s + LOSS_S) for i in (1, 2, 3, 4)
    ]
    r = run(s)
    log = r.log
    lost = log["target_lost"] > 0.5
    k0 = int(np.argmax(lost))
    k1 = k0 + int(np.argmax(~lost[k0:])) if (~lost[k0:]).any() else len(lost)
    k0 = min(k0, int(np.searchsorted(log["time"], start_s)))  # from the moment it goes dark
    p_W = np.column_stack([log[f"p_WB_{a}"] for a in "xyz"])
    return {
        "start_s": start_s,
        "seed": seed,
        "stray_m": float(np.linalg.norm(p_W[k0:k1] - p_W[k0], axis=1).max()),
        "altitude_change_m": float(np.abs(p_W[k0:k1, 2] - p_W[k0, 2]).max()),
        "reacquired": bool(r.metrics["target_reacquired"]),
        "episodes": len(r.metrics["target_lost_episodes_s"]),
        "status": r.metrics["status"],
    }


def _point(args):
    return lost_mid_leg(*args)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--diagrams", type=Path, default=DIAGRAMS, help="folder of scenario files")
    ap.add_argument("--seeds", default="1,2,3,4,5", help="comma-separated seeds")
    ap.add_argument("--mode", default="features", choices=["features", "image"])
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    try:
        seeds = [int(v) for v in args.seeds.split(",")]
    except ValueError:
        raise ConfigError(f"--seeds {args.seeds!r}: expected comma-separated integers") from None
    scenario = str(args.diagrams / "tracking_fast.yaml")
    with executor(args.workers) as pool:
        cases = [(scenario, args.mode, seed, t0) for t0 in LOSS_STARTS_S for seed in seeds]
        rows = list(pool.map(_point, cases))
    print(f"tracking_fast ({args.mode}), all LEDs hidden {LOSS_S:.0f} s from mid-leg (measured from then):")
    for r in rows:
        print(
            f"  t = {r['start_s']:.2f} s, seed {r['seed']}: stray {r['stray_m']:.3f} m, altitude {r['altitude_change_m']:.3f} m,"
            f" reacquired {r['reacquired']} ({r['episodes']} loss episodes), {r['status']}"
        )
    ok = sum(r["stray_m"] < 0.5 and r["altitude_change_m"] < 0.3 and r["reacquired"] for r in rows)
    print(f"  within 0.5 m and 0.3 m and reacquired: {ok} of {len(rows)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_script(main))
