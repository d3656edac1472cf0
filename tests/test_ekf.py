"""The error-state EKF: unit checks of each step, consistency (NEES) at every vision
rate, and the delayed fusion horizon against fusing delayed measurements as current."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hsvs_drake.config import EkfConfig, ImuConfig
from hsvs_drake.estimation.delayed import COUNTERS, IMU_ROW, VISION_ROW, DelayedEkf, VisionSample
from hsvs_drake.estimation.ekf import (
    G_T,
    EkfNoise,
    ekf_predict,
    ekf_update_vision,
    initial_covariance,
    inject,
    propagate_state,
    skew,
    transition_matrix,
)
from hsvs_drake.sensors.imu import imu_noise_sequences
from hsvs_drake.studies.consistency import nees_bounds, simulate_run

from oracles import quaternions as drake_q
from oracles.ekf import ekf_update_position, ekf_update_tilt, ekf_update_yaw, tilt_basis, yaw_jacobian

NOISE = EkfNoise.from_config(ImuConfig(), EkfConfig())
DT = 1 / 250


def hover_state(yaw=0.0):
    x = np.zeros(16)
    x[0:3] = [-0.6, -0.1, -0.1]
    x[6:10] = [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]
    return x


def test_hover_propagation_is_stationary():
    x = hover_state(0.3)
    f = drake_q.rotation(x[6:10]).T @ -G_T  # the accelerometer at rest reads +g up
    x1 = propagate_state(x, f, np.zeros(3), DT)
    np.testing.assert_allclose(x1, x, atol=1e-15)


def test_propagation_integrates_constant_acceleration():
    x = hover_state()
    f = np.array([1.0, 0.0, 9.81])
    for _ in range(250):
        x = propagate_state(x, f, np.zeros(3), DT)
    np.testing.assert_allclose(x[3:6], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(x[0:3], [-0.6 + 0.5, -0.1, -0.1], atol=1e-12)


def test_predict_adds_the_discrete_process_noise():
    """From P = 0 one step gives exactly Q: density² · dt on each noise-driven state."""
    _, P = ekf_predict(hover_state(), np.zeros((15, 15)), -G_T, np.zeros(3), DT, NOISE)
    expected = np.concatenate(
        [
            np.zeros(3),
            np.full(3, (NOISE.accel**2 + NOISE.target_accel**2) * DT),
            np.full(3, NOISE.gyro**2 * DT),
            np.full(3, NOISE.accel_bias**2 * DT),
            np.full(3, NOISE.gyro_bias**2 * DT),
        ]
    )
    np.testing.assert_allclose(P, np.diag(expected), atol=1e-20)


def test_predict_propagates_attitude_error_into_velocity():
    """A roll error δθ_x on a hovering vehicle tilts its thrust towards -y: the velocity
    error is -g δθ_x dt along y, so cov(v_y, θ_x) = -g dt σ²."""
    P0 = np.zeros((15, 15))
    P0[6, 6] = 0.01**2
    _, P = ekf_predict(hover_state(), P0, -G_T, np.zeros(3), DT, NOISE)
    assert P[4, 6] == pytest.approx(G_T[2] * DT * 0.01**2, rel=1e-9)
    assert P[3, 6] == pytest.approx(0.0, abs=1e-20)


@settings(max_examples=30)
@given(st.tuples(*[st.floats(-0.05, 0.05)] * 3))
def test_position_update_joseph_form_stays_symmetric_positive(offset):
    x = hover_state()
    P = initial_covariance(EkfConfig())
    x2, P2, d2, ok = ekf_update_position(x, P, x[0:3] + np.array(offset), NOISE)
    assert ok
    np.testing.assert_allclose(P2, P2.T, atol=0)
    assert np.all(np.linalg.eigvalsh(P2) > 0)
    assert np.all(np.diag(P2)[0:3] < np.diag(P)[0:3])
    # The position moves most of the way to the (much more precise) measurement.
    np.testing.assert_allclose(x2[0:3], x[0:3] + np.array(offset), atol=0.01 * np.abs(offset).max() + 1e-12)


def test_gate_rejects_an_outlier():
    x = hover_state()
    P = initial_covariance(EkfConfig())
    _, P2, d2, ok = ekf_update_position(x, P, x[0:3] + [2.0, 0, 0], NOISE)
    assert not ok and d2 > NOISE.gate_sigma**2 * 3
    np.testing.assert_array_equal(P2, P)


@given(st.floats(-3.0, 3.0), st.floats(-0.5, 0.5), st.floats(-0.5, 0.5))
def test_yaw_jacobian_matches_finite_differences(yaw, roll, pitch):
    q = drake_q.times_exp(drake_q.exp([0.0, 0.0, yaw]), [roll, pitch, 0.0])
    J = yaw_jacobian(q)
    h = 1e-6
    num = [
        (drake_q.yaw(drake_q.times_exp(q, h * e)) - drake_q.yaw(drake_q.times_exp(q, -h * e))) / (2 * h)
        for e in np.eye(3)
    ]
    np.testing.assert_allclose(J, num, atol=1e-6)


def test_yaw_update_moves_yaw():
    x = hover_state(0.0)
    P = initial_covariance(EkfConfig())
    x2, _, _, ok = ekf_update_yaw(x, P, 0.01, NOISE)
    assert ok and 0.0 < drake_q.yaw(x2[6:10]) <= 0.01


@given(st.floats(-3.0, 3.0), st.floats(-0.6, 0.6), st.floats(-0.6, 0.6))
def test_tilt_model_matches_finite_differences(yaw, roll, pitch):
    """up = R(q)ᵀ e_z moves by [up]× δθ for a body-side error δθ, and the two tilt
    directions are orthonormal and orthogonal to up."""
    q = drake_q.times_exp(drake_q.exp([0.0, 0.0, yaw]), [roll, pitch, 0.0])
    up = drake_q.rotation(q)[2, :]
    h = 1e-6
    num = np.column_stack(
        [
            (
                drake_q.rotation(drake_q.times_exp(q, h * e))[2, :]
                - drake_q.rotation(drake_q.times_exp(q, -h * e))[2, :]
            )
            / (2 * h)
            for e in np.eye(3)
        ]
    )
    np.testing.assert_allclose(skew(up), num, atol=1e-8)
    E = tilt_basis(up)
    np.testing.assert_allclose(E @ E.T, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(E @ up, [0.0, 0.0], atol=1e-12)


def test_tilt_update_corrects_roll_but_not_yaw():
    """A filter 1° off in roll, shown the true up vector, moves its roll most of the way
    back (the tilt measurement is far more precise than the initial attitude sigma) and
    leaves yaw alone (a rotation about up does not change up)."""
    x = hover_state(0.4)
    truth = x[6:10].copy()
    x[6:10] = drake_q.times_exp(truth, [math.radians(1.0), 0.0, 0.0])
    P = initial_covariance(EkfConfig())
    x2, _, _, ok = ekf_update_tilt(x, P, drake_q.rotation(truth)[2, :], NOISE)
    assert ok
    R_err = drake_q.rotation(truth).T @ drake_q.rotation(x2[6:10])
    assert math.acos(min(1.0, (np.trace(R_err) - 1) / 2)) < math.radians(0.1)
    assert drake_q.yaw(x2[6:10]) == pytest.approx(0.4, abs=1e-6)


def test_accel_bias_is_not_learned_while_the_vehicle_accelerates():
    """PX4's EKF2_ABL_ACCLIM: above the limit, position updates leave b_a alone."""
    cfg = EkfConfig(bias_learning_max_accel_mps2=0.3)
    noise = EkfNoise.from_config(ImuConfig(), cfg)
    for excess, learns in ((0.0, True), (1.0, False)):
        filt = DelayedEkf(hover_state(), initial_covariance(cfg), noise, horizon=0)
        f = -G_T + np.array([excess, 0.0, 0.0])
        for k in range(1, 26):
            filt.push_imu(k * DT, f, np.zeros(3), DT)
        assert filt.accel == pytest.approx(excess, abs=1e-9)
        b0 = filt.x[10:13].copy()
        filt.push_vision(VisionSample(25 * DT, filt.x[0:3] + [0.01, 0.0, 0.0], 0.0))
        assert filt.accepted == 1
        assert (np.abs(filt.x[10:13] - b0).max() > 1e-6) == learns


