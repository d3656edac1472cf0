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
from hsvs_drake.plant import allocation_matrix

_I_FACTOR_RATE = math.radians(400.0)  # rad/s, PX4: integrate less when the error is large


@dataclass(frozen=True)
class RateGains:
    inertia: np.ndarray  # kg·m², diagonal
    kp: np.ndarray  # 1/s
    ki: np.ndarray  # 1/s²
    kd: np.ndarray  # -
    integrator_limit: np.ndarray  # rad/s²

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
) -> tuple[np.ndarray, np.ndarray]:
    """One tick: (torque demand [N·m], new integral [rad/s²]).

    `saturation` holds, per axis, +1 / -1 if the mixer could not deliver the last
    torque in the positive / negative direction, else 0; the integrator then does not
    grow further that way.
    """
    e = rate_sp - rate
    acc = g.kp * e + integral - g.kd * (rate - rate_prev) / dt
    i_factor = np.maximum(0.0, 1.0 - (e / _I_FACTOR_RATE) ** 2)
    d_int = i_factor * g.ki * e * dt
    d_int = np.where(saturation * e > 0, 0.0, d_int)
    integral = np.clip(integral + d_int, -g.integrator_limit, g.integrator_limit)
    return g.inertia * acc, integral


def mix(
    thrust: float,
    torque: np.ndarray,
    A: np.ndarray,
    A_inv: np.ndarray,
    f_min: float,
    f_max: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Rotor thrusts in [f_min, f_max] (N) for a collective thrust and torque demand.

    Returns (rotor thrusts, saturation flags per torque axis as in `rate_control_step`).
    """
    f_t = A_inv[:, 0] * thrust
    f_rp = A_inv[:, 1:3] @ torque[0:2]
    span = f_max - f_min
    spread = f_rp.max() - f_rp.min()
    if spread > span:  # not even a collective shift fits: scale roll/pitch down
        f_rp *= span / spread
    f = f_t + f_rp
    hi, lo = f.max() - f_max, f_min - f.min()
    if hi > 0:
        f -= hi  # give up collective thrust to keep roll/pitch
    elif lo > 0:
        f += lo
    f_y = A_inv[:, 3] * torque[2]
    k = 1.0
    for i in range(4):
        if f_y[i] > 1e-12:
            k = min(k, (f_max - f[i]) / f_y[i])
        elif f_y[i] < -1e-12:
            k = min(k, (f_min - f[i]) / f_y[i])
    f = np.clip(f + max(k, 0.0) * f_y, f_min, f_max)
    achieved = A @ f
    lost = torque - achieved[1:4]
    tol = 1e-9 * (1.0 + np.abs(torque))
    saturation = np.where(lost > tol, 1.0, np.where(lost < -tol, -1.0, 0.0))
    return f, saturation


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
        self._dt = 1.0 / controller.rate_rate_hz
        self._A = allocation_matrix(vehicle.arm_length_m, vehicle.yaw_moment_ratio_m)
        self._A_inv = np.linalg.inv(self._A)
        self._f_min = vehicle.thrust_min_per_rotor_n
        self._f_max = vehicle.thrust_max_per_rotor_n
        hover = vehicle.mass_kg * 9.81 / 4.0
        self._rate_setpoint = self.DeclareVectorInputPort("rate_setpoint", 4)
        self._body_rates = self.DeclareVectorInputPort("body_rates", 3)
        self._cmd = self.DeclareDiscreteState(np.full(4, hover))
        # [integral (3), previous rate (3), saturation flags (3), primed]
        self._memory = self.DeclareDiscreteState(10)
        self.DeclareStateOutputPort("rotor_thrust_cmd", self._cmd)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)

    def _update(self, context, discrete_state) -> None:
        sp = self._rate_setpoint.Eval(context)
        rate = self._body_rates.Eval(context)
        mem = context.get_discrete_state(self._memory).value()
        rate_prev = mem[3:6] if mem[9] else rate
        torque, integral = rate_control_step(sp[0:3], rate, rate_prev, mem[0:3], mem[6:9], self._gains, self._dt)
        f, saturation = mix(sp[3], torque, self._A, self._A_inv, self._f_min, self._f_max)
        discrete_state.set_value(self._cmd, f)
        discrete_state.set_value(self._memory, np.concatenate([integral, rate, saturation, [1.0]]))
