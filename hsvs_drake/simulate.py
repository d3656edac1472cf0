"""Runs a Scenario's diagram, computes the metrics of DESIGN §6 and writes the outputs.

`run(scenario)` returns a `SimulationResult` (metrics and a time-aligned log);
`write_outputs(result, out_dir)` writes metrics.json, log.csv and the figures.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig

from hsvs_drake.config import Scenario, validate
from hsvs_drake.diagram import BuiltDiagram, build_diagram, set_initial_conditions
from hsvs_drake.frames import quat_to_matrix_batch
from hsvs_drake.plant import STATE_P_WB, STATE_Q_WB, STATE_V_WB, STATE_W_WB
from hsvs_drake.vision.estimator import frames_summary


@dataclass
class SimulationResult:
    scenario: Scenario
    metrics: dict
    log: dict[str, np.ndarray]  # column name -> (N,) array; "time" first


def simulate(scenario: Scenario, built: BuiltDiagram | None = None) -> tuple[BuiltDiagram, Simulator, float]:
    """Advance the diagram to the scenario's duration; return it, the simulator and wall time (s)."""
    built = built or build_diagram(scenario)
    simulator = Simulator(built.diagram)
    m = scenario.simulation
    ApplySimulatorConfig(
        SimulatorConfig(
            integration_scheme=m.integration_scheme,
            max_step_size=m.max_step_s,
            use_error_control=False,
            target_realtime_rate=0.0,
            publish_every_time_step=False,
        ),
        simulator,
    )
    set_initial_conditions(built, scenario, simulator.get_mutable_context())
    start = time.perf_counter()
    simulator.Initialize()
    simulator.AdvanceTo(m.duration_s)
    return built, simulator, time.perf_counter() - start


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def settling_time(
    t: np.ndarray, err_mm: np.ndarray, yaw_err_deg: np.ndarray, tol_mm: float, tol_deg: float
) -> float | None:
    """First time after which every axis stays within tol_mm and yaw within tol_deg."""
    bad = (np.abs(err_mm) > tol_mm).any(axis=1) | (np.abs(yaw_err_deg) > tol_deg)
    if bad[-1]:
        return None
    idx = np.flatnonzero(bad)
    return float(t[0]) if idx.size == 0 else float(t[idx[-1] + 1])


