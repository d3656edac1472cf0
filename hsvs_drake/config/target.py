"""Schema of the target: the 4-LED plate and how the robot arm moves it, and the plate
rule (`check_plate`) that `hsvs track --target` applies too."""

import dataclasses as dc
import itertools
import math

from hsvs_drake.config.rules import NONNEGATIVE, ConfigError, between, checked, one_of, vector
from hsvs_drake.geometry.plate import (
    affine_weights,
    in_convex_position,
    led_directions,
    smallest_direction_gap,
)

TARGET_MOTIONS = ("static", "arm")
# The plate's largest LED distance (m) lies in [PLATE_MIN_M, PLATE_MAX_M]: a 2 cm plate is
# a few pixels at a metre, a 2 m one no longer a "plate" for the camera's field of view.
PLATE_MIN_M, PLATE_MAX_M = 0.02, 2.0
# Three LEDs are collinear when their triangle's doubled area is below this times span².
PLATE_MIN_TRIANGLE = 0.02
# The detector (`hsvs_drake.vision.layout`) tells the LEDs apart by their directions from
# the plate's centre: a point keeps its LED while it turns less than half the smallest gap
# between neighbouring directions. Measured over views 0.5-1.5 m away, ±0.2 m off axis,
# roll and yaw ±30°, perspective turns a convex plate's points by about half that gap,
# so the gap itself is not the limit; blob-centroid noise is (σ/r rad for a point r px
# from the centre): at least 5° each side, i.e. 10° between neighbours.
PLATE_MIN_DIRECTION_GAP_DEG = 10.0
LED_POSITIONS_RULE = vector(4, vector(3, between(-PLATE_MAX_M, PLATE_MAX_M)))


@dc.dataclass
class TargetConfig:
    """The 4-LED plate and how the robot arm moves it."""

    motion: str = checked("static", one_of(*TARGET_MOTIONS))  # "static" or "arm" (back and forth)
    p_WO_m: list[float] = checked(
        lambda: [0.0, 0.0, 1.5], vector(3, between(-1000.0, 1000.0))
    )  # m, the plate frame O's origin in W (LED 1 on the default plate)
    # deg, heading in W of the plate normal O_z (= T_x); within ±360° as setpoint.yaw_deg
    yaw_deg: float = checked(0.0, between(-360.0, 360.0))
    # m, in W (|.| = 0.6); a robot arm's reach
    stroke_m: list[float] = checked(lambda: [0.2, 0.4, 0.4], vector(3, between(-10.0, 10.0)))
    v_max_mps: float = checked(0.5, between(0.0, 20.0, "(]"))  # m/s, arm cruise speed (paper §6.3)
    a_max_mps2: float = checked(1.0, between(0.0, 100.0, "(]"))  # m/s², arm acceleration (paper: 0.1 or 1.0)
    dwell_s: float = checked(1.0, NONNEGATIVE)  # s, pause at each end of the stroke
    start_s: float = checked(3.0, NONNEGATIVE)  # s, time the arm starts its first leg
    # m, LEDs 1-4 [x, y, z] in the plate frame O (z = 0; any origin in the plate's plane,
    # the paper's §3.2 numbering: LED 1 the origin, O_x towards 2, O_y towards 3); default
    # the paper's 0.21 × 0.15 m plate. The rule: `check_plate`.
    led_positions_m: list[list[float]] = checked(
        lambda: [[0.0, 0.0, 0.0], [0.21, 0.0, 0.0], [0.0, 0.15, 0.0], [0.21, 0.15, 0.0]],
        LED_POSITIONS_RULE,
    )

    def check_together(self, where: str) -> None:
        """The plate's shape (`check_plate_shape`)."""
        check_plate_shape(self.led_positions_m, f"{where}led_positions_m")


