"""`hsvs envelope`: the requirement language and its errors, the met / failed / uncertain
verdicts against intervals computed by hand, the lowest-rate rule, and on a tiny grid of
short feature-level runs: the files, envelope.json's shape, and a rerun that changes only
--require simulating nothing."""

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from hsvs_drake.cli import main
from hsvs_drake.studies.envelope_require import (
    AXIS_METRICS,
    FAILED,
    MET,
    SCALAR_METRICS,
    UNCERTAIN,
    Bound,
    answer,
    column,
    interval_verdict,
    judge_cell,
    largest_latency,
    lowest_rate,
    margin_verdict,
    mean_interval,
    parse_requirement,
)

DIAGRAMS = Path(__file__).resolve().parents[1] / "diagrams"
# Student's t, 97.5th percentile (a two-sided 95% interval), in the closed forms of 1 and 2
# degrees of freedom: the Cauchy quantile tan(π(p − ½)) and (2p − 1) / √(2p(1 − p)).
T975 = {1: math.tan(math.pi * 0.475), 2: 0.95 / math.sqrt(2 * 0.975 * 0.025)}


# --- the requirement language -------------------------------------------------------


def test_a_requirement_parses_into_its_bounds():
    bounds = parse_requirement(" pos_error_mean_mm[2] <= 30 , phase_margin_deg>=45,yaw_error_mean_deg<=1.5")
    assert bounds == [
        Bound("pos_error_mean_mm", 2, "<=", 30.0),
        Bound("phase_margin_deg", None, ">=", 45.0),
        Bound("yaw_error_mean_deg", None, "<=", 1.5),
    ]
    assert [b.text for b in bounds] == [
        "pos_error_mean_mm[2]<=30",
        "phase_margin_deg>=45",
        "yaw_error_mean_deg<=1.5",
    ]
    assert bounds[0].columns == ("pos_error_mean_z_mm",)  # the sweep table's name of that column
    assert bounds[1].columns == ("phase_margin_x_deg", "phase_margin_y_deg", "phase_margin_z_deg")
    assert bounds[1].is_margin and not bounds[0].is_margin
    assert bounds[2].columns == ("yaw_error_mean_deg",)


def test_without_an_index_the_worst_axis_for_the_direction_is_taken():
    assert Bound("phase_margin_deg", None, ">=", 45).worst([50.0, 44.0, 60.0]) == 44.0
    assert Bound("pos_error_mean_mm", None, "<=", 30).worst([10.0, 31.0, 5.0]) == 31.0


