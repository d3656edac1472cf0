"""The paper's full loop (vision 350 Hz → 120 Hz link → EKF with a 250 Hz IMU): the four
experiments fly and a hidden target is survived (the Table 2 direction over five seeds
is in test_paper_table2.py, its own module so a second test worker can take it)."""

import numpy as np
import pytest

from hsvs_drake.config import load_scenario
from hsvs_drake.sim.simulate import run

from conftest import DIAGRAMS

pytestmark = pytest.mark.slow

PAPER = ["position_hold", "tracking_slow", "tracking_fast", "tracking_fast_30hz"]


@pytest.fixture(scope="module")
def paper_runs():
    return {name: run(load_scenario(DIAGRAMS / f"{name}.yaml")) for name in PAPER}


def test_paper_scenarios_use_the_paper_rates():
    for name in PAPER:
        s = load_scenario(DIAGRAMS / f"{name}.yaml")
        assert s.feedback == "vision_ekf" and s.link.rate_hz == 120 and s.imu.rate_hz == 250
        assert s.camera.rate_hz == (30 if name.endswith("30hz") else 350)
        assert s.camera.mode == "image"


@pytest.mark.parametrize("name", PAPER)
def test_paper_scenario_flies_without_losing_the_target(paper_runs, name):
    m = paper_runs[name].metrics
    assert m["target_lost_episodes_s"] == []
    assert m["frames_rejected"] == 0
    assert m["ekf"]["vision_gated"] == 0 and m["ekf"]["resets"] == 0
    assert max(m["pos_error_max_mm"]) < 200.0
    # The controller's position is the moving average: at 30 Hz its (m/2)-frame lag,
    # 117 ms, is ~40 mm at the arm's 0.33 m/s per axis; at 350 Hz ~3 mm.
    assert max(m["est_error_rms_mm"]) < (60.0 if name.endswith("30hz") else 10.0)


def test_position_hold_error_below_30_mm(paper_runs):
    assert max(paper_runs["position_hold"].metrics["pos_error_mean_mm"]) < 30.0


def test_slow_tracking_is_more_accurate_than_fast(paper_runs):
    slow = np.array(paper_runs["tracking_slow"].metrics["pos_error_mean_mm"])
    fast = np.array(paper_runs["tracking_fast"].metrics["pos_error_mean_mm"])
    assert np.all(slow < fast)


def test_hidden_target_is_survived_and_logged():
    r = run(load_scenario(DIAGRAMS / "target_hidden.yaml"))
    m, log = r.metrics, r.log
    assert len(m["target_lost_episodes_s"]) == 1
    start, end = m["target_lost_episodes_s"][0]
    assert 6.0 < start < 6.0 + 0.1 + 0.05  # the timeout after the LEDs go dark
    assert 6.5 <= end < 6.7  # seen again soon after they come back
    assert m["target_reacquired"]
    assert m["target_lost_max_distance_m"] < 0.5
    assert max(m["pos_error_max_mm"]) < 500.0
    lost = log["target_lost"] > 0.5
    assert lost.any() and not lost[-1]
    assert m["frames_detail"]["no_detection"] >= 0.5 * 350 * 0.9


def test_cli_simulate_vision_ekf_writes_ekf_and_loss_columns(tmp_path):
    from hsvs_drake.cli import main

    text = (DIAGRAMS / "target_hidden.yaml").read_text().replace("duration_s: 10.0", "duration_s: 7.0")
    text = text.replace("mode: image", "mode: features")
    scenario = tmp_path / "hidden_short.yaml"
    scenario.write_text(text)
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "out")]) == 0
    header = (tmp_path / "out" / "log.csv").read_text().splitlines()[0].split(",")
    for col in ("target_lost", "p_BT_ekf_x", "v_TB_ekf_z", "p_BT_est_y"):
        assert col in header
    import json

    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["feedback"] == "vision_ekf" and len(m["target_lost_episodes_s"]) == 1
    assert m["ekf"]["vision_fused"] > 0
