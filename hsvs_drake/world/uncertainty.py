"""The true world against what the onboard software assumes (the `uncertainty:` section).

`true_world(scenario, seed)` applies each fixed offset and each `_sigma` dispersion
(drawn per seed) to the nominal configuration and returns what the renderer, the plant
and the IMU use; the estimator, the EKF and the controllers keep the scenario's nominal
values. Every dispersion's unit normal is drawn in a fixed order whether or not its
sigma is zero, so a source switched on alone gets the same draw as among all of them
(the error budget compares like with like).
"""

from __future__ import annotations

import copy
import dataclasses as dc
import math
from dataclasses import dataclass

import numpy as np
from pydrake.math import RollPitchYaw, RotationMatrix

from hsvs_drake.config import CameraConfig, Scenario, UncertaintyConfig, VehicleConfig
from hsvs_drake.seeding import stream
from hsvs_drake.sensors.camera_model import R_BC, CameraModel


@dataclass
class TrueWorld:
    """What the world is, where it differs from the model."""

    vehicle: VehicleConfig  # the plant's true mass, inertia, thrust coefficient, motor lag
    thrust_ratio: float  # produced thrust (and drag moment) per commanded newton, -
    camera: CameraConfig  # true p_BC
    camera_model: CameraModel  # true intrinsics
    R_BC: np.ndarray  # true camera mounting (3, 3)
    led_positions_O: np.ndarray  # (4, 3) m, the LEDs where they really are on the plate
    camera_time_offset_s: float  # camera clock minus IMU clock, s
    R_BS_imu: np.ndarray  # true IMU mounting (3, 3)


MIN_FACTOR = 0.1  # a drawn mass, inertia, thrust or motor lag is at least 10% of nominal


def physical_inertia(moments: list[float]) -> list[float]:
    """Principal moments clipped so that each is at most the sum of the other two (a
    rigid body's triangle inequality), which independent per-axis draws can break."""
    m = list(moments)
    for i in range(3):
        others = sum(m) - m[i]
        m[i] = min(m[i], 0.999 * others)
    return m


def rotation_from_rpy_deg(rpy_deg) -> np.ndarray:
    """Rotation about B's axes by roll, pitch, yaw (deg), Drake's RollPitchYaw convention.

    Parameters
    ----------
    rpy_deg : sequence of 3 floats
        Roll, pitch and yaw, deg.

    Returns
    -------
    (3, 3) ndarray
        The rotation matrix (e.g. R_BB' of a mounting error).
    """
    return RotationMatrix(RollPitchYaw(*(math.radians(a) for a in rpy_deg))).matrix()


# The order of the unit normals drawn for one seed (never reorder: it fixes the draws).
_DRAWS = (
    ("camera_rotation", 3),
    ("camera_offset", 3),
    ("focal_length", 1),
    ("principal_point", 2),
    ("distortion_k1", 1),
    ("led_position", 12),
    ("time_offset", 1),
    ("imu_rotation", 3),
    ("mass", 1),
    ("inertia", 3),
    ("thrust_coefficient", 1),
    ("motor_time_constant", 1),
)


def _unit_draws(seed: int) -> dict[str, np.ndarray]:
    rng = stream(seed, "true_world")
    return {name: rng.standard_normal(n) for name, n in _DRAWS}


def true_world(scenario: Scenario, seed: int | None = None) -> TrueWorld:
    """The true world of a scenario for one seed (default: the scenario's).

    Parameters
    ----------
    scenario : Scenario
        Nominal configuration and its `uncertainty` section.
    seed : int, optional
        Draws the dispersions; default `scenario.simulation.seed`.

    Returns
    -------
    TrueWorld
        Equal to the nominal model when every uncertainty field is zero.
    """
    u: UncertaintyConfig = scenario.uncertainty
    z = _unit_draws(scenario.simulation.seed if seed is None else seed)

    def pct(fixed: float, sigma: float, draw) -> float:
        # A far tail draw must still be a vehicle: at least a tenth of the nominal.
        return max(1.0 + (fixed + sigma * float(draw[0])) / 100.0, MIN_FACTOR)

    vehicle = copy.deepcopy(scenario.vehicle)
    vehicle.mass_kg *= pct(u.mass_percent, u.mass_sigma_percent, z["mass"])
    vehicle.inertia_kgm2 = physical_inertia(
        [
            I * pct(u.inertia_percent, u.inertia_sigma_percent, [d])
            for I, d in zip(vehicle.inertia_kgm2, z["inertia"])
        ]
    )
    vehicle.motor_time_constant_s *= pct(
        u.motor_time_constant_percent, u.motor_time_constant_sigma_percent, z["motor_time_constant"]
    )
    thrust_ratio = pct(
        u.thrust_coefficient_percent, u.thrust_coefficient_sigma_percent, z["thrust_coefficient"]
    )

    camera = copy.deepcopy(scenario.camera)
    offset_mm = np.asarray(u.camera_offset_mm) + u.camera_offset_sigma_mm * z["camera_offset"]
    camera.p_BC_m = (np.asarray(camera.p_BC_m) + offset_mm / 1000.0).tolist()
    camera.focal_length_mm *= pct(u.focal_length_percent, u.focal_length_sigma_percent, z["focal_length"])
    camera.distortion_k1 += u.distortion_k1 + u.distortion_k1_sigma * float(z["distortion_k1"][0])
    model = CameraModel.from_config(camera)
    pp = np.asarray(u.principal_point_px) + u.principal_point_sigma_px * z["principal_point"]
    model = dc.replace(model, cx=model.cx + float(pp[0]), cy=model.cy + float(pp[1]))

    rotation = np.asarray(u.camera_rotation_deg) + u.camera_rotation_sigma_deg * z["camera_rotation"]
    imu_rotation = np.asarray(u.imu_rotation_deg) + u.imu_rotation_sigma_deg * z["imu_rotation"]
    leds_O = np.asarray(scenario.target.led_positions_m, float)  # the plate as designed
    leds = leds_O + u.led_position_sigma_mm / 1000.0 * z["led_position"].reshape(4, 3)
    time_offset_ms = u.camera_imu_time_offset_ms + u.camera_imu_time_offset_sigma_ms * float(
        z["time_offset"][0]
    )
    return TrueWorld(
        vehicle=vehicle,
        thrust_ratio=thrust_ratio,
        camera=camera,
        camera_model=model,
        R_BC=rotation_from_rpy_deg(rotation) @ R_BC,
        led_positions_O=leds,
        camera_time_offset_s=time_offset_ms / 1000.0,
        R_BS_imu=rotation_from_rpy_deg(imu_rotation),
    )


def has_dispersion(u: UncertaintyConfig) -> bool:
    """Whether any `_sigma` field is non-zero (the true world then depends on the seed).

    Parameters
    ----------
    u : UncertaintyConfig
        The `uncertainty:` section.

    Returns
    -------
    bool
        True if any `_sigma` field (a scalar, or a list by its largest magnitude) is non-zero.
    """
    return any(
        (v if isinstance(v, (int, float)) else max(abs(x) for x in v)) != 0
        for f in dc.fields(u)
        if f.name.endswith("_sigma") or "_sigma_" in f.name
        for v in [getattr(u, f.name)]
    )
