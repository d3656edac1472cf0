"""Error sources of a real flight, with known answers: Dryden turbulence statistics,
drag against a constant wind, camera mounting and offset errors, a mass error; the
paper's metric; bad input for the new sections."""

import copy
import math

import numpy as np
import pytest
import scipy.linalg
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from hsvs_drake.config import ConfigError, Scenario, WindConfig, load_scenario
from hsvs_drake.geometry.frames import GRAVITY
from hsvs_drake.sim.simulate import run
from hsvs_drake.world.uncertainty import rotation_from_rpy_deg, true_world
from hsvs_drake.world.wind import WindField, drag_force_W, dryden_continuous

from conftest import DIAGRAMS


@pytest.mark.parametrize("sigma, T", [((1.0, 0.5, 0.3), 1.0), ((0.2, 0.4, 0.6), 3.0)])
def test_dryden_filters_have_the_specified_variance(sigma, T):
    A, B, C = dryden_continuous(sigma, T)
    P = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)
    np.testing.assert_allclose(np.diag(C @ P @ C.T), np.square(sigma), rtol=1e-9)


def _autocorrelation(x: np.ndarray, lags: np.ndarray) -> np.ndarray:
    x = x - x.mean()
    return np.array([np.dot(x[: len(x) - k], x[k:]) / np.dot(x, x) for k in lags])


def _e_folding_lag(rho: np.ndarray, h: float) -> float:
    """First lag (s) where the autocorrelation falls below 1/e, interpolated."""
    k = int(np.argmax(rho < math.exp(-1)))
    return h * (k - 1 + (rho[k - 1] - math.exp(-1)) / (rho[k - 1] - rho[k]))


def _dryden_e_folding(T: float, second_order: bool) -> float:
    """The theoretical 1/e time: u: R = e^{-τ/T}; v, w: R = (1 - τ/2T) e^{-τ/T}."""
    if not second_order:
        return T
    tau = np.linspace(0, 5 * T, 200001)
    rho = (1 - tau / (2 * T)) * np.exp(-tau / T)
    return float(tau[np.argmax(rho < math.exp(-1))])


def test_turbulence_std_and_correlation_time_match_the_specification():
    """400 correlation times of the Drake blocks: std within 15%, 1/e time within 25%."""
    wind = WindConfig(turbulence_sigma_mps=[0.8, 0.5, 0.3], correlation_time_s=0.5, rate_hz=100)
    builder = DiagramBuilder()
    w = builder.AddNamedSystem("wind", WindField(wind))
    log = LogVectorOutput(w.get_output_port(), builder, 1.0 / wind.rate_hz)
    diagram = builder.Build()
    sim = Simulator(diagram)
    w.set_seed(sim.get_mutable_context(), 3)
    sim.AdvanceTo(400 * wind.correlation_time_s)
    data = log.FindLog(sim.get_context()).data()
    h = 1.0 / wind.rate_hz
    lags = np.arange(0, int(5 * wind.correlation_time_s / h))
    for i, sigma in enumerate(wind.turbulence_sigma_mps):
        x = data[i]
        assert abs(x.std() / sigma - 1) < 0.15, (i, x.std())
        measured = _e_folding_lag(_autocorrelation(x, lags), h)
        expected = _dryden_e_folding(wind.correlation_time_s, second_order=i > 0)
        assert abs(measured / expected - 1) < 0.25, (i, measured, expected)


def _truth_hold(duration=15.0) -> Scenario:
    s = load_scenario(DIAGRAMS / "position_hold_truth.yaml")
    s.simulation.duration_s = duration
    return s


def _predicted_tilt_deg(s: Scenario, wind_x: float) -> float:
    """Steady pitch that balances drag in a wind along W_x (hovering, fixed point)."""
    theta = 0.0
    m = s.vehicle.mass_kg
    for _ in range(50):
        R = np.array(
            [[math.cos(theta), 0, math.sin(theta)], [0, 1, 0], [-math.sin(theta), 0, math.cos(theta)]]
        )
        F = drag_force_W(R, np.array([-wind_x, 0.0, 0.0]), m, s.vehicle, s.wind.air_density_kgm3)
        theta = math.atan2(F[0], m * GRAVITY - F[2])
    return math.degrees(theta)