def test_inject_composes_attitude_on_the_body_side():
    x = hover_state(0.5)
    dx = np.zeros(15)
    dx[6:9] = [0.0, 0.0, 0.1]
    assert drake_q.yaw(inject(x, dx)[6:10]) == pytest.approx(0.6)


def test_delayed_filter_fuses_at_capture_time():
    """A measurement captured between two IMU samples is fused after exactly the part of
    the step before it: the same as splitting the IMU step by hand."""
    x, P = hover_state(), initial_covariance(EkfConfig())
    f, w = np.array([0.3, 0.0, 9.81]), np.zeros(3)
    filt = DelayedEkf(x.copy(), P.copy(), NOISE, horizon=2)
    sample = VisionSample(0.006, np.array([-0.59, -0.1, -0.1]), 0.0)
    filt.push_vision(sample)
    for k in range(1, 6):
        filt.push_imu(k * DT, f, w, DT)
    xr, Pr = x.copy(), P.copy()
    xr, Pr = ekf_predict(xr, Pr, f, w, DT, NOISE)  # to 0.004
    xr, Pr = ekf_predict(xr, Pr, f, w, 0.002, NOISE)  # to 0.006
    xr, Pr, _, _ = ekf_update_position(xr, Pr, sample.p_TB, NOISE)
    xr, Pr, _, _ = ekf_update_yaw(xr, Pr, sample.yaw, NOISE)
    xr, Pr = ekf_predict(xr, Pr, f, w, 0.002, NOISE)  # to 0.008
    xr, Pr = ekf_predict(xr, Pr, f, w, DT, NOISE)  # to 0.012 = 5 samples - horizon 2
    assert filt.time == pytest.approx(0.012)
    np.testing.assert_allclose(filt.x, xr, atol=1e-15)
    np.testing.assert_allclose(filt.P, Pr, atol=1e-18)
    assert filt.accepted == 1


