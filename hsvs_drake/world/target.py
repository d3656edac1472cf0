"""Target motion: the pose X_WO of the LED plate, static or moved back and forth by the arm.

In the diagram the motion is a C++ `TrajectorySource` (exact piecewise quadratic) named
``target``, giving [p_WO, v_WO, a_WO]; the plate keeps its orientation (``yaw_deg``).
The arm profile (paper §6.3) is a trapezoidal velocity profile along a stroke vector:
accelerate at a_max to v_max, cruise, decelerate; dwell at each end; repeat. When the
stroke is too short to reach v_max the profile is triangular.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.trajectories import PiecewisePolynomial

from hsvs_drake.config import TargetConfig
from hsvs_drake.geometry.vectors import VectorLayout

# Layout of the target_state output: [p_WO (m), v_WO (m/s), a_WO (m/s²)], in W.
TARGET_STATE = VectorLayout("target_state", p_WO=3, v_WO=3, a_WO=3)
TARGET_STATE_SIZE = TARGET_STATE.size


@dataclass(frozen=True)
class TrapezoidLeg:
    """One leg of length `distance` (m) with speed and acceleration limits."""

    distance: float  # m
    v_peak: float  # m/s, reached speed (= v_max unless triangular)
    a: float  # m/s²
    t_accel: float  # s, time spent accelerating (and decelerating)
    t_cruise: float  # s

    @property
    def duration(self) -> float:
        return 2.0 * self.t_accel + self.t_cruise

    @property
    def triangular(self) -> bool:
        return self.t_cruise == 0.0


def trapezoid_leg(distance: float, v_max: float, a_max: float) -> TrapezoidLeg:
    """The trapezoidal velocity profile of one leg, triangular when v_max is out of reach.

    Parameters
    ----------
    distance : float
        Leg length, m (<= 0 gives an empty leg).
    v_max : float
        Speed limit, m/s.
    a_max : float
        Acceleration limit, m/s².

    Returns
    -------
    TrapezoidLeg
        Distance (m), peak speed (m/s), acceleration (m/s²), acceleration and cruise
        times (s).
    """
    if distance <= 0.0:
        return TrapezoidLeg(0.0, 0.0, a_max, 0.0, 0.0)
    if v_max * v_max / a_max >= distance:  # cannot reach v_max: triangular
        v_peak = math.sqrt(distance * a_max)
        return TrapezoidLeg(distance, v_peak, a_max, v_peak / a_max, 0.0)
    t_accel = v_max / a_max
    t_cruise = (distance - v_max * t_accel) / v_max
    return TrapezoidLeg(distance, v_max, a_max, t_accel, t_cruise)


def leg_state(leg: TrapezoidLeg, t: float) -> tuple[float, float, float]:
    """(s, v, a) along the leg at time t since its start; clamped outside [0, duration].

    Parameters
    ----------
    leg : TrapezoidLeg
        The leg's profile.
    t : float
        Time since the start of the leg, s.

    Returns
    -------
    s : float
        Distance travelled along the leg, m (0 before the start, `distance` after the end).
    v : float
        Speed along the leg, m/s.
    a : float
        Acceleration along the leg, m/s².
    """
    ta, tc, v, a = leg.t_accel, leg.t_cruise, leg.v_peak, leg.a
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    if t < ta:
        return 0.5 * a * t * t, a * t, a
    s_a = 0.5 * a * ta * ta
    if t < ta + tc:
        return s_a + v * (t - ta), v, 0.0
    td = t - ta - tc
    if td < ta:
        return s_a + v * tc + v * td - 0.5 * a * td * td, v - a * td, -a
    return leg.distance, 0.0, 0.0


def arm_offset(t: float, target: TargetConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Offset of the plate from its first pose, its velocity and acceleration (W, SI).

    Parameters
    ----------
    t : float
        Time, s.
    target : TargetConfig
        Stroke (m), speed and acceleration limits, dwell and start times.

    Returns
    -------
    offset : (3,) ndarray
        Displacement from p_WO_m along the stroke, in W, m.
    velocity : (3,) ndarray
        In W, m/s.
    acceleration : (3,) ndarray
        In W, m/s².
    """
    stroke = np.asarray(target.stroke_m, dtype=float)
    length = float(np.linalg.norm(stroke))
    zero = np.zeros(3)
    if length == 0.0 or t <= target.start_s:
        return zero, zero.copy(), zero.copy()
    unit = stroke / length
    leg = trapezoid_leg(length, target.v_max_mps, target.a_max_mps2)
    period = 2.0 * (leg.duration + target.dwell_s)
    tau = (t - target.start_s) % period
    half = leg.duration + target.dwell_s
    if tau < half:
        s, v, a = leg_state(leg, tau)
    else:  # the way back
        s, v, a = leg_state(leg, tau - half)
        s, v, a = length - s, -v, -a
    return unit * s, unit * v, unit * a