def build_log(built: BuiltDiagram, simulator: Simulator, scenario: Scenario) -> dict[str, np.ndarray]:
    """Time-aligned log columns from the VectorLogSinks (all share one publish period)."""
    ctx = simulator.get_context()
    raw = {name: lg.FindLog(ctx) for name, lg in built.loggers.items()}
    n = min(r.num_samples() for r in raw.values())
    t = raw["plant_state"].sample_times()[:n]
    data = {name: r.data()[:, :n].T for name, r in raw.items()}
    plant, target = data["plant_state"], data["target_state"]

    R_WT = built.R_WT
    R_TW = R_WT.T
    p_WB = plant[:, STATE_P_WB]
    R_WB = quat_to_matrix_batch(plant[:, STATE_Q_WB])
    R_TB = np.einsum("ij,njk->nik", R_TW, R_WB)
    p_BT = (target[:, 0:3] - p_WB) @ R_TW.T
    v_TB = (plant[:, STATE_V_WB] - target[:, 3:6]) @ R_TW.T
    yaw = np.arctan2(R_TB[:, 1, 0], R_TB[:, 0, 0])
    tilt = np.arccos(np.clip(R_TB[:, 2, 2], -1.0, 1.0))
    w_B = np.einsum("nji,nj->ni", R_WB, plant[:, STATE_W_WB])

    sp = np.asarray(scenario.setpoint.p_BT_m)
    yaw_sp = math.radians(scenario.setpoint.yaw_deg)
    # Where the UAV should be in W: the target's frame plus the setpoint offset.
    p_WB_sp = target[:, 0:3] - R_WT @ sp
    fb = data["feedback"]
    fb_yaw = np.arctan2(
        2 * (fb[:, 6] * fb[:, 9] + fb[:, 7] * fb[:, 8]), 1 - 2 * (fb[:, 8] ** 2 + fb[:, 9] ** 2)
    )
    att = data["attitude_setpoint"]
    log = {"time": t}
    for i, ax in enumerate("xyz"):
        log[f"p_BT_{ax}"] = p_BT[:, i]
    log["yaw_deg"] = np.degrees(yaw)
    for i, ax in enumerate("xyz"):
        log[f"p_BT_sp_{ax}"] = np.full(n, sp[i])
    log["yaw_sp_deg"] = np.full(n, math.degrees(yaw_sp))
    for i, ax in enumerate("xyz"):
        log[f"v_TB_{ax}"] = v_TB[:, i]
    for i, ax in enumerate("xyz"):
        log[f"p_BT_est_{ax}"] = fb[:, i]
    log["yaw_est_deg"] = np.degrees(fb_yaw)
    for i, ax in enumerate("xyz"):
        log[f"p_WB_{ax}"] = p_WB[:, i]
    for i, ax in enumerate("xyz"):
        log[f"p_WB_sp_{ax}"] = p_WB_sp[:, i]
    for i, ax in enumerate("xyz"):
        log[f"p_WO_{ax}"] = target[:, i]
    log["tilt_deg"] = np.degrees(tilt)
    for i, ax in enumerate(("roll", "pitch", "yaw")):
        log[f"rate_{ax}_dps"] = np.degrees(w_B[:, i])
    for i, ax in enumerate("xyz"):
        log[f"thrust_sp_{ax}_n"] = data["thrust_T"][:, i]
    log["thrust_sp_n"] = att[:, 4]
    for i in range(4):
        log[f"rotor{i + 1}_cmd_n"] = data["rotor_thrust_cmd"][:, i]
    if "target_lost" in data:
        log["target_lost"] = data["target_lost"][:, 0]
    if "ekf_estimate" in data:
        for i, ax in enumerate("xyz"):
            log[f"p_BT_ekf_{ax}"] = -data["ekf_estimate"][:, i]
        for i, ax in enumerate("xyz"):
            log[f"v_TB_ekf_{ax}"] = data["ekf_estimate"][:, 3 + i]
    return log


def compute_metrics(
    log: dict[str, np.ndarray], scenario: Scenario, wall: float, frames: dict[str, int] | None = None
) -> dict:
    t = log["time"]
    err_mm = 1000.0 * np.column_stack([log[f"p_BT_{a}"] - log[f"p_BT_sp_{a}"] for a in "xyz"])
    yaw_err_deg = np.degrees(_wrap(np.radians(log["yaw_deg"] - log["yaw_sp_deg"])))
    est_err_mm = 1000.0 * np.column_stack([log[f"p_BT_est_{a}"] - log[f"p_BT_{a}"] for a in "xyz"])
    ev = scenario.evaluation
    end = ev.end_s or scenario.simulation.duration_s
    w = (t >= ev.start_s - 1e-9) & (t <= end + 1e-9)
    abs_err = np.abs(err_mm[w])
    abs_yaw = np.abs(yaw_err_deg[w])
    v = scenario.vehicle
    rotors = np.column_stack([log[f"rotor{i}_cmd_n"] for i in range(1, 5)])
    at_limit = (rotors >= v.thrust_max_per_rotor_n - 1e-6) | (rotors <= v.thrust_min_per_rotor_n + 1e-6)
    sat = at_limit.any(axis=1)
    longest = 0
    run_len = 0
    for s in sat:
        run_len = run_len + 1 if s else 0
        longest = max(longest, run_len)
    dt_log = 1.0 / scenario.simulation.log_rate_hz
    sim_time = float(scenario.simulation.duration_s)
    return {
        "scenario": scenario.name,
        "feedback": scenario.feedback,
        "recognition_rate_hz": None if scenario.feedback == "truth" else scenario.camera.rate_hz,
        "feedback_rate_hz": scenario.truth_feedback.rate_hz if scenario.feedback == "truth" else None,
        "evaluation_window_s": [ev.start_s, end],
        "pos_error_mean_mm": abs_err.mean(axis=0).tolist(),
        "pos_error_std_mm": abs_err.std(axis=0).tolist(),
        "pos_error_rms_mm": np.sqrt((err_mm[w] ** 2).mean(axis=0)).tolist(),
        "pos_error_max_mm": abs_err.max(axis=0).tolist(),
        "yaw_error_mean_deg": float(abs_yaw.mean()),
        "yaw_error_std_deg": float(abs_yaw.std()),
        "yaw_error_max_deg": float(abs_yaw.max()),
        "est_error_rms_mm": np.sqrt((est_err_mm[w] ** 2).mean(axis=0)).tolist(),
        "settling_time_s": settling_time(
            t, err_mm, yaw_err_deg, ev.settle_tolerance_mm, ev.settle_tolerance_deg
        ),
        "max_tilt_deg": float(log["tilt_deg"].max()),
        "rotor_saturation_fraction": float(sat[w].mean()),
        "rotor_saturation_longest_s": longest * dt_log,
        **_lost_metrics(log),
        "frames": frames["frames"] if frames else None,
        "frames_rejected": frames["rejected"] if frames else None,
        "frames_detail": frames,
        "sim_time_s": sim_time,
        "wall_time_s": wall,
        "real_time_factor": sim_time / wall if wall > 0 else None,
        "seed": scenario.simulation.seed,
    }