def test_reset_after_repeated_rejections():
    x, P = hover_state(), initial_covariance(EkfConfig())
    filt = DelayedEkf(x, P, NOISE, horizon=0)
    far = np.array([1.0, 1.0, 1.0])
    for k in range(NOISE.reset_after):
        filt.push_vision(VisionSample(k * DT, far, 0.0))
    assert filt.resets == 1
    np.testing.assert_allclose(filt.x[0:3], far)


def test_a_longer_run_draws_the_same_imu_errors_first():
    """The first seconds of a longer run are the shorter run: each error stream is drawn
    sample by sample, so the duration does not reshuffle them."""
    imu = ImuConfig(accel_turn_on_bias=0.05, gyro_turn_on_bias=0.002)
    short, long = imu_noise_sequences(imu, 2.0, 7), imu_noise_sequences(imu, 5.0, 7)
    np.testing.assert_array_equal(long[: len(short)], short)


def test_imu_noise_sequences_are_seeded_and_sized():
    imu = ImuConfig()
    a, b = imu_noise_sequences(imu, 2.0, 3), imu_noise_sequences(imu, 2.0, 3)
    np.testing.assert_array_equal(a, b)
    assert len(a) >= 500
    white = np.diff(a[:, 0])  # bias changes slowly: differences are the white part
    assert np.std(white) == pytest.approx(math.sqrt(2) * imu.accel_noise_density * math.sqrt(250), rel=0.15)


