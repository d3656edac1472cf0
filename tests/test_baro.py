"""The barometer and the height / vertical-velocity complementary filter
(hsvs_drake/estimation/world_velocity.py)."""

from __future__ import annotations

import numpy as np
import pytest

from hsvs_drake.config import BaroConfig
from hsvs_drake.estimation.world_velocity import baro_aided_velocity_step, complementary_height_step
from hsvs_drake.sensors.baro import Barometer
from hsvs_drake.world.plant import PLANT_STATE_SIZE, STATE_P_WB


@pytest.mark.parametrize("bias", [-0.1, 0.0, 0.05])
@pytest.mark.parametrize("bandwidth", [0.5, 1.0, 3.0])
def test_a_constant_accelerometer_bias_leaves_no_velocity_error(bias, bandwidth):
    """Climbing at 0.3 m/s with the accelerometer reading `bias` too much: velocity and
    height converge to the truth and the bias is learned (the IMU integral alone would be
    off by bias · t, a second-order filter by 2 bias / ω)."""
    dt, v_true = 0.004, 0.3
    n = int(60.0 / bandwidth / dt)
    h, v, b = 0.0, 0.0, 0.0
    for k in range(n):
        h, v, b = complementary_height_step(h, v, b, bias, v_true * (k + 1) * dt, bandwidth, dt)
    np.testing.assert_allclose(v, v_true, atol=1e-3)
    np.testing.assert_allclose(b, bias, atol=1e-3)
    np.testing.assert_allclose(h, v_true * n * dt, atol=2e-3)


def test_barometer_noise_reaches_the_velocity_attenuated():
    """White height noise of 5 cm at 250 Hz: the velocity estimate's noise stays a few
    mm/s at ω = 1 rad/s (the noise passes only through the loop's low-pass paths;
    about 4.4 mm/s with this draw)."""
    rng = np.random.default_rng(0)
    dt, h, v, b, vs = 0.004, 0.0, 0.0, 0.0, []
    for k in range(int(200.0 / dt)):
        h, v, b = complementary_height_step(h, v, b, 0.0, 0.05 * rng.standard_normal(), 1.0, dt)
        vs.append(v)
    sigma = np.std(vs[len(vs) // 4 :])
    assert 0.001 < sigma < 0.01


def _barometer_heights(seed: int, z: float = 1.84, n: int = 400) -> np.ndarray:
    from pydrake.systems.analysis import Simulator

    baro = Barometer(BaroConfig(rate_hz=50, noise_m=0.05), seed)
    context = baro.CreateDefaultContext()
    x = np.zeros(PLANT_STATE_SIZE)
    x[0], x[STATE_P_WB] = 1.0, [0.3, -0.2, z]
    baro.GetInputPort("plant_state").FixValue(context, x)
    sim = Simulator(baro, context)
    out = []
    for k in range(n):
        sim.AdvanceTo(k / 50 + 1e-4)
        out.append(baro.GetOutputPort("height").Eval(context)[0])
    return np.array(out)


def test_the_barometer_reads_the_height_with_its_noise_and_is_seeded():
    a = _barometer_heights(1)
    # 400 samples: the mean is within 4 standard errors, the sigma within about 15 %.
    assert abs(a.mean() - 1.84) < 4 * 0.05 / np.sqrt(400)
    np.testing.assert_allclose(a.std(), 0.05, rtol=0.15)
    assert len(np.unique(a)) == len(a)  # a new draw per sample
    np.testing.assert_array_equal(a, _barometer_heights(1))
    assert not np.array_equal(a, _barometer_heights(2))


def test_baro_config_refuses_a_bad_rate(tmp_path):
    from hsvs_drake.config import ConfigError, load_scenario

    f = tmp_path / "s.yaml"
    f.write_text("baro: {rate_hz: -5}\n")
    with pytest.raises(ConfigError, match="baro.rate_hz"):
        load_scenario(f)


@pytest.mark.parametrize("bandwidth", [0.5, 1.0, 3.0])
def test_complementary_filter_has_a_triple_pole_at_minus_bandwidth(bandwidth):
    """The step is x' = x + A x dt on the errors (height, velocity, bias) with no input:
    A's characteristic polynomial is (s + ω)³ = s³ + 3ω s² + 3ω² s + ω³."""
    dt = 1e-3
    A = np.column_stack(
        [(np.array(complementary_height_step(*e, 0.0, 0.0, bandwidth, dt)) - e) / dt for e in np.eye(3)]
    )
    w = bandwidth
    np.testing.assert_allclose(np.poly(A), [1.0, 3 * w, 3 * w**2, w**3], rtol=1e-9)


def test_baro_aided_velocity_primes_at_the_barometer_then_integrates():
    """Unprimed, the height starts at the barometer's (no error: the vertical velocity
    moves by the IMU alone); horizontally the acceleration integrates: v + a dt."""
    dt = 0.004
    v, h = baro_aided_velocity_step((0.1, -0.2, 0.3), (0.0, 0.0, 0.0), (1.0, 2.0, -0.5), 12.0, 1.0, dt)
    assert h[0] == pytest.approx(12.0 + 0.3 * dt) and h[1] == 0.0 and h[2] == 1.0
    assert v == pytest.approx((0.1 + 1.0 * dt, -0.2 + 2.0 * dt, 0.3 - 0.5 * dt))
    # Primed: the barometer 1 m above the estimate pulls height, velocity and bias up.
    v2, h2 = baro_aided_velocity_step(v, (h[0] - 1.0, 0.0, 1.0), (0.0, 0.0, 0.0), h[0], 1.0, dt)
    assert h2[0] > h[0] - 1.0 + v[2] * dt and v2[2] > v[2] and h2[1] < 0.0
