"""Schema of the sensors: the camera (with its faults), the IMU, the barometer and the
truth sampler of `feedback: truth`."""

import dataclasses as dc

from hsvs_drake.config.rules import (
    FINITE,
    NONNEGATIVE,
    POSITIVE,
    RATE_HZ,
    ConfigError,
    between,
    checked,
    integer,
    one_of,
    vector,
)

CAMERA_MODES = ("image", "features")


@dc.dataclass
class OcclusionConfig:
    """One LED hidden from the camera for a while (fault injection)."""

    led: int = checked(1, integer(1, 4, "LED number"))  # 1..4, the paper's LED numbering
    start_s: float = checked(0.0, NONNEGATIVE)  # s
    end_s: float = checked(0.0, NONNEGATIVE)  # s

    def check_together(self, where: str) -> None:
        if self.end_s < self.start_s:
            raise ConfigError(f"{where}end_s: {self.end_s!r} is not allowed; must be >= start_s")


@dc.dataclass
class CameraConfig:
    """The forward-looking global-shutter camera (XIMEA MQ003CG-CM, Theia SY110M)."""

    rate_hz: int = checked(
        350, integer(1, 10_000, "rate in Hz")
    )  # Hz, recognition rate (paper: ~350, study: 30)
    mode: str = checked(
        "image", one_of(*CAMERA_MODES)
    )  # "image": render and detect; "features": project + noise
    width_px: int = checked(648, integer(8, 8192, "pixel count"))  # px, paper Table 1
    height_px: int = checked(488, integer(8, 8192, "pixel count"))  # px, paper Table 1
    # A machine-vision lens and sensor: 0.5-100 mm focal lengths, 0.5-50 µm pixels (a 1e-300
    # mm lens or 1e300 µm pixels were accepted and built a camera that sees nothing).
    focal_length_mm: float = checked(1.7, between(0.5, 100.0))  # mm, paper Table 1
    pixel_pitch_um: float = checked(7.4, between(0.5, 50.0))  # µm, sensor datasheet (assumption)
    distortion_k1: float = checked(0.0, FINITE)  # -, OpenCV radial coefficient (0: the lens is rectified)
    distortion_k2: float = checked(0.0, FINITE)  # -
    p_BC_m: list[float] = checked(lambda: [0.08, 0.0, 0.02], vector(3))  # m, in B
    # LED rendering (assumptions: 5 mm diffused LEDs, a small optical blur).
    led_radius_m: float = checked(0.004, POSITIVE)  # m, radius of the glowing disc
    psf_sigma_px: float = checked(0.8, POSITIVE)  # px, optical blur (Gaussian sigma)
    led_peak_dn: float = checked(200.0, POSITIVE)  # DN, peak brightness of an LED blob at led_ref_depth_m
    led_ref_depth_m: float = checked(0.6, POSITIVE)  # m
    exposure_s: float = checked(0.0005, NONNEGATIVE)  # s; motion blur integrates the LED path over it
    motion_blur: bool = True
    black_level_dn: float = checked(8.0, NONNEGATIVE)  # DN, dark background
    read_noise_dn: float = checked(1.5, NONNEGATIVE)  # DN, Gaussian read noise (sigma)
    conversion_gain_e_per_dn: float = checked(4.0, POSITIVE)  # e-/DN; shot noise sigma = sqrt(signal / gain)
    # Faults.
    frame_drop_probability: float = checked(0.0, between(0.0, 1.0, "[)"))  # -, per frame
    occlusions: list[OcclusionConfig] = dc.field(default_factory=list)
    spurious_spots_per_frame: float = checked(0.0, NONNEGATIVE)  # -, mean count of reflections (Poisson)
    spurious_peak_dn: float = checked(220.0, POSITIVE)  # DN
    # Feature-level mode: pixel noise sigma. Default measured from the image pipeline
    # (tests/test_vision.py::test_feature_noise_matches_image_pipeline).
    feature_noise_px: float = checked(0.016, NONNEGATIVE)  # px

    def check_together(self, where: str) -> None:
        if self.mode == "features" and self.spurious_spots_per_frame > 0:
            raise ConfigError(
                f"{where}spurious_spots_per_frame: reflections are rendered light; they have no effect with "
                f"{where}mode: features (use mode: image)"
            )
        # Only a rendered frame is exposed: a feature-level camera has no exposure to fit
        # in the frame period (and at 2 kHz and above the default 0.5 ms would not).
        if self.mode == "image" and self.exposure_s >= 1.0 / self.rate_hz:
            raise ConfigError(
                f"{where}exposure_s: {self.exposure_s!r} is not allowed; must be shorter than 1/rate_hz"
            )


