"""What a run produces: the time-aligned log, the metrics (metrics.json), and the result
that carries both. Pure post-processing of the loggers; no simulation here."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hsvs_drake.config import Scenario, TargetLostConfig
from hsvs_drake.control.position import ATTITUDE_SETPOINT
from hsvs_drake.estimation.ekf import P_ as EKF_P_TB
from hsvs_drake.estimation.ekf import V_ as EKF_V_TB
from hsvs_drake.feedback.target_lost import TARGET_LOST
from hsvs_drake.geometry.frames import (
    REL_P_BT,
    REL_Q_TB,
    quat_to_matrix_batch,
    wrap_angle,
    yaw_of_quat,
    yaw_of_rotation,
)
from hsvs_drake.sim.monitor import MONITOR, divergence_reason
from hsvs_drake.world.plant import STATE_P_WB, STATE_Q_WB, STATE_V_WB, STATE_W_WB
from hsvs_drake.world.target import TARGET_STATE

AXES = "xyz"


@dataclass
class SimulationResult:
    """A finished run: its scenario, its metrics (metrics.json) and its log (log.csv)."""

    scenario: Scenario
    metrics: dict
    log: dict[str, np.ndarray]  # column name -> (N,) array; "time" first
    files: list = field(default_factory=list)  # files the run wrote itself (the --video footage)


def logged_data(loggers: dict, context) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(sample times, {logger name: (N, width) samples}) from VectorLogSinks that share
    one publish period, cut to the shortest.

    Parameters
    ----------
    loggers : dict of str to VectorLogSink
        The log sinks by name; must include "plant_state" (its sample times are used).
    context : Context
        The root context the simulation ran in.

    Returns
    -------
    t : (N,) ndarray
        Sample times, s.
    data : dict of str to (N, width) ndarray
        Each logger's samples, one row per time, in its vector's units.
    """
    raw = {name: lg.FindLog(context) for name, lg in loggers.items()}
    n = min(r.num_samples() for r in raw.values())
    t = raw["plant_state"].sample_times()[:n]
    return t, {name: r.data()[:, :n].T for name, r in raw.items()}


def _columns(log: dict, pattern: str, values: np.ndarray, names=AXES) -> None:
    """One column per name, `pattern` with "{}" standing for it."""
    for i, a in enumerate(names):
        log[pattern.format(a)] = values[:, i]


def build_log(t: np.ndarray, data: dict[str, np.ndarray], R_WT: np.ndarray, scenario: Scenario) -> dict:
    """The log.csv columns: relative pose and its setpoint in T, the estimate fed back,
    world positions, tilt, body rates, thrusts; EKF and target-lost columns when present.

    Parameters
    ----------
    t : (N,) ndarray
        Sample times, s.
    data : dict of str to (N, width) ndarray
        Logged samples by logger name (as `logged_data` gives them): "plant_state" (13),
        "target_state" (9), "feedback" (13), "attitude_setpoint" (5), "thrust_T" (3),
        "rotor_thrust_cmd" (4), and optionally "target_lost" (`TARGET_LOST`) and "ekf_estimate" (16).
    R_WT : (3, 3) ndarray
        Orientation of the servo frame T in W.
    scenario : Scenario
        For the setpoint p_BT_m (m) and yaw_deg (deg).

    Returns
    -------
    dict of str to (N,) ndarray
        Columns by name, "time" (s) first; positions in m (p_BT_* in T, p_WB_*, p_WO_* in
        W), the attitude q_WB_[wxyz] (unit quaternion), velocities in m/s, yaw and tilt in deg, body rates in deg/s, thrusts in N.
    """
    plant, target = data["plant_state"], data["target_state"]
    n = len(t)
    R_TW = R_WT.T
    p_WB = plant[:, STATE_P_WB]
    R_WB = quat_to_matrix_batch(plant[:, STATE_Q_WB])
    R_TB = np.einsum("ij,njk->nik", R_TW, R_WB)
    sp = np.asarray(scenario.setpoint.p_BT_m)
    fb = data["feedback"]
    log = {"time": t}
    _columns(log, "p_BT_{}", (target[:, TARGET_STATE.p_WO] - p_WB) @ R_TW.T)
    log["yaw_deg"] = np.degrees(yaw_of_rotation(R_TB))
    _columns(log, "p_BT_sp_{}", np.tile(sp, (n, 1)))
    log["yaw_sp_deg"] = np.full(n, scenario.setpoint.yaw_deg)
    _columns(log, "v_TB_{}", (plant[:, STATE_V_WB] - target[:, TARGET_STATE.v_WO]) @ R_TW.T)
    _columns(log, "p_BT_est_{}", fb[:, REL_P_BT])
    log["yaw_est_deg"] = np.degrees(yaw_of_quat(fb[:, REL_Q_TB]))
    _columns(log, "p_WB_{}", p_WB)
    _columns(log, "q_WB_{}", plant[:, STATE_Q_WB], "wxyz")
    # Where the UAV should be in W: the target's frame plus the setpoint offset.
    _columns(log, "p_WB_sp_{}", target[:, TARGET_STATE.p_WO] - R_WT @ sp)
    _columns(log, "p_WO_{}", target[:, TARGET_STATE.p_WO])
    log["tilt_deg"] = np.degrees(np.arccos(np.clip(R_TB[:, 2, 2], -1.0, 1.0)))
    w_B = np.einsum("nji,nj->ni", R_WB, plant[:, STATE_W_WB])
    _columns(log, "rate_{}_dps", np.degrees(w_B), ("roll", "pitch", "yaw"))
    _columns(log, "thrust_sp_{}_n", data["thrust_T"])
    log["thrust_sp_n"] = data["attitude_setpoint"][:, ATTITUDE_SETPOINT.thrust]
    _columns(log, "rotor{}_cmd_n", data["rotor_thrust_cmd"], ("1", "2", "3", "4"))
    if "target_lost" in data:
        log["target_lost"] = data["target_lost"][:, TARGET_LOST.lost]
    if "ekf_estimate" in data:
        _columns(log, "p_BT_ekf_{}", -data["ekf_estimate"][:, EKF_P_TB])
        _columns(log, "v_TB_ekf_{}", data["ekf_estimate"][:, EKF_V_TB])
        # The vehicle's own velocity from the IMU (T's axes), what the lost-target brake uses.
        _columns(log, "v_WB_ekf_{}", data["ekf_velocity_W"] @ R_WT.T)
    _columns(log, "wind_{}_mps", data["wind"] if "wind" in data else np.zeros((n, 3)))
    return log


