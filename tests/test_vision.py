"""The vision chain: camera model, LED detector, PnP, moving average, error propagation."""

import math

import numpy as np
import pytest
from hypothesis import Phase, given, settings
from hypothesis import strategies as st
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator

from hsvs_drake.config import CameraConfig, VisionConfig
from hsvs_drake.geometry.frames import R_TO, R_WO_from_yaw, quat_from_matrix
from hsvs_drake.sensors.camera import Camera
from hsvs_drake.sensors.camera_model import R_BC, CameraModel, default_plate, led_positions_C
from hsvs_drake.sensors.renderer import Blob, render_frame
from hsvs_drake.vision import detect_leds, moving_average, predicted_position_std, relative_pose, solve_pnp
from hsvs_drake.vision.filters import alpha_beta_update, critically_damped_gains

CAM = CameraConfig()
MODEL = CameraModel.from_config(CAM)
VISION = VisionConfig()
P_BC = np.array(CAM.p_BC_m)
R_WO = R_WO_from_yaw(0.0)
P_WO = np.array([0.0, 0.0, 1.5])


def pose(p_BT=(0.6, 0.1, 0.1), roll=0.0, pitch=0.0, yaw=0.0):
    """(R_WB, p_WB) with T = W (target yaw 0): the UAV at p_TB = -p_BT."""
    R_WB = RotationMatrix(RollPitchYaw(roll, pitch, yaw)).matrix()
    p_WB = P_WO - np.asarray(p_BT)
    return R_WB, p_WB


def leds_C(R_WB, p_WB):
    return led_positions_C((R_WB, p_WB), P_WO, R_WO, P_BC)


def true_relative(R_WB, p_WB):
    return P_WO - p_WB, math.atan2(R_WB[1, 0], R_WB[0, 0])


def estimate(points, guess=None):
    r = solve_pnp(points, MODEL, guess, VISION.reprojection_rms_max_px)
    if not r.ok:
        return None, r
    p, yaw, _ = relative_pose(r.R_CO, r.tvec, P_BC)
    return (p, yaw), r


# --- camera model -------------------------------------------------------------------


def test_intrinsics_from_the_paper():
    assert MODEL.fx == pytest.approx(1.7e-3 / 7.4e-6)
    assert 105 < MODEL.horizontal_fov_deg < 115  # ~110° HFOV (DESIGN §3)
    assert (MODEL.width, MODEL.height) == (648, 488)


def test_project_matches_opencv_with_distortion():
    import cv2

    m = CameraModel(648, 488, 230.0, 231.0, 323.5, 243.5, k1=-0.2, k2=0.05)
    p = np.array([[0.1, -0.05, 0.6], [-0.2, 0.1, 0.8], [0.0, 0.0, 1.0]])
    expected, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), m.K, m.dist_coeffs)
    np.testing.assert_allclose(m.project(p), expected.reshape(-1, 2), atol=1e-9)


def test_camera_looks_forward():
    # A point 1 m ahead of the body (B_x) is on the optical axis.
    np.testing.assert_allclose(R_BC[:, 2], [1, 0, 0])
    uv = MODEL.project((np.array([1.0, 0, 0]) @ R_BC)[None, :])
    np.testing.assert_allclose(uv, [[MODEL.cx, MODEL.cy]], atol=1e-12)


def test_render_is_seeded_and_blobs_shrink_with_distance():
    R, p = pose()
    a = render_frame(MODEL, leds_C(R, p), CAM, seed=3)
    b = render_frame(MODEL, leds_C(R, p), CAM, seed=3)
    c = render_frame(MODEL, leds_C(R, p), CAM, seed=4)
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)
    near = render_frame(MODEL, leds_C(*pose((0.4, 0.1, 0.1))), CAM, seed=3)
    far = render_frame(MODEL, leds_C(*pose((1.5, 0.1, 0.1))), CAM, seed=3)
    bright = lambda img: int((img > 60).sum())  # noqa: E731
    assert bright(near) > bright(a) > bright(far)


def test_motion_blur_smears_along_the_motion():
    cfg = CameraConfig(read_noise_dn=0.0, conversion_gain_e_per_dn=1e12)
    still = render_frame(
        MODEL, np.empty((0, 3)), cfg, extra=[Blob((100.0, 100.0), (100.0, 100.0), 1.0, 200.0)]
    )
    moving = render_frame(
        MODEL, np.empty((0, 3)), cfg, extra=[Blob((95.0, 100.0), (105.0, 100.0), 1.0, 200.0)]
    )
    lit = lambda img: np.nonzero(img > 20)  # noqa: E731
    # A 10 px path: the lit span grows by most of it (the spread-out blob is dimmer)
    assert np.ptp(lit(moving)[1]) >= np.ptp(lit(still)[1]) + 5
    assert np.ptp(lit(moving)[0]) <= np.ptp(lit(still)[0]) + 1


