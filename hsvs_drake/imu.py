"""The IMU: Drake's Accelerometer and Gyroscope on the body, sampled with noise.

`ImuSampler` adds, to the ideal signals, white noise, a bias random walk and a turn-on
bias, and saturates. All random draws for the run are made at construction from the
seed and looked up by sample index, so the system holds no random state and a scenario
with a seed always gives the same IMU samples.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.sensors import Accelerometer

from hsvs_drake.config import ImuConfig
from hsvs_drake.frames import GRAVITY

IMU_SIZE = 6  # [specific force f_B (m/s²), body rate w_B (rad/s)]


def imu_noise_sequences(imu: ImuConfig, duration_s: float, seed: int) -> np.ndarray:
    """(N, 6) additive error per sample: bias (turn-on + random walk) + white noise."""
    n = int(math.ceil(duration_s * imu.rate_hz)) + 2
    rng = np.random.default_rng([seed, 0x1A0])
    dt = 1.0 / imu.rate_hz
    white = (
        rng.standard_normal((n, 6))
        * np.repeat([imu.accel_noise_density, imu.gyro_noise_density], 3)
        / math.sqrt(dt)
    )
    walk = (
        rng.standard_normal((n, 6))
        * np.repeat([imu.accel_bias_random_walk, imu.gyro_bias_random_walk], 3)
        * math.sqrt(dt)
    )
    turn_on = rng.standard_normal(6) * np.repeat([imu.accel_turn_on_bias, imu.gyro_turn_on_bias], 3)
    bias = turn_on + np.cumsum(walk, axis=0) - walk[0]
    return bias + white


class ImuSampler(LeafSystem):
    """The IMU as the flight controller reads it: ideal signals plus errors, saturated.

    .. pydrake_system::

        name: ImuSampler
        input_ports:
        - specific_force
        - angular_velocity
        output_ports:
        - imu

    ``imu`` is [f_B (m/s²), w_B (rad/s)]; the error added at time t is that of sample
    round(t · rate_hz), so a consumer sampling at the IMU rate reads one IMU sample per
    tick. Errors past the planned duration repeat the last one.
    """

    def __init__(self, imu: ImuConfig, duration_s: float, seed: int):
        super().__init__()
        self._rate = imu.rate_hz
        self._errors = imu_noise_sequences(imu, duration_s, seed)
        self._limit = np.repeat([imu.accel_saturation, imu.gyro_saturation], 3)
        self._force = self.DeclareVectorInputPort("specific_force", 3)
        self._rates = self.DeclareVectorInputPort("angular_velocity", 3)
        self.DeclareVectorOutputPort("imu", BasicVector(IMU_SIZE), self._calc)

    def _calc(self, context, output) -> None:
        k = min(int(round(context.get_time() * self._rate)), len(self._errors) - 1)
        ideal = np.concatenate([self._force.Eval(context), self._rates.Eval(context)])
        output.SetFromVector(np.clip(ideal + self._errors[k], -self._limit, self._limit))


def add_imu(builder: DiagramBuilder, quad, imu: ImuConfig, duration_s: float, seed: int) -> ImuSampler:
    """Accelerometer (C++) at the CoM, the existing ideal gyro, and the noisy sampler."""
    accel = builder.AddNamedSystem(
        "accelerometer", Accelerometer(quad.body, RigidTransform(), [0.0, 0.0, -GRAVITY])
    )
    builder.Connect(quad.plant.get_body_poses_output_port(), accel.get_body_poses_input_port())
    builder.Connect(
        quad.plant.get_body_spatial_velocities_output_port(), accel.get_body_velocities_input_port()
    )
    builder.Connect(
        quad.plant.get_body_spatial_accelerations_output_port(), accel.get_body_accelerations_input_port()
    )
    sampler = builder.AddNamedSystem("imu", ImuSampler(imu, duration_s, seed))
    builder.Connect(accel.get_measurement_output_port(), sampler.GetInputPort("specific_force"))
    builder.Connect(quad.gyro.get_measurement_output_port(), sampler.GetInputPort("angular_velocity"))
    return sampler