@pytest.mark.slow
def test_constant_wind_gives_the_predicted_tilt_and_the_integrators_remove_the_error():
    s = _truth_hold()
    s.vehicle.rotor_drag_per_s = [0.4, 0.4]
    s.vehicle.body_drag_area_m2 = 0.01
    s.wind.mean_mps = [3.0, 0.0, 0.0]
    log = run(s).log
    last = log["time"] > s.simulation.duration_s - 1.0
    predicted = _predicted_tilt_deg(s, 3.0)
    assert predicted > 5.0  # a real tilt, not a rounding
    assert abs(log["tilt_deg"][last].mean() / predicted - 1) < 0.05
    for a in "xyz":
        err_mm = 1000 * np.abs(log[f"p_BT_{a}"][last] - log[f"p_BT_sp_{a}"][last])
        assert err_mm.max() < 5.0, a
    np.testing.assert_allclose(log["wind_x_mps"][last], 3.0)


@pytest.mark.slow
def test_a_mass_error_is_removed_by_the_velocity_integrator():
    s = _truth_hold()
    s.uncertainty.mass_percent = 10.0
    log = run(s).log
    t = log["time"]
    z_err = 1000 * (log["p_BT_z"] - log["p_BT_sp_z"])
    early = np.abs(z_err[(t > 0.5) & (t < 3.0)]).max()
    late = np.abs(z_err[t > s.simulation.duration_s - 2.0]).max()
    assert early > 5.0  # the 10% heavier vehicle sags at first
    assert late < 1.0


def _vision_ekf_hold(duration=10.0) -> Scenario:
    s = load_scenario(DIAGRAMS / "position_hold.yaml")
    s.camera.mode = "features"
    s.simulation.duration_s = duration
    s.evaluation.start_s = duration - 3.0
    return s


@pytest.fixture(scope="module")
def ideal_vision_hold():
    """The same hold without the source: the loop's own few-mm hover offset (the EKF's
    tilt / accelerometer-bias split) is subtracted from each source's effect."""
    return run(_vision_ekf_hold())


@pytest.mark.slow
def test_camera_offset_gives_the_geometric_truth_error_while_the_estimate_servos(ideal_vision_hold):
    """The estimator assumes the nominal p_BC: p_BT_est = p_BT - δ, and the loop servos the
    estimate, so the truth error moves by +δ (in T ≈ B at yaw 0) and the estimate's not."""
    s = _vision_ekf_hold()
    delta_mm = np.array([10.0, -8.0, 6.0])
    s.uncertainty.camera_offset_mm = delta_mm.tolist()
    m = run(s).metrics
    base = ideal_vision_hold.metrics
    shift = np.subtract(m["pos_error_signed_mean_mm"], base["pos_error_signed_mean_mm"])
    np.testing.assert_allclose(shift, delta_mm, atol=0.5)
    np.testing.assert_allclose(m["est_pos_error_mean_mm"], base["est_pos_error_mean_mm"], atol=0.5)


@pytest.mark.slow
def test_camera_yaw_mounting_error_gives_the_geometric_yaw_and_position_error(ideal_vision_hold):
    """A camera yawed by ε about B_z: the estimated yaw is off by ε (the loop yaws the
    vehicle by -ε) and the position estimate by R_TB (R_ε - I) p_BC."""
    s = _vision_ekf_hold()
    eps_deg = 2.0
    s.uncertainty.camera_rotation_deg = [0.0, 0.0, eps_deg]
    r = run(s)
    last = r.log["time"] > s.evaluation.start_s
    yaw_true = r.log["yaw_deg"][last].mean()
    assert abs(yaw_true - (-eps_deg)) < 0.1
    assert r.metrics["est_yaw_error_mean_deg"] < 0.1
    R_eps = rotation_from_rpy_deg([0, 0, eps_deg])
    R_TB = rotation_from_rpy_deg([0, 0, -eps_deg])
    predicted_mm = -1000 * R_TB @ (R_eps - np.eye(3)) @ np.array(s.camera.p_BC_m)
    shift = np.subtract(
        r.metrics["pos_error_signed_mean_mm"], ideal_vision_hold.metrics["pos_error_signed_mean_mm"]
    )
    np.testing.assert_allclose(shift, predicted_mm, atol=0.5)


def test_true_world_is_the_model_when_every_uncertainty_is_zero():
    s = Scenario()
    w = true_world(s, seed=4)
    assert w.vehicle == s.vehicle and w.thrust_ratio == 1.0 and w.camera == s.camera
    np.testing.assert_array_equal(w.R_BS_imu, np.eye(3))


