"""The error budget: its cases, its resume by identity, its table and figure."""

import csv

import pytest

from hsvs_drake.cli import main
from hsvs_drake.config import ConfigError, Scenario, load_scenario
from hsvs_drake.studies.budget import BUDGET_FILE, RUNS_FILE, budget, budget_cases, scenario_identity

from conftest import DIAGRAMS

TINY = """feedback: truth
vehicle: {rotor_drag_per_s: [0.4, 0.4]}
wind: {mean_mps: [1.0, 0.0, 0.0]}
uncertainty: {mass_sigma_percent: 5.0, thrust_coefficient_percent: 5.0}
simulation: {duration_s: 2.0, seed: 1}
evaluation: {start_s: 1.0}
"""


def test_cases_are_ideal_each_nonzero_source_and_all():
    s = load_scenario(DIAGRAMS / "position_hold_realistic.yaml")
    cases = budget_cases(s)
    names = list(cases)
    assert names[0] == "ideal" and names[-1] == "all"
    assert {"wind_mean", "turbulence", "camera_rotation", "mass", "led_position"} <= set(names)
    assert "principal_point" in names and "camera_offset" in names
    ideal = cases["ideal"]
    assert ideal.wind.mean_mps == [0.0, 0.0, 0.0] and ideal.uncertainty.mass_sigma_percent == 0.0
    assert ideal.vehicle.rotor_drag_per_s == s.vehicle.rotor_drag_per_s  # drag is the airframe, kept
    only_mass = cases["mass"]
    assert only_mass.uncertainty.mass_sigma_percent == s.uncertainty.mass_sigma_percent
    assert only_mass.uncertainty.camera_rotation_sigma_deg == 0.0 and only_mass.wind.mean_mps == [
        0.0,
        0.0,
        0.0,
    ]


def test_a_scenario_without_sources_has_only_ideal_and_all():
    assert list(budget_cases(Scenario())) == ["ideal", "all"]


def test_identity_changes_with_the_scenario_and_the_seed():
    s = Scenario()
    a = scenario_identity(s, 1)
    assert a == scenario_identity(Scenario(), 1)
    assert a != scenario_identity(s, 2)
    s.simulation.duration_s = 4.0
    assert a != scenario_identity(s, 1)


@pytest.mark.slow
def test_budget_writes_its_table_and_figure_and_resumes_only_what_changed(tmp_path):
    f = tmp_path / "tiny.yaml"
    f.write_text(TINY)
    out = tmp_path / "budget"
    rows, counts = budget(f, range(2), out, workers=2)
    assert counts == {
        "reused": 0,
        "ran": 10,
        "stale": 0,
    }  # (ideal, wind_mean, mass, thrust_coefficient, all) × 2
    cases = [r["case"] for r in rows]
    assert sorted(cases) == sorted(
        ["ideal", "wind_mean", "mass", "thrust_coefficient", "all", "rss_of_singles"]
    )
    table = list(csv.DictReader((out / BUDGET_FILE).open()))
    assert [r["case"] for r in table] == cases and (out / "budget.png").stat().st_size > 10_000
    by = {r["case"]: r for r in rows}
    # The wind pushes the vehicle downwind until the integrators catch up. (A camera
    # offset with truth feedback, where no camera is in the loop, is refused up front.)
    assert by["wind_mean"]["contribution_x_mm"] > 1.0
    bad = tmp_path / "camera_in_truth.yaml"
    bad.write_text(TINY.replace("thrust_coefficient_percent: 5.0", "camera_offset_mm: [5.0, 0.0, 0.0]"))
    with pytest.raises(ConfigError, match="uncertainty.camera_offset_mm has no effect here"):
        budget(bad, range(2), out, workers=2)
    assert by["ideal"]["contribution_x_mm"] == 0.0
    _, again = budget(f, range(2), out, workers=2)
    assert again == {"reused": 10, "ran": 0, "stale": 0}
    f.write_text(TINY.replace("mass_sigma_percent: 5.0", "mass_sigma_percent: 6.0"))
    _, edited = budget(f, range(2), out, workers=2)
    assert edited == {"reused": 6, "ran": 4, "stale": 4}  # mass and all, both seeds
    runs = list(csv.DictReader((out / RUNS_FILE).open()))
    assert len(runs) == 10 and len({(r["case"], r["seed"]) for r in runs}) == 10


def test_cli_budget_bad_seeds_exit_2(capsys):
    assert main(["budget", str(DIAGRAMS / "position_hold_realistic.yaml"), "--seeds", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--seeds 0" in err