@dc.dataclass
class ImuConfig:
    """IMU on the body (Drake Accelerometer + Gyroscope), sampled with noise.

    Values are assumptions for a Pixhawk 2.1-class MEMS IMU (ICM-20xxx family).
    """

    rate_hz: int = checked(250, RATE_HZ)  # Hz, paper §6.4
    # The upper bounds lie far past any IMU a vehicle flies on (the ICM-20602 of this class:
    # 100 µg/√Hz = 1e-3 m/s²/√Hz and 0.004 °/s/√Hz = 7e-5 rad/s/√Hz of noise, ±25 mg and
    # ±1 °/s of offset): the noises a thousand times, the biases 40 to 60 times. Far beyond
    # them the EKF's covariance overflowed (1e300: OverflowError in estimation/ekf.py).
    # m/s²/√Hz, white noise; at most 1 (16 m/s² per sample at 250 Hz)
    accel_noise_density: float = checked(0.003, between(0.0, 1.0))
    # rad/s/√Hz, white noise; at most 0.1 (1.6 rad/s per sample at 250 Hz)
    gyro_noise_density: float = checked(0.0003, between(0.0, 0.1))
    # m/s³/√Hz; at most 1 (the bias wanders 1 m/s² in the first second)
    accel_bias_random_walk: float = checked(0.0004, between(0.0, 1.0))
    # rad/s²/√Hz; at most 0.1 (0.1 rad/s in the first second)
    gyro_bias_random_walk: float = checked(0.00002, between(0.0, 0.1))
    # m/s², sigma of the bias drawn at start; at most 10 (about 1 g)
    accel_turn_on_bias: float = checked(0.05, between(0.0, 10.0))
    # rad/s, sigma of the bias drawn at start; at most 1 (57 °/s)
    gyro_turn_on_bias: float = checked(0.002, between(0.0, 1.0))
    # m/s², ±16 g; from ±2 g, a MEMS accelerometer's smallest range (below 1 g it clips the
    # hover itself: 1e-300 read nothing and "held" 337 mm low), to ±200 g, a high-g one's
    # (ADXL375)
    accel_saturation: float = checked(156.9, between(19.6, 2000.0))
    # rad/s, ±2000 deg/s; from 2 rad/s (±115 deg/s, under a MEMS gyro's smallest ±125 deg/s)
    # to 100 rad/s (±5700 deg/s, past a flight controller's ±2000-4000)
    gyro_saturation: float = checked(34.9, between(2.0, 100.0))


@dc.dataclass
class BaroConfig:
    """Barometric altimeter on the flight controller (MS5611-class): the world height
    the target-lost failsafe holds, as PX4's EKF2 always has one (EKF2_BARO_CTRL)."""

    rate_hz: int = checked(50, integer(0, 1000, "rate in Hz (0: no barometer)"))  # Hz
    # m, sigma of each sample (PX4: EKF2_BARO_NOISE); at most 10 m, 200 times the default:
    # more, and the height the failsafe holds on it is no height (1e300 ran unrefused)
    noise_m: float = checked(0.05, between(0.0, 10.0))
    # rad/s, natural frequency of the height / vertical-velocity complementary filter
    bandwidth_rad_s: float = checked(1.0, between(0.01, 100.0))


@dc.dataclass
class TruthFeedbackConfig:
    """`feedback: truth`: the true relative state, sampled."""

    rate_hz: int = checked(250, RATE_HZ)  # Hz
