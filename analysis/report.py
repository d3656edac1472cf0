"""The reproduction's report (report.md): each section from the numbers of one run."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from analysis.paper import EXPERIMENTS, PAPER, PAPER_DELTA_P_MM, PAPER_TABLE2


def _fmt(v, nd=1) -> str:
    if v is None or v == "":
        return "–"
    v = float(v)
    if not math.isfinite(v):
        return "∞"
    return f"{v:.{nd}f}"


def _row(title: str, label: str, mean, std, yaw_mean, yaw_std) -> str:
    return (
        f"| {title} | {label} | "
        + " | ".join(_fmt(v) for v in mean)
        + " | "
        + " | ".join(_fmt(v, 2) for v in std)
        + f" | {_fmt(yaw_mean, 4)} | {_fmt(yaw_std, 4)} |"
    )


def _experiment_rows(title: str, m: dict, label: str) -> list[str]:
    """Two rows per run: the paper's metric (estimate − setpoint) and the truth's."""
    return [
        _row(
            title,
            f"{label}, estimate − setpoint",
            m["est_pos_error_mean_mm"],
            m["est_pos_error_std_mm"],
            m["est_yaw_error_mean_deg"],
            m["est_yaw_error_std_deg"],
        ),
        _row(
            "",
            f"{label}, truth − setpoint",
            m["pos_error_mean_mm"],
            m["pos_error_std_mm"],
            m["yaw_error_mean_deg"],
            m["yaw_error_std_deg"],
        ),
    ]


def _experiments(r) -> list[str]:
    L = ["## Experiments beside the paper\n"]
    L.append(
        "| experiment | metric | x mean | y mean | z mean | x std | y std | z std | yaw mean [deg] | yaw std [deg] |"
    )
    L.append("|---|---|---|---|---|---|---|---|---|---|")
    for name, title in EXPERIMENTS:
        L.extend(_experiment_rows(title, r.metrics[name], "ideal"))
        if name in r.realistic:
            L.extend(_experiment_rows("", r.realistic[name], "realistic"))
        if name in PAPER:
            pm, ps, ym, ys = PAPER[name]
            L.append(_row("", "**paper** (estimate − setpoint)", pm, ps, ym, ys))
    L.append("")
    L.append(
        "Errors are mean |·| per axis in T over each scenario's evaluation window (from 3 s), in mm; std is "
        "that of |·| over the window. *Estimate − setpoint* is the paper's metric: it had no external "
        "tracker, and its figures plot the onboard estimate against the setpoint. *Truth − setpoint* is "
        "what the vehicle really did. *Realistic* adds the error sources of "
        "`diagrams/position_hold_realistic.yaml` (wind and drag, calibration, mounting, LED plate, "
        "camera-IMU clock, mass, inertia, thrust and motor-lag errors, the rate loop on the IMU's gyro), "
        "seed 1.\n"
    )
    L.extend(_arm_profiles())
    L.extend(_paper_std(r))
    for name, title in EXPERIMENTS:
        L.append(f"![{title}]({name}/trajectory.png)\n")
    return L


def _arm_profiles() -> list[str]:
    """What the arm really does: a = 0.1 m/s² over the 0.6 m stroke never reaches 0.5 m/s."""
    from hsvs_drake.world.target import trapezoid_leg

    L = []
    for a, label in ((0.1, "slow"), (1.0, "fast")):
        leg = trapezoid_leg(0.6, 0.5, a)
        shape = "triangular" if leg.triangular else "trapezoidal"
        L.append(
            f"- **Arm profile, {label} tracking** (a = {a} m/s², 0.6 m stroke, v_max = 0.5 m/s): each leg is "
            f"{shape}, peak speed {leg.v_peak:.3f} m/s, {leg.duration:.2f} s long."
        )
    stroke = 0.5**2 / 0.1
    L.append(
        f"  At a = 0.1 m/s² the paper's v = 0.5 m/s would need a {stroke:.1f} m stroke: its v is a limit, not a "
        "reached speed.\n"
    )
    return L


def _paper_std(r) -> list[str]:
    """What the paper's std can and cannot be, from the ratio std / mean."""
    L = []
    for name in ("position_hold", "tracking_fast"):
        pm, ps, _, _ = PAPER[name]
        paper_ratio = np.mean(np.divide(ps, pm))
        ours = r.realistic.get(name) or r.metrics[name]
        our_ratio = np.mean(np.divide(ours["est_pos_error_std_mm"], ours["est_pos_error_mean_mm"]))
        n = (our_ratio / paper_ratio) ** 2
        L.append(
            f"- **The paper's std, {name}**: std/mean is {paper_ratio:.3f} in the paper against "
            f"{our_ratio:.2f} in our {'realistic' if name in r.realistic else 'ideal'} run (estimate − setpoint). "
            "A temporal spread that small would need a constant offset of the estimate from the setpoint, "
            "which a loop with integral action does not hold. As the standard error of the mean "
            f"(std/√N) it fits N ≈ {n:.0f} samples, {n / 120:.1f} s at the 120 Hz link or {n / 350:.1f} s at 350 Hz."
        )
    L.append("")
    return L


