"""The reproduction's report writer (on made-up numbers; the real run is `make reproduce`)."""

from pathlib import Path

from analysis.paper import EXPERIMENTS
from analysis.report import report_text
from analysis.reproduce import Reproduction
from hsvs_drake.studies.margins import AxisMargins


def _reproduction(tmp_path: Path) -> Reproduction:
    m = {
        "pos_error_mean_mm": [1.0, 2.0, 3.0],
        "pos_error_std_mm": [0.1, 0.2, 0.3],
        "yaw_error_mean_deg": 0.01,
        "yaw_error_std_deg": 0.001,
        "est_pos_error_mean_mm": [0.5, 1.0, 1.5],
        "est_pos_error_std_mm": [0.5, 0.8, 1.5],
        "est_yaw_error_mean_deg": 0.005,
        "est_yaw_error_std_deg": 0.004,
    }
    metrics = {name: dict(m) for name, _ in EXPERIMENTS}
    realistic = {name: {**m, "pos_error_mean_mm": [9.0, 17.0, 1.0]} for name, _ in EXPERIMENTS}
    metrics["tracking_fast_30hz"]["pos_error_mean_mm"] = [1.0, 2.0, 4.5]
    prop = {
        "pixel_noise_px": 0.016,
        "delta_p_mm": [0.1, 0.7, 0.7],
        "delta_p_mm_per_px": [5.0, 46.0, 45.0],
        "pixel_noise_for_paper_delta_p_px": [11.0, 3.0, 3.0],
    }
    rows = [{"value": "30", "pos_error_mean_z_mm": 34.0}, {"value": "350", "pos_error_mean_z_mm": 24.0}]
    filters = [
        {
            "value": f,
            "pos_error_mean_x_mm": 1.0,
            "pos_error_mean_y_mm": 2.0,
            "pos_error_mean_z_mm": z,
            "phase_margin_deg": pm,
        }
        for f, z, pm in (("none", 21.5, 61.2), ("moving_average", 24.7, 54.9), ("low_pass", 23.9, 56.0))
    ]
    return Reproduction(
        metrics=metrics,
        propagation=prop,
        margin_rows=[AxisMargins(a, 9.1, 54.9, 2.27, 5.59, 0.422) for a in "xyz"],
        margin_plots=[tmp_path / "margins" / "bode.png", tmp_path / "margins" / "nyquist.png"],
        latency_png=tmp_path / "latency.png",
        rate_rows=rows,
        delay_rows=rows[:1],
        filter_rows=filters,
        crosscheck=(0.426, 0.3, 2.0),
        elapsed_s=90.0,
        out=tmp_path,
        realistic=realistic,
        budgets={
            "position_hold_realistic": (
                _budget_rows(),
                tmp_path / "budget_position_hold_realistic" / "budget.png",
            )
        },
        budget_seeds=3,
    )


def _budget_rows():
    def row(case, signed_x, est_x, contribution_x):
        r = {"case": case, "seeds": 3, "yaw_truth_mean_deg": 0.1}
        for a in "xyz":
            r[f"truth_mean_{a}_mm"] = abs(signed_x) + 1.0 if a == "x" else 1.0
            r[f"truth_rms_{a}_mm"] = r[f"truth_mean_{a}_mm"] * 1.2
            r[f"truth_signed_{a}_mm"] = signed_x if a == "x" else 0.0
            r[f"est_mean_{a}_mm"] = est_x if a == "x" else 1.0
            r[f"est_std_{a}_mm"] = 0.5 * r[f"est_mean_{a}_mm"]
            r[f"contribution_{a}_mm"] = contribution_x if a == "x" else 0.0
        return r

    return [
        row("ideal", 0.0, 1.0, 0.0),
        row("camera_offset", 8.0, 1.1, 8.0),  # a bias the paper's metric does not see
        row("turbulence", 0.2, 6.0, 3.0),  # seen by the paper's metric, no bias
        row("all", 8.1, 4.1, 8.5),
        {
            "case": "rss_of_singles",
            "seeds": 3,
            "truth_rms_x_mm": 8.6,
            "truth_rms_y_mm": 1.2,
            "truth_rms_z_mm": 1.2,
        },
    ]


def test_report_text_has_every_section(tmp_path):
    text = report_text(_reproduction(tmp_path))
    for heading in (
        "## Experiments beside the paper",
        "## Table 2 analogue",
        "## Error propagation",
        "## Stability margins",
        "## Recognition rate and latency",
        "### Smoothing filter",
        "## Differences from the paper",
    ):
        assert heading in text
    assert "1.50×" in text  # 30 Hz / 350 Hz z error, from the numbers given
    assert "τ* = 426 ms" in text and "agree within 25%" in text
    assert "](margins/bode.png)" in text and "](latency.png)" in text


def test_report_lists_the_time_of_each_part(tmp_path):
    r = _reproduction(tmp_path)
    assert "Where the run's time went" not in report_text(r)  # nothing timed, nothing said
    r.parts_s = {"error budgets": 61.4, "paper experiments": 125.0}
    text = report_text(r)
    assert "## Where the run's time went" in text
    assert "| error budgets | 61 |" in text and "| paper experiments | 125 |" in text


def test_report_filter_table_has_error_and_margin_per_filter(tmp_path):
    text = report_text(_reproduction(tmp_path))
    assert "| none | 1.0 | 2.0 | 21.5 | 61.2 |" in text
    assert "| moving_average | 1.0 | 2.0 | 24.7 | 54.9 |" in text
    assert "| low_pass | 1.0 | 2.0 | 23.9 | 56.0 |" in text


def test_report_disagreement_is_said(tmp_path):
    r = _reproduction(tmp_path)
    r.crosscheck = (0.426, 1.3, 2.0)  # already growing below τ*
    assert "DISAGREE" in report_text(r)


def test_report_has_the_realistic_rows_and_the_budget(tmp_path):
    text = report_text(_reproduction(tmp_path))
    assert "|  | realistic, truth − setpoint | 9.0 | 17.0 | 1.0 |" in text
    assert "|  | **paper** (estimate − setpoint) | 30.2 | 63.2 | 19.0 |" in text
    assert "## Error budget" in text and "](budget_position_hold_realistic/budget.png)" in text
    assert "more than 0.5 mm of signed bias: camera_offset (8.0 mm)" in text
    assert "by more than 0.5 mm: turbulence (+5.0 mm)" in text
    assert "| rss_of_singles (RMS) | 8.60 / 1.20 / 1.20 |" in text
    assert "No case gives the paper's pattern" in text and "std/mean 0.50" in text


def test_report_states_the_arm_profiles_and_the_paper_std(tmp_path):
    text = report_text(_reproduction(tmp_path))
    assert (
        "slow tracking** (a = 0.1 m/s², 0.6 m stroke, v_max = 0.5 m/s): each leg is triangular, peak speed 0.245 m/s"
        in text
    )
    assert "would need a 2.5 m stroke" in text
    # paper hold std/mean = mean(0.64/30.2, 1.4/63.2, 0.43/19.0) = 0.0222; ours 0.8 / 1 ... as given
    assert "std/mean is 0.022 in the paper" in text