def test_dispersions_are_drawn_per_seed_and_independent_of_other_sources():
    s = Scenario()
    s.uncertainty.mass_sigma_percent = 5.0
    a, b = true_world(s, 1), true_world(s, 2)
    assert a.vehicle.mass_kg != b.vehicle.mass_kg
    s2 = copy.deepcopy(s)
    s2.uncertainty.led_position_sigma_mm = 2.0  # another source on: the mass draw stays
    assert true_world(s2, 1).vehicle.mass_kg == a.vehicle.mass_kg


@pytest.mark.parametrize(
    "text, expected",
    [
        ("uncertainty:\n  mass_sigma_percent: -1.0\n", "uncertainty.mass_sigma_percent: -1.0 is not allowed"),
        ("uncertainty:\n  camera_rotation_deg: [0, 11, 0]\n", "uncertainty.camera_rotation_deg[1]: 11"),
        ("uncertainty:\n  focal_length_percent: 25\n", "uncertainty.focal_length_percent: 25"),
        ("wind:\n  mean_mps: [15, 15, 0]\n", "wind.mean_mps: 21.2 m/s is not allowed"),
        ("wind:\n  mean_mps: [30, 0, 0]\n", "wind.mean_mps[0]: 30"),
        ("wind:\n  mean_mps: [3, 0, 0]\n", "wind acts on the vehicle only through drag"),
        ("wind:\n  turbulence_sigma_mps: [-0.1, 0, 0]\n", "wind.turbulence_sigma_mps[0]: -0.1"),
    ],
)
def test_bad_realism_input_names_the_field(tmp_path, text, expected):
    f = tmp_path / "s.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_scenario(f)
    assert expected in str(err.value) and "\n" not in str(err.value)


def test_the_paper_metric_is_estimate_minus_setpoint():
    s = _truth_hold(duration=4.0)
    s.evaluation.start_s = 2.0
    m = run(s).metrics
    # Truth feedback: the fed-back estimate is the (held) truth.
    np.testing.assert_allclose(m["est_pos_error_mean_mm"], m["pos_error_mean_mm"], atol=0.05)
    assert all(abs(v) <= e + 1e-12 for v, e in zip(m["pos_error_signed_mean_mm"], m["pos_error_mean_mm"]))


def test_truth_hold_golden_metrics():
    """The truth-feedback hold as it was before the realism sections existed."""
    m = run(load_scenario(DIAGRAMS / "position_hold_truth.yaml")).metrics
    np.testing.assert_allclose(m["pos_error_mean_mm"], [0.3591519, 0.3258441, 0.1036954], rtol=1e-6)
    assert m["yaw_error_mean_deg"] == pytest.approx(0.0018, abs=0.0005)


@pytest.mark.parametrize("seed", range(300))
def test_dispersed_true_worlds_are_physical(seed):
    """Large dispersions never make an impossible plant (Drake refuses a negative mass, a
    negative lag or an inertia breaking the triangle inequality)."""
    s = Scenario()
    u = s.uncertainty
    u.mass_sigma_percent = u.inertia_sigma_percent = u.motor_time_constant_sigma_percent = 50.0
    u.thrust_coefficient_sigma_percent = 50.0
    w = true_world(s, seed)
    I = sorted(w.vehicle.inertia_kgm2)
    assert w.vehicle.mass_kg > 0 and w.vehicle.motor_time_constant_s > 0 and w.thrust_ratio > 0
    assert I[2] <= I[0] + I[1]


def test_a_fixed_error_plus_three_sigmas_must_stay_in_bounds(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("uncertainty: {camera_rotation_deg: [8, 0, 0], camera_rotation_sigma_deg: 1.0}\n")
    with pytest.raises(ConfigError, match="uncertainty.camera_rotation_sigma_deg: 8 deg fixed"):
        load_scenario(f)
    f.write_text("uncertainty: {camera_rotation_deg: [6, 6, 6]}\n")
    with pytest.raises(ConfigError, match="is more than 10 deg"):
        load_scenario(f)


def test_the_imu_rate_gyro_needs_an_imu(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("feedback: truth\ncontroller: {rate_gyro: imu}\n")
    with pytest.raises(ConfigError, match="controller.rate_gyro: 'imu' needs an IMU"):
        load_scenario(f)
