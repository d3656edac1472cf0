"""The IMU: Drake's Accelerometer and Gyroscope on the body, sampled with noise.

`ImuSampler` adds, to the ideal signals, white noise, a bias random walk and a turn-on
bias, and saturates. The seed is a numeric parameter in the Context; an initialization
event draws the whole run's errors from it into the Context's abstract state, where the
output looks them up by sample index. So the system keeps nothing on `self`, and one
built diagram gives, for a seed, the IMU samples a rebuilt one would.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import BasicVector, DiagramBuilder, InputPort, OutputPort
from pydrake.systems.sensors import Accelerometer, Gyroscope

from hsvs_drake.config import ImuConfig
from hsvs_drake.geometry.frames import GRAVITY
from hsvs_drake.geometry.vectors import VectorLayout
from hsvs_drake.seeding import SeededSystem, stream

IMU = VectorLayout("imu", f_B=3, w_B=3)  # [specific force (m/s²), body rate (rad/s)], in B


def imu_noise_sequences(imu: ImuConfig, duration_s: float, seed: int, label: str = "imu") -> np.ndarray:
    """(N, 6) additive error per sample: bias (turn-on + random walk) + white noise.

    Parameters
    ----------
    imu : ImuConfig
        Rate (Hz), noise densities, bias random walks and turn-on bias sigmas.
    duration_s : float
        Duration to cover, s.
    seed : int
        Seed of the draw.
    label : str, optional
        The streams' label (the IMU system's name): ``LABEL/white``, ``/walk``, ``/turn_on``.

    Returns
    -------
    (N, 6) ndarray
        N = ceil(duration_s · rate_hz) + 2 rows, row k the error of the sample at
        t = k / rate_hz: [accelerometer x, y, z (m/s²), gyro x, y, z (rad/s)], in B.
    """
    n = int(math.ceil(duration_s * imu.rate_hz)) + 2
    # One stream per kind of error, each filled sample by sample: a longer run draws the
    # same errors for the samples a shorter one has (its first seconds are the same run).
    white_rng, walk_rng = (stream(seed, f"{label}/{use}") for use in ("white", "walk"))
    dt = 1.0 / imu.rate_hz
    white = (
        white_rng.standard_normal((n, 6))
        * np.repeat([imu.accel_noise_density, imu.gyro_noise_density], 3)
        / math.sqrt(dt)
    )
    walk = (
        walk_rng.standard_normal((n, 6))
        * np.repeat([imu.accel_bias_random_walk, imu.gyro_bias_random_walk], 3)
        * math.sqrt(dt)
    )
    bias = turn_on_bias(imu, seed, label) + np.cumsum(walk, axis=0) - walk[0]
    return bias + white


def turn_on_bias(imu: ImuConfig, seed: int, label: str = "imu") -> np.ndarray:
    """The bias of the first sample: [accelerometer (m/s²), gyro (rad/s)], in B, (6,), as
    `imu_noise_sequences` draws it for `seed` and `label` (what a calibration at rest
    before the run would measure, less its own error)."""
    turn_on_rng = stream(seed, f"{label}/turn_on")
    return turn_on_rng.standard_normal(6) * np.repeat([imu.accel_turn_on_bias, imu.gyro_turn_on_bias], 3)


class ImuSampler(SeededSystem):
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
        self._config = imu
        self._duration = duration_s
        self._rate = imu.rate_hz
        self._limit = np.repeat([imu.accel_saturation, imu.gyro_saturation], 3)
        self._seed = self.DeclareSeedParameter(seed)
        self._errors = self.DeclareAbstractState(AbstractValue.Make(np.zeros((1, IMU.size))))
        self._force = self.DeclareVectorInputPort("specific_force", 3)
        self._rates = self.DeclareVectorInputPort("angular_velocity", 3)
        self.DeclareVectorOutputPort("imu", BasicVector(IMU.size), self._calc)
        # The gyro alone, for the rate loop: it does not wait on the accelerometer, whose
        # specific force needs the plant's accelerations (a forward-dynamics solve).
        self.DeclareVectorOutputPort(
            "gyro",
            BasicVector(3),
            self._calc_gyro,
            {self.time_ticket(), self._rates.ticket(), self.abstract_state_ticket(self._errors)},
        )
        self.DeclareInitializationUnrestrictedUpdateEvent(self._draw_errors)

    def _draw_errors(self, context, state) -> None:
        seed = self.get_seed(context)
        errors = imu_noise_sequences(self._config, self._duration, seed, self.get_name())
        state.get_mutable_abstract_state(int(self._errors)).set_value(errors)

    def _calc_gyro(self, context, output) -> None:
        errors = context.get_abstract_state(int(self._errors)).get_value()
        k = min(int(round(context.get_time() * self._rate)), len(errors) - 1)
        limit = self._limit[IMU.w_B]
        output.SetFromVector(np.clip(self._rates.Eval(context) + errors[k, IMU.w_B], -limit, limit))

    def _calc(self, context, output) -> None:
        errors = context.get_abstract_state(int(self._errors)).get_value()
        k = min(int(round(context.get_time() * self._rate)), len(errors) - 1)
        ideal = np.concatenate([self._force.Eval(context), self._rates.Eval(context)])
        output.SetFromVector(np.clip(ideal + errors[k], -self._limit, self._limit))


def add_imu(
    builder: DiagramBuilder,
    quad,
    imu: ImuConfig,
    duration_s: float,
    seed: int,
    R_BS: np.ndarray | None = None,
    connect: Callable[[OutputPort, InputPort], None] | None = None,
) -> ImuSampler:
    """Accelerometer and gyroscope (C++) at the CoM, mounted as `R_BS`, and the noisy sampler.

    Parameters
    ----------
    builder : DiagramBuilder
        The builder holding the quadrotor.
    quad : Quadrotor
        What `add_quadrotor` added (plant, body, gyro).
    imu : ImuConfig
        Rate, noise and saturation of the IMU.
    duration_s : float
        The run's duration, s (errors are drawn for it).
    seed : int
        Seed of the IMU's errors (a numeric parameter; see `ImuSampler.set_seed`).
    R_BS : (3, 3) ndarray, optional
        The IMU's true mounting in B (default: aligned with B, as the EKF assumes).
    connect : callable, optional
        How the sensors are connected to the sampler (default `builder.Connect`; the
        loop passes its checked `Wiring.connect`).

    Returns
    -------
    ImuSampler
        The system named "imu"; its ``imu`` output is [f_B (m/s²), w_B (rad/s)], in B.
    """
    X_BS = RigidTransform() if R_BS is None else RigidTransform(RotationMatrix(R_BS), np.zeros(3))
    accel = builder.AddNamedSystem("accelerometer", Accelerometer(quad.body, X_BS, [0.0, 0.0, -GRAVITY]))
    gyro = builder.AddNamedSystem("imu_gyro", Gyroscope(quad.body, X_BS))
    builder.Connect(quad.plant.get_body_poses_output_port(), gyro.get_body_poses_input_port())
    builder.Connect(
        quad.plant.get_body_spatial_velocities_output_port(), gyro.get_body_velocities_input_port()
    )
    builder.Connect(quad.plant.get_body_poses_output_port(), accel.get_body_poses_input_port())
    builder.Connect(
        quad.plant.get_body_spatial_velocities_output_port(), accel.get_body_velocities_input_port()
    )
    builder.Connect(
        quad.plant.get_body_spatial_accelerations_output_port(), accel.get_body_accelerations_input_port()
    )
    sampler = builder.AddNamedSystem("imu", ImuSampler(imu, duration_s, seed))
    connect = connect or builder.Connect
    connect(accel.get_measurement_output_port(), sampler.GetInputPort("specific_force"))
    connect(gyro.get_measurement_output_port(), sampler.GetInputPort("angular_velocity"))
    return sampler
