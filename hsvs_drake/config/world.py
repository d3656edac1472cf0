"""Schema of the vehicle and of the world acting on it: the airframe, the wind, and the
true world's departures from what the onboard software assumes (`uncertainty`)."""

import dataclasses as dc
import math

from hsvs_drake.config.rules import (
    ConfigError,
    VectorRule,
    between,
    checked,
    integer,
    short,
    vector,
)
from hsvs_drake.geometry.frames import GRAVITY


@dc.dataclass
class VehicleConfig:
    """The quadrotor: a QAV250 racing frame carrying a Jetson TX2 and a high-speed camera."""

    # The bounds span every multirotor from a 27 g micro quadrotor (Crazyflie: 46 mm arms,
    # ~1.6e-5 kg·m²) to a heavy lifter (tens of kg, metre arms, rotors of a few hundred N),
    # broad around this 250-class frame yet finite: 1e300 m arms or a 1e300 s motor lag
    # were accepted and "held" the start offset with a vehicle that could not move.
    mass_kg: float = checked(0.88, between(0.01, 100.0))  # kg, paper Table 1 (with battery)
    # kg·m², principal moments about FLU body axes. Assumption: a 0.88 kg, 250 mm
    # class frame with the battery and TX2 stacked on the centre plate.
    inertia_kgm2: list[float] = checked(lambda: [0.0045, 0.0045, 0.0075], vector(3, between(1e-6, 100.0)))
    # m, centre to motor axis (250 mm motor to motor)
    arm_length_m: float = checked(0.125, between(0.01, 2.0))
    # N, per rotor. Assumption: 2205-class motor on 5" props at 4S, thrust/weight ~2.5.
    thrust_max_per_rotor_n: float = checked(5.5, between(0.0, 1000.0, "(]"))
    # N, idle thrust per rotor (assumption)
    thrust_min_per_rotor_n: float = checked(0.1, between(0.0, 1000.0))
    # m, rotor drag torque per newton of thrust (assumption, 5" props); from 1 mm (0 leaves
    # yaw uncontrollable: the mixer's allocation was singular, a LinAlgError) to 0.5 m, 30
    # times this one's
    yaw_moment_ratio_m: float = checked(0.016, between(0.001, 0.5))
    # s, first-order thrust lag (assumption); from 5 ms, a quarter of this rotor's, to 1 s,
    # past a heavy lifter's (a 1 s lag already diverges under these gains). At least
    # simulation.max_step_s too (`Scenario.check_together`): 0.1 ms integrated at 1 ms
    # overflowed.
    motor_time_constant_s: float = checked(0.02, between(0.005, 1.0))
    # 1/s, rotor drag per unit mass along B_x, B_y: F = -m R diag(d_x, d_y, 0) Rᵀ v_rel
    # (Faessler, Franchi, Scaramuzza, RA-L 2018, identified about 0.5 and 0.4 1/s on a
    # 0.7 kg quadrotor). 0: no drag, the paper-reproduction scenarios' idealisation.
    rotor_drag_per_s: list[float] = checked(lambda: [0.0, 0.0], vector(2, between(0.0, 10.0)))
    # m², C_d · A of the airframe for quadratic body drag (a 250-class frame with its
    # camera and battery: C_d ≈ 1 over ≈ 0.01 m² frontal area, assumption). 0: none.
    body_drag_area_m2: float = checked(0.0, between(0.0, 1.0))

    def has_drag(self) -> bool:
        """Whether the airframe has any drag coefficient (else wind cannot act on it)."""
        return any(d > 0 for d in self.rotor_drag_per_s) or self.body_drag_area_m2 > 0

    def hover_thrust_n(self) -> float:
        """Collective thrust (N) that holds the vehicle's weight."""
        return self.mass_kg * GRAVITY

    def hover_thrust_per_rotor_n(self) -> float:
        """Per-rotor thrust (N) at hover."""
        return self.hover_thrust_n() / 4.0

    def check_together(self, where: str) -> None:
        moments = self.inertia_kgm2
        for i in range(3):
            others = [moments[j] for j in range(3) if j != i]
            if moments[i] > sum(others):  # Drake's RotationalInertia refuses it (IsPhysicallyValid)
                raise ConfigError(
                    f"{where}inertia_kgm2: {short(moments)} is no rigid body's; each principal moment must be at"
                    f" most the sum of the other two ({moments[i]:g} > {others[0]:g} + {others[1]:g})"
                )
        if self.thrust_min_per_rotor_n >= self.thrust_max_per_rotor_n:
            raise ConfigError(f"{where}thrust_min_per_rotor_n: must be below {where}thrust_max_per_rotor_n")
        hover = self.hover_thrust_per_rotor_n()
        if not (self.thrust_min_per_rotor_n < hover < self.thrust_max_per_rotor_n):
            raise ConfigError(
                f"{where}thrust_max_per_rotor_n: hover needs {hover:.3f} N per rotor, "
                "which must lie strictly between the per-rotor thrust limits"
            )