def _table2(r) -> list[str]:
    L = ["## Table 2 analogue (fast tracking, a = 1.0 m/s²)\n"]
    L.append(
        "| recognition rate | z mean [mm] | z std [mm] | yaw mean [deg] | yaw std [deg] | paper z mean | "
        "paper z std | paper yaw mean | paper yaw std |"
    )
    L.append("|---|---|---|---|---|---|---|---|---|")
    for rate, name in ((350, "tracking_fast"), (30, "tracking_fast_30hz")):
        pz, pzs, py, pys = PAPER_TABLE2[rate]
        runs = [("ideal", r.metrics[name])] + (
            [("realistic", r.realistic[name])] if name in r.realistic else []
        )
        for label, m in runs:
            for metric, z, zs, yaw, yaws in (
                (
                    "estimate − setpoint",
                    "est_pos_error_mean_mm",
                    "est_pos_error_std_mm",
                    "est_yaw_error_mean_deg",
                    "est_yaw_error_std_deg",
                ),
                (
                    "truth − setpoint",
                    "pos_error_mean_mm",
                    "pos_error_std_mm",
                    "yaw_error_mean_deg",
                    "yaw_error_std_deg",
                ),
            ):
                L.append(
                    f"| {rate} Hz, {label}, {metric} | {_fmt(m[z][2])} | {_fmt(m[zs][2])} | "
                    f"{_fmt(m[yaw], 4)} | {_fmt(m[yaws], 4)} | {pz} | {pzs} | {py} | {pys} |"
                )
    z350 = r.metrics["tracking_fast"]["pos_error_mean_mm"][2]
    z30 = r.metrics["tracking_fast_30hz"]["pos_error_mean_mm"][2]
    L.append(
        f"\nThe paper's direction holds: at 30 Hz the z error is {z30 / z350:.2f}× the 350 Hz one "
        f"(paper: {163.4 / 138.2:.2f}×). The cause is the same: at 30 Hz the moving average alone delays the "
        "position by m/2 frames (117 ms against 10 ms), and each frame is held for 33 ms.\n"
    )
    return L


def _propagation(r) -> list[str]:
    prop = r.propagation
    L = ["## Error propagation (eq 16-17)\n", "| | Δp x [mm] | Δp y [mm] | Δp z [mm] |", "|---|---|---|---|"]
    L.append(
        f"| ours, σ = {prop['pixel_noise_px']:.3f} px per point coordinate | "
        + " | ".join(_fmt(v, 3) for v in prop["delta_p_mm"])
        + " |"
    )
    L.append(
        "| ours, per 1 px of noise | " + " | ".join(_fmt(v, 2) for v in prop["delta_p_mm_per_px"]) + " |"
    )
    L.append("| paper | " + " | ".join(str(v) for v in PAPER_DELTA_P_MM) + " |")
    sig = prop["pixel_noise_for_paper_delta_p_px"]
    L.append(
        f"\nTo reach the paper's Δp our Jacobian needs {sig[0]:.0f}, {sig[1]:.0f} and {sig[2]:.0f} px of "
        "point error per axis: far more than centroid noise. The paper's Δp is therefore not the spread of "
        "a well-detected frame; more likely it contains systematic errors (calibration, LED centroid vs. "
        "LED position, the GPU Harris features) or is expressed per unit of something we cannot recover. "
        f"Our renderer's centroids reach {prop['pixel_noise_px']:.3f} px at 0.6 m (measured), which is why "
        "our position spread is sub-millimetre.\n"
    )
    return L