def target_kinematics(t: float, target: TargetConfig) -> np.ndarray:
    """The target_state vector [p_WO, v_WO, a_WO] at time t.

    Parameters
    ----------
    t : float
        Time, s.
    target : TargetConfig
        The plate's start position and motion ("static" or "arm").

    Returns
    -------
    (9,) ndarray
        [p_WO (m), v_WO (m/s), a_WO (m/s²)] of LED 1 (the origin of O), in W.
    """
    out = np.zeros(TARGET_STATE_SIZE)
    out[TARGET_STATE.p_WO] = target.p_WO_m
    if target.motion == "arm":
        dp, v, a = arm_offset(t, target)
        out[TARGET_STATE.p_WO] += dp
        out[TARGET_STATE.v_WO] = v
        out[TARGET_STATE.a_WO] = a
    return out


def phase_times(target: TargetConfig, duration: float) -> list[float]:
    """Every time the arm profile changes phase (and 0, and a time past `duration`).

    Parameters
    ----------
    target : TargetConfig
        The plate's motion (only "arm" with a nonzero stroke has phases), its limits, dwell
        and start times.
    duration : float
        Simulated duration to cover, s.

    Returns
    -------
    list of float
        Sorted, distinct times, s: 0, the arm's start and phase changes up to past
        `duration`, and a last time at least 1 s past `duration`.
    """
    times = [0.0]
    stroke = float(np.linalg.norm(target.stroke_m))
    if target.motion == "arm" and stroke > 0.0:
        leg = trapezoid_leg(stroke, target.v_max_mps, target.a_max_mps2)
        pieces = [leg.t_accel, leg.t_cruise, leg.t_accel, target.dwell_s] * 2
        t = target.start_s
        times.append(t)
        while t <= duration:
            for dt in pieces:
                if dt > 0.0:
                    t += dt
                    times.append(t)
    times.append(max(times[-1], duration) + 1.0)
    return sorted(set(times))


def target_trajectory(target: TargetConfig, duration: float) -> PiecewisePolynomial:
    """p_WO(t) as an exact piecewise-quadratic trajectory up to past `duration`.

    Cubic Hermite interpolation through the exact position and velocity at every phase
    change reproduces each quadratic piece exactly, so a C++ TrajectorySource can give
    [p, v, a] without a Python callback.

    Parameters
    ----------
    target : TargetConfig
        The plate's start position and motion.
    duration : float
        Simulated duration to cover, s.

    Returns
    -------
    PiecewisePolynomial
        p_WO(t) (3 rows, m, in W) with breaks at `phase_times`; its derivatives are v_WO
        (m/s) and a_WO (m/s²).
    """
    breaks = phase_times(target, duration)
    kin = np.array([target_kinematics(t, target) for t in breaks])
    return PiecewisePolynomial.CubicHermite(breaks, kin[:, TARGET_STATE.p_WO].T, kin[:, TARGET_STATE.v_WO].T)
