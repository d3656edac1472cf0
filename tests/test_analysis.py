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
    }
    metrics = {name: dict(m) for name, _ in EXPERIMENTS}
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
    )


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


def test_report_filter_table_has_error_and_margin_per_filter(tmp_path):
    text = report_text(_reproduction(tmp_path))
    assert "| none | 1.0 | 2.0 | 21.5 | 61.2 |" in text
    assert "| moving_average | 1.0 | 2.0 | 24.7 | 54.9 |" in text
    assert "| low_pass | 1.0 | 2.0 | 23.9 | 56.0 |" in text


def test_report_disagreement_is_said(tmp_path):
    r = _reproduction(tmp_path)
    r.crosscheck = (0.426, 1.3, 2.0)  # already growing below τ*
    assert "DISAGREE" in report_text(r)
