"""The paper's Table 2 direction over five seeds: fast tracking is less accurate at a 30 Hz
recognition rate than at 350 Hz (the full loop of test_paper_loop.py)."""

import pytest

from hsvs_drake.config import load_scenario
from hsvs_drake.sim.simulate import run

from conftest import DIAGRAMS

pytestmark = pytest.mark.slow


def test_table2_direction_on_five_seeds():
    """Fast tracking: the z error at a 30 Hz recognition rate exceeds the 350 Hz one on
    every seed. Feature-level camera (same pixel noise as the image pipeline) to keep
    the suite fast; the image-mode figures are in the closing notes."""
    z = {}
    for name in ("tracking_fast", "tracking_fast_30hz"):
        z[name] = []
        for seed in range(1, 6):
            s = load_scenario(DIAGRAMS / f"{name}.yaml")
            s.camera.mode = "features"
            s.simulation.seed = seed
            z[name].append(run(s).metrics["pos_error_mean_mm"][2])
    assert all(a < b for a, b in zip(z["tracking_fast"], z["tracking_fast_30hz"]))
