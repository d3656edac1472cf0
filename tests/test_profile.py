"""The per-system time table of benchmarks/realtime_loop.py (hsvs_drake.sim.profile)."""

from hsvs_drake.config import load_scenario
from hsvs_drake.sim.profile import system_times

from conftest import DIAGRAMS


def test_each_python_system_is_charged_its_callbacks_once():
    s = load_scenario(DIAGRAMS / "position_hold_truth.yaml")
    s.simulation.duration_s = 0.5
    rows, wall, sim = system_times(s)
    by_name = {r.name: r for r in rows}
    k = s.controller
    # One periodic update per tick (plus the initialization tick where declared), not the
    # nested helper calls inside it.
    assert abs(by_name["rate_controller"].calls - k.rate_rate_hz * sim) <= 2
    assert abs(by_name["position_controller"].calls - k.position_rate_hz * sim) <= 2
    assert sum(r.seconds for r in rows) < wall and sim == 0.5
