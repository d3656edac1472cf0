"""The body-rate PID written plainly in numpy: the oracle `rate_control_step`'s 1 kHz
float path is tested against (tests/test_fast_paths.py) and benchmarked against
(benchmarks/fast_paths.py). The position/velocity loop has no such twin: the package
runs its one numpy version, tested against hand-derived values (tests/test_control.py).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from hsvs_drake.control.rate import RateGains

# PX4 RateControl: i_factor = max(0, 1 - (e / radians(400))²)
I_FACTOR_RATE = math.radians(400.0)  # rad/s


def rate_control_reference(
    rate_sp: np.ndarray,
    rate: np.ndarray,
    rate_prev: np.ndarray,
    integral: np.ndarray,
    saturation: np.ndarray,
    g: RateGains,
    dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """`rate_control_step` in numpy: (torque [N·m], new integral [rad/s²]).

    Parameters and returns are those of `hsvs_drake.control.rate.rate_control_step`.
    """
    sp, r, rp, it, sat = (
        np.asarray(x, dtype=float) for x in (rate_sp, rate, rate_prev, integral, saturation)
    )
    inertia, kp, ki, kd, limit = _gain_arrays(g)
    e = sp - r
    torque = inertia * (kp * e + it - kd * (r - rp) / dt)  # τ = J (K_p e + ∫ - K_d ω̇)
    d_int = np.maximum(0.0, 1.0 - (e / I_FACTOR_RATE) ** 2) * ki * e * dt
    d_int[sat * e > 0] = 0.0  # no wind-up into a saturated mixer
    return torque, np.clip(it + d_int, -limit, limit)


@functools.cache
def _gain_arrays(g: RateGains) -> tuple[np.ndarray, ...]:
    """The gains as arrays, once per gain set (so a benchmark times the PID, not this)."""
    return tuple(np.asarray(k, dtype=float) for k in (g.inertia, g.kp, g.ki, g.kd, g.integrator_limit))
