"""The paper's numbers (Applied Sciences 2019, 9, 4552) and its experiments; and how the
analysis scripts end on bad input."""

import sys
from collections.abc import Callable

from hsvs_drake.config import ConfigError


def run_script(main: Callable[[], int]) -> int:
    """Run a script's main: bad input is one line on stderr and exit code 2."""
    try:
        return main()
    except ConfigError as e:
        print(f"{sys.argv[0]}: {e}", file=sys.stderr)
        return 2


# (scenario file stem in diagrams/, title in the report)
EXPERIMENTS = [
    ("position_hold", "Position hold, 350 Hz (Fig 12)"),
    ("tracking_slow", "Tracking, v 0.5, a 0.1, 350 Hz (Fig 15)"),
    ("tracking_fast", "Tracking, v 0.5, a 1.0, 350 Hz (Fig 16)"),
    ("tracking_fast_30hz", "Tracking, v 0.5, a 1.0, 30 Hz (Fig 17)"),
]
# §6: (mean |error| mm xyz, std mm xyz, yaw mean deg, yaw std deg)
PAPER = {
    "position_hold": ([30.2, 63.2, 19.0], [0.64, 1.4, 0.43], 2.3291, 0.1689),
    "tracking_slow": ([41.4, 51.2, 34.5], [1.2, 1.3, 1.0], 0.7006, 0.0574),
    "tracking_fast": ([50.5, 80.1, 129.1], [1.8, 2.6, 4.9], 1.0101, 0.0019),
}
# Table 2 (tracking, a = 1.0): rate Hz -> (z mean mm, z std mm, yaw mean deg, yaw std deg)
PAPER_TABLE2 = {350: (138.2, 5.7, 1.0246, 0.1255), 30: (163.4, 12.9, 1.4859, 0.1939)}
# Eq 16-17: the paper's error propagation, mm
PAPER_DELTA_P_MM = [57.3, 125.9, 142.7]
