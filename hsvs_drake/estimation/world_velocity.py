"""The vehicle's own (world) velocity for the target-lost failsafe: the IMU's acceleration
integrated from rest, its vertical part bounded by the barometer.

The velocity is kept outside the EKF: in the filter it would be tied to the relative
velocity, and the target's unseen acceleration would leak in. T is levelled and does not
rotate, so an acceleration in T's axes (`ekf.acceleration_T`) integrates to the world
velocity in T's axes, and T's z is the world's.
"""

from __future__ import annotations


def integrate_velocity(v_W, a_T, dt: float) -> tuple[float, float, float]:
    """One IMU step of the inertial velocity: v' = v + a dt.

    Parameters
    ----------
    v_W : sequence of 3 floats
        The vehicle's velocity, m/s, in T's axes.
    a_T : sequence of 3 floats
        Its acceleration over the step (gravity removed), m/s², in T's axes.
    dt : float
        Time step, s.

    Returns
    -------
    tuple of 3 floats
        The new velocity, m/s.
    """
    return (v_W[0] + a_T[0] * dt, v_W[1] + a_T[1] * dt, v_W[2] + a_T[2] * dt)


def complementary_height_step(
    height: float, v_up: float, bias_up: float, a_up: float, baro: float, bandwidth: float, dt: float
) -> tuple[float, float, float]:
    """One step of the third-order complementary filter of height, vertical velocity and
    vertical accelerometer bias.

    The IMU's vertical acceleration drives the velocity; the barometer's height error e
    corrects height, velocity and bias with gains 3ω, 3ω², ω³ (a triple pole at -ω). The
    bias state makes a constant accelerometer bias leave neither a velocity nor a height
    error in steady state; a second-order filter would keep a velocity error of 2b/ω.

    Parameters
    ----------
    height : float
        Height estimate, m (world z, up).
    v_up : float
        Vertical velocity estimate, m/s (world z, up).
    bias_up : float
        Estimate of the vertical acceleration's bias, m/s².
    a_up : float
        Vertical acceleration from the IMU (gravity removed), m/s².
    baro : float
        The barometer's height, m.
    bandwidth : float
        ω, rad/s.
    dt : float
        Time step, s.

    Returns
    -------
    (height, v_up, bias_up) : tuple of float
        The new estimates, m, m/s and m/s².
    """
    w = bandwidth
    e = baro - height
    # ḣ = v + 3ω e,  v̇ = a − b + 3ω² e,  ḃ = −ω³ e  (explicit Euler over dt)
    height += (v_up + 3.0 * w * e) * dt
    v_up += (a_up - bias_up + 3.0 * w * w * e) * dt
    bias_up -= w * w * w * e * dt
    return height, v_up, bias_up


def baro_aided_velocity_step(
    v_W, height_state, a_T, baro: float, bandwidth: float, dt: float
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """One IMU step of the world velocity with the barometer: horizontally the IMU
    integral (`integrate_velocity`), vertically `complementary_height_step`, which bounds
    the drift of the IMU integral (the turn-on bias the EKF cannot learn while the target
    accelerates). Not yet primed, the height filter starts at the barometer's height with
    no bias.

    Parameters
    ----------
    v_W : sequence of 3 floats
        The vehicle's velocity, m/s, in T's axes (z up).
    height_state : sequence of 3 floats
        [height (m), vertical acceleration bias (m/s²), primed (1.0) or not (0.0)].
    a_T : sequence of 3 floats
        The vehicle's acceleration over the step (gravity removed), m/s², in T's axes.
    baro : float
        The barometer's height, m.
    bandwidth : float
        The complementary filter's ω, rad/s.
    dt : float
        Time step, s.

    Returns
    -------
    v_W : tuple of 3 floats
        The new velocity, m/s.
    height_state : tuple of 3 floats
        The new [height, bias, 1.0] (primed).
    """
    height, bias, primed = height_state
    if primed == 0.0:
        height, bias = baro, 0.0
    height, v_up, bias = complementary_height_step(height, v_W[2], bias, a_T[2], baro, bandwidth, dt)
    return (v_W[0] + a_T[0] * dt, v_W[1] + a_T[1] * dt, v_up), (height, bias, 1.0)