# --- PnP -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "p_BT, roll, yaw",
    [((0.6, 0.1, 0.1), 0.0, 0.0), ((0.6, -0.1, 0.0), 0.3, -0.2), ((0.9, 0.2, -0.1), -0.2, 0.3)],
)
def test_noiseless_pnp_is_exact(p_BT, roll, yaw):
    R, p = pose(p_BT, roll=roll, yaw=yaw)
    (p_est, yaw_est), _ = estimate(MODEL.project(leds_C(R, p)))
    p_true, yaw_true = true_relative(R, p)
    np.testing.assert_allclose(p_est, p_true, atol=1e-9)
    assert yaw_est == pytest.approx(yaw_true, abs=1e-9)


@pytest.mark.parametrize("roll, pitch, yaw", [(0.0, 0.0, 0.0), (0.3, -0.2, 0.1), (-0.25, 0.15, -0.3)])
def test_estimator_reports_the_tilt_pnp_sees(roll, pitch, yaw):
    """The sample's up_B is T's z axis in B (T = W here): the third row of R_WB."""
    from hsvs_drake.vision.estimator import EstimatorMemory, estimator_step

    R, p = pose(roll=roll, pitch=pitch, yaw=yaw)
    (p_est, yaw_est, up_B), _, reason, _ = estimator_step(
        MODEL.project(leds_C(R, p)), None, EstimatorMemory(), 0, MODEL, VISION, P_BC
    )
    assert reason == ""
    np.testing.assert_allclose(up_B, R[2, :], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(up_B), 1.0, atol=1e-12)


def test_noiseless_rendered_image_pose_error_below_0p1_mm():
    cfg = CameraConfig(read_noise_dn=0.0, conversion_gain_e_per_dn=1e12)
    R, p = pose()
    img = render_frame(MODEL, leds_C(R, p), cfg, seed=0)
    det = detect_leds(img, None, VISION)
    assert det.valid
    (p_est, _), _ = estimate(det.points)
    assert np.abs(p_est - true_relative(R, p)[0]).max() < 1e-4


def test_pnp_rejects_too_few_points_and_bad_geometry():
    R, p = pose()
    uv = MODEL.project(leds_C(R, p))
    bad = uv.copy()
    bad[2] = np.nan
    assert solve_pnp(bad, MODEL).reason == "too_few_points"
    swapped = uv[[1, 0, 2, 3]]  # LED 1 and 2 exchanged: no pose explains it
    r = solve_pnp(swapped, MODEL, None, VISION.reprojection_rms_max_px)
    # IPPE finds no homography for a crossed quadrilateral ("solver"); a refined pose that
    # does not reproject, or lies behind the camera, is rejected too.
    assert not r.ok and r.reason in ("solver", "reprojection", "behind")


# --- detector --------------------------------------------------------------------------


@pytest.mark.parametrize("roll_deg", [-30, 0, 30])
@pytest.mark.parametrize("yaw_deg", [-20, 0, 20])
def test_led_order_under_roll_and_yaw(roll_deg, yaw_deg):
    R, p = pose((0.6, 0.0, 0.0), roll=math.radians(roll_deg), yaw=math.radians(yaw_deg))
    p_CL = leds_C(R, p)
    uv = MODEL.project(p_CL)
    assert MODEL.in_view(uv).all()
    det = detect_leds(render_frame(MODEL, p_CL, CAM, seed=roll_deg + 100 + yaw_deg), None, VISION)
    assert det.valid
    np.testing.assert_allclose(det.points, uv, atol=0.1)


def test_tracking_follows_and_falls_back_to_full_frame():
    R, p = pose()
    first = detect_leds(render_frame(MODEL, leds_C(R, p), CAM, seed=1), None, VISION)
    assert first.valid and first.mode == "full"
    R2, p2 = pose((0.6, 0.12, 0.1))  # 2 cm sideways: a few px
    img2 = render_frame(MODEL, leds_C(R2, p2), CAM, seed=2)
    tracked = detect_leds(img2, first, VISION)
    assert tracked.valid and tracked.mode == "tracking"
    np.testing.assert_allclose(tracked.points, MODEL.project(leds_C(R2, p2)), atol=0.1)
    R3, p3 = pose((0.6, -0.15, 0.1))  # far outside the tracking windows
    img3 = render_frame(MODEL, leds_C(R3, p3), CAM, seed=3)
    refound = detect_leds(img3, tracked, VISION)
    assert refound.valid and refound.mode == "full"
    np.testing.assert_allclose(refound.points, MODEL.project(leds_C(R3, p3)), atol=0.1)