def check_plate(leds: object, name: str = "led_positions_m") -> None:
    """The whole plate rule, for a value read from anywhere (`hsvs track --target`): four
    [x, y, z] points within ±`PLATE_MAX_M` m (the field's rule), then `check_plate_shape`.

    Parameters
    ----------
    leds : object
        The value read, meant as four [x, y, z] points in m.
    name : str, optional
        The field's name in the message.

    Raises
    ------
    ConfigError
        One line naming `name` and what is allowed.
    """
    if not isinstance(leds, list) or not all(isinstance(p, list) for p in leds):
        raise ConfigError(f"{name}: {leds!r} is not allowed; must be four [x, y, z] points in m")
    LED_POSITIONS_RULE.check(name, leds)
    check_plate_shape(leds, name)


def check_plate_shape(leds: list[list[float]], name: str) -> None:
    """A plate the detector can separate: flat (every z = 0), LEDs 1-4 spanning between
    `PLATE_MIN_M` and `PLATE_MAX_M` (their largest distance), no three collinear (each
    triangle's doubled area >= `PLATE_MIN_TRIANGLE` × that distance²), the four the corners
    of a convex quadrilateral (none inside the others' triangle: its direction from the
    centre would swing with perspective), and neighbouring LEDs' directions from the
    plate's centre at least `PLATE_MIN_DIRECTION_GAP_DEG` apart (the detector's sections).

    Parameters
    ----------
    leds : list of 4 [x, y, z]
        The LEDs in the plate frame O, m (already four finite points).
    name : str
        The field's name in the message.

    Raises
    ------
    ConfigError
        One line naming `name` and what is allowed.
    """
    if any(p[2] != 0.0 for p in leds):
        raise ConfigError(f"{name}: {leds!r} is not allowed; every z must be 0 (the plate is O's xy plane)")
    span = max(math.dist(a, b) for a, b in itertools.combinations(leds, 2))
    if not PLATE_MIN_M <= span <= PLATE_MAX_M:
        raise ConfigError(
            f"{name}: spans {span:.4g} m; must span {PLATE_MIN_M} to {PLATE_MAX_M} m (largest LED distance)"
        )
    for a, b, c in itertools.combinations(range(4), 3):
        (ax, ay, _), (bx, by, _), (cx, cy, _) = leds[a], leds[b], leds[c]
        doubled_area = abs((bx - ax) * (cy - ay) - (by - ay) * (cx - ax))
        if doubled_area < PLATE_MIN_TRIANGLE * span * span:
            raise ConfigError(
                f"{name}: LEDs {a + 1}, {b + 1}, {c + 1} are (nearly) collinear; no three may be"
            )
    xy = [p[:2] for p in leds]
    weights = affine_weights(xy)
    if not in_convex_position(weights):
        positive = [w > 0.0 for w in weights]
        odd = positive.index(positive.count(True) == 1)  # the sign alone: a mean of the others
        raise ConfigError(
            f"{name}: LED {odd + 1} lies inside the triangle of the other three; the four must be"
            " the corners of a convex quadrilateral"
        )
    _check_directions(xy, name)


def _check_directions(xy: list[list[float]], name: str) -> None:
    """Neighbouring LEDs' directions from the centre at least the minimum gap apart."""
    angles = led_directions(xy)
    gap = math.degrees(smallest_direction_gap(angles))
    if gap < PLATE_MIN_DIRECTION_GAP_DEG:
        order = sorted(range(4), key=lambda i: angles[i])
        gaps = [(angles[order[(k + 1) % 4]] - angles[order[k]]) % (2 * math.pi) for k in range(4)]
        k = min(range(4), key=gaps.__getitem__)
        a, b = sorted((order[k] + 1, order[(k + 1) % 4] + 1))
        raise ConfigError(
            f"{name}: LEDs {a} and {b} are {gap:.3g} deg apart seen from the plate's centre; neighbours"
            f" must be at least {PLATE_MIN_DIRECTION_GAP_DEG:g} deg apart (the detector's sections)"
        )
