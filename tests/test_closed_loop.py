"""Closed loop on truth feedback: the acceptance figures of the foundation issue."""

import json

import numpy as np
import pytest

from hsvs_drake.cli import main
from hsvs_drake.config import load_scenario
from hsvs_drake.loop.diagram import build_diagram, systems_by_name
from hsvs_drake.sim.simulate import run

from conftest import DIAGRAMS

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def hold():
    return run(load_scenario(DIAGRAMS / "position_hold_truth.yaml"))


@pytest.fixture(scope="module")
def fast():
    return run(load_scenario(DIAGRAMS / "tracking_fast_truth.yaml"))


def test_position_hold_settles_within_3_s(hold):
    m = hold.metrics
    assert m["settling_time_s"] is not None and m["settling_time_s"] <= 3.0
    assert m["evaluation_window_s"][0] == 3.0


def test_position_hold_accuracy(hold):
    m = hold.metrics
    assert max(m["pos_error_mean_mm"]) < 2.0
    assert m["yaw_error_mean_deg"] < 0.1
    assert m["rotor_saturation_fraction"] == 0.0


def test_position_hold_starts_where_the_scenario_says(hold):
    log, s = hold.log, hold.scenario
    p0 = np.array([log[f"p_BT_{a}"][0] for a in "xyz"])
    np.testing.assert_allclose(p0, np.array(s.setpoint.p_BT_m) - s.simulation.initial_offset_m, atol=1e-12)
    assert log["yaw_deg"][0] == pytest.approx(s.simulation.initial_yaw_offset_deg)
    assert np.linalg.norm(s.simulation.initial_offset_m) == pytest.approx(0.3)


def test_fast_tracking_follows_without_long_saturation(fast):
    m = fast.metrics
    # The cascade lags the arm's 1 m/s² accelerations: errors of centimetres, not metres.
    assert 1.0 < max(m["pos_error_mean_mm"]) < 60.0
    assert max(m["pos_error_max_mm"]) < 150.0
    assert m["rotor_saturation_longest_s"] < 0.1
    assert m["max_tilt_deg"] < 30.0
    # The target really moved 0.6 m.
    log = fast.log
    travel = np.ptp(np.column_stack([log[f"p_WO_{a}"] for a in "xyz"]), axis=0)
    assert np.linalg.norm(travel) == pytest.approx(0.6, rel=1e-3)


def test_simulation_is_deterministic():
    s = load_scenario(DIAGRAMS / "tracking_fast_truth.yaml")
    s.simulation.duration_s = 5.0
    a, b = run(s), run(s)
    for key in a.log:
        np.testing.assert_array_equal(a.log[key], b.log[key])


def test_every_system_is_named():
    built = build_diagram(load_scenario(DIAGRAMS / "position_hold_truth.yaml"))
    names = list(systems_by_name(built.diagram))
    assert len(names) == len(set(names))
    assert not any(n.startswith("drake/") or n == "" for n in names)
    for required in (
        "plant",
        "propellers",
        "motor_lag",
        "target",
        "truth_feedback",
        "position_controller",
        "attitude_controller",
        "rate_controller",
    ):
        assert required in names


def test_cli_simulate_writes_outputs(tmp_path):
    scenario = tmp_path / "short.yaml"
    text = (DIAGRAMS / "position_hold_truth.yaml").read_text().replace("duration_s: 15.0", "duration_s: 4.0")
    scenario.write_text(text)
    out = tmp_path / "out"
    assert main(["simulate", str(scenario), "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    for key in (
        "scenario",
        "recognition_rate_hz",
        "pos_error_mean_mm",
        "pos_error_std_mm",
        "pos_error_rms_mm",
        "yaw_error_mean_deg",
        "yaw_error_std_deg",
        "est_error_rms_mm",
        "frames",
        "frames_rejected",
        "sim_time_s",
        "wall_time_s",
        "real_time_factor",
    ):
        assert key in metrics
    assert metrics["sim_time_s"] == 4.0 and metrics["scenario"] == "short"
    header = (out / "log.csv").read_text().splitlines()[0].split(",")
    for col in ("time", "p_BT_x", "p_BT_sp_x", "yaw_deg", "p_WO_z", "rotor1_cmd_n", "thrust_sp_n"):
        assert col in header
    rows = (out / "log.csv").read_text().splitlines()
    assert len(rows) == 1 + 4 * 250 + 1
    for png in ("trajectory.png", "relative_error.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_diagram_svg(tmp_path):
    out = tmp_path / "d.svg"
    assert main(["diagram", str(DIAGRAMS / "position_hold_truth.yaml"), "--out", str(out)]) == 0
    svg = out.read_text()
    assert svg.lstrip().startswith("<?xml") and "<svg" in svg
    for name in ("position_controller", "rate_controller", "truth_feedback", "plant"):
        assert name in svg
