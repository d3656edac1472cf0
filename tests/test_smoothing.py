"""The smoothing filter (eq 5): the Drake system against numpy.convolve, scipy's lfilter
and hand-computed values, and the margins model following the filter choice."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator

from hsvs_drake.config import Scenario, VisionConfig
from hsvs_drake.geometry.frames import wrap_angle
from hsvs_drake.studies.margins import margins
from hsvs_drake.vision.estimator import SAMPLE
from hsvs_drake.vision.filters import low_pass_alpha, low_pass_step
from hsvs_drake.vision.smoothing import MEASUREMENT, SmoothingFilter

from oracles.hand_margins import low_pass_response, smoothing_response

RATE = 350
PERIOD = 1.0 / RATE
DELAY = VisionConfig().processing_delay_s


def samples(n: int, seed: int = 0) -> np.ndarray:
    """n per-frame samples [p_BT (3), yaw] near the hold pose, yaw straddling ±π."""
    rng = np.random.default_rng(seed)
    s = np.column_stack([0.6 + 0.01 * rng.standard_normal((n, 3)), math.pi - 0.02 + 0.04 * rng.random(n)])
    s[:, 3] = wrap_angle(s[:, 3])
    return s


def run_filter(vision: VisionConfig, frames: np.ndarray, accepted=None) -> list[np.ndarray]:
    """Feed the SmoothingFilter one sample per camera tick (as the estimator would, its
    event simultaneous with the filter's) and read the output after each tick."""
    system = SmoothingFilter(vision, RATE)
    sim = Simulator(system)
    ctx = sim.get_mutable_context()
    port = system.GetInputPort("sample")
    sample = np.zeros(SAMPLE.size)
    port.FixValue(ctx, sample)
    sim.Initialize()
    outputs = []
    for k, x in enumerate(frames):
        # The estimator's tick k lands at k T + delay; the filter reads the old sample
        # at that instant, so present the new one just after.
        sim.AdvanceTo(k * PERIOD + DELAY + 1e-7)
        ok = accepted is None or accepted[k]
        sample = sample.copy()
        sample[SAMPLE.valid] = 1.0 if ok else 0.0
        if ok:
            sample[SAMPLE.p_BT], sample[SAMPLE.yaw] = x[0:3], x[3]
            sample[SAMPLE.time] = k * PERIOD
            sample[SAMPLE.seq] += 1
        port.FixValue(ctx, sample)
        outputs.append(system.GetOutputPort("measurement").Eval(ctx).copy())
    return outputs


def circular_mean(yaw: np.ndarray) -> float:
    """The angle of the mean unit phasor, as complex numbers: not the package's formula."""
    return float(np.angle(np.exp(1j * yaw).sum()))


def test_moving_average_system_is_eq5_of_the_accepted_frames():
    """Eq 5 against numpy.convolve (a box of m + 1 = 8 taps; before 8 frames, the mean of
    those there are) and the complex-phasor mean of the yaw."""
    frames = samples(20)
    out = run_filter(VisionConfig(smoothing="moving_average", moving_average_order=7), frames)
    box = np.column_stack([np.convolve(frames[:, i], np.ones(8) / 8, mode="full")[:20] for i in range(3)])
    filled = np.minimum(np.arange(1, 21), 8)[:, None]
    expected = box * 8 / filled  # the first frames: sum over the frames there are / their count
    for k, y in enumerate(out):
        np.testing.assert_allclose(y[MEASUREMENT.p_BT], expected[k], rtol=1e-14)
        expected_yaw = circular_mean(frames[max(0, k - 7) : k + 1, 3])
        assert abs(wrap_angle(y[MEASUREMENT.yaw] - expected_yaw)) < 1e-12
        np.testing.assert_array_equal(y[MEASUREMENT.p_BT_raw], frames[k, 0:3])  # the EKF's sample


def test_rejected_frames_leave_the_window_alone():
    frames = samples(12, seed=1)
    accepted = [True] * 12
    accepted[5] = accepted[6] = False
    out = run_filter(VisionConfig(moving_average_order=3), frames, accepted)
    kept = frames[[k for k in range(12) if accepted[k]]]
    # After frame 11 the window holds accepted frames 8..11 (m + 1 = 4 of them).
    np.testing.assert_allclose(out[11][MEASUREMENT.p_BT], kept[-4:, 0:3].mean(axis=0), atol=1e-15)
    assert out[6][MEASUREMENT.valid] == 0.0
    np.testing.assert_allclose(out[6][MEASUREMENT.p_BT], out[4][MEASUREMENT.p_BT], atol=0)


def test_low_pass_system_is_the_first_order_recursion():
    """y_k = (1 - a) y_(k-1) + a x_k from y_0 = x_0, a = 1 - exp(-2π f_c T), against
    scipy.signal.lfilter (yaw unwrapped first, then wrapped back)."""
    from scipy.signal import lfilter

    frames = samples(15, seed=2)
    out = run_filter(VisionConfig(smoothing="low_pass", low_pass_cutoff_hz=15.0), frames)
    a = 1.0 - math.exp(-2.0 * math.pi * 15.0 * PERIOD)
    cols = frames.copy()
    cols[:, 3] = np.unwrap(cols[:, 3])
    expected = np.column_stack(
        [lfilter([a], [1.0, -(1.0 - a)], cols[:, i], zi=[(1.0 - a) * cols[0, i]])[0] for i in range(4)]
    )
    for k in range(1, 15):
        np.testing.assert_allclose(out[k][MEASUREMENT.p_BT], expected[k, 0:3], rtol=1e-13)
        assert abs(wrap_angle(out[k][MEASUREMENT.yaw] - expected[k, 3])) < 1e-12


def test_none_passes_each_frame_through():
    frames = samples(5, seed=3)
    out = run_filter(VisionConfig(smoothing="none"), frames)
    for k, y in enumerate(out):
        np.testing.assert_array_equal(y[MEASUREMENT.p_BT], frames[k, 0:3])
        assert y[MEASUREMENT.yaw] == frames[k, 3]


def test_yaw_filter_none_keeps_the_raw_yaw():
    frames = samples(10, seed=4)
    out = run_filter(VisionConfig(yaw_filter="none"), frames)
    assert out[9][MEASUREMENT.yaw] == frames[9, 3]


@given(st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi), st.floats(0.0, 1.0))
def test_low_pass_yaw_moves_the_short_way(y, x, alpha):
    out = low_pass_step(np.array([0, 0, 0, y]), np.array([0, 0, 0, x]), alpha, 3)[3]
    assert -math.pi <= out < math.pi
    d = wrap_angle(x - y)
    assert abs(wrap_angle(out - y)) <= abs(d) + 1e-12  # never past the measurement
    assert abs(wrap_angle(out - (y + alpha * d))) < 1e-9