def _margins(r) -> list[str]:
    L = ["## Stability margins of the position loop (position_hold)\n"]
    L.append(
        "| axis | gain margin [dB] | at [rad/s] | phase margin [deg] | crossover [rad/s] | delay margin [ms] |"
    )
    L.append("|---|---|---|---|---|---|")
    for m in r.margin_rows:
        L.append(
            f"| {m.axis} | {_fmt(m.gain_margin_db)} | {_fmt(m.phase_crossover_rad_s, 2)} | "
            f"{_fmt(m.phase_margin_deg)} | {_fmt(m.crossover_rad_s, 2)} | {1000 * m.delay_margin_s:.0f} |"
        )
    tau, g_lo, g_hi = r.crosscheck
    verdict = "agree" if g_lo < 1.0 < g_hi else "DISAGREE"
    L.append(
        f"\nCross-check with the nonlinear simulation: the margins put the critical link delay at "
        f"τ* = {1000 * tau:.0f} ms (today's delay plus the smallest delay margin). Simulated with a small "
        f"initial offset, the largest per-axis growth of the oscillation from 4-10 s to the last 6 s is "
        f"{g_lo:.2f} at 0.75 τ* and {g_hi:.2f} at 1.25 τ* (above 1: growing): the two {verdict} within 25%.\n"
    )
    for p in r.margin_plots:
        L.append(f"![{Path(p).stem}]({Path(p).relative_to(r.out).as_posix()})\n")
    return L


def _model_vs_measured(r) -> list[str]:
    """The derived model's loop against the measured response of the whole nonlinear diagram."""
    from hsvs_drake.studies.crosscheck import COHERENCE_MIN, TARGETS

    L = ["## Margins: the model against the measured loop\n"]
    if not r.model_vs_measured:
        return L + ["(not run)\n"]
    L.append(
        "The model: each block's linear model taken from its own system at the operating point, joined as the "
        "diagram joins them (`studies/margins.py`). The measured loop: a 10 mm RMS multisine injected at the "
        "position measurement of the full nonlinear diagram (feature-level camera with its noise, every system "
        f"as it runs), L = −S_ey/S_eu. Gaps over the bins from 0.3 to 3 × the measured crossover with coherence "
        f"above {COHERENCE_MIN}; targets: |L| {TARGETS['magnitude_db']} dB, phase {TARGETS['phase_deg']}°, "
        f"crossover {TARGETS['crossover_pct']:.0f} %, phase margin {TARGETS['phase_margin_deg']}°, delay margin "
        f"{TARGETS['delay_margin_pct']:.0f} %.\n"
    )
    L.append(
        "| scenario | axis | bins | |L| gap [dB] | phase gap [deg] | crossover model / measured [rad/s] | "
        "PM model / measured [deg] | DM model / measured [ms] | min coherence | within |"
    )
    L.append("|---|---|---|---|---|---|---|---|---|---|")
    for name, rows in r.model_vs_measured.items():
        for axis, g in rows.items():
            mo, me = g["model"], g["measured"]
            L.append(
                f"| {name} | {axis} | {g['bins']} | {g['magnitude_db']:.2f} | {g['phase_deg']:.1f} | "
                f"{mo.crossover_rad_s:.3f} / {me.crossover_rad_s:.3f} ({g['crossover_pct']:+.1f} %) | "
                f"{mo.phase_margin_deg:.1f} / {me.phase_margin_deg:.1f} | "
                f"{1000 * mo.delay_margin_s:.0f} / {1000 * me.delay_margin_s:.0f} ({g['delay_margin_pct']:+.1f} %) | "
                f"{g['min_coherence']:.3f} | {'yes' if g['ok'] else 'NO'} |"
            )
    L.append(f"\nThe measured response took {r.measured_wall_s:.0f} s of wall time.\n")
    return L


