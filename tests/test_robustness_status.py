"""A run status you can trust (issue 19 §3): divergence judged on the simulated state at
the controller rate, not on the log; relative to where the run is going; every number
in metrics.json finite or null; absurd setpoints and offsets refused up front."""

import json
import math

import numpy as np
import pytest
from pydrake.math import RollPitchYaw, RotationMatrix

from hsvs_drake.cli import main
from hsvs_drake.config import load_scenario
from hsvs_drake.sim.monitor import (
    CAUSE_DISTANCE,
    CAUSE_NOT_FINITE,
    CAUSE_TILT,
    DIVERGED_DISTANCE_M,
    MONITOR,
    DivergenceMonitor,
    divergence_step,
    relative_distance_and_tilt,
)
from hsvs_drake.sim.results import compute_metrics, finite_or_null
from hsvs_drake.sim.simulate import run

from conftest import DIAGRAMS


def distance_from_setpoint(log) -> np.ndarray:
    return np.linalg.norm(np.column_stack([log[f"p_BT_{a}"] - log[f"p_BT_sp_{a}"] for a in "xyz"]), axis=1)


def fresh_memory() -> np.ndarray:
    m = np.zeros(MONITOR.size)
    m[MONITOR.closest_m] = math.inf
    return m


# --- the rule, tick by tick ---------------------------------------------------------------


def test_a_run_that_closes_in_from_far_is_not_diverged_and_growth_past_the_closest_is():
    m = fresh_memory()
    for k, d in enumerate([5.0, 4.0, 2.0, 0.5, 0.1, 0.6, 1.05]):
        assert not divergence_step(m, 0.004 * k, d, 3.0, True), d
    assert m[MONITOR.closest_m] == 0.1
    assert divergence_step(m, 0.1, 0.1 + DIVERGED_DISTANCE_M + 1e-6, 3.0, True)
    assert m[MONITOR.cause] == CAUSE_DISTANCE and m[MONITOR.time_s] == 0.1


def test_tilt_and_a_non_finite_state_trip_the_monitor_and_the_first_verdict_is_kept():
    m = fresh_memory()
    assert not divergence_step(m, 0.0, 0.2, 79.9, True)
    assert divergence_step(m, 0.5, 0.2, 80.1, True) and m[MONITOR.cause] == CAUSE_TILT
    assert divergence_step(m, 0.6, math.nan, math.nan, False)  # latched: still the tilt at 0.5 s
    assert m[MONITOR.cause] == CAUSE_TILT and m[MONITOR.time_s] == 0.5
    m = fresh_memory()
    assert divergence_step(m, 1.0, math.nan, math.nan, False) and m[MONITOR.cause] == CAUSE_NOT_FINITE


def test_distance_and_tilt_from_the_plant_state_match_drakes_rotations():
    rng = np.random.default_rng(3)
    yaw_WT = 0.7
    R_WT = RotationMatrix.MakeZRotation(yaw_WT).matrix()
    for _ in range(20):
        rpy = RollPitchYaw(*rng.uniform(-1.2, 1.2, 3))
        q = RotationMatrix(rpy).ToQuaternion().wxyz()
        p_WB, p_WO, sp = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        x = [*q, *p_WB, 0, 0, 0, 0, 0, 0]
        d, tilt = relative_distance_and_tilt(x, list(p_WO), R_WT.T.tolist(), list(sp))
        z_B = RotationMatrix(rpy).matrix()[:, 2]
        assert tilt == pytest.approx(math.degrees(math.acos(z_B[2])), abs=1e-9)
        assert d == pytest.approx(np.linalg.norm(R_WT.T @ (p_WO - p_WB) - sp), abs=1e-12)


