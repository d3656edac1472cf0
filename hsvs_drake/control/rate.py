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
    """Numeric form of the rate part of ControllerConfig: per body axis [roll, pitch,
    yaw], as plain floats (the 1 kHz loop's arithmetic on floats beats numpy's on
    3-vectors)."""

    inertia: tuple[float, float, float]  # kg·m², diagonal of J
    kp: tuple[float, float, float]  # 1/s, MC_ROLLRATE_P, MC_PITCHRATE_P, MC_YAWRATE_P
    ki: tuple[float, float, float]  # 1/s², MC_ROLLRATE_I, MC_PITCHRATE_I, MC_YAWRATE_I
    kd: tuple[float, float, float]  # -, MC_ROLLRATE_D, MC_PITCHRATE_D, MC_YAWRATE_D
    integrator_limit: tuple[float, float, float]  # rad/s², MC_RR_INT_LIM, MC_PR_INT_LIM, MC_YR_INT_LIM

    @staticmethod
    def from_config(c: ControllerConfig, v: VehicleConfig) -> RateGains:
        def floats(values: list[float]) -> tuple[float, float, float]:
            x, y, z = (float(value) for value in values)
            return x, y, z

        return RateGains(
            floats(v.inertia_kgm2),
            floats(c.kp_rate),
            floats(c.ki_rate),
            floats(c.kd_rate),
            floats(c.rate_integrator_limit),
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
    grow further that way. Written per axis in floats: this runs at 1 kHz, and plain
    numpy would cost ~5% more of a simulated second (benchmarks/fast_paths.py).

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
    w_sp, w, w_prev, w_int, sat = (as_floats(v) for v in (rate_sp, rate, rate_prev, integral, saturation))
    torque, new_integral = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    for i in range(3):
        error = w_sp[i] - w[i]
        # ω̇_sp = K_p e + ∫ - K_d (ω - ω_prev) / dt: D on the measurement, no setpoint kick
        angular_acc = g.kp[i] * error + w_int[i] - g.kd[i] * (w[i] - w_prev[i]) / dt
        torque[i] = g.inertia[i] * angular_acc  # τ = J ω̇_sp
        if sat[i] * error > 0:
            d_int = 0.0  # the mixer is saturated that way: do not wind up further
        else:
            # PX4: i_factor = max(0, 1 - (e / 400°/s)²); ∫ += i_factor K_i e dt
            i_factor = max(0.0, 1.0 - (error / _I_FACTOR_RATE) ** 2)
            d_int = i_factor * g.ki[i] * error * dt
        limit = g.integrator_limit[i]
        new_integral[i] = min(max(w_int[i] + d_int, -limit), limit)
    return torque, new_integral


@dataclass(frozen=True)
class Mixer:
    """Quad-X allocation with per-rotor limits; plain floats for the 1 kHz loop."""

    A: tuple[tuple[float, ...], ...]  # 4×4 rows, [F (N), τ (N·m)] = A f
    A_inv: tuple[tuple[float, ...], ...]  # 4×4 rows, f = A⁻¹ [F, τ]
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
        """Rotor thrusts in [f_min, f_max] (N) for a collective thrust (N) and torque (N·m).

        Sequential desaturation: roll/pitch are kept by shifting the collective thrust
        (or, if their spread alone exceeds the thrust range, scaled down); yaw gets what
        is left.

        Parameters
        ----------
        thrust : float
            Collective thrust demand, N.
        tx, ty, tz : float
            Torque demand [τ_x, τ_y, τ_z] in B, N·m.

        Returns
        -------
        rotor_thrusts : list of 4 floats
            Thrusts of rotors 1-4 (PX4 quad-X numbering), N, each in [f_min, f_max].
        saturation : list of 3 floats
            Per torque axis: +1 / -1 if the torque could not be delivered in the positive
            / negative direction, else 0 (as in `rate_control_step`).
        """
        Ai, f_min, f_max = self.A_inv, self.f_min, self.f_max
        # f = A⁻¹ [F, τ_x, τ_y, τ_z]
        f = [a[0] * thrust + a[1] * tx + a[2] * ty + a[3] * tz for a in Ai]
        if f_min <= min(f) and max(f) <= f_max:
            return f, [0.0, 0.0, 0.0]  # the common case: nothing saturates
        # 1. Roll/pitch: f_rp = A⁻¹ [0, τ_x, τ_y, 0], scaled by span / spread if its spread
        # alone exceeds the rotor range f_max - f_min.
        f_rp = [a[1] * tx + a[2] * ty for a in Ai]
        span = f_max - f_min
        spread = max(f_rp) - min(f_rp)
        if spread > span:
            f_rp = [v * (span / spread) for v in f_rp]
        # 2. Collective: f = A⁻¹ [F, 0, 0, 0] + f_rp, shifted down (or up) until it fits,
        # giving up collective thrust to keep roll/pitch.
        f = [a[0] * thrust + r for a, r in zip(Ai, f_rp)]
        above, below = max(f) - f_max, f_min - min(f)
        if above > 0:
            f = [v - above for v in f]
        elif below > 0:
            f = [v + below for v in f]
        # 3. Yaw last: f += k A⁻¹ [0, 0, 0, τ_z], k in [0, 1] the largest that fits every rotor.
        f_yaw = [a[3] * tz for a in Ai]
        k = 1.0
        for fi, fy in zip(f, f_yaw):
            if fy > 1e-12:
                k = min(k, (f_max - fi) / fy)
            elif fy < -1e-12:
                k = min(k, (f_min - fi) / fy)
        k = max(k, 0.0)
        f = [min(max(fi + k * fy, f_min), f_max) for fi, fy in zip(f, f_yaw)]
        return f, self._saturation(f, (tx, ty, tz))

    def _saturation(self, f: list[float], torque: tuple[float, float, float]) -> list[float]:
        """Per torque axis, the sign of what `f` fails to deliver: τ - (A f)_τ, beyond 1e-9."""
        flags = []
        for row, demand in zip(self.A[1:], torque):
            missing = demand - (row[0] * f[0] + row[1] * f[1] + row[2] * f[2] + row[3] * f[3])
            tol = 1e-9 * (1.0 + abs(demand))
            flags.append(1.0 if missing > tol else (-1.0 if missing < -tol else 0.0))
        return flags


class RateController(LeafSystem):
    """Body-rate PID and mixer at `rate_rate_hz`.

    .. pydrake_system::

        name: RateController
        input_ports:
        - rate_setpoint
        - body_rates
        output_ports:
        - rotor_thrust_cmd

    - ``rate_setpoint``: `RATE_SETPOINT`, [body-rate setpoint w_B (rad/s, B), collective
      thrust (N)].
    - ``body_rates``: the measured body rates (the gyro, or the true rates), rad/s, in B.
    - ``rotor_thrust_cmd``: the commanded thrusts of rotors 1-4 (PX4 quad-X numbering), N,
      each in [f_min, f_max]; state, held between ticks.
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
