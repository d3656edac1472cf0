"""Schema of the target: the 4-LED plate and how the robot arm moves it."""

import dataclasses as dc
import itertools
import math

from hsvs_drake.config.rules import FINITE, NONNEGATIVE, ConfigError, between, checked, one_of, vector

TARGET_MOTIONS = ("static", "arm")
# The plate's largest LED distance (m) lies in [PLATE_MIN_M, PLATE_MAX_M]: a 2 cm plate is
# a few pixels at a metre, a 2 m one no longer a "plate" for the camera's field of view.
PLATE_MIN_M, PLATE_MAX_M = 0.02, 2.0
# Three LEDs are collinear when their triangle's doubled area is below this times span².
PLATE_MIN_TRIANGLE = 0.02


@dc.dataclass
class TargetConfig:
    """The 4-LED plate and how the robot arm moves it."""

    motion: str = checked("static", one_of(*TARGET_MOTIONS))  # "static" or "arm" (back and forth)
    p_WO_m: list[float] = checked(
        lambda: [0.0, 0.0, 1.5], vector(3, between(-1000.0, 1000.0))
    )  # m, LED 1 in W
    yaw_deg: float = checked(0.0, FINITE)  # deg, heading in W of the plate normal O_z (= T_x)
    # m, in W (|.| = 0.6); a robot arm's reach
    stroke_m: list[float] = checked(lambda: [0.2, 0.4, 0.4], vector(3, between(-10.0, 10.0)))
    v_max_mps: float = checked(0.5, between(0.0, 20.0, "(]"))  # m/s, arm cruise speed (paper §6.3)
    a_max_mps2: float = checked(1.0, between(0.0, 100.0, "(]"))  # m/s², arm acceleration (paper: 0.1 or 1.0)
    dwell_s: float = checked(1.0, NONNEGATIVE)  # s, pause at each end of the stroke
    start_s: float = checked(3.0, NONNEGATIVE)  # s, time the arm starts its first leg
    # m, LEDs 1-4 [x, y, z] in the plate frame O (z = 0; the paper's §3.2 numbering: 1 the
    # origin, O_x towards 2, O_y towards 3); default the paper's 0.21 × 0.15 m plate
    led_positions_m: list[list[float]] = checked(
        lambda: [[0.0, 0.0, 0.0], [0.21, 0.0, 0.0], [0.0, 0.15, 0.0], [0.21, 0.15, 0.0]],
        vector(4, vector(3, between(-PLATE_MAX_M, PLATE_MAX_M))),
    )

    def check_together(self, where: str) -> None:
        """The plate is flat (every z = 0) and not degenerate: LEDs 1-4 span between
        `PLATE_MIN_M` and `PLATE_MAX_M` (their largest distance), and no three are
        collinear (each triangle's doubled area >= `PLATE_MIN_TRIANGLE` × that distance²)."""
        leds = self.led_positions_m
        name = f"{where}led_positions_m"
        if any(p[2] != 0.0 for p in leds):
            raise ConfigError(
                f"{name}: {leds!r} is not allowed; every z must be 0 (the plate is O's xy plane)"
            )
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
