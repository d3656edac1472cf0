"""The paper's Table 2 direction over five seeds: fast tracking is less accurate at a 30 Hz
recognition rate than at 350 Hz (the full loop of test_paper_loop.py)."""

import pytest

from hsvs_drake.config import load_scenario
from hsvs_drake.sim.simulate import run

from conftest import DIAGRAMS

pytestmark = pytest.mark.slow


def test_table2_direction_on_five_seeds():
    """Fast tracking: the z error at a 30 Hz recognition rate exceeds the 350 Hz one on
    every seed. Feature-level camera (same pixel noise as the image pipeline) and one
    full cycle of the arm (3 s at rest, out 1.7 s, 1 s dwell, back 1.7 s, 1 s dwell: to
    8.4 s, scored from 3 s; the 20 s flight repeats it) to keep the suite fast; the
    image-mode 20 s figures are in `make reproduce`'s report."""
    z = {}
    for name in ("tracking_fast", "tracking_fast_30hz"):
        z[name] = []
        for seed in range(1, 6):
            s = load_scenario(DIAGRAMS / f"{name}.yaml")
            s.camera.mode = "features"
            s.simulation.duration_s = 8.4
            assert s.evaluation.start_s == s.target.start_s == 3.0  # the cycle is scored whole
            s.simulation.seed = seed
            z[name].append(run(s).metrics["pos_error_mean_mm"][2])
    assert all(a < b for a, b in zip(z["tracking_fast"], z["tracking_fast_30hz"]))