@pytest.mark.slow
@pytest.mark.parametrize("rate_hz", [30, 120, 350, 1000])
def test_nees_consistent_at_every_vision_rate(rate_hz):
    """20 seeded runs, vision fed straight into the EKF (no 120 Hz throttle), with 10 ms
    latency: the run-averaged NEES of position and velocity stays in the 95% bounds."""
    runs = [simulate_run(seed, rate_hz, duration_s=5.0, latency_s=0.01) for seed in range(20)]
    avg = np.mean([r.nees_pv for r in runs], axis=0)
    settled = runs[0].times > 1.5
    lo, hi = nees_bounds(len(runs))
    assert lo < avg[settled].mean() < hi
    inside = ((avg[settled] > lo) & (avg[settled] < hi)).mean()
    assert inside > 0.9  # 95% expected; samples are correlated in time


@pytest.mark.slow
def test_delayed_horizon_beats_fusing_delayed_vision_as_current():
    ekf = EkfConfig(delay_horizon_s=0.024)
    compensated = [simulate_run(s, 120, 5.0, latency_s=0.02, ekf=ekf) for s in range(5)]
    naive = [simulate_run(s, 120, 5.0, latency_s=0.02, ekf=ekf, compensate_delay=False) for s in range(5)]

    def rms(runs):
        return math.sqrt(
            np.mean([(r.current_position_error[r.times > 1.5] ** 2).sum(axis=1).mean() for r in runs])
        )

    assert rms(compensated) < 0.3 * rms(naive)


TILT_NOISE = EkfNoise.from_config(ImuConfig(), EkfConfig(tilt_noise_rad=0.01))


def tilted_case(learn=True):
    """A generic prior (tilted, yawed, correlated) and a vision sample a little off it."""
    rng = np.random.default_rng(4)
    q = np.array([1.0, 0.05, -0.03, 0.2])
    x = np.concatenate(
        [[0.6, 0.1, 0.1], [0.05, -0.02, 0.0], q / np.linalg.norm(q), [0.02, -0.01, 0.03], [0.001] * 3]
    )
    A = rng.normal(size=(15, 15)) * 0.003
    P = initial_covariance(EkfConfig()) * 0.01 + A @ A.T
    p = x[0:3] + [0.002, -0.001, 0.0015]
    up = drake_q.rotation(x[6:10])[2] + [0.004, -0.003, 0.0]
    return x, P, p, drake_q.yaw(x[6:10]) + 0.005, up / np.linalg.norm(up)


@pytest.mark.parametrize("learn", [True, False])
def test_stacked_vision_update_is_the_sequential_one_to_second_order(learn):
    """Independent measurement noise: the stacked update is the sequential one, except
    that yaw and tilt are linearised at the prior attitude — a difference second order in
    the ~5 mrad, ~2 mm innovations (2.8e-6 here, against corrections of 3.4e-3)."""
    x, P, p, yaw, up = tilted_case()
    xb, Pb, d2, ok = ekf_update_vision(x, P, p, yaw, up, TILT_NOISE, learn)
    xs, Ps, d2s, oks = ekf_update_position(x, P, p, TILT_NOISE, learn)
    xs, Ps, _, _ = ekf_update_yaw(xs, Ps, yaw, TILT_NOISE, learn)
    xs, Ps, _, _ = ekf_update_tilt(xs, Ps, up, TILT_NOISE, learn)
    assert ok and oks
    assert d2 == pytest.approx(d2s, rel=1e-12)  # the position comes first in both
    assert np.abs(xs - x).max() > 1e-3  # the update moves the state
    np.testing.assert_allclose(xb, xs, atol=5e-6)
    # The covariance: the same to 1e-3 of what the update took off it (measured 1.2e-4).
    assert np.abs(Pb - Ps).max() < 1e-3 * np.abs(Ps - P).max()
    np.testing.assert_array_equal(Pb, Pb.T)
    if not learn:
        np.testing.assert_array_equal(xb[10:13], x[10:13])


