"""PX4-style cascaded controller: position P, velocity PID, attitude P, rate PID, mixer."""

from hsvs_drake.control.attitude import AttitudeController, AttitudeGains, attitude_control
from hsvs_drake.control.position import (
    PositionController,
    PositionGains,
    attitude_axes,
    attitude_from_thrust,
    position_control_step,
    thrust_from_acceleration,
    velocity_setpoint,
)
from hsvs_drake.control.rate import Mixer, RateController, RateGains, rate_control_step

__all__ = [
    "AttitudeController",
    "Mixer",
    "AttitudeGains",
    "PositionController",
    "PositionGains",
    "RateController",
    "RateGains",
    "attitude_axes",
    "attitude_control",
    "attitude_from_thrust",
    "position_control_step",
    "rate_control_step",
    "thrust_from_acceleration",
    "velocity_setpoint",
]