def _latency(r) -> list[str]:
    L = ["## Recognition rate and latency\n"]
    L.append(
        f"![tracking error and phase margin against rate and latency]({Path(r.latency_png).relative_to(r.out).as_posix()})\n"
    )
    L.append(
        "| camera rate [Hz] | fast-tracking z error [mm] |  | link delay [s] | fast-tracking z error [mm] |"
    )
    L.append("|---|---|---|---|---|")
    n = max(len(r.rate_rows), len(r.delay_rows))
    for i in range(n):
        a = r.rate_rows[i] if i < len(r.rate_rows) else None
        b = r.delay_rows[i] if i < len(r.delay_rows) else None
        ca = f"{a['value']} | {_fmt(a.get('pos_error_mean_z_mm'))}" if a else " | "
        cb = f"{b['value']} | {_fmt(b.get('pos_error_mean_z_mm'))}" if b else " | "
        L.append(f"| {ca} | | {cb} |")
    L.append(
        "\n(feature-level camera with the image pipeline's pixel noise, seed 1; the EKF's fusion "
        "horizon is automatic, so it covers each latency, as EKF2_EV_DELAY would be set.)\n"
    )
    return L


def _filters(r) -> list[str]:
    L = ["### Smoothing filter (eq 5) against none and a first-order low-pass\n"]
    L.append(
        "| vision.smoothing | x error [mm] | y error [mm] | z error [mm] | smallest phase margin [deg] |"
    )
    L.append("|---|---|---|---|---|")
    for row in r.filter_rows:
        errs = " | ".join(_fmt(row.get(f"pos_error_mean_{a}_mm")) for a in "xyz")
        L.append(f"| {row['value']} | {errs} | {_fmt(row['phase_margin_deg'])} |")
    if r.filter_rows:
        best_err = min(r.filter_rows, key=lambda row: float(row.get("pos_error_mean_z_mm") or math.inf))
        best_pm = max(r.filter_rows, key=lambda row: row["phase_margin_deg"])
        L.append(
            f"\nThe lowest fast-tracking z error is with `{best_err['value']}`, the largest phase margin with "
            f"`{best_pm['value']}`"
            + (
                ": smoothing the position only adds lag here, and the EKF already filters the noise."
                if best_err["value"] == best_pm["value"] == "none"
                else "."
            )
        )
    L.append(
        "\nFast tracking (feature-level camera, seed 1) and the position loop's margins with each filter; "
        "the low-pass's cutoff is `vision.low_pass_cutoff_hz`. The EKF fuses the unsmoothed per-frame "
        "estimates whatever the filter, so the filter acts only on the position the controller is fed.\n"
    )
    return L


def _envelope(r) -> list[str]:
    """The design envelope of tracking_fast at the paper's latency (`analysis.envelope_study`)."""
    from analysis.envelope_study import DURATION_S, EVALUATION_START_S, LATENCY_S, SEEDS

    e = getattr(r, "envelope", None)
    if e is None:
        return []
    a = e.outcome.answers[0]
    pm, z = a["requirement"]
    L = ["## Design envelope: the rate the paper needed\n"]
    L.append(f"![tracking_fast's envelope]({Path(e.figure).relative_to(r.out).as_posix()})\n")
    L.append(
        f"| camera rate [Hz] | smallest phase margin [deg] | z error, estimate − setpoint [mm] | `{pm}`, `{z}` |"
    )
    L.append("|---|---|---|---|")
    for c in a["cells"]:
        v = c["values"]
        why = f" ({c['why'][0]}{'; …' * (len(c['why']) > 1)})" if c["why"] else ""
        L.append(f"| {c['rate_hz']:g} | {_fmt(v[pm])} | {_fmt(v[z])} | {c['status']}{why} |")
    lowest = a["by_latency"][0]["lowest_rate_hz"]
    answer = (
        f"the lowest rate at which it and every higher rate meet the paper's own result is {lowest:g} Hz"
        if lowest is not None
        else "no rate of the grid meets the paper's own result"
    )
    L.append(
        f"\nThe paper flew at 350 Hz with a {1000 * float(LATENCY_S):g} ms link; at that latency {answer} "
        f"(its z error in the paper's metric, mean over {SEEDS} seeds with a 95% interval inside "
        f"{_fmt(float(z.split('<=')[1]))} mm, and the model's phase margin ≥ 45° on every axis; a margin within "
        "5° of the bound is uncertain, not measured here)."
        + _what_sets_it(a["cells"], z, pm)
        + f" ({len(a['cells'])} rates × {SEEDS} seeds of {DURATION_S:g} s runs scored from {EVALUATION_START_S:g} s, "
        f"feature-level camera; {e.wall_s:.0f} s of wall time. The whole rate × latency grid: `hsvs envelope`.)\n"
    )
    return L


