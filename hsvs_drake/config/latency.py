"""Latency-model helpers: how old a vision measurement is when it reaches the EKF, and
the EKF's fusion horizon derived from it."""

from hsvs_drake.config.scenario import Scenario


def vision_age_on_arrival_s(s: Scenario) -> float:
    """Worst age (s) of a vision measurement when it reaches the EKF.

    Processing, transport and link delays, plus one link period when the link holds samples
    (rate_hz > 0).

    Parameters
    ----------
    s : Scenario
        The scenario (its vision and link sections are read).

    Returns
    -------
    float
        The age, s.
    """
    age = s.vision.processing_delay_s + s.vision.transport_delay_s + s.link.delay_s
    if s.link.rate_hz > 0:
        age += 1.0 / s.link.rate_hz
    return age


def ekf_horizon_s(s: Scenario) -> float:
    """The EKF's fusion horizon (s): as configured, or automatic when negative.

    Automatic: the worst vision age on arrival (`vision_age_on_arrival_s`) plus one IMU period.

    Parameters
    ----------
    s : Scenario
        The scenario (its ekf, vision, link and imu sections are read).

    Returns
    -------
    float
        The horizon, s (>= 0).
    """
    if s.ekf.delay_horizon_s >= 0:
        return s.ekf.delay_horizon_s
    return vision_age_on_arrival_s(s) + 1.0 / s.imu.rate_hz