def settling_time(
    t: np.ndarray, err_mm: np.ndarray, yaw_err_deg: np.ndarray, tol_mm: float, tol_deg: float
) -> float | None:
    """First time after which every axis stays within tol_mm and yaw within tol_deg.

    Parameters
    ----------
    t : (N,) ndarray
        Sample times, s.
    err_mm : (N, 3) ndarray
        Position error per axis, mm.
    yaw_err_deg : (N,) ndarray
        Yaw error, deg.
    tol_mm : float
        Position tolerance per axis, mm.
    tol_deg : float
        Yaw tolerance, deg.

    Returns
    -------
    float or None
        The settling time, s (t[0] if always within); None if the last sample is outside.
    """
    bad = (np.abs(err_mm) > tol_mm).any(axis=1) | (np.abs(yaw_err_deg) > tol_deg)
    if bad[-1]:
        return None
    idx = np.flatnonzero(bad)
    return float(t[0]) if idx.size == 0 else float(t[idx[-1] + 1])


def run_status(
    log: dict[str, np.ndarray],
    monitor: np.ndarray,
    failure: str | None = None,
    lost_config: TargetLostConfig | None = None,
) -> dict:
    """How the run ended: "diverged" (the monitor's verdict, `sim.monitor`: judged on the
    plant's state at the controller rate, not on the log), "failed" (the simulator
    stopped), "target_lost" (the failsafe escalated, at the time it did; or vision lost
    at the end) or "ok"; with the reason and the time (s) it began (None when ok).

    Parameters
    ----------
    log : dict of str to (N,) ndarray
        The columns of `build_log` (for the target-lost flag and the last time).
    monitor : (6,) ndarray
        The divergence monitor's `MONITOR` vector at the end of the run.
    failure : str, optional
        Why the simulator stopped early, as one line.
    lost_config : TargetLostConfig, optional
        The failsafe's settings, for the reason of an escalation.

    Returns
    -------
    dict
        "status", "status_reason" (one clause; "" when ok) and "status_time_s" (s or None).
    """
    t = log["time"]
    if monitor[MONITOR.tripped]:
        reason = divergence_reason(monitor) + (f"; then {failure}" if failure else "")
        return {
            "status": "diverged",
            "status_reason": reason,
            "status_time_s": float(monitor[MONITOR.time_s]),
        }
    if failure:
        return {"status": "failed", "status_reason": failure, "status_time_s": float(t[-1])}
    if monitor[MONITOR.escalated_s] >= 0:
        return {
            "status": "target_lost",
            "status_reason": escalation_reason(
                monitor, lost_config, float(np.interp(monitor[MONITOR.escalated_s], t, log["p_WB_z"]))
            ),
            "status_time_s": float(monitor[MONITOR.escalated_s]),
        }
    if "target_lost" in log and log["target_lost"][-1] > 0.5:
        lost = log["target_lost"] > 0.5
        k = len(lost) - int(np.argmax(~lost[::-1])) if (~lost).any() else 0
        return {
            "status": "target_lost",
            "status_reason": "vision lost at the end of the run",
            "status_time_s": float(t[k]),
        }
    return {"status": "ok", "status_reason": "", "status_time_s": None}