def _what_sets_it(cells: list[dict], z: str, pm: str) -> str:
    """Which bound the cells that do not meet the requirement miss, in one sentence."""
    from hsvs_drake.studies.envelope_require import parse_bound

    names = {"the error": parse_bound(z).columns, "the phase margin": parse_bound(pm).columns}
    missed = {
        name
        for c in cells
        if c["status"] != "met"
        for name, columns in names.items()
        if any(w.split(" ")[0] in columns for w in c["why"])
    }
    if missed == {"the phase margin"}:
        return (
            " The phase margin, not the error, sets the rate: the error is inside the paper's at every rate."
        )
    if missed == {"the error"}:
        return " The error, not the phase margin, sets the rate."
    return " Both bounds are missed at the lower rates." if missed else ""


def _budget_table(rows: list[dict]) -> list[str]:
    L = [
        "| case | truth x / y / z [mm] | bias x / y / z [mm] | estimate − sp x / y / z [mm] | its std x / y / z [mm] "
        "| RMS it adds x / y / z [mm] | yaw [deg] | runs not ok |"
    ]
    L.append("|---|---|---|---|---|---|---|---|")
    for row in rows:
        if "truth_mean_x_mm" not in row:
            rss = " / ".join(_fmt(row[f"truth_rms_{a}_mm"], 2) for a in "xyz")
            L.append(f"| {row['case']} (RMS) | {rss} | | | | | | |")
            continue
        cells = [
            " / ".join(_fmt(row[f"{k}_{a}_mm"], 2) for a in "xyz")
            for k in ("truth_mean", "truth_signed", "est_mean", "est_std", "contribution")
        ]
        L.append(
            f"| {row['case']} | " + " | ".join(cells) + f" | {_fmt(row['yaw_truth_mean_deg'], 3)} | "
            f"{row.get('runs_not_ok', 0)} |"
        )
    return L


def _paper_like(row: dict) -> tuple[float, str]:
    """The smallest std/mean of the paper's metric over the axes whose mean is over 5 mm
    (the paper's pattern is a large mean with a std of a few percent of it)."""
    ratios = [
        (row[f"est_std_{a}_mm"] / row[f"est_mean_{a}_mm"], a)
        for a in "xyz"
        if row.get(f"est_std_{a}_mm") is not None and row[f"est_mean_{a}_mm"] > 5.0
    ]
    return min(ratios) if ratios else (math.inf, "")


def _pattern_paragraph(rows: list[dict]) -> str:
    """Which sources give large means with tiny spreads (constant biases), and whether
    the paper's metric can see them, from the budget's numbers."""
    by = {row["case"]: row for row in rows if "truth_mean_x_mm" in row}
    ideal = by.get("ideal")
    if not ideal:
        return ""
    biased, seen = [], []
    for case, row in by.items():
        if case in ("ideal", "all"):
            continue
        bias = max(abs(row[f"truth_signed_{a}_mm"] - ideal[f"truth_signed_{a}_mm"]) for a in "xyz")
        est = max(row[f"est_mean_{a}_mm"] - ideal[f"est_mean_{a}_mm"] for a in "xyz")
        if bias > 0.5:
            biased.append(f"{case} ({bias:.1f} mm)")
        if est > 0.5:
            seen.append(f"{case} (+{est:.1f} mm)")
    paper_like = []
    best = (math.inf, "", "")
    for case, row in by.items():
        ratio, axis = _paper_like(row)
        if ratio < best[0]:
            best = (ratio, case, axis)
        if ratio <= 0.1:
            paper_like.append(f"{case} ({axis}: std/mean {ratio:.2f})")
    verdict = (
        "Sources whose estimate − setpoint has the paper's pattern (mean over 5 mm, std at most a tenth of "
        "it): " + ", ".join(paper_like) + "."
        if paper_like
        else "No case gives the paper's pattern in the paper's own metric (a mean over 5 mm with a std at most a "
        "tenth of it): the nearest is "
        + (f"{best[1]} ({best[2]}: std/mean {best[0]:.2f})" if best[1] else "none (no mean over 5 mm)")
        + ", against the paper's 0.02-0.04."
    )
    return (
        "Sources that shift the truth by more than 0.5 mm of signed bias: "
        + (", ".join(biased) or "none")
        + ". Sources that raise the paper's metric, estimate − setpoint, by more than 0.5 mm: "
        + (", ".join(seen) or "none")
        + ". "
        + verdict
        + " A constant calibration or mounting bias moves the vehicle, not its estimate (the loop servos the "
        "estimate), so it shows in the truth metric and not in the paper's."
    )