def test_stacked_vision_update_gates_each_part_on_its_own():
    x, P, p, yaw, up = tilted_case()
    # A position 1 m off is gated out; yaw and tilt still fuse.
    xb, Pb, d2, ok = ekf_update_vision(x, P, p + 1.0, yaw, up, TILT_NOISE)
    assert not ok and d2 > 25 * 3
    assert abs(drake_q.yaw(xb[6:10]) - yaw) < abs(drake_q.yaw(x[6:10]) - yaw)
    # A yaw 90° off is gated out: the attitude moves only through the tilt, little in yaw.
    xy, _, _, ok = ekf_update_vision(x, P, p, yaw + 1.5, up, TILT_NOISE)
    assert ok
    assert abs(drake_q.yaw(xy[6:10]) - drake_q.yaw(x[6:10])) < 0.01
    # Everything off: the prior comes back unchanged.
    sideways = tilt_basis(up)[0]  # 90° from up
    x0, P0, _, ok = ekf_update_vision(x, P, p + 1.0, yaw + 1.5, sideways, TILT_NOISE)
    assert not ok and x0 is x and P0 is P


def test_output_predictor_kept_by_steps_is_the_full_repropagation():
    """`current` is kept one sample at a time between fusions: after every push it equals
    the delayed state predicted afresh through the whole buffer (to rounding)."""
    filt = DelayedEkf(hover_state(0.2), initial_covariance(EkfConfig()), TILT_NOISE, horizon=5)
    home = hover_state()[0:3]
    rng = np.random.default_rng(7)
    for k in range(1, 200):
        if k % 3 == 0:
            filt.push_vision(
                VisionSample((k - 4.3) * DT, home + rng.normal(0, 0.003, 3), 0.2, np.array([0.0, 0.0, 1.0]))
            )
        filt.push_imu(k * DT, -G_T + rng.normal(0, 0.05, 3), rng.normal(0, 0.02, 3), DT)
        kept = filt.current(DT).copy()
        afresh = filt.x
        for row in filt.imu[: int(filt.counters[COUNTERS.imu_count])]:
            afresh = propagate_state(afresh, row[IMU_ROW.f_B], row[IMU_ROW.w_B], DT)
        np.testing.assert_allclose(kept, afresh, rtol=0, atol=1e-12)
    assert filt.accepted > 60  # of 66: fusions did happen between the checks


def test_samples_without_a_position_fuse_attitude_and_never_reset():
    """p_TB None: yaw and tilt are fused, the position's gate is not counted, and no
    number of such samples resets the position."""
    filt = DelayedEkf(hover_state(0.2), initial_covariance(EkfConfig()), TILT_NOISE, horizon=0)
    for k in range(3 * TILT_NOISE.reset_after):
        filt.push_vision(VisionSample(k * DT, None, 0.25, np.array([0.0, 0.0, 1.0])))
    assert filt.resets == 0 and filt.accepted == 0 and filt.rejected == 0
    np.testing.assert_array_equal(filt.x[0:3], hover_state()[0:3])
    assert drake_q.yaw(filt.x[6:10]) == pytest.approx(0.25, abs=0.01)


def _error_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """b ⊖ a in the error state: differences, and δθ = Log(q_a⁻¹ ⊗ q_b) (Drake)."""
    d = np.concatenate([b[0:6] - a[0:6], np.zeros(3), b[10:16] - a[10:16]])
    d[6:9] = drake_q.log(drake_q.multiply(a[6:10] * [1, -1, -1, -1], b[6:10]))
    return d


@settings(max_examples=40)
@given(
    st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1),
    st.lists(st.floats(-20, 20), min_size=3, max_size=3),
    st.lists(st.floats(-6, 6), min_size=3, max_size=3),
    st.lists(st.floats(-0.5, 0.5), min_size=6, max_size=6),
)
def test_transition_matrix_is_the_jacobian_of_the_propagation(q, f, w, biases):
    """F against central differences of the nominal propagation through injected errors
    (the error difference taken with Drake's rotations): equal to the first order in dt
    that F keeps (its neglected terms are ½ R [f]× dt², ½ R dt², ½ [ω]× dt²)."""
    dt = 1e-3
    x = np.concatenate([[0.1, -0.2, 0.3, 0.5, 0.0, -0.4], np.array(q) / np.linalg.norm(q), biases])
    f, w = np.array(f), np.array(w)
    F = transition_matrix(x, f, w, dt)
    h = 1e-6
    x1 = propagate_state(x, f, w, dt)
    J = np.column_stack(
        [
            (
                _error_between(x1, propagate_state(inject(x, h * e), f, w, dt))
                - _error_between(x1, propagate_state(inject(x, -h * e), f, w, dt))
            )
            / (2 * h)
            for e in np.eye(15)
        ]
    )
    scale = 1.0 + np.linalg.norm(f - x[10:13]) + np.linalg.norm(w - x[13:16])
    np.testing.assert_allclose(F, J, atol=scale * dt**2 + 1e-7)
    assert np.abs(F - np.eye(15)).max() >= dt  # F is not the identity: the check means something


