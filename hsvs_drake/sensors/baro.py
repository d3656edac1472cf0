"""The barometric altimeter and the height / vertical-velocity complementary filter that
fuses it with the IMU: the world reference the target-lost failsafe brakes against."""

from __future__ import annotations

import numpy as np

from hsvs_drake.config import BaroConfig
from hsvs_drake.seeding import SeededSystem
from hsvs_drake.world.plant import PLANT_STATE_SIZE, STATE_P_WB

_STREAM = 0xBA20  # the barometer's own random stream, beside the camera's and the IMU's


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
    height += (v_up + 3.0 * w * e) * dt
    v_up += (a_up - bias_up + 3.0 * w * w * e) * dt
    bias_up -= w * w * w * e * dt
    return height, v_up, bias_up


class Barometer(SeededSystem):
    """The vehicle's height as a barometer reports it, at `rate_hz`, with white noise.

    .. pydrake_system::

        name: Barometer
        input_ports:
        - plant_state
        output_ports:
        - height

    ``height`` (m, world z up, plus noise of `noise_m`) is held between samples. The
    noise of sample k is drawn from (seed, stream, k), the seed a numeric parameter in
    the Context (`set_seed`), so reruns and reseeded contexts give the same samples.
    """

    def __init__(self, config: BaroConfig, seed: int):
        super().__init__()
        self._noise = config.noise_m
        self._rate = config.rate_hz
        self._seed = self.DeclareSeedParameter(seed)
        self._plant_state = self.DeclareVectorInputPort("plant_state", PLANT_STATE_SIZE)
        self._height = self.DeclareDiscreteState(1)
        self.DeclareStateOutputPort("height", self._height)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / config.rate_hz, 0.0, self._sample)
        self.DeclareInitializationDiscreteUpdateEvent(self._sample)

    def _sample(self, context, discrete_state) -> None:
        k = int(round(context.get_time() * self._rate))
        seed = self.get_seed(context)
        noise = self._noise * np.random.default_rng([seed, _STREAM, k]).standard_normal()
        z = self._plant_state.Eval(context)[STATE_P_WB][2]
        discrete_state.get_mutable_vector(int(self._height)).SetAtIndex(0, z + noise)