def test_the_monitor_system_flags_a_nan_state_at_its_next_tick():
    from pydrake.systems.analysis import Simulator

    monitor = DivergenceMonitor(250, np.eye(3), [0.6, 0.1, 0.1])
    ctx = monitor.CreateDefaultContext()
    x = np.zeros(13)
    x[0] = 1.0  # level, at the origin
    monitor.GetInputPort("target_state").FixValue(ctx, np.zeros(9))
    monitor.GetInputPort("plant_state").FixValue(ctx, x)
    sim = Simulator(monitor, ctx)
    sim.AdvanceTo(0.01)
    verdict = monitor.GetOutputPort("divergence").Eval(ctx)
    assert verdict[MONITOR.tripped] == 0.0
    assert verdict[MONITOR.distance_m] == pytest.approx(math.sqrt(0.38))
    x[4] = math.nan  # p_WB x
    monitor.GetInputPort("plant_state").FixValue(ctx, x)
    sim.AdvanceTo(0.015)
    verdict = monitor.GetOutputPort("divergence").Eval(ctx)
    assert verdict[MONITOR.cause] == CAUSE_NOT_FINITE and verdict[MONITOR.time_s] == pytest.approx(0.012)


# --- the status of whole runs -------------------------------------------------------------


def excursion(log_rate_hz: int):
    """Truth feedback behind a target that dashes 2 m at 3 m/s from t = 3.1 s: the
    position loop (5 m/s limit, K_p 2/s) lags 1.57 m for 0.7 s between two whole seconds,
    then catches up."""
    s = load_scenario(DIAGRAMS / "position_hold_truth.yaml")
    s.simulation.duration_s, s.evaluation.start_s = 6.0, 1.0
    s.simulation.initial_offset_m, s.simulation.initial_yaw_offset_deg = [0.0, 0.0, 0.0], 0.0
    s.simulation.log_rate_hz = log_rate_hz
    t = s.target
    t.motion, t.stroke_m, t.v_max_mps, t.a_max_mps2, t.start_s, t.dwell_s = (
        "arm",
        [0, 2, 0],
        3.0,
        20.0,
        3.1,
        3.0,
    )
    return run(s)


def test_the_status_is_the_simulated_states_at_either_log_rate():
    fine, coarse = excursion(250), excursion(1)
    d_fine, d_coarse = distance_from_setpoint(fine.log), distance_from_setpoint(coarse.log)
    # The 1 Hz log never shows the excursion: a status judged on it would say "ok".
    assert (d_coarse - np.minimum.accumulate(d_coarse) < DIVERGED_DISTANCE_M).all()
    # The 250 Hz log (the controller's rate) does: its first sample past the bound is the verdict.
    past = d_fine - np.minimum.accumulate(d_fine) > DIVERGED_DISTANCE_M
    assert past.any()
    t_first = fine.log["time"][int(np.argmax(past))]
    for m in (fine.metrics, coarse.metrics):
        assert m["status"] == "diverged", m["status_reason"]
        assert m["status_time_s"] == pytest.approx(t_first, abs=1e-9)
        assert "m from the setpoint" in m["status_reason"] and "closest" in m["status_reason"]


@pytest.mark.parametrize("offset", [[1.5, 0.0, 0.0], [0.0, 0.0, -5.0]])
@pytest.mark.parametrize("log_rate_hz", [250, 1])
def test_a_run_that_converges_from_far_is_ok(offset, log_rate_hz):
    s = load_scenario(DIAGRAMS / "position_hold_truth.yaml")
    s.simulation.initial_offset_m, s.simulation.duration_s = offset, 8.0
    s.simulation.log_rate_hz = log_rate_hz
    r = run(s)
    d = distance_from_setpoint(r.log)
    assert d[0] == pytest.approx(np.linalg.norm(offset), abs=1e-6)  # it did start far away
    assert d[-1] < 0.01
    assert r.metrics["status"] == "ok" and r.metrics["status_time_s"] is None


def test_metrics_hold_null_where_the_log_is_not_finite():
    r = run(_short_truth())
    log = dict(r.log)
    log["p_BT_x"] = log["p_BT_x"].copy()
    log["p_BT_x"][-5:] = math.inf
    log["tilt_deg"] = log["tilt_deg"].copy()
    log["tilt_deg"][-1] = math.nan
    m = compute_metrics(log, r.scenario, 1.0, np.zeros(MONITOR.size))
    text = json.dumps(m, allow_nan=False)  # raises on inf or nan
    again = json.loads(text)
    assert again["pos_error_max_mm"][0] is None and again["max_tilt_deg"] is None
    assert again["pos_error_max_mm"][1] == pytest.approx(r.metrics["pos_error_max_mm"][1])
    assert finite_or_null({"a": [1.0, -math.inf, {"b": math.nan}], "c": 2}) == {
        "a": [1.0, None, {"b": None}],
        "c": 2,
    }


