"""The plate is a scenario field (`target.led_positions_m`): other plates are rendered,
detected (sections following the plate) and solved by PnP, in the loop too; the plate
rule refuses the plates the detector cannot separate, for a scenario and for
`hsvs track --target` alike."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.math import RollPitchYaw, RotationMatrix

from hsvs_drake.config import CameraConfig, ConfigError, VisionConfig, load_scenario
from hsvs_drake.config.target import PLATE_MIN_DIRECTION_GAP_DEG, check_plate
from hsvs_drake.config.validation import check_fields
from hsvs_drake.geometry.frames import R_WO_from_yaw
from hsvs_drake.io.footage import load_target
from hsvs_drake.io.frames import FootageError
from hsvs_drake.sensors.camera_model import CameraModel, led_positions_C
from hsvs_drake.sensors.renderer import render_frame
from hsvs_drake.sim.simulate import run
from hsvs_drake.vision.detector import detect_leds
from hsvs_drake.vision.layout import PlateLayout, affine_residual, best_four
from hsvs_drake.vision.pnp import position_jacobian, relative_pose, solve_pnp

from conftest import DIAGRAMS


def plate(width, height):
    return np.array([[0, 0, 0], [width, 0, 0], [0, height, 0], [width, height, 0]], float)


PLATES = {"0.30 x 0.30": plate(0.30, 0.30), "0.40 x 0.12": plate(0.40, 0.12)}
# LED 1 need not be the origin: the same square about its centre.
CENTRED = plate(0.30, 0.30) - [0.15, 0.15, 0.0]
# LEDs numbered round the rim: 1 and 3 opposite, not 1 and 4.
ROUND = np.array([[0, 0, 0], [0.3, 0, 0], [0.3, 0.2, 0], [0, 0.2, 0]], float)
ALL_PLATES = {**PLATES, "centred": CENTRED, "round": ROUND}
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


@pytest.mark.parametrize("name", list(ALL_PLATES))
@pytest.mark.parametrize("roll_deg, yaw_deg", [(0, 0), (25, 0), (-25, 15), (10, -20)])
def test_other_plates_are_detected_and_solved(name, roll_deg, yaw_deg):
    """Rendered from 0.8 m at roll and yaw: every frame detected in LED order (to 0.3 px),
    and the PnP position error eq 17's propagation J δ of the detection's own pixel error
    δ, to 0.3 mm (the errors themselves reach 4.5 mm for the narrow plate; a fixed 0.02 px
    noise assumption no longer held for every draw of the renderer since 9819d20). The
    square about its centre (O's origin is no LED) and a plate numbered round its rim
    too; p_BT is then the plate's origin, wherever it is."""
    leds_O = ALL_PLATES[name]
    R_WB = RotationMatrix(RollPitchYaw(math.radians(roll_deg), 0.0, math.radians(yaw_deg))).matrix()
    p_WB = P_WO - np.array([0.8, 0.15, 0.1])
    p_CL = led_positions_C((R_WB, p_WB), P_WO, R_WO, P_BC, leds_O=leds_O)
    truth_uv = MODEL.project(p_CL)
    assert MODEL.in_view(truth_uv, margin=20).all()
    exact = solve_pnp(truth_uv, MODEL, None, VISION.reprojection_rms_max_px, leds_O)
    J = position_jacobian(exact, MODEL, P_BC, leds_O)
    for seed in range(5):
        det = detect_leds(render_frame(MODEL, p_CL, CAM, seed=seed), None, VISION, leds_O)
        assert det.valid, f"seed {seed}"
        np.testing.assert_allclose(det.points, truth_uv, atol=0.3)
        r = solve_pnp(det.points, MODEL, None, VISION.reprojection_rms_max_px, leds_O)
        assert r.ok
        p_BT, _, _ = relative_pose(r.R_CO, r.tvec, P_BC)
        error, propagated = p_BT - (P_WO - p_WB), J @ (det.points - truth_uv).ravel()
        assert np.abs(error - propagated).max() < 3e-4, f"seed {seed}"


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


BAD_PLATES = {
    "three collinear": ([[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0, 0.1, 0]], "collinear"),
    "not flat": ([[0, 0, 0], [0.21, 0, 0], [0, 0.15, 0.01], [0.21, 0.15, 0]], "every z must be 0"),
    "1.4 cm: too small": ([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0.01, 0.01, 0]], "must span"),
    "three points": ([[0, 0, 0], [0.3, 0, 0], [0, 0.3, 0]], "must have 4"),
    "nan": ([[0, 0, 0], [0.3, 0, 0], [0, 0.3, 0], [0.3, 0.3, math.nan]], "is not allowed"),
    "5 m out": ([[5, 0, 0], [5.3, 0, 0], [5, 0.3, 0], [5.3, 0.3, 0]], "is not allowed"),
    # LED 4 on LED 1's ray from the centre: their directions coincide (tolerance 0)
    "LED 4 inside": ([[0, 0, 0], [0.2, 0, 0], [0, 0.2, 0], [0.05, 0.05, 0]], "LED 4 lies inside"),
    # inside, off that ray: directions apart, but it swings with perspective
    "LED 4 inside, off the ray": (
        [[0, 0, 0], [0.2, 0, 0], [0, 0.2, 0], [0.08, 0.05, 0]],
        "LED 4 lies inside",
    ),
    "0.40 x 0.03: LEDs 8.6 deg apart": (plate(0.40, 0.03).tolist(), "LEDs 2 and 4 are 8.58 deg apart"),
}


