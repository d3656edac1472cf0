"""The target-lost failsafe's numbers, as plain functions: the vehicle's own world
velocity and height, when a loss escalates, and the velocity setpoint the escalated
vehicle flies (level, holding its world position, descending to a safe height).

The world velocity integrates the acceleration a rotorcraft's forces give, not the
accelerometer's horizontal channels: the rotors push along body z, so across it the
specific force is the airframe's drag alone (`world.wind.drag_force_W` with the nominal
coefficients, in still air; zero for the drag-free airframe). The accelerometer's x, y
channels carry that drag plus a bias the EKF learns slowly (a 0.145 m/s² turn-on bias
was still 0.03 m/s² off after 4 s, tracking_fast seed 3), and integrated from rest they
left the EKF's `velocity_W` 0.03-0.25 m/s off when the LEDs went dark mid-leg on
tracking_fast (seeds 1-10; up to 0.32 m/s 2 s later), enough to carry a braking vehicle
into the plate (seed 3: 2.3 m, never reacquired); this one was 1-8 mm/s off then, at
most 13 mm/s. Along body z the accelerometer (less the EKF's bias) is kept, and the
vertical velocity is the EKF's, bounded by the barometer (`estimation.world_velocity`).
What the model does not know is its error: a mean wind's drag, d·|wind| (0.08 m/s² in
tracking_fast_realistic), and a tilt the EKF takes from a mis-mounted camera (g per
radian); there (seeds 1-5) this velocity was 0.17-0.92 m/s off against the EKF's
0.17-1.87 m/s. PX4's EKF2 reads the same model the other way round (EKF2_DRAG_CTRL:
the accelerometer's x, y as drag, for the velocity).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hsvs_drake.config import VehicleConfig
from hsvs_drake.geometry.frames import rotation_floats
from hsvs_drake.geometry.vectors import VectorLayout
from hsvs_drake.world.wind import drag_force_W

# The failsafe's memory: [world velocity (m/s, T's axes: T is levelled, its z the world's),
# displacement from the escalated hold point (m, T's axes), height (m, world z), the
# escalated descent's target height (m), primed (1 once the height has a barometer sample)].
FAILSAFE = VectorLayout("failsafe", v_W=3, p_hold=3, height=1, height_target=1, primed=1)


@dataclass(frozen=True)
class Drag:
    """The airframe's nominal drag, for the failsafe's specific force across body z."""

    mass_kg: float  # kg, the controller's mass
    vehicle: VehicleConfig  # rotor_drag_per_s (1/s), body_drag_area_m2 (m²)
    air_density_kgm3: float  # kg/m³


def world_velocity_step(
    v_W: list[float], q_TB, f_z: float, b_az: float, v_up: float, drag: Drag | None, dt: float
) -> tuple[float, float, float]:
    """One tick of the failsafe's world velocity.

    Parameters
    ----------
    v_W : list of 3 float
        The velocity so far, m/s, in T's axes.
    q_TB : sequence of 4 float
        The EKF's attitude of B in T [w, x, y, z] (unit).
    f_z : float
        The accelerometer's specific force along body z, m/s².
    b_az : float
        The EKF's accelerometer bias along body z, m/s².
    v_up : float
        The vertical velocity (the EKF's, bounded by the barometer), m/s; taken as is.
    drag : Drag or None
        The nominal drag (None: the drag-free airframe, no specific force across z).
    dt : float
        The tick, s.

    Returns
    -------
    (float, float, float)
        The new velocity, m/s, in T's axes: v_xy + a_xy dt, with a = R_TB [f_x, f_y,
        f_z - b_az] - g and [f_x, f_y] the drag's specific force across body z; v_z = v_up.
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_floats(q_TB, normalise=False)
    fx = fy = 0.0
    if drag is not None:
        R = np.array([[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]])
        F = drag_force_W(R, np.asarray(v_W, dtype=float), drag.mass_kg, drag.vehicle, drag.air_density_kgm3)
        fx, fy, _ = (R.T @ F / drag.mass_kg).tolist()
    fz = f_z - b_az
    ax = r00 * fx + r01 * fy + r02 * fz
    ay = r10 * fx + r11 * fy + r12 * fz
    return v_W[0] + ax * dt, v_W[1] + ay * dt, v_up


def height_step(height: float, v_up: float, baro: float, bandwidth: float, dt: float) -> float:
    """One tick of the height: the vertical velocity integrated, pulled towards the
    barometer at `bandwidth` (rad/s): h' = v + ω (baro - h), explicit Euler over dt (m)."""
    return height + (v_up + bandwidth * (baro - height)) * dt


def escalation_due(t: float, arrival_s: float, timeout_s: float, escalate_after_s: float) -> bool:
    """Whether a loss escalates at time t: vision has been lost (nothing new for
    `timeout_s`) for `escalate_after_s` more, i.e. t - arrival > timeout + escalate_after
    (arrival: of the newest accepted measurement, s; 0 if none ever came)."""
    return t - arrival_s > timeout_s + escalate_after_s


def escalated_velocity_setpoint(
    p_hold: list[float],
    height: float,
    height_target: float,
    kp: list[float],
    max_velocity_xy: float,
    descent_rate: float,
) -> tuple[float, float, float]:
    """The escalated vehicle's velocity setpoint, m/s in T's axes: back to the hold point
    horizontally, v_xy = -K_p p_hold (norm at most `max_velocity_xy`), and to the target
    height vertically, v_z = K_p,z (h_target - h) within ±`descent_rate`.

    Parameters
    ----------
    p_hold : list of 3 float
        Displacement from the hold point (where it escalated), m, T's axes.
    height, height_target : float
        The height and the one to descend to, m.
    kp : list of 3 float
        The position gains, 1/s (`controller.kp_position`).
    max_velocity_xy : float
        Horizontal speed limit, m/s.
    descent_rate : float
        Vertical speed limit, m/s (`target_lost.descent_rate_mps`).

    Returns
    -------
    (float, float, float)
        The setpoint, m/s.
    """
    vx, vy = -kp[0] * p_hold[0], -kp[1] * p_hold[1]
    n = math.hypot(vx, vy)
    if n > max_velocity_xy:
        vx, vy = vx * max_velocity_xy / n, vy * max_velocity_xy / n
    vz = min(max(kp[2] * (height_target - height), -descent_rate), descent_rate)
    return vx, vy, vz