def _short_truth():
    s = load_scenario(DIAGRAMS / "position_hold_truth.yaml")
    s.simulation.duration_s, s.evaluation.start_s = 1.0, 0.5
    return s


@pytest.mark.parametrize(
    "text, field",
    [
        ("setpoint: {p_BT_m: [1.0e300, 0, 0]}", "setpoint.p_BT_m[0]"),
        ("simulation: {initial_offset_m: [1.0e200, 0, 0]}", "simulation.initial_offset_m[0]"),
        ("simulation: {initial_offset_m: [0, 0, -100.5]}", "simulation.initial_offset_m[2]"),
    ],
)
def test_absurd_setpoints_and_offsets_are_refused_with_the_bound(tmp_path, capsys, text, field):
    f = tmp_path / "s.yaml"
    f.write_text(f"feedback: truth\n{text}\n")
    assert main(["simulate", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"{field}:" in err and "[-100.0, 100.0]" in err
    assert not (tmp_path / "out" / "metrics.json").exists()


@pytest.mark.parametrize(
    "text, field, bound",
    [
        ("setpoint: {yaw_deg: 1.0e308}", "setpoint.yaw_deg", "[-360.0, 360.0]"),
        (
            "simulation: {initial_yaw_offset_deg: -1.0e308}",
            "simulation.initial_yaw_offset_deg",
            "[-180.0, 180.0]",
        ),
    ],
)
def test_absurd_yaw_setpoints_and_offsets_are_refused_with_the_bound(tmp_path, capsys, text, field, bound):
    """A 1e308° yaw setpoint ran, reported ok with an 84° yaw error, and the plot raised."""
    f = tmp_path / "s.yaml"
    f.write_text(f"feedback: truth\n{text}\n")
    assert main(["simulate", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"{field}:" in err and bound in err


def test_an_evaluation_window_past_the_run_is_refused(tmp_path, capsys):
    """evaluation.end_s 1e308 on a 1 s run was accepted and matplotlib warned twice."""
    f = tmp_path / "s.yaml"
    f.write_text(
        "feedback: truth\nsimulation: {duration_s: 1.0}\nevaluation: {start_s: 0.2, end_s: 1.0e308}\n"
    )
    assert main(["simulate", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "evaluation.end_s:" in err and "simulation.duration_s" in err


def test_an_envelope_whose_model_margins_failed_says_so_and_exits_3(capsys):
    """The envelope kept a cell's failed model margins in margins.csv and envelope.json
    alone, and exited 0 (every margin bound "uncertain", the answer "nothing meets it",
    nothing on stderr): now one line says how many cells and why, exit 3."""
    from types import SimpleNamespace

    from hsvs_drake.commands.envelope import _failures

    ok = {"why": []}
    bad = {"why": ["pos_error_mean_z_mm uncertain", "model margins failed: ValueError: cannot reshape"]}
    assert _failures(SimpleNamespace(answers=[{"cells": [ok, ok]}])) == 0
    assert capsys.readouterr().err == ""
    assert _failures(SimpleNamespace(answers=[{"cells": [ok, bad]}, {"cells": [bad]}])) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "failed in 2 of 3 cells" in err and "ValueError: cannot reshape" in err


def test_a_control_character_in_a_name_is_shown_escaped_in_the_one_line(tmp_path, capsys):
    """An ESC or a NUL in a path or a --param value reached the terminal raw (an ESC
    starts an escape sequence); every control character is shown escaped."""
    from hsvs_drake.cli import main

    missing = tmp_path / "a\x1b[2Jb\x01.yaml"
    assert main(["simulate", str(missing), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "\x1b" not in err and "\x01" not in err, err
    assert "a\\x1b[2Jb\\x01.yaml" in err
