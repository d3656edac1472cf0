"""Body-rate PID (PX4 RateControl) and the quad-X mixer with sequential desaturation.

Gains are angular accelerations: torque = inertia ⊙ (kp e + integral - kd ω̇). The
mixer keeps attitude authority when rotors saturate: roll/pitch first (shifting the
collective thrust, then scaling roll/pitch if even that cannot fit), yaw last, as
PX4's ControlAllocationSequentialDesaturation does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import LeafSystem

from hsvs_drake.config import ControllerConfig, VehicleConfig
from hsvs_drake.geometry.vectors import VectorLayout, as_floats
from hsvs_drake.world.plant import allocation_matrix

# [body-rate setpoint (rad/s, B), collective thrust (N)]
RATE_SETPOINT = VectorLayout("rate_setpoint", w_B=3, thrust=1)
# [integral (rad/s²), previous rate (rad/s), mixer saturation flags (-1/0/+1), primed]
RATE_MEMORY = VectorLayout("rate_memory", integral=3, rate_prev=3, saturation=3, primed=1)

_I_FACTOR_RATE = math.radians(400.0)  # rad/s, PX4: integrate less when the error is large


@dataclass(frozen=True)
class RateGains:
    inertia: np.ndarray  # kg·m², diagonal
    kp: np.ndarray  # 1/s
    ki: np.ndarray  # 1/s²
    kd: np.ndarray  # -
    integrator_limit: np.ndarray  # rad/s²

    # Plain-float copies for the 1 kHz loop.
    def __post_init__(self) -> None:
        for name in ("inertia", "kp", "ki", "kd"):
            object.__setattr__(self, f"{name}_list", np.asarray(getattr(self, name), float).tolist())
        object.__setattr__(self, "limit_list", np.asarray(self.integrator_limit, float).tolist())

    @staticmethod
    def from_config(c: ControllerConfig, v: VehicleConfig) -> RateGains:
        return RateGains(
            np.array(v.inertia_kgm2),
            np.array(c.kp_rate),
            np.array(c.ki_rate),
            np.array(c.kd_rate),
            np.array(c.rate_integrator_limit),
        )


def rate_control_step(
    rate_sp: np.ndarray,
    rate: np.ndarray,
    rate_prev: np.ndarray,
    integral: np.ndarray,
    saturation: np.ndarray,
    g: RateGains,
    dt: float,
) -> tuple[list[float], list[float]]:
    """One tick: (torque demand [N·m], new integral [rad/s²]) as lists of 3 floats.

    `saturation` holds, per axis, +1 / -1 if the mixer could not deliver the last
    torque in the positive / negative direction, else 0; the integrator then does not
    grow further that way. Written per axis in floats: this runs at 1 kHz.

    Parameters
    ----------
    rate_sp : (3,) array_like
        Body-rate setpoint in B, rad/s.
    rate : (3,) array_like
        Measured body rate (gyro) in B, rad/s.
    rate_prev : (3,) array_like
        The measured rate at the previous tick, rad/s (for the D term).
    integral : (3,) array_like
        Rate-loop integrator, rad/s².
    saturation : (3,) array_like
        The mixer's last saturation flags per torque axis, -1, 0 or +1.
    g : RateGains
        Inertia (kg·m²), gains and integrator limits (rad/s²).
    dt : float
        Rate-loop period, s.

    Returns
    -------
    torque : list of 3 float
        Torque demand [τ_x, τ_y, τ_z] in B, N·m.
    integral : list of 3 float
        The new integrator, rad/s², clamped to ±g.integrator_limit.
    """
    torque = [0.0, 0.0, 0.0]
    new_int = [0.0, 0.0, 0.0]
    sp, r, rp, it, sat = (as_floats(v) for v in (rate_sp, rate, rate_prev, integral, saturation))
    for i in range(3):
        e = sp[i] - r[i]
        acc = g.kp_list[i] * e + it[i] - g.kd_list[i] * (r[i] - rp[i]) / dt
        torque[i] = g.inertia_list[i] * acc
        d_int = 0.0 if sat[i] * e > 0 else max(0.0, 1.0 - (e / _I_FACTOR_RATE) ** 2) * g.ki_list[i] * e * dt
        lim = g.limit_list[i]
        new_int[i] = min(max(it[i] + d_int, -lim), lim)
    return torque, new_int


def rate_control_reference(
    rate_sp: np.ndarray,
    rate: np.ndarray,
    rate_prev: np.ndarray,
    integral: np.ndarray,
    saturation: np.ndarray,
    g: RateGains,
    dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """`rate_control_step` written plainly in numpy: the reference the 1 kHz float path
    is tested (tests/test_fast_paths.py) and benchmarked (benchmarks/fast_paths.py) against.

    Parameters and returns are those of `rate_control_step`.
    """
    sp, r, rp, it, sat = (
        np.asarray(x, dtype=float) for x in (rate_sp, rate, rate_prev, integral, saturation)
    )
    e = sp - r
    torque = g.inertia * (g.kp * e + it - g.kd * (r - rp) / dt)
    d_int = np.maximum(0.0, 1.0 - (e / _I_FACTOR_RATE) ** 2) * g.ki * e * dt
    d_int[sat * e > 0] = 0.0
    return torque, np.clip(it + d_int, -g.integrator_limit, g.integrator_limit)


@dataclass(frozen=True)
class Mixer:
    """Quad-X allocation with per-rotor limits; plain floats for the 1 kHz loop."""

    A: tuple  # 4×4, [F, tau] = A f
    A_inv: tuple  # 4×4
    f_min: float  # N, per rotor
    f_max: float  # N, per rotor

    @staticmethod
    def from_vehicle(v: VehicleConfig) -> Mixer:
        A = allocation_matrix(v.arm_length_m, v.yaw_moment_ratio_m)
        to_tuple = lambda M: tuple(tuple(row) for row in M.tolist())  # noqa: E731
        return Mixer(
            to_tuple(A), to_tuple(np.linalg.inv(A)), v.thrust_min_per_rotor_n, v.thrust_max_per_rotor_n
        )

    def allocate(self, thrust: float, tx: float, ty: float, tz: float) -> tuple[list[float], list[float]]:
        """(rotor thrusts, saturation flags per torque axis); see `mix`."""
        Ai, f_min, f_max = self.A_inv, self.f_min, self.f_max
        f = [a[0] * thrust + a[1] * tx + a[2] * ty + a[3] * tz for a in Ai]
        if f_min <= min(f) and max(f) <= f_max:
            return f, [0.0, 0.0, 0.0]  # the common case: nothing saturates
        f_rp = [a[1] * tx + a[2] * ty for a in Ai]
        span = f_max - f_min
        spread = max(f_rp) - min(f_rp)
        if spread > span:  # not even a collective shift fits: scale roll/pitch down
            f_rp = [v * (span / spread) for v in f_rp]
        f = [a[0] * thrust + r for a, r in zip(Ai, f_rp)]
        hi, lo = max(f) - f_max, f_min - min(f)
        if hi > 0:
            f = [v - hi for v in f]  # give up collective thrust to keep roll/pitch
        elif lo > 0:
            f = [v + lo for v in f]
        f_y = [a[3] * tz for a in Ai]
        k = 1.0
        for fi, fy in zip(f, f_y):
            if fy > 1e-12:
                k = min(k, (f_max - fi) / fy)
            elif fy < -1e-12:
                k = min(k, (f_min - fi) / fy)
        k = max(k, 0.0)
        f = [min(max(fi + k * fy, f_min), f_max) for fi, fy in zip(f, f_y)]
        sat = []
        for row, demand in zip(self.A[1:], (tx, ty, tz)):
            lost = demand - (row[0] * f[0] + row[1] * f[1] + row[2] * f[2] + row[3] * f[3])
            tol = 1e-9 * (1.0 + abs(demand))
            sat.append(1.0 if lost > tol else (-1.0 if lost < -tol else 0.0))
        return f, sat


def mix(thrust: float, torque: np.ndarray, mixer: Mixer) -> tuple[np.ndarray, np.ndarray]:
    """Rotor thrusts in [f_min, f_max] (N) for a collective thrust (N) and torque (N·m).

    Sequential desaturation: roll/pitch are kept by shifting the collective thrust (or,
    if their spread alone exceeds the thrust range, scaled down); yaw gets what is left.
    Returns (rotor thrusts, per-axis saturation flags as in `rate_control_step`).

    Parameters
    ----------
    thrust : float
        Collective thrust demand, N.
    torque : (3,) array_like
        Torque demand [τ_x, τ_y, τ_z] in B, N·m.
    mixer : Mixer
        Allocation matrix and per-rotor limits f_min, f_max (N).

    Returns
    -------
    rotor_thrusts : (4,) ndarray
        Thrusts of rotors 1-4 (PX4 quad-X numbering), N, each in [f_min, f_max].
    saturation : (3,) ndarray
        Per torque axis: +1 / -1 if the torque could not be delivered in the positive /
        negative direction, else 0.
    """
    f, sat = mixer.allocate(float(thrust), *(float(t) for t in torque))
    return np.array(f), np.array(sat)


class RateController(LeafSystem):
    """Body-rate PID and mixer at `rate_rate_hz`.

    .. pydrake_system::

        name: RateController
        input_ports:
        - rate_setpoint
        - body_rates
        output_ports:
        - rotor_thrust_cmd

    ``rate_setpoint`` is [body rates (rad/s), collective thrust (N)]; ``body_rates``
    the gyro (rad/s, B). ``rotor_thrust_cmd`` (N, rotors 1-4) is held between ticks.
    """

    def __init__(self, controller: ControllerConfig, vehicle: VehicleConfig):
        super().__init__()
        self._gains = RateGains.from_config(controller, vehicle)
        self._mixer = Mixer.from_vehicle(vehicle)
        self._dt = 1.0 / controller.rate_rate_hz
        hover = vehicle.hover_thrust_per_rotor_n()
        self._rate_setpoint = self.DeclareVectorInputPort("rate_setpoint", RATE_SETPOINT.size)
        self._body_rates = self.DeclareVectorInputPort("body_rates", 3)
        self._cmd = self.DeclareDiscreteState(np.full(4, hover))
        self._memory = self.DeclareDiscreteState(RATE_MEMORY.size)
        self.DeclareStateOutputPort("rotor_thrust_cmd", self._cmd)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)

    def _update(self, context, discrete_state) -> None:
        M = RATE_MEMORY
        sp = self._rate_setpoint.Eval(context).tolist()
        rate = self._body_rates.Eval(context).tolist()
        mem_vector = discrete_state.get_mutable_value(self._memory)
        mem = mem_vector.tolist()
        rate_prev = mem[M.rate_prev] if mem[M.primed] else rate
        torque, integral = rate_control_step(
            sp[RATE_SETPOINT.w_B], rate, rate_prev, mem[M.integral], mem[M.saturation], self._gains, self._dt
        )
        f, sat = self._mixer.allocate(sp[RATE_SETPOINT.thrust], *torque)
        discrete_state.get_mutable_value(self._cmd)[:] = f
        mem_vector[M.integral] = integral
        mem_vector[M.rate_prev] = rate
        mem_vector[M.saturation] = sat
        mem_vector[M.primed] = 1.0