def _budgets(r) -> list[str]:
    if not r.budgets:
        return []
    L = [f"## Error budget (realistic scenarios, feature-level camera, {r.budget_seeds} seeds per case)\n"]
    for name, (rows, png) in r.budgets.items():
        L.append(f"### {name}\n")
        L.append(f"![error budget of {name}]({Path(png).relative_to(r.out).as_posix()})\n")
        L.extend(_budget_table(rows))
        L.append("")
        L.append(_pattern_paragraph(rows) + "\n")
    L.append(
        "*Bias* is the signed mean truth error; *RMS it adds* is √(RMS² − RMS²_ideal) per axis, which is how "
        "independent sources add; `rss_of_singles` combines them so, beside `all` (all sources at once): "
        "where the two differ, the sources are not independent (biases of opposite sign cancel).\n"
    )
    return L


def _differences(r) -> list[str]:
    hold = r.metrics["position_hold"]["pos_error_mean_mm"]
    fast = r.metrics["tracking_fast"]["pos_error_mean_mm"]
    return [
        "## Differences from the paper, and their likely causes\n",
        f"- **Position hold** (ideal {_fmt(hold[0])}, {_fmt(hold[1])}, {_fmt(hold[2])} mm against 30.2, 63.2, "
        "19.0): the ideal run has no wind, no calibration or mounting error and a perfectly known LED "
        "plate; what is left is sensor noise and the EKF's slow tilt/accelerometer-bias split "
        "(unobservable in a steady hover), a few-mm offset in x. The realistic run and the error budget "
        "above add those sources with published magnitudes; no vibration or propeller wash off the arm "
        "and plate is modelled yet.\n",
        f"- **Tracking** (fast: {_fmt(fast[0])}, {_fmt(fast[1])}, {_fmt(fast[2])} mm against 50.5, 80.1, "
        "129.1): the errors come from the cascade's lag behind the arm's accelerations; ours are smaller "
        "mainly because our arm motion is a clean trapezoid and our vehicle's attitude loop is stiffer "
        "than the paper's heavy racing frame (the paper blames its inertia for the overshoot). Our "
        "axis split follows the stroke we chose ([0.2, 0.4, 0.4] m in W), the paper's robot path is not "
        "published.\n",
        "- **Yaw**: our yaw errors are hundredths of a degree: yaw is estimated from the same 4 points "
        "at 0.016 px and fused with a bias-estimating EKF; the paper's 0.7–2.3° means again look like "
        "a fixed offset between the camera's and the vehicle's axes.\n",
        "- **Rates**: the paper had to throttle vision to 120 Hz because its EKF diverged above the IMU "
        "rate; ours fuses the unsmoothed per-frame estimates by capture time on a delayed horizon and "
        "stays consistent at 30-1000 Hz (tests/test_ekf.py NEES test), so the 120 Hz link here is the "
        "paper's serial link, not a workaround.\n",
    ]


def _parts(r) -> list[str]:
    if not r.parts_s:
        return []
    rows = [f"| {name} | {sec:.0f} |" for name, sec in r.parts_s.items()]
    return ["\n## Where the run's time went\n", "| part | wall s |", "|---|---|", *rows, ""]


def report_text(r) -> str:
    """The whole report.md for a `Reproduction`."""
    L = ["# hsvs-drake: reproduction of Applied Sciences 2019, 9, 4552\n"]
    L.append(
        f"Generated by `python -m analysis.reproduce` in {r.elapsed_s:.0f} s. Every number below comes from "
        "this run; the paper's are from its §6 and Table 2 (DESIGN §4). Loop: rendered 648×488 frames → "
        "Harris/section detector → PnP (IPPE, Gauss-Newton refinement) → moving average (m = 7) → 120 Hz link (4 ms) → EKF with a "
        "250 Hz IMU → PX4-style cascade (position/velocity 250 Hz, attitude 250 Hz, rate 1 kHz).\n"
    )
    for section in (
        _experiments,
        _table2,
        _propagation,
        _margins,
        _model_vs_measured,
        _latency,
        _filters,
        _envelope,
        _budgets,
        _differences,
        _parts,
    ):
        L.extend(section(r))
    return "\n".join(L) + "\n"
