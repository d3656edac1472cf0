"""The measured loop response: the break in the diagram, the multisine, the estimator on a
loop of known response, the amplitude bound, and (slow) the whole nonlinear loop
against the model."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from hsvs_drake.config import ConfigError, load_scenario
from hsvs_drake.geometry.frames import GRAVITY, RELATIVE_STATE_SIZE
from hsvs_drake.loop.diagram import build_diagram, systems_by_name
from hsvs_drake.loop.loop_break import LoopBreak
from hsvs_drake.studies.crosscheck import model_against_measured
from hsvs_drake.studies.measured import (
    amplitude_bound_mm,
    break_response,
    design_multisine,
    measured_loop,
    measured_margins,
    measurement_scenario,
    needs_unexcited_run,
)

from conftest import DIAGRAMS


@pytest.fixture(scope="module")
def hold_truth():
    return load_scenario(DIAGRAMS / "position_hold_truth.yaml")


@pytest.fixture(scope="module")
def hold():
    return load_scenario(DIAGRAMS / "position_hold.yaml")


def test_the_break_adds_the_excitation_to_one_entry_and_logs_both_sides(hold_truth):
    excitation = design_multisine(hold_truth, 5.0)
    brk = LoopBreak(excitation.trajectory(100), 2, excitation.dt)
    b = DiagramBuilder()
    state = np.arange(1.0, RELATIVE_STATE_SIZE + 1.0)
    source = b.AddSystem(ConstantVectorSource(state))
    b.AddSystem(brk)
    b.Connect(source.get_output_port(), brk.GetInputPort("relative_state"))
    sim = Simulator(b.Build())
    sim.AdvanceTo(50 * excitation.dt)
    context = sim.get_context()
    e = excitation.values(100)
    out = brk.GetOutputPort("relative_state").Eval(brk.GetMyContextFromRoot(context))
    expected = state.copy()
    expected[2] += e[50]
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-15)
    t, y, u = brk.logged(context)
    np.testing.assert_allclose(t, np.arange(51) * excitation.dt, atol=1e-12)
    np.testing.assert_array_equal(y, np.repeat(state[:3, None], 51, axis=1))  # p_BT as fed
    np.testing.assert_allclose(u[2] - y[2], e[:51], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(u[:2], y[:2])


def test_the_multisine_lies_on_the_fft_grid_of_its_period(hold_truth):
    ex = design_multisine(hold_truth, 10.0)
    n = ex.period_samples
    assert ex.dt == 1.0 / hold_truth.controller.position_rate_hz
    assert 0.45 < ex.omega[0] < 0.55 and 27.0 < ex.omega[-1] <= 30.0
    assert len(ex.harmonics) >= 18 and np.all(np.diff(ex.harmonics) > 0)
    one = ex.values(n)
    spectrum = np.abs(np.fft.rfft(one))
    off = np.ones(len(spectrum), bool)
    off[ex.harmonics] = False
    assert np.max(spectrum[off]) < 1e-12 * np.max(spectrum)  # nothing leaks between bins
    assert math.sqrt(np.mean(one**2)) == pytest.approx(0.010, rel=1e-12)  # 10 mm RMS
    np.testing.assert_allclose(ex.values(3 * n)[2 * n :], one, atol=1e-12)  # periodic
    assert ex.crest_factor() < 2.3
    np.testing.assert_array_equal(design_multisine(hold_truth, 10.0).phases, ex.phases)


def _known_loop(excitation, periods, noise_m, seed=0):
    """u and y of a discrete loop L(z) = K z⁻¹ / (1 − a z⁻¹) closed at the break, with
    white noise added to what returns; the record after 20 periods of settling."""
    K, a = 0.05, 0.995
    n = excitation.period_samples
    total = (20 + periods) * n
    e = excitation.values(total)
    noise = np.random.default_rng(seed).normal(0.0, noise_m, total)
    u, y = np.zeros(total), np.zeros(total)
    x = 0.0  # the loop's state: y = x + noise
    for i in range(total):
        y[i] = x + noise[i]
        u[i] = y[i] + e[i]
        x = a * x - K * u[i]  # y ≈ −L u
    z = np.exp(1j * excitation.omega * excitation.dt)
    L = K / z / (1.0 - a / z)
    return u[20 * n :], y[20 * n :], L


def test_the_estimate_recovers_a_known_loop_and_its_coherence_falls_with_noise(hold_truth):
    ex = design_multisine(hold_truth, 10.0)
    u, y, L = _known_loop(ex, 4, 0.0)
    est, coh_u, coh_y = break_response(u, y, ex, 4)
    np.testing.assert_allclose(est, L, rtol=1e-6)
    assert np.min(coh_u) > 1 - 1e-9 and np.min(coh_y) > 1 - 1e-9
    u, y, _ = _known_loop(ex, 4, 0.005)
    est, coh_u, coh_y = break_response(u, y, ex, 4)
    assert np.max(np.abs(est / L - 1)) < 0.15  # still near: the noise is not correlated with e
    assert np.min(np.minimum(coh_u, coh_y)) < 0.99
    noisier = break_response(*_known_loop(ex, 4, 0.02)[:2], ex, 4)
    assert np.mean(np.minimum(*noisier[1:])) < np.mean(np.minimum(coh_u, coh_y))


def test_the_amplitude_bound_is_the_tilt_range_over_the_gains(hold):
    ex = design_multisine(hold, 10.0)
    crest = ex.crest_factor()
    bound, limit = amplitude_bound_mm(hold, "x", crest)
    k = hold.controller
    # peak a_sp = 2 K_p,pos K_p,vel e_peak must stay within g tan 10°
    closed = 1e3 * GRAVITY * math.tan(math.radians(10.0)) / (2 * k.kp_position[0] * k.kp_velocity[0]) / crest
    assert bound == pytest.approx(closed, rel=1e-12) and "tilt" in limit
    stiffer = measurement_scenario(hold, 1.0)
    stiffer.controller.kp_velocity = [10.0, 5.0, 6.0]
    assert amplitude_bound_mm(stiffer, "x", crest)[0] == pytest.approx(bound / 2, rel=1e-12)
    z_bound, z_limit = amplitude_bound_mm(hold, "z", crest)
    assert "thrust" in z_limit and 10.0 < z_bound < 1000.0


@pytest.mark.parametrize("call", ["loop", "margins"])
def test_an_amplitude_that_would_saturate_is_refused_in_one_line(hold, call):
    with pytest.raises(ConfigError) as err:
        if call == "loop":
            measured_loop(hold, "x", amplitude_mm=500.0)
        else:
            measured_margins(hold, amplitude_mm=500.0, workers=1)
    text = str(err.value)
    assert "\n" not in text and "500 mm RMS" in text and "allowed on x" in text


def test_the_break_sits_between_the_truth_sampler_and_the_cascade(hold_truth):
    ex = design_multisine(hold_truth, 10.0)
    brk = LoopBreak(ex.trajectory(10), 0, ex.dt)
    built = build_diagram(hold_truth, loop_break=brk)
    feeds = {
        (dst.get_name(), int(i)): (src.get_name(), int(j))
        for (dst, i), (src, j) in built.diagram.connection_map().items()
    }
    truth = built.truth.output
    into_break = feeds[("loop_break", int(brk.GetInputPort("relative_state").get_index()))]
    assert into_break == (truth.get_system().get_name(), int(truth.get_index()))
    into_cascade = feeds[("cascade", int(built.cascade.GetInputPort("relative_state").get_index()))]
    assert into_cascade == ("loop_break", int(brk.GetOutputPort("relative_state").get_index()))
    assert "loop_break" not in systems_by_name(build_diagram(hold_truth).diagram)


def test_a_moving_target_or_wind_makes_the_measurement_subtract_an_unexcited_run(hold):
    assert not needs_unexcited_run(hold)
    assert needs_unexcited_run(load_scenario(DIAGRAMS / "tracking_fast.yaml"))
    assert needs_unexcited_run(load_scenario(DIAGRAMS / "position_hold_realistic.yaml"))


@pytest.mark.study
def test_the_measured_truth_loop_agrees_with_the_model(hold_truth):
    gaps = model_against_measured(hold_truth, measured_margins(hold_truth))
    for axis, g in gaps.items():
        assert g["bins"] >= 8, axis
        assert g["ok"], (axis, g)
        assert g["min_coherence"] > 0.99  # truth feedback: only the excitation drives the loop


# Measured 2026-12-17 (session 8): every axis of the four within target (README table).
@pytest.mark.study
@pytest.mark.parametrize(
    "name", ["position_hold", "position_hold_vision", "tracking_fast", "position_hold_realistic"]
)
def test_the_measured_loop_agrees_with_the_model(name):
    """Issue 18's Done-when on every axis: |L| within 0.5 dB and the phase within 3 deg
    from 0.3 to 3 ω_c where the coherence is above 0.9, crossover within 5 %, phase
    margin within 3 deg, delay margin within 10 %."""
    s = load_scenario(DIAGRAMS / f"{name}.yaml")
    gaps = model_against_measured(s, measured_margins(s))
    for axis, g in gaps.items():
        assert g["bins"] >= 8 and g["min_coherence"] > 0.9, (axis, g)
        assert g["ok"], (axis, g)