@pytest.mark.parametrize("name", list(BAD_PLATES))
def test_plate_rule_for_a_scenario_and_for_hsvs_track(name, tmp_path):
    """One rule, one line naming the field: the scenario's `target.led_positions_m` and
    a target YAML for `hsvs track --target` are refused alike."""
    bad, problem = BAD_PLATES[name]
    s = load_scenario(DIAGRAMS / "position_hold.yaml")
    s.target.led_positions_m = bad
    with pytest.raises(ConfigError, match="target.led_positions_m") as scenario_error:
        check_fields(s)
    message = str(scenario_error.value)
    assert problem in message and "\n" not in message
    (tmp_path / "t.yaml").write_text(f"led_positions_m: {bad!r}\n".replace("nan", ".nan"))
    with pytest.raises(FootageError) as track_error:
        load_target(tmp_path / "t.yaml")
    assert track_error.value.problem == message.removeprefix("target.")


@pytest.mark.parametrize("good", [CENTRED, ROUND, plate(0.40, 0.12), plate(0.21, 0.15)])
def test_plate_rule_takes_other_origins_and_orders(good, tmp_path):
    check_plate(good.tolist())
    (tmp_path / "t.yaml").write_text(f"led_positions_m: {good.tolist()!r}\n")
    np.testing.assert_array_equal(load_target(tmp_path / "t.yaml"), good)


coordinate = st.floats(-0.3, 0.3, allow_nan=False).map(lambda v: round(v, 3))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(coordinate, coordinate), min_size=4, max_size=4))
def test_every_plate_the_rule_takes_the_detector_separates(xy):
    """Any four points: if the rule takes them, the detector's layout has a tolerance of
    at least half the rule's minimum gap (5 deg); if the rule finds an LED inside the
    others' triangle, the detector refuses the plate too."""
    leds = [[x, y, 0.0] for x, y in xy]
    try:
        check_plate(leds)
    except ConfigError as e:
        if "inside the triangle" in str(e):
            with pytest.raises(ValueError, match="inside the triangle"):
                PlateLayout.of(np.array(leds))
        return
    layout = PlateLayout.of(np.array(leds))
    assert math.degrees(layout.tolerance) >= 0.5 * PLATE_MIN_DIRECTION_GAP_DEG - 1e-9


def test_the_stray_blob_filter_follows_the_plate():
    """Four LEDs and two reflections: the four chosen are the LEDs, in order, for the
    paper's plate and for one numbered round its rim. Scored as the paper's
    parallelogram with LEDs 1 and 4 opposite (the filter's former rule), the rim-numbered
    plate's true four are far off (residual > 1) and nothing is chosen."""
    R_WB = RotationMatrix(RollPitchYaw(math.radians(12), 0.0, math.radians(8))).matrix()
    p_WB = P_WO - np.array([0.9, 0.1, 0.12])
    for leds_O in (plate(0.21, 0.15), ROUND):
        uv = MODEL.project(led_positions_C((R_WB, p_WB), P_WO, R_WO, P_BC, leds_O=leds_O))
        strays = uv.mean(axis=0) + np.array([[40.0, 55.0], [-70.0, 20.0]])
        peaks = np.vstack([strays[:1], uv, strays[1:]])
        values = np.array([250.0, 240, 230, 220, 210, 200])
        layout = PlateLayout.of(leds_O)
        assert affine_residual(uv, layout.weights) < 0.05
        np.testing.assert_array_equal(best_four(peaks, values, layout, 0.0), uv)
    paper_rule = dataclasses.replace(PlateLayout.of(ROUND), weights=(1.0, -1.0, -1.0, 1.0))
    assert affine_residual(uv, paper_rule.weights) > 1.0
    assert best_four(peaks, values, paper_rule, 0.0) is None


@pytest.mark.slow
@pytest.mark.parametrize("name", [*PLATES, "centred"])
def test_other_plates_in_the_loop(name):
    """Image-mode hold with the plate as the scenario's field, from a 5 cm offset (the
    shipped 20 cm one swings a large plate's LEDs out of the image at the start): every
    frame detected and accepted, and the vision estimate within 2 mm of the truth."""
    s = load_scenario(DIAGRAMS / "position_hold.yaml")
    s.target.led_positions_m = ALL_PLATES[name].tolist()
    s.simulation.initial_offset_m = [0.05, -0.05, 0.02]
    s.simulation.duration_s, s.evaluation.start_s = 4.0, 2.0
    m = run(s).metrics
    assert m["frames"] == pytest.approx(4.0 * 350, abs=2)
    assert m["frames_rejected"] == 0
    assert max(m["est_pos_error_mean_mm"]) < 2.0