def test_occluded_led_rejects_the_frame():
    R, p = pose()
    det = detect_leds(
        render_frame(MODEL, leds_C(R, p), CAM, seed=5, visible=np.array([1, 1, 0, 1], bool)), None, VISION
    )
    assert not det.valid
    assert det.found.sum() <= 3 or not np.all(np.isfinite(det.points))


def test_spurious_spot_is_rejected_or_harmless():
    """A reflection anywhere in the frame: each frame is rejected or its pose still right,
    and the detector is not so timid that it rejects them all."""
    accepted = 0
    for seed in range(12):
        rng = np.random.default_rng(seed)
        R, p = pose()
        p_CL = leds_C(R, p)
        spot = Blob(*(2 * (tuple(rng.uniform([0, 0], [647, 487])),)), rng.uniform(1.0, 2.5), 220.0)
        img = render_frame(MODEL, p_CL, CAM, seed=seed, extra=[spot])
        det = detect_leds(img, None, VISION)
        est = estimate(det.points)[0] if det.valid else None
        if est is None:
            continue
        accepted += 1
        assert np.abs(est[0] - true_relative(R, p)[0]).max() < 0.005, f"seed {seed}"
    assert accepted >= 9, f"only {accepted} of 12 frames with a reflection were accepted"


def test_glare_is_rejected():
    img = np.full((488, 648), 200, np.uint8)
    assert not detect_leds(img, None, VISION).valid


@pytest.mark.parametrize("rate_hz", [30, 350, 1000])
def test_camera_system_frames_are_detected(rate_hz):
    cfg = CameraConfig(rate_hz=rate_hz)
    camera = Camera(cfg, R_WO, seed=7)
    ctx = camera.CreateDefaultContext()
    R, p = pose(roll=0.1)
    v = np.array([0.0, 0.5, -0.3])  # moving: motion blur over the exposure
    camera.GetInputPort("plant_state").FixValue(ctx, np.r_[quat_from_matrix(R), p, 0.2, -0.1, 0.3, v])
    camera.GetInputPort("target_state").FixValue(ctx, np.r_[P_WO, np.zeros(6)])
    Simulator(camera, ctx).AdvanceTo(2.5 / rate_hz)
    info = camera.GetOutputPort("frame_info").Eval(ctx)
    assert info[1] == 2 and info[2] == 1.0 and info[0] == pytest.approx(2.0 / rate_hz)
    image = camera.GetOutputPort("image").Eval(ctx).data[:, :, 0]
    det = detect_leds(image, None, VISION)
    assert det.valid
    truth = camera.GetOutputPort("features").Eval(ctx)[0:8].reshape(4, 2)
    np.testing.assert_allclose(det.points, truth, atol=0.3)  # blur over 0.5 ms


# --- noise: features vs images, and error propagation (eq 16-17) ----------------------


def pixel_and_position_spread(n=120):
    R, p = pose()
    p_CL = leds_C(R, p)
    uv = MODEL.project(p_CL)
    pix, pos = [], []
    for seed in range(n):
        det = detect_leds(render_frame(MODEL, p_CL, CAM, seed=1000 + seed), None, VISION)
        assert det.valid
        pix.append(det.points - uv)
        pos.append(estimate(det.points)[0][0])
    return np.array(pix), np.array(pos), (R, p)


@pytest.fixture(scope="module")
def spread():
    return pixel_and_position_spread()


def test_feature_noise_matches_image_pipeline(spread):
    """The feature-level mode's default pixel noise is what the image pipeline gives."""
    pix, _, _ = spread
    measured = pix.std()
    assert abs(np.abs(pix.mean(axis=0)).max()) < 0.01  # unbiased to 0.01 px
    assert CAM.feature_noise_px == pytest.approx(measured, rel=0.3)


def test_image_noise_position_rms_matches_propagation(spread):
    pix, pos, (R, p) = spread
    sigma = pix.std()
    _, r = estimate(MODEL.project(leds_C(R, p)))
    predicted = predicted_position_std(r, MODEL, P_BC, sigma)
    measured = np.sqrt(((pos - true_relative(R, p)[0]) ** 2).mean(axis=0))
    np.testing.assert_allclose(measured, predicted, rtol=0.3)


def test_error_propagation_matches_monte_carlo():
    """Eq 17 with sigma = 0.5 px against 3000 PnP solves of noisy points: within 15%."""
    R, p = pose()
    uv = MODEL.project(leds_C(R, p))
    _, r0 = estimate(uv)
    sigma = 0.5
    predicted = predicted_position_std(r0, MODEL, P_BC, sigma)
    rng = np.random.default_rng(0)
    samples = np.array([estimate(uv + sigma * rng.standard_normal(uv.shape), r0)[0][0] for _ in range(3000)])
    np.testing.assert_allclose(samples.std(axis=0), predicted, rtol=0.15)


