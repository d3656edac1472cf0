"""The plate is a scenario field (`target.led_positions_m`): other plates are rendered,
detected (sections following the plate) and solved by PnP, in the loop too."""

import math

import numpy as np
import pytest
from pydrake.math import RollPitchYaw, RotationMatrix

from hsvs_drake.config import CameraConfig, ConfigError, VisionConfig, load_scenario
from hsvs_drake.config.validation import check_fields
from hsvs_drake.geometry.frames import R_WO_from_yaw
from hsvs_drake.sensors.camera_model import CameraModel, led_positions_C
from hsvs_drake.sensors.renderer import render_frame
from hsvs_drake.sim.simulate import run
from hsvs_drake.vision.detector import detect_leds
from hsvs_drake.vision.layout import PlateLayout
from hsvs_drake.vision.pnp import predicted_position_std, relative_pose, solve_pnp

from conftest import DIAGRAMS


def plate(width, height):
    return np.array([[0, 0, 0], [width, 0, 0], [0, height, 0], [width, height, 0]], float)


PLATES = {"0.30 x 0.30": plate(0.30, 0.30), "0.40 x 0.12": plate(0.40, 0.12)}
CAM, VISION = CameraConfig(), VisionConfig()
MODEL = CameraModel.from_config(CAM)
P_BC, P_WO, R_WO = np.array(CAM.p_BC_m), np.array([0.0, 0.0, 1.5]), R_WO_from_yaw(0.0)


def test_layout_follows_the_plate():
    """Directions by hand: the square's at ±45° and ±135°, the 0.40 × 0.12's at
    atan2(±0.06, ±0.20); the narrow plate's tolerance is half its smallest gap."""
    square = PlateLayout.of(PLATES["0.30 x 0.30"])
    np.testing.assert_allclose(np.degrees(square.angles), [-135, -45, 135, 45], atol=1e-12)
    assert square.tolerance == pytest.approx(math.radians(30.0))
    narrow = PlateLayout.of(PLATES["0.40 x 0.12"])
    a = math.degrees(math.atan2(0.06, 0.20))
    np.testing.assert_allclose(np.degrees(narrow.angles), [-180 + a, -a, 180 - a, a], atol=1e-12)
    assert narrow.tolerance == pytest.approx(math.radians(a))


@pytest.mark.parametrize("name", list(PLATES))
@pytest.mark.parametrize("roll_deg, yaw_deg", [(0, 0), (25, 0), (-25, 15), (10, -20)])
def test_other_plates_are_detected_and_solved(name, roll_deg, yaw_deg):
    """Rendered from 0.8 m at roll and yaw: every frame detected in LED order (to 0.3 px),
    and the PnP position within 4 sigma of eq 17's spread (0.02 px of image noise; about
    1 mm along the plate's axes for the square at 0.8 m, 1.5 mm for the narrow one)."""
    leds_O = PLATES[name]
    R_WB = RotationMatrix(RollPitchYaw(math.radians(roll_deg), 0.0, math.radians(yaw_deg))).matrix()
    p_WB = P_WO - np.array([0.8, 0.15, 0.1])
    p_CL = led_positions_C((R_WB, p_WB), P_WO, R_WO, P_BC, leds_O=leds_O)
    truth_uv = MODEL.project(p_CL)
    assert MODEL.in_view(truth_uv, margin=20).all()
    exact = solve_pnp(truth_uv, MODEL, None, VISION.reprojection_rms_max_px, leds_O)
    sigma_m = predicted_position_std(exact, MODEL, P_BC, 0.02, leds_O)
    for seed in range(5):
        det = detect_leds(render_frame(MODEL, p_CL, CAM, seed=seed), None, VISION, leds_O)
        assert det.valid, f"seed {seed}"
        np.testing.assert_allclose(det.points, truth_uv, atol=0.3)
        r = solve_pnp(det.points, MODEL, None, VISION.reprojection_rms_max_px, leds_O)
        assert r.ok
        p_BT, _, _ = relative_pose(r.R_CO, r.tvec, P_BC)
        assert np.all(np.abs(p_BT - (P_WO - p_WB)) < 4 * sigma_m), f"seed {seed}"


def test_the_sections_are_the_plates_own():
    """A tall 0.12 × 0.40 m plate: its LEDs lie 38° from the paper plate's directions, so
    read with the paper's layout (the detector's former constant) it is taken for the
    paper's plate turned by 90°, in the wrong LED order; read with its own, in order."""
    leds_O = plate(0.12, 0.40)
    p_WB = P_WO - np.array([0.9, 0.05, 0.2])
    p_CL = led_positions_C((np.eye(3), p_WB), P_WO, R_WO, P_BC, leds_O=leds_O)
    for seed in range(3):
        image = render_frame(MODEL, p_CL, CAM, seed=seed)
        paper = detect_leds(image, None, VISION)  # default: the paper's plate
        assert not paper.valid or np.abs(paper.points - MODEL.project(p_CL)).max() > 50.0
        det = detect_leds(image, None, VISION, leds_O)
        assert det.valid
        np.testing.assert_allclose(det.points, MODEL.project(p_CL), atol=0.3)


@pytest.mark.parametrize(
    "bad",
    [
        [[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0, 0.1, 0]],  # three collinear
        [[0, 0, 0], [0.21, 0, 0], [0, 0.15, 0.01], [0.21, 0.15, 0]],  # not flat
        [[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0.01, 0.01, 0]],  # 1.4 cm: too small
        [[0, 0, 0], [0.3, 0, 0], [0, 0.3, 0]],  # three points
        [[0, 0, 0], [0.3, 0, 0], [0, 0.3, 0], [0.3, 0.3, math.nan]],
    ],
)
def test_plate_rule(bad):
    s = load_scenario(DIAGRAMS / "position_hold.yaml")
    s.target.led_positions_m = bad
    with pytest.raises(ConfigError, match="target.led_positions_m"):
        check_fields(s)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(PLATES))
def test_other_plates_in_the_loop(name):
    """Image-mode hold with the plate as the scenario's field, from a 5 cm offset (the
    shipped 20 cm one swings a large plate's LEDs out of the image at the start): every
    frame detected and accepted, and the vision estimate within 2 mm of the truth."""
    s = load_scenario(DIAGRAMS / "position_hold.yaml")
    s.target.led_positions_m = PLATES[name].tolist()
    s.simulation.initial_offset_m = [0.05, -0.05, 0.02]
    s.simulation.duration_s, s.evaluation.start_s = 4.0, 2.0
    m = run(s).metrics
    assert m["frames"] == pytest.approx(4.0 * 350, abs=2)
    assert m["frames_rejected"] == 0
    assert max(m["est_pos_error_mean_mm"]) < 2.0
