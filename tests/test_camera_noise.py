"""The camera's noise does not repeat where the detector looks: a 20 s, 350 Hz image-mode
hold (the plate still in the image, the worst case for a repeating background)."""

import hashlib

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from hsvs_drake.config import CameraConfig, VisionConfig
from hsvs_drake.geometry.frames import R_WO_from_yaw
from hsvs_drake.seeding import stream
from hsvs_drake.sensors.camera import Camera
from hsvs_drake.sensors.renderer import FRESH_NOISE_HALF_PX
from hsvs_drake.vision.detector import detect_leds
from hsvs_drake.vision.moments import HARRIS_HALF_PX
from hsvs_drake.world.plant import PLANT_STATE_SIZE, STATE_P_WB, STATE_Q_WB
from hsvs_drake.world.target import TARGET_STATE, TARGET_STATE_SIZE

pytestmark = pytest.mark.slow

RATE_HZ, DURATION_S, SEED = 350, 20.0, 1
N_FRAMES = int(RATE_HZ * DURATION_S)
# LED 1's background ring: from past the blob (its patch reaches 3.5 sigma, ~4 px) to
# the edge of the fresh-noise window.
RING = (8, FRESH_NOISE_HALF_PX)


@pytest.fixture(scope="module")
def hold():
    """Per frame: LED 1's centroid error (detected minus projected truth, px) and a hash
    of its background ring; the bank's crop offsets drawn."""
    cfg, vision = CameraConfig(rate_hz=RATE_HZ, mode="image"), VisionConfig()
    camera = Camera(cfg, R_WO_from_yaw(0.0), seed=SEED)
    camera.set_name("camera")
    ctx = camera.CreateDefaultContext()
    x = np.zeros(PLANT_STATE_SIZE)
    x[STATE_Q_WB], x[STATE_P_WB] = [1.0, 0.0, 0.0, 0.0], [-0.6, -0.1, 1.4]
    tgt = np.zeros(TARGET_STATE_SIZE)
    tgt[TARGET_STATE.p_WO] = [0.0, 0.0, 1.5]
    camera.GetInputPort("plant_state").FixValue(ctx, x)
    camera.GetInputPort("target_state").FixValue(ctx, tgt)
    sim = Simulator(camera, ctx)
    errors, rings, previous = [], [], None
    for k in range(N_FRAMES):
        sim.AdvanceTo((k + 0.5) / RATE_HZ)
        image = camera.GetOutputPort("image").Eval(ctx).data[:, :, 0]
        truth = camera.GetOutputPort("features").Eval(ctx)[0:2]
        previous = detect_leds(image, previous, vision)
        assert previous.valid, f"frame {k}"
        errors.append(previous.points[0] - truth)
        u, v = (int(round(c)) for c in truth)
        lo, hi = RING
        window = image[v - hi : v + hi + 1, u - hi : u + hi + 1].astype(np.int16)
        window[hi - lo : hi + lo + 1, hi - lo : hi + lo + 1] = -1  # the blob: shot noise, not background
        rings.append(hashlib.sha1(window.tobytes()).hexdigest())
    offsets = [
        tuple(stream(SEED, "camera/render", k).integers(0, (8, 32, 32)).tolist()) for k in range(N_FRAMES)
    ]
    return np.array(errors), rings, offsets


def test_the_fresh_window_holds_what_sets_an_led_point():
    """The Harris window (±(HARRIS_HALF_PX + filter pad) of the brightest pixel) and the
    centroid's (±window_half_px of the Harris centroid) lie inside the fresh noise."""
    v = VisionConfig()
    pad = v.harris_block_size // 2 + v.harris_aperture // 2 + 1
    assert FRESH_NOISE_HALF_PX >= HARRIS_HALF_PX + max(pad, v.window_half_px) + 2


def test_no_two_frames_share_the_background_at_led_1(hold):
    """The bank's crops repeat within the run (thousands of frames share a crop offset,
    and the plate does not move), yet LED 1's background ring is new in every frame."""
    _, rings, offsets = hold
    assert N_FRAMES - len(set(offsets)) > 1000  # what the bank alone would show
    assert len(set(rings)) == N_FRAMES


def test_led_1_centroid_errors_are_uncorrelated(hold):
    """Lag-k autocorrelation of LED 1's centroid error, u and v, within ±0.05 for k = 1..50."""
    errors, _, _ = hold
    e = errors - errors.mean(axis=0)
    for axis in range(2):
        x = e[:, axis]
        r = np.array([x[:-k] @ x[k:] for k in range(1, 51)]) / (x @ x)
        assert np.abs(r).max() < 0.05, f"axis {axis}: lag {np.argmax(np.abs(r)) + 1}, r = {r.max():.3f}"
    assert errors.std(axis=0).min() > 1e-3  # the errors are noise, not a constant