def escalation_reason(monitor: np.ndarray, lost: TargetLostConfig | None, z_escalated: float) -> str:
    """One clause: since when vision was lost, when the failsafe escalated and what it did
    (the monitor's ticks, at the controller rate).

    The failsafe never climbs (`feedback.vision_ekf_feedback`: at the escalation it aims
    for the lower of the safe height and its height then), so a safe height not below
    `z_escalated` (the vehicle's world z when it escalated, m) is said as holding that
    height. The failsafe
    compares with its own estimate of its height, within a few cm of the true one: a safe
    height that close may be said either way, and both are then nearly true.
    """
    how = ""
    if lost:
        z = float(z_escalated)
        how = (
            f", descending at {lost.descent_rate_mps:g} m/s to {lost.safe_height_m:g} m"
            if lost.safe_height_m < z
            else f" and its height ({z:.2f} m when it escalated; target_lost.safe_height_m "
            f"{lost.safe_height_m:g} m is not below it and the failsafe never climbs)"
        )
    return (
        f"vision lost from t = {monitor[MONITOR.lost_s]:.2f} s; the failsafe escalated at t = "
        f"{monitor[MONITOR.escalated_s]:.2f} s (target_lost.escalate_after_s): level, holding its world "
        f"position{how}"
    )


def finite_or_null(value: object) -> object:
    """`value` with every non-finite float (NaN, ±inf) replaced by None, lists and dicts
    walked: what JSON can hold (metrics.json has no Infinity or NaN)."""
    if isinstance(value, dict):
        return {k: finite_or_null(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_null(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def compute_metrics(
    log: dict[str, np.ndarray],
    scenario: Scenario,
    wall: float,
    monitor: np.ndarray,
    frames: dict[str, int] | None = None,
    failure: str | None = None,
) -> dict:
    """The metrics (metrics.json) from a run's log, over the evaluation window; every
    number finite or None (a diverged run's log can hold NaN or inf).

    Parameters
    ----------
    log : dict of str to (N,) ndarray
        The columns of `build_log`.
    scenario : Scenario
        Evaluation window and tolerances, vehicle thrust limits, rates, name and seed.
    wall : float
        Wall-clock time of the simulation, s.
    monitor : (6,) ndarray
        The divergence monitor's verdict (`sim.monitor.MONITOR`) at the end of the run.
    frames : dict of str to int, optional
        The vision estimator's frame counters (`frames_summary`); None without vision.
    failure : str, optional
        Why the simulator stopped early (the log is then partial; metrics over what exists).

    Returns
    -------
    dict
        Metric name -> value: position errors per axis in mm (lists of 3), yaw errors in
        deg, settling time and durations in s, rates in Hz, fractions, frame counts.
    """
    # A diverged run's log can hold inf or NaN: its metrics are None, without warnings.
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        t = log["time"]
        err_mm = 1000.0 * np.column_stack([log[f"p_BT_{a}"] - log[f"p_BT_sp_{a}"] for a in "xyz"])
        yaw_err_deg = np.degrees(wrap_angle(np.radians(log["yaw_deg"] - log["yaw_sp_deg"])))
        est_err_mm = 1000.0 * np.column_stack([log[f"p_BT_est_{a}"] - log[f"p_BT_{a}"] for a in "xyz"])
        ev = scenario.evaluation
        end = ev.end_s or scenario.simulation.duration_s
        w = (t >= ev.start_s - 1e-9) & (t <= end + 1e-9)
        if not w.any():  # a run that stopped before its window: what exists
            w = np.ones(len(t), dtype=bool)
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
        sim_time = float(t[-1]) if failure else float(scenario.simulation.duration_s)
        return finite_or_null(
            {
                "scenario": scenario.name,
                **run_status(log, monitor, failure, scenario.target_lost),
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
                **_paper_metrics(log, err_mm, w),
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
        )


def _paper_metrics(log: dict[str, np.ndarray], err_mm: np.ndarray, w: np.ndarray) -> dict:
    """The paper's metric (it had no external tracker: its errors are the onboard
    estimate − setpoint), and the signed truth error (a bias shows as itself)."""
    est_mm = 1000.0 * np.column_stack([log[f"p_BT_est_{a}"] - log[f"p_BT_sp_{a}"] for a in AXES])
    est_yaw = np.degrees(wrap_angle(np.radians(log["yaw_est_deg"] - log["yaw_sp_deg"])))
    return {
        "est_pos_error_mean_mm": np.abs(est_mm[w]).mean(axis=0).tolist(),
        "est_pos_error_std_mm": np.abs(est_mm[w]).std(axis=0).tolist(),
        "est_yaw_error_mean_deg": float(np.abs(est_yaw[w]).mean()),
        "est_yaw_error_std_deg": float(np.abs(est_yaw[w]).std()),
        "pos_error_signed_mean_mm": err_mm[w].mean(axis=0).tolist(),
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