@dc.dataclass
class WindConfig:
    """Wind in W at the vehicle: a mean and Dryden turbulence (MIL-HDBK-1797 forms)."""

    mean_mps: list[float] = checked(lambda: [0.0, 0.0, 0.0], vector(3, between(-20.0, 20.0)))  # m/s, in W
    # m/s, std of the turbulence along the mean wind (u), across it (v) and up (w)
    turbulence_sigma_mps: list[float] = checked(lambda: [0.0, 0.0, 0.0], vector(3, between(0.0, 20.0)))
    # s, L/V of the Dryden forms: a hovering vehicle has no airspeed to divide by
    correlation_time_s: float = checked(1.0, between(0.01, 1000.0))
    rate_hz: int = checked(100, integer(1, 10_000, "rate in Hz"))  # Hz, turbulence filter update rate
    air_density_kgm3: float = checked(1.2, between(0.1, 2.0))  # kg/m³, indoor air at sea level

    def blows(self) -> bool:
        """Whether there is any wind: a non-zero mean or turbulence."""
        return any(v != 0 for v in self.mean_mps) or any(v != 0 for v in self.turbulence_sigma_mps)

    def check_together(self, where: str) -> None:
        speed = math.sqrt(sum(v * v for v in self.mean_mps))
        if speed > 20.0:
            raise ConfigError(
                f"{where}mean_mps: {speed:.1f} m/s is not allowed; the mean wind must be at most 20 m/s"
            )
        if any(s > 0 for s in self.turbulence_sigma_mps) and self.rate_hz * self.correlation_time_s < 2.0:
            raise ConfigError(
                f"{where}rate_hz: {self.rate_hz} is not allowed; must give at least 2 samples per correlation time"
            )


def _degrees(limit: float) -> VectorRule:
    return vector(3, between(-limit, limit))


@dc.dataclass
class UncertaintyConfig:
    """The true world minus what the onboard software assumes: fixed offsets and, in the
    `_sigma` twins, dispersions drawn per seed. The renderer, the plant and the IMU use
    the true values; the estimator, the EKF and the controllers the nominal ones."""

    # deg, true camera mounting relative to the nominal, roll/pitch/yaw about B's axes
    camera_rotation_deg: list[float] = checked(lambda: [0.0, 0.0, 0.0], _degrees(10.0))
    camera_rotation_sigma_deg: float = checked(0.0, between(0.0, 10.0))  # deg, per axis
    # mm, true camera position minus the nominal p_BC, in B
    camera_offset_mm: list[float] = checked(lambda: [0.0, 0.0, 0.0], vector(3, between(-50.0, 50.0)))
    camera_offset_sigma_mm: float = checked(0.0, between(0.0, 50.0))  # mm, per axis
    focal_length_percent: float = checked(0.0, between(-20.0, 20.0))  # %, true minus nominal focal length
    focal_length_sigma_percent: float = checked(0.0, between(0.0, 20.0))  # %
    # px, true principal point minus the nominal (the image centre)
    principal_point_px: list[float] = checked(lambda: [0.0, 0.0], vector(2, between(-50.0, 50.0)))
    principal_point_sigma_px: float = checked(0.0, between(0.0, 50.0))  # px, per axis
    distortion_k1: float = checked(0.0, between(-1.0, 1.0))  # -, true minus nominal radial k1
    distortion_k1_sigma: float = checked(0.0, between(0.0, 1.0))  # -
    led_position_sigma_mm: float = checked(0.0, between(0.0, 20.0))  # mm, per LED and axis, around the plate
    camera_imu_time_offset_ms: float = checked(0.0, between(-50.0, 50.0))  # ms, camera clock minus IMU clock
    camera_imu_time_offset_sigma_ms: float = checked(0.0, between(0.0, 50.0))  # ms
    imu_rotation_deg: list[float] = checked(
        lambda: [0.0, 0.0, 0.0], _degrees(10.0)
    )  # deg, IMU mounting error
    imu_rotation_sigma_deg: float = checked(0.0, between(0.0, 10.0))  # deg, per axis
    mass_percent: float = checked(0.0, between(-50.0, 50.0))  # %, true minus the controller's mass
    mass_sigma_percent: float = checked(0.0, between(0.0, 50.0))  # %
    inertia_percent: float = checked(0.0, between(-50.0, 50.0))  # %, true minus the controller's inertia
    inertia_sigma_percent: float = checked(0.0, between(0.0, 50.0))  # %, per axis
    thrust_coefficient_percent: float = checked(
        0.0, between(-50.0, 50.0)
    )  # %, thrust per command, true - model
    thrust_coefficient_sigma_percent: float = checked(0.0, between(0.0, 50.0))  # %
    motor_time_constant_percent: float = checked(0.0, between(-50.0, 200.0))  # %, true minus the model's
    motor_time_constant_sigma_percent: float = checked(0.0, between(0.0, 50.0))  # %

    def check_together(self, where: str) -> None:
        # A fixed offset plus three sigmas stays within each field's own limit.
        for fixed, sigma, limit, unit in (
            ("camera_rotation_deg", "camera_rotation_sigma_deg", 10.0, "deg"),
            ("imu_rotation_deg", "imu_rotation_sigma_deg", 10.0, "deg"),
            ("focal_length_percent", "focal_length_sigma_percent", 20.0, "%"),
        ):
            value = getattr(self, fixed)
            size = math.sqrt(sum(v * v for v in value)) if isinstance(value, list) else abs(value)
            if size + 3 * getattr(self, sigma) > limit:
                raise ConfigError(
                    f"{where}{sigma}: {size:g} {unit} fixed + 3 × {getattr(self, sigma):g} {unit} is more than "
                    f"{limit:g} {unit}; the total error must stay within {limit:g} {unit}"
                )