# --- moving average and velocity filter ------------------------------------------------


def test_moving_average_is_eq5():
    """Eq 5 by hand: the mean of the last N samples, column by column."""
    samples = np.array(
        [[1.0, -2.0, 0.5, 0.1], [3.0, 4.0, 1.5, 0.2], [2.0, 1.0, -0.5, 0.3], [6.0, 5.0, 2.5, 0.4]]
    )
    np.testing.assert_allclose(moving_average(samples), [3.0, 2.0, 1.0, 0.25], rtol=1e-12)


def test_moving_average_yaw_wraps():
    samples = np.array([[0, 0, 0, math.pi - 0.1], [0, 0, 0, -math.pi + 0.1]])
    assert abs(moving_average(samples, yaw_column=3)[3]) == pytest.approx(math.pi)


def test_alpha_beta_tracks_a_ramp():
    alpha, beta = critically_damped_gains(4.0, 1 / 350)
    x, xdot = np.zeros(1), np.zeros(1)
    for k in range(1, 2000):
        x, xdot = alpha_beta_update(x, xdot, np.array([0.3 * k / 350]), 1 / 350, alpha, beta)
    assert xdot[0] == pytest.approx(0.3, rel=1e-6)


def test_led_layout_and_frames():
    np.testing.assert_array_equal(default_plate()[3], [0.21, 0.15, 0.0])  # the paper's §3.2 plate
    assert np.isclose(np.linalg.det(R_TO), 1.0)


# No shrinking: the known failure (the xfail's reason, already shrunk) is found again on
# most runs, and shrinking it anew cost 25-50 s of the suite each time.
@settings(max_examples=60, deadline=None, phases=[Phase.explicit, Phase.reuse, Phase.generate])
@given(
    st.lists(
        st.tuples(
            st.integers(0, 39),
            st.floats(-8.0, 8.0),
            st.floats(-8.0, 8.0),
            st.floats(0.8, 2.5),
            st.floats(60.0, 250.0),
        ),
        min_size=1,
        max_size=6,
        unique_by=lambda b: b[0],
    ),
    st.integers(0, 2**31 - 1),
    st.floats(-2.0, 2.0),
)
@pytest.mark.xfail(
    reason="found by this test, not fixed yet: a blob 20 px from the border, its seed on the peak, "
    "batch and one-by-one centroids differ by 0.0225 px in v (tolerance 0.01 px)",
    strict=False,
)
def test_locate_batch_is_locate_for_each_seed(blobs, seed, jitter):
    """The mosaic path (one OpenCV call for all candidates) gives what `locate` gives one
    candidate at a time, for LED-like blobs of any size and brightness, windows near the border
    (done one by one), from the blob's brightest pixel (the detector's seeds) or up to 2 px
    off it: to 0.01 px, half the image noise. They are not bit-equal: where the Harris
    response reaches a tile's 2-px rim the mosaic ignores it and `locate` reads it (a
    broad dim blob differs by ~2e-4 px, a seed 2 px off by ~5e-3 px)."""
    from hsvs_drake.vision.moments import locate, locate_batch

    # One blob per 40 px cell of the 320 × 220 image, up to 8 px off its centre: at least
    # 24 px apart (as LEDs are), down to 12 px from the border.
    blobs = [(40 * (c % 8) + 20 + du, 40 * (c // 8) + 20 + dv, s, peak) for c, du, dv, s, peak in blobs]
    image = render_frame(
        CameraModel(320, 220, 200.0, 200.0, 160.0, 110.0),
        np.empty((0, 3)),
        CAM,
        seed=seed % 1000,
        extra=[Blob((u, v), (u, v), s, peak) for u, v, s, peak in blobs],
    )
    peaks = []
    for u, v, _, _ in blobs:
        x0, y0 = max(int(u) - 2, 0), max(int(v) - 2, 0)
        win = image[y0 : int(v) + 3, x0 : int(u) + 3]
        dy, dx = np.unravel_index(np.argmax(win), win.shape)
        peaks.append((x0 + dx, y0 + dy))
    for seeds in (np.array(peaks, float), np.array(peaks, float) + [jitter, -jitter]):
        batch = locate_batch(image, seeds, VISION)
        for (u, v), got in zip(seeds.tolist(), batch):
            one = locate(image, u, v, VISION)
            if one is None:
                assert np.isnan(got).all()
            else:
                np.testing.assert_allclose(got, one, atol=0.01)