def test_every_number_of_metrics_json_can_be_required():
    """The names the parser knows are the numbers a run's metrics.json holds (a short
    feature-level vision run): its per-axis lists, and its single numbers but the seed."""
    from hsvs_drake.config import load_scenario
    from hsvs_drake.sim.simulate import run

    s = load_scenario(DIAGRAMS / "position_hold_vision.yaml")
    s.camera.mode = "features"
    s.simulation.duration_s, s.evaluation.start_s = 0.6, 0.2
    metrics = run(s).metrics
    lists = {k for k, v in metrics.items() if isinstance(v, list) and len(v) == 3}
    numbers = {k for k, v in metrics.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    assert lists == set(AXIS_METRICS)
    assert set(SCALAR_METRICS) <= set(metrics)
    assert numbers - {"seed"} <= set(SCALAR_METRICS)
    assert {"yaw_error_mean_deg", "target_lost_time_s", "frames", "max_tilt_deg"} <= numbers


@pytest.mark.parametrize(
    ("require", "says"),
    [
        ("speed_mps<=3", "unknown metric 'speed_mps'"),
        ("pos_error_mean_mm[2]<30", "operator '<' is not allowed"),
        ("pos_error_mean_mm[2]==30", "operator '==' is not allowed"),
        ("phase_margin_deg=>45", "operator '=>' is not allowed"),
        ("pos_error_mean_mm[3]<=30", "the index must be 0, 1 or 2"),
        ("yaw_error_mean_deg[1]<=3", "is one number, not one per axis"),
        ("phase_margin_deg>=abc", "is not a finite number"),
        ("phase_margin_deg>=nan", "is not a finite number"),
        ("phase_margin_deg", "expected NAME<=VALUE or NAME>=VALUE"),
        (" , ", "--require: empty"),
        # As the user wrote them, not as parsed (40.00000001 is not 40, -0 is not 0).
        ("pos_error_mean_mm<=0,pos_error_mean_mm<=-0", "'pos_error_mean_mm<=0' and 'pos_error_mean_mm<=-0'"),
        (
            "pos_error_mean_mm<=40,pos_error_mean_mm<=40",
            "--require: 'pos_error_mean_mm<=40' and 'pos_error_mean_mm<=40' are the same bound",
        ),
        (
            "phase_margin_deg>=45, pos_error_mean_mm[2]<=30,phase_margin_deg >= 45.0",
            "--require: 'phase_margin_deg>=45' and 'phase_margin_deg >= 45.0' are the same bound",
        ),
    ],
)
def test_a_bad_requirement_is_one_line_before_anything_runs(tmp_path, capsys, require, says):
    out = tmp_path / "env"
    code = main(["envelope", str(DIAGRAMS / "tracking_fast.yaml"), "--require", require, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert says in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()  # before --out is created: nothing ran


@pytest.mark.parametrize(
    ("scenario", "options", "says"),
    [
        ("tracking_fast", ["--latencies", "-0.01"], "--latencies -0.01: link.delay_s"),
        (
            "tracking_fast",
            ["--latencies", "0.01,10.5"],
            "--latencies 10.5: link.delay_s: 10.5 is not allowed",
        ),
        ("position_hold_vision", ["--latencies", "11"], "--latencies 11: vision.transport_delay_s"),
        ("tracking_fast", ["--latencies", ","], "--latencies: empty"),
        ("tracking_fast", ["--rates", ""], "--rates: empty"),
        ("tracking_fast", ["--rates", "30,0"], "--rates 0: camera.rate_hz"),
        ("tracking_fast", ["--smoothing", "kalman"], "--smoothing kalman: vision.smoothing"),
        ("tracking_fast", ["--plate-scale", "0"], "--plate-scale '0': must be a positive number"),
        ("tracking_fast", ["--plate-scale", "40"], "--plate-scale 40: target.led_positions_m"),
        ("tracking_fast", ["--param", "link.delay_s=0.1"], "the envelope sets it with --latencies"),
        ("tracking_fast", ["--seeds", "1"], "needs at least 2 seeds"),
        ("tracking_fast_truth", [], "feedback: truth has no camera and no link"),
        (
            "position_hold_vision",
            ["--blocks", "no_such_blocks.py"],
            "--blocks no_such_blocks.py: no such file",
        ),
    ],
)
def test_a_bad_grid_is_one_line_before_anything_runs(tmp_path, capsys, scenario, options, says):
    out = tmp_path / "env"
    argv = [
        "envelope",
        str(DIAGRAMS / f"{scenario}.yaml"),
        "--require",
        "pos_error_mean_mm<=30",
        "--out",
        str(out),
    ]
    code = main(argv + options)
    err = capsys.readouterr().err
    assert code == 2
    assert says in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()


# --- verdicts against intervals computed by hand --------------------------------------


def test_the_interval_is_students_t_on_the_seeds_mean():
    mean, low, high = mean_interval([1.0, 2.0, 3.0])  # s = 1, n = 3
    assert mean == 2.0
    assert low == pytest.approx(2.0 - T975[2] / math.sqrt(3), rel=1e-12)
    assert high == pytest.approx(2.0 + T975[2] / math.sqrt(3), rel=1e-12)
    _, low, high = mean_interval([10.0, 12.0])  # s = sqrt(2), n = 2
    assert high - 11.0 == pytest.approx(T975[1] * math.sqrt(2) / math.sqrt(2), rel=1e-12)
    assert mean_interval([5.0]) == (5.0, -math.inf, math.inf)  # one seed: no interval


@pytest.mark.parametrize(
    ("op", "value", "low", "high", "verdict"),
    [
        ("<=", 30, 25, 29, MET),
        ("<=", 30, 25, 30, MET),  # holds at the bound itself
        ("<=", 30, 28, 32, UNCERTAIN),
        ("<=", 30, 30, 32, UNCERTAIN),  # holds at its low end
        ("<=", 30, 31, 35, FAILED),
        (">=", 45, 46, 50, MET),
        (">=", 45, 44, 46, UNCERTAIN),
        (">=", 45, 40, 44.9, FAILED),
        (">=", 45, math.nan, math.nan, UNCERTAIN),
    ],
)
def test_a_bound_holds_over_the_whole_interval_or_fails_over_it(op, value, low, high, verdict):
    assert interval_verdict(Bound("pos_error_mean_mm", 2, op, value), low, high) == verdict


def _runs(z: list[float], x: list[float] | None = None, status: str = "ok") -> list[dict]:
    x = x or [1.0] * len(z)
    return [
        {"run_status": status, column("pos_error_mean_mm", 0): a, column("pos_error_mean_mm", 1): 1.0}
        | {column("pos_error_mean_mm", 2): b}
        for a, b in zip(x, z)
    ]


def test_a_cell_meets_fails_or_is_uncertain_by_its_intervals():
    z = [10.0, 11.0, 12.0]  # mean 11, interval 11 ± 4.303 / sqrt(3) = [8.52, 13.48]
    half = T975[2] / math.sqrt(3)
    assert 11 - half > 8.5 and 11 + half < 13.5
    bound = parse_requirement
    assert judge_cell(bound("pos_error_mean_mm[2]<=13.5"), _runs(z), None).status == MET
    assert judge_cell(bound("pos_error_mean_mm[2]<=8.5"), _runs(z), None).status == FAILED
    assert judge_cell(bound("pos_error_mean_mm[2]<=11"), _runs(z), None).status == UNCERTAIN
    # Every axis without an index: x far above the bound fails the cell though z meets it.
    both = _runs(z, x=[40.0, 41.0, 42.0])
    verdict = judge_cell(bound("pos_error_mean_mm<=13.5"), both, None)
    assert verdict.status == FAILED and any("pos_error_mean_x_mm failed" in w for w in verdict.why)
    # One bound failed beats another uncertain; uncertain beats met.
    assert judge_cell(bound("pos_error_mean_mm[2]<=11,pos_error_mean_mm[0]<=30"), both, None).status == FAILED
    assert (
        judge_cell(bound("pos_error_mean_mm[2]<=11,pos_error_mean_mm[1]<=30"), both, None).status == UNCERTAIN
    )


def test_a_seed_that_diverged_fails_the_cell():
    runs = _runs([1.0, 1.0, 1.0])
    runs[1]["run_status"] = "diverged"
    verdict = judge_cell(parse_requirement("pos_error_mean_mm[2]<=100"), runs, None)
    assert verdict.status == FAILED and "1 of 3 seeds ended diverged" in verdict.why[0]


def _margins(pm: tuple[float, float, float]) -> dict:
    return {column("phase_margin_deg", i): v for i, v in enumerate(pm)}


def test_a_margin_near_its_bound_is_uncertain_unless_measured():
    pm45 = parse_requirement("phase_margin_deg>=45")
    runs = _runs([1.0, 1.0])
    assert judge_cell(pm45, runs, _margins((60, 52, 70))).status == MET  # 7 deg clear
    assert judge_cell(pm45, runs, _margins((60, 38, 70))).status == FAILED  # 7 deg short
    near = _margins((60, 47, 70))  # within 5 deg
    assert judge_cell(pm45, runs, near).status == UNCERTAIN
    assert judge_cell(pm45, runs, near, _margins((59, 46, 69))).status == MET
    assert judge_cell(pm45, runs, near, _margins((59, 44, 69))).status == FAILED
    # Not an angle: within 10 % of the bound.
    dm = Bound("delay_margin_s", None, ">=", 0.1)
    assert margin_verdict(dm, 0.109)[0] == UNCERTAIN
    assert margin_verdict(dm, 0.111)[0] == MET
    assert margin_verdict(dm, 0.089)[0] == FAILED


def test_the_lowest_rate_is_met_at_it_and_at_every_higher_rate():
    s = {30.0: FAILED, 60.0: MET, 120.0: UNCERTAIN, 240.0: MET, 350.0: MET}
    assert lowest_rate(s) == 240.0  # not 60: 120 does not meet
    assert lowest_rate({**s, 120.0: MET}) == 60.0
    assert lowest_rate({**s, 350.0: UNCERTAIN}) is None  # the highest does not meet
    assert lowest_rate(dict.fromkeys(s, MET)) == 30.0
    d = {0.002: MET, 0.01: MET, 0.02: FAILED, 0.05: MET}
    assert largest_latency(d) == 0.01
    assert largest_latency({**d, 0.002: UNCERTAIN}) is None


def test_the_answer_and_its_cheapest_cell():
    grid = {
        (30.0, 0.01): FAILED, (120.0, 0.01): MET, (350.0, 0.01): MET,
        (30.0, 0.1): FAILED, (120.0, 0.1): FAILED, (350.0, 0.1): MET,
    }  # fmt: skip
    a = answer(grid)
    assert a["by_latency"] == [
        {"latency_s": 0.01, "lowest_rate_hz": 120.0},
        {"latency_s": 0.1, "lowest_rate_hz": 350.0},
    ]
    assert a["by_rate"] == [
        {"rate_hz": 30.0, "largest_latency_s": None},
        {"rate_hz": 120.0, "largest_latency_s": 0.01},
        {"rate_hz": 350.0, "largest_latency_s": 0.1},
    ]
    assert a["cheapest"] == {"rate_hz": 120.0, "latency_s": 0.01}
    assert answer(dict.fromkeys(grid, FAILED))["cheapest"] is None


# --- a tiny grid of short runs, then a rerun with another requirement ------------------

GRID = [
    str(DIAGRAMS / "position_hold_vision.yaml"),
    *("--rates", "60,350", "--latencies", "0.002", "--smoothing", "none,moving_average", "--seeds", "2"),
    *(
        "--param",
        "camera.mode=features",
        "--param",
        "simulation.duration_s=1.0",
        "--param",
        "evaluation.start_s=0.5",
    ),
    *("--workers", "2"),
]


def _table(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny envelope run twice: a requirement, then another on the same grid."""
    out = tmp_path_factory.mktemp("envelope")
    first = main(
        ["envelope", *GRID, "--require", "pos_error_mean_mm<=1000,phase_margin_deg>=30", "--out", str(out)]
    )
    runs = _table(out / "envelope.csv")
    margins_bytes = (out / "margins.csv").read_bytes()
    second = main(["envelope", *GRID, "--require", "pos_error_mean_mm[1]<=0.001", "--out", str(out)])
    return out, first, second, runs, margins_bytes


def test_the_envelope_writes_a_row_per_cell_and_seed_and_its_answer(tiny):
    out, first, _, runs, _ = tiny
    assert first == 0
    assert len(runs) == 2 * 1 * 2 * 2  # rates × latencies × smoothings × seeds
    assert {(r["rate_hz"], r["smoothing"], r["seed"]) for r in runs} == {
        (r, m, s) for r in ("60", "350") for m in ("none", "moving_average") for s in ("0", "1")
    }
    assert all(r["run_status"] == "ok" and float(r["phase_margin_x_deg"]) > 0 for r in runs)
    assert all(r["target_lost_time_s"] != "" and float(r["frames"]) > 0 for r in runs)
    assert {r["status"] for r in runs} == {MET}  # 1 m and 30 deg: met everywhere
    assert (out / "envelope.png").stat().st_size > 10_000


def test_a_rerun_with_another_requirement_simulates_nothing(tiny, capsys):
    out, _, second, runs, margins_bytes = tiny
    assert second == 0
    again = _table(out / "envelope.csv")
    # The same runs, not redone: a run redone would have another job time in its worker.
    key = ("identity", "job_time_s", "pos_error_mean_z_mm")
    assert sorted(tuple(r[k] for k in key) for r in again) == sorted(tuple(r[k] for k in key) for r in runs)
    assert (out / "margins.csv").read_bytes() == margins_bytes
    assert {r["status"] for r in again} == {FAILED}  # 1 µm on y: failed everywhere


def test_envelope_json_has_an_answer_per_smoothing(tiny):
    out = tiny[0]
    doc = json.loads((out / "envelope.json").read_text())
    assert isinstance(doc, list) and [a["smoothing"] for a in doc] == ["none", "moving_average"]
    for a in doc:
        assert a["requirement"] == ["pos_error_mean_mm[1]<=0.001"]
        assert a["plate_scale"] == 1.0 and a["latency_field"] == "vision.transport_delay_s"
        assert [e["latency_s"] for e in a["by_latency"]] == [0.002]
        assert [e["rate_hz"] for e in a["by_rate"]] == [60.0, 350.0]
        statuses = {(c["rate_hz"], c["latency_s"]): c["status"] for c in a["cells"]}
        assert a["by_latency"][0]["lowest_rate_hz"] == lowest_rate({r: s for (r, _), s in statuses.items()})
        assert a["cheapest"] is None
        values = [c["values"]["pos_error_mean_mm[1]<=0.001"] for c in a["cells"]]
        assert all(v > 0.001 for v in values)


def test_the_first_answer_agrees_with_the_rows_it_came_from(tiny):
    """The first requirement's verdicts, recomputed here from the table's numbers: every
    cell's worst phase margin was ≥ 30 and every error mean's interval below 1000 mm."""
    _, _, _, runs, _ = tiny
    by_cell: dict = {}
    for r in runs:
        by_cell.setdefault((r["rate_hz"], r["smoothing"]), []).append(r)
    for rows in by_cell.values():
        for a in "xyz":
            z = np.array([float(r[f"pos_error_mean_{a}_mm"]) for r in rows])
            high = z.mean() + T975[len(z) - 1] * z.std(ddof=1) / math.sqrt(len(z))
            assert high <= 1000
        assert min(float(rows[0][f"phase_margin_{a}_deg"]) for a in "xyz") >= 30


def test_the_cells_margins_are_those_of_hsvs_margins():
    """The envelope reads the margins on a coarse grid refined at the crossovers; they are
    `margins`' (2000 frequencies) to 0.01° and 0.1 % (a vision loop at 60 Hz)."""
    from hsvs_drake.config import load_scenario
    from hsvs_drake.studies.envelope_margins import cell_margins
    from hsvs_drake.studies.margins import margins

    s = load_scenario(DIAGRAMS / "position_hold_vision.yaml")
    s.camera.mode, s.camera.rate_hz = "features", 60
    for ours, dense in zip(cell_margins(s), margins(s)):
        assert ours.phase_margin_deg == pytest.approx(dense.phase_margin_deg, abs=0.01)
        for k in ("gain_margin_db", "crossover_rad_s", "phase_crossover_rad_s", "delay_margin_s"):
            assert getattr(ours, k) == pytest.approx(getattr(dense, k), rel=1e-3)


@pytest.mark.study
def test_confirm_measures_a_cell_near_a_margin_bound_and_lets_it_decide(tmp_path, capsys):
    """position_hold_vision's model phase margin at 350 Hz is ~63.6 deg: a bound of 62 is
    within 5 deg, so the cell is uncertain; --confirm measures it (the whole nonlinear
    loop) and the measured margin decides, kept in margins.csv and reused by a rerun."""
    argv = [
        "envelope",
        str(DIAGRAMS / "position_hold_vision.yaml"),
        *("--rates", "350", "--latencies", "0.002", "--seeds", "1", "--require", "phase_margin_deg>=62"),
        *(
            "--param",
            "camera.mode=features",
            "--param",
            "simulation.duration_s=1",
            "--param",
            "evaluation.start_s=0.5",
        ),
        *("--out", str(tmp_path)),
    ]
    assert main(argv) == 0
    (row,) = _table(tmp_path / "envelope.csv")
    assert row["status"] == UNCERTAIN and "not measured" in row["status_why"]
    assert main([*argv, "--confirm"]) == 0
    measured = [r for r in _table(tmp_path / "margins.csv") if r["kind"] == "measured"]
    assert len(measured) == 1 and not measured[0]["error"]
    pm = min(float(measured[0][f"phase_margin_{a}_deg"]) for a in "xyz")
    (row,) = _table(tmp_path / "envelope.csv")
    assert row["status"] == (MET if pm >= 62 else FAILED) and row["margins_from"] == "model+measured"
    capsys.readouterr()
    assert main([*argv, "--confirm"]) == 0
    assert "measured: 0" in capsys.readouterr().out


def test_the_report_section_states_the_rate_the_paper_could_have_used(tmp_path):
    """analysis.report's envelope section, on made-up verdicts: the lowest rate of the
    answer, the bound that set it, the cost."""
    from types import SimpleNamespace

    from analysis.envelope_study import REQUIREMENT, EnvelopeStudy
    from analysis.report import _envelope
    from hsvs_drake.studies.envelope import Outcome

    pm, z = REQUIREMENT.split(",")
    cells = [
        {
            "rate_hz": 30.0,
            "latency_s": 0.004,
            "status": UNCERTAIN,
            "why": ["phase_margin_x_deg uncertain: …"],
        },
        {"rate_hz": 60.0, "latency_s": 0.004, "status": FAILED, "why": ["phase_margin_y_deg failed: …"]},
        {"rate_hz": 350.0, "latency_s": 0.004, "status": MET, "why": []},
    ]
    for c, (p, e) in zip(cells, ((46.0, 35.0), (44.0, 30.0), (56.0, 26.0))):
        c["values"] = {pm: p, z: e}
    grid = {(c["rate_hz"], c["latency_s"]): c["status"] for c in cells}
    doc = {"requirement": [pm, z], **answer(grid), "cells": cells}
    study = EnvelopeStudy(Outcome({}, {}, [doc], [], {}), tmp_path / "envelope" / "envelope.png", 61.0)
    text = "\n".join(_envelope(SimpleNamespace(envelope=study, out=tmp_path)))
    assert "](envelope/envelope.png)" in text
    assert "meet the paper's own result is 350 Hz" in text  # not 30: 60 Hz fails between
    assert "The phase margin, not the error, sets the rate" in text
    assert "| 60 | 44.0 | 30.0 | failed (phase_margin_y_deg failed: …) |" in text
    assert "61 s of wall time" in text