def _feed(filt: DelayedEkf, k: int, rng: np.random.Generator) -> None:
    """One IMU tick of a delayed filter, with a vision sample (some without a position)
    captured within the horizon every other tick."""
    if k % 2 == 0:
        p = None if k % 6 == 0 else hover_state()[0:3] + rng.normal(0, 0.003, 3)
        filt.push_vision(VisionSample((k - 2.5) * DT, p, 0.2, np.array([0.0, 0.0, 1.0])))
    filt.push_imu(k * DT, -G_T + rng.normal(0, 0.05, 3), rng.normal(0, 0.02, 3), DT)


def test_delayed_ekf_memory_is_all_in_its_arrays():
    """A filter rebuilt every tick from a copy of its arrays (what `EkfSystem` does with
    its Context) runs bit for bit as one kept alive; `over` works in place, on views."""
    kept = DelayedEkf(hover_state(0.2), initial_covariance(EkfConfig()), TILT_NOISE, horizon=3)
    rebuilt = DelayedEkf(hover_state(0.2), initial_covariance(EkfConfig()), TILT_NOISE, horizon=3)
    r1, r2 = np.random.default_rng(5), np.random.default_rng(5)
    queued = 0
    for k in range(1, 80):
        _feed(kept, k, r1)
        rebuilt = DelayedEkf.over([m.copy() for m in rebuilt.memory()], TILT_NOISE, 3)
        _feed(rebuilt, k, r2)
        np.testing.assert_array_equal(rebuilt.current(DT), kept.current(DT))
        for mine, theirs in zip(kept.memory(), rebuilt.memory(), strict=True):
            np.testing.assert_array_equal(theirs, mine)
        queued = max(queued, kept.counters[COUNTERS.pending_count])
    assert kept.accepted > 20 and queued > 0  # there were fusions, and a queue
    memory = kept.memory()
    view = DelayedEkf.over(memory, TILT_NOISE, 3)
    view.push_imu(80 * DT, -G_T, np.zeros(3), DT)
    assert memory[0] is kept.x and kept.time == pytest.approx(77 * DT)  # moved kept's arrays


def test_vision_queue_keeps_capture_order_and_refuses_to_overflow():
    """Samples queue by capture time, a later push after an earlier one of the same time;
    None fields come back None; a full queue is an error, not a lost sample."""
    filt = DelayedEkf(
        hover_state(), initial_covariance(EkfConfig()), TILT_NOISE, horizon=2, pending_capacity=4
    )
    up = np.array([0.0, 0.0, 1.0])
    for time, yaw in ((0.004, 0.1), (0.002, 0.2), (0.004, 0.3), (0.001, 0.4)):
        filt.push_vision(VisionSample(time, None if yaw == 0.2 else hover_state()[0:3], yaw, up))
    rows = filt.pending[:4]
    np.testing.assert_array_equal(rows[:, VISION_ROW.yaw], [0.4, 0.2, 0.1, 0.3])
    second = filt._pop_vision()
    assert second.time == 0.001 and second.p_TB is not None and second.up_B is not None
    assert filt._pop_vision().p_TB is None
    filt.push_vision(VisionSample(0.003, None, 0.5))
    filt.push_vision(VisionSample(0.003, None, 0.6, None))
    with pytest.raises(RuntimeError, match="full"):
        filt.push_vision(VisionSample(0.003, None, 0.7))
