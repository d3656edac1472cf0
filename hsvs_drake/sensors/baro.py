"""The barometric altimeter: the height the target-lost failsafe's world velocity is
bounded by (the filter that fuses it with the IMU is `estimation.world_velocity`)."""

from __future__ import annotations

from hsvs_drake.config import BaroConfig
from hsvs_drake.seeding import SeededSystem
from hsvs_drake.world.plant import PLANT_STATE_SIZE, STATE_P_WB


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
        noise = self._noise * self.rng(context, "noise", k).standard_normal()
        z = self._plant_state.Eval(context)[STATE_P_WB][2]
        discrete_state.get_mutable_vector(int(self._height)).SetAtIndex(0, z + noise)