def test_low_pass_response_is_unity_at_dc_and_matches_its_difference_equation():
    T = PERIOD
    assert abs(low_pass_response(np.array([1e-9j]), 15.0, T)[0] - 1.0) < 1e-6
    # The impulse response of y_k = y_{k-1} + a (x_k - y_{k-1}) is a (1 - a)^k; its DTFT
    # at ω is the response.
    a = low_pass_alpha(15.0, T)
    w = 2 * math.pi * 20.0
    k = np.arange(4000)
    dtft = np.sum(a * (1 - a) ** k * np.exp(-1j * w * k * T))
    assert abs(low_pass_response(np.array([1j * w]), 15.0, T)[0] - dtft) < 1e-9


def test_margins_follow_the_filter_choice():
    s = Scenario(feedback="vision_ekf")
    pm = {}
    for f in ("none", "moving_average", "low_pass"):
        s.vision.smoothing = f
        pm[f] = min(m.phase_margin_deg for m in margins(s))
    assert smoothing_response(np.array([1j]), Scenario(vision=VisionConfig(smoothing="none")))[0] == 1
    # Smoothing only adds lag: no filter has the most phase margin.
    assert pm["none"] > pm["moving_average"] and pm["none"] > pm["low_pass"]
    assert pm["none"] - pm["moving_average"] > 0.5


def test_diagram_has_the_vision_estimator_and_smoothing_filter():
    from hsvs_drake.config import load_scenario
    from hsvs_drake.io.dot import diagram_dot
    from hsvs_drake.loop.diagram import build_diagram, systems_by_name

    from conftest import DIAGRAMS

    built = build_diagram(load_scenario(DIAGRAMS / "position_hold.yaml"))
    names = list(systems_by_name(built.diagram))
    assert "vision_estimator" in names and "smoothing_filter" in names
    dot = diagram_dot(built.diagram)
    assert "smoothing_filter|SmoothingFilter" in dot and "vision_estimator|VisionEstimator" in dot
    assert "sample → sample" in dot  # estimator → filter


@pytest.mark.parametrize("value", ["moving_average", "low_pass", "none"])
def test_sweep_takes_the_filter_name(value):
    from hsvs_drake.config.overrides import apply_value

    assert apply_value(Scenario(feedback="vision_ekf"), "vision.smoothing", value).vision.smoothing == value


def test_sweep_refuses_an_unknown_filter():
    from hsvs_drake.config import ConfigError
    from hsvs_drake.config.overrides import apply_value

    with pytest.raises(
        ConfigError, match="vision.smoothing: 'median' is not allowed; must be one of moving_average"
    ):
        apply_value(Scenario(feedback="vision_ekf"), "vision.smoothing", "median")
