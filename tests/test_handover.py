"""The EKF takes over with the gyro bias a calibration at rest before the flight would
give (PX4's gyro_calibration while disarmed): the IMU's own gyro averaged at rest, within
`EkfConfig.initial_gyro_bias_sigma`, and its error distributed as that sigma says."""

import math

import numpy as np
from pydrake.systems.analysis import Simulator

from hsvs_drake.config import load_scenario
from hsvs_drake.estimation.ekf import BG_
from hsvs_drake.loop.diagram import build_diagram, set_initial_conditions
from hsvs_drake.seeding import seed_all
from hsvs_drake.sensors.imu import imu_noise_sequences

from conftest import DIAGRAMS

REST_S = 10.0  # s of rest the default sigma is derived for


def handover_gyro_bias(built, scenario, seed: int) -> np.ndarray:
    context = Simulator(built.diagram).get_mutable_context()
    seed_all(built.diagram, context, seed)
    set_initial_conditions(built, scenario, context)
    ekf_context = built.ekf.GetMyContextFromRoot(context)
    return ekf_context.get_discrete_state(built.ekf.group("estimate")).CopyToVector()[BG_]


def test_the_ekf_takes_over_with_the_gyro_bias_of_a_calibration_at_rest():
    s = load_scenario(DIAGRAMS / "position_hold.yaml")
    s.camera.mode = "features"
    built = build_diagram(s)
    imu, sigma = s.imu, s.ekf.initial_gyro_bias_sigma
    # The default sigma is the closed form of averaging the gyro for REST_S at rest.
    rest = math.hypot(
        imu.gyro_noise_density / math.sqrt(REST_S), imu.gyro_bias_random_walk * math.sqrt(REST_S)
    )
    assert 0.9 * rest < sigma < 1.1 * rest
    errors = []
    for seed in range(1, 31):
        b = handover_gyro_bias(built, s, seed)
        # The independent reference: the IMU's errors (its own draw, white noise and bias
        # walk included) averaged over REST_S from t = 0, as a calibration at rest sees them.
        seq = imu_noise_sequences(imu, REST_S, seed, built.imu.get_name())[:, 3:]
        at_rest = seq[: int(REST_S * imu.rate_hz)].mean(axis=0)
        errors.append((b - at_rest) / math.hypot(sigma, rest))
        assert np.abs(b).max() < 1.0  # rad/s: a calibrated bias, not an unconverged one
    z = np.concatenate(errors)
    # 90 draws of a unit normal (two independent errors of about equal sigma, normalised):
    # the sample std within [0.75, 1.3] has probability > 0.999 for a correct sigma.
    assert 0.75 < z.std() < 1.3, z.std()
    assert abs(z.mean()) < 0.4, z.mean()
    # Deterministic: the same seed gives the same hand-over.
    np.testing.assert_array_equal(handover_gyro_bias(built, s, 7), handover_gyro_bias(built, s, 7))
