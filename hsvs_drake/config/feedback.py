"""Schema of what carries feedback to the flight controller: the serial link and the
target-lost failsafe (its timeout and its escalation)."""

import dataclasses as dc

from hsvs_drake.config.rules import POSITIVE, between, checked, integer


@dc.dataclass
class LinkConfig:
    """The companion-computer → flight-controller serial link (MAVLink, paper §6.4)."""

    # Hz, zero-order hold at the link rate (0: no hold, every sample passes)
    rate_hz: int = checked(120, integer(0, 100_000, "rate in Hz (0: no hold)"))
    delay_s: float = checked(0.004, between(0.0, 10.0))  # s, serial transport (1 ms resolution)


@dc.dataclass
class TargetLostConfig:
    """What the vehicle does when vision stops arriving: it brakes and hovers in the world
    (`timeout_s` after the last measurement), and if vision stays away it escalates
    (`escalate_after_s`): it levels, holds its world position on the IMU and barometer and
    descends to a safe height (`feedback: vision_ekf` with a barometer; `hsvs_drake.feedback.failsafe`)."""

    timeout_s: float = checked(0.1, POSITIVE)  # s without a valid measurement before braking
    # s lost (after timeout_s) before the failsafe escalates (latched to the end of the run).
    # PX4 dead-reckons on its IMU for EKF2_NOAID_TOUT = 5 s without horizontal aiding before it
    # calls its position invalid, and its failsafe lands COM_POS_FS_DELAY = 1 s later: 5 s here,
    # as long as PX4 trusts an inertial position. The failsafe's world velocity was within 13 mm/s
    # over tracking_fast's 2 s losses (seeds 1-10, which all reacquire) and off by 35 mm/s on
    # average in the 7 s after a 5 s one (seed 3): worth holding that long, not much longer
    escalate_after_s: float = checked(5.0, between(0.0, 600.0))
    # m/s, escalated descent rate: PX4's MPC_LAND_CRWL (0.3 m/s), the last stage of its
    # landing, not MPC_LAND_SPEED (0.7 m/s): the vehicle knows only the barometer's height,
    # so it descends as PX4 does near the ground, a plate and a robot arm close by
    descent_rate_mps: float = checked(0.3, between(0.0, 1.0, "(]"))
    # m, height (the barometer's, world z above the floor) the escalated vehicle descends to
    # and hovers at, below a 1.5 m plate and above ground effect (about a rotor diameter,
    # 0.13 m, for this 250-class frame); a vehicle already lower holds its height
    safe_height_m: float = checked(0.5, between(0.0, 100.0))
