"""Schema of what carries feedback to the flight controller: the serial link and the
target-lost failsafe's timeout."""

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
    """What the vehicle does when vision stops arriving."""

    timeout_s: float = checked(0.1, POSITIVE)  # s without a valid measurement before braking