def _lost_metrics(log: dict[str, np.ndarray]) -> dict:
    """When vision was lost: the episodes [start, end] (s), their total, and how far the
    UAV strayed from its setpoint meanwhile."""
    if "target_lost" not in log:
        return {}
    t, lost = log["time"], log["target_lost"] > 0.5
    edges = np.flatnonzero(np.diff(lost.astype(int)))
    episodes, start = [], t[0] if lost[0] else None
    for i in edges:
        if lost[i + 1]:
            start = t[i + 1]
        else:
            episodes.append([float(start), float(t[i + 1])])
            start = None
    if start is not None:
        episodes.append([float(start), None])
    err = np.column_stack([log[f"p_BT_{a}"] - log[f"p_BT_sp_{a}"] for a in "xyz"])
    stray = float(np.linalg.norm(err[lost], axis=1).max()) if lost.any() else 0.0
    return {
        "target_lost_episodes_s": episodes,
        "target_lost_time_s": float(lost.mean() * (t[-1] - t[0])) if len(t) > 1 else 0.0,
        "target_lost_max_distance_m": stray,
        "target_reacquired": bool(not lost[-1]),
    }


def run(scenario: Scenario, out_dir: str | Path | None = None) -> SimulationResult:
    """Simulate the scenario; return its metrics and log (and write them to out_dir).

    The scenario is range-checked first (ConfigError), as a file would be.
    """
    validate(scenario)
    built, simulator, wall = simulate(scenario)
    log = build_log(built, simulator, scenario)
    frames = None
    if built.ekf is not None:
        ekf_ctx = built.ekf.GetMyContextFromRoot(simulator.get_context())
        stats = built.ekf.GetOutputPort("stats").Eval(ekf_ctx)
        ekf_stats = {"vision_fused": int(stats[0]), "vision_gated": int(stats[1]), "resets": int(stats[4])}
    else:
        ekf_stats = None
    if built.estimator is not None:
        ctx = built.estimator.GetMyContextFromRoot(simulator.get_context())
        frames = frames_summary(built.estimator.GetOutputPort("counters").Eval(ctx))
    metrics = compute_metrics(log, scenario, wall, frames)
    if ekf_stats is not None:
        metrics["ekf"] = ekf_stats
    result = SimulationResult(scenario, metrics, log)
    if out_dir is not None:
        write_outputs(result, out_dir)
    return result


def write_outputs(result: SimulationResult, out_dir: str | Path) -> list[Path]:
    """metrics.json, log.csv and the paper-style figures; returns the paths written."""
    from hsvs_drake.plots import plot_relative_errors, plot_trajectory

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "metrics.json", out / "log.csv"]
    paths[0].write_text(json.dumps(result.metrics, indent=2) + "\n")
    names = list(result.log)
    cols = np.column_stack([result.log[k] for k in names])
    with paths[1].open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(names)
        writer.writerows([f"{x:.9g}" for x in row] for row in cols)
    paths.append(plot_trajectory(result, out / "trajectory.png"))
    paths.append(plot_relative_errors(result, out / "relative_error.png"))
    return paths
