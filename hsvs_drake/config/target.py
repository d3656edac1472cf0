"""Schema of the target: the 4-LED plate and how the robot arm moves it."""

import dataclasses as dc

from hsvs_drake.config.rules import FINITE, NONNEGATIVE, between, checked, one_of, vector

TARGET_MOTIONS = ("static", "arm")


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
