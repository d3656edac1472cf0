"""Which fields act in which configuration: a field that has no effect in the scenario's
configuration (the serial link with `feedback: vision`, the detector's thresholds with a
feature-level camera, the EKF without one, the smoothing with `position_source: ekf`) is
refused when a file, `--param` or a study sets it, with the field that acts instead, so
that no study answers "it does not matter" about a field the loop never reads.

A rule is (a section or a `section.field`, when it acts, why not otherwise); a field acts
when its section's rule and its own both say so. A per-axis field's entry acts only where
the same entry of the field it acts through is not zero (`PER_AXIS`): an entry written
away from its default there is refused, naming the entry. `tests/test_config_activity.py`
checks every rule's "no effect" against simulation (the entries' too): setting such a
field leaves the log as it is.
"""

from __future__ import annotations

import dataclasses as dc
from collections.abc import Callable, Iterable, Iterator

from hsvs_drake.config.rules import ConfigError

VISION_MODES = ("vision", "vision_ekf")

# Camera fields that only the renderer reads, and the detector's (image mode only).
IMAGE_ONLY = (
    "camera.led_radius_m",
    "camera.psf_sigma_px",
    "camera.led_peak_dn",
    "camera.led_ref_depth_m",
    "camera.exposure_s",
    "camera.motion_blur",
    "camera.black_level_dn",
    "camera.read_noise_dn",
    "camera.conversion_gain_e_per_dn",
    "camera.spurious_spots_per_frame",
    "camera.spurious_peak_dn",
    "vision.bright_threshold_dn",
    "vision.harris_block_size",
    "vision.harris_aperture",
    "vision.harris_k",
    "vision.harris_relative_threshold",
    "vision.window_half_px",
    "vision.tracking",
    "vision.tracking_window_half_px",
    "vision.max_bright_pixels",
)
# The target-lost failsafe's escalation: it holds a world position on the IMU and the
# barometer, so only `vision_ekf` with a barometer escalates.
ESCALATION = ("target_lost.escalate_after_s", "target_lost.descent_rate_mps", "target_lost.safe_height_m")
CAMERA_UNCERTAINTY = (
    "uncertainty.camera_rotation_deg",
    "uncertainty.camera_rotation_sigma_deg",
    "uncertainty.camera_offset_mm",
    "uncertainty.camera_offset_sigma_mm",
    "uncertainty.focal_length_percent",
    "uncertainty.focal_length_sigma_percent",
    "uncertainty.principal_point_px",
    "uncertainty.principal_point_sigma_px",
    "uncertainty.distortion_k1",
    "uncertainty.distortion_k1_sigma",
    "uncertainty.led_position_sigma_mm",
)
# The camera clock's offset from the IMU's shifts every frame's stamp alike: only the EKF
# reads a stamp against another clock (it fuses each frame at its capture time on the
# IMU's); `feedback: vision` reads only the time between captures, which a constant
# offset leaves as it is (a 50 ms offset moved p_BT by 1e-12 mm: rounding).
CLOCK_OFFSET = ("uncertainty.camera_imu_time_offset_ms", "uncertainty.camera_imu_time_offset_sigma_ms")
# The accelerometer's errors and range: with `feedback: vision` the IMU gives the rate loop
# its gyro alone (controller.rate_gyro: imu; `loop/diagram.py` wires no accelerometer), so
# only vision_ekf's EKF reads the accelerometer (a log byte-identical with 0.5 m/s²/√Hz).
ACCELEROMETER = (
    "imu.accel_noise_density",
    "imu.accel_bias_random_walk",
    "imu.accel_turn_on_bias",
    "imu.accel_saturation",
)
# The smoothing filter (eq 5): only the position controller reads its output, and with
# `position_source: ekf` it reads the EKF's position instead, which fuses each frame's raw
# PnP (`hsvs_drake.estimation.ekf_system`): none vs low_pass gave a byte-identical log.
SMOOTHING = ("vision.smoothing", "vision.moving_average_order", "vision.low_pass_cutoff_hz")


def _vision(s) -> bool:
    return s.feedback in VISION_MODES


def _ekf(s) -> bool:
    return s.feedback == "vision_ekf"


def _imu(s) -> bool:
    return s.feedback == "vision_ekf" or (s.feedback == "vision" and s.controller.rate_gyro == "imu")


def _smoothed(s) -> bool:
    return not (s.feedback == "vision_ekf" and s.position_source == "ekf")


def _image(s) -> bool:
    return s.camera.mode == "image"


def _escalates(s) -> bool:
    return s.feedback == "vision_ekf" and s.baro.rate_hz > 0


def _no_escalation(s) -> str:
    if s.feedback == "vision_ekf":
        return "baro.rate_hz is 0: without a barometer the failsafe brakes (target_lost.timeout_s) and never escalates"
    return (
        f"feedback: {s.feedback} has no IMU and barometer to hold a world position on: it brakes until vision "
        "returns (target_lost.timeout_s); only vision_ekf escalates"
    )


def _no_clock(s) -> str:
    if s.feedback == "vision":
        return (
            "feedback: vision reads only the time between frames, which a constant camera clock offset "
            "leaves as it is (vision_ekf fuses each frame at its stamp); a latency is vision.transport_delay_s"
        )
    return "feedback: truth has no camera"


def _no_link(s) -> str:
    if s.feedback == "vision":
        return "feedback: vision has no serial link: its latency is vision.transport_delay_s"
    return "feedback: truth has no serial link"


Rule = tuple[str, Callable[[object], bool], Callable[[object], str]]
RULES: tuple[Rule, ...] = (
    ("camera", _vision, lambda s: "feedback: truth has no camera"),
    ("vision", _vision, lambda s: "feedback: truth has no vision chain"),
    ("target_lost", _vision, lambda s: "feedback: truth never loses the target"),
    ("link", _ekf, _no_link),
    ("ekf", _ekf, lambda s: f"feedback: {s.feedback} has no EKF (only vision_ekf has)"),
    ("baro", _ekf, lambda s: f"feedback: {s.feedback} has no barometer (only vision_ekf has)"),
    ("position_source", _ekf, lambda s: f"feedback: {s.feedback} has no EKF to take the position from"),
    (
        "imu",
        _imu,
        lambda s: (
            f"feedback: {s.feedback} has no IMU (vision_ekf has; vision with controller.rate_gyro: imu)"
        ),
    ),
    (
        "truth_feedback",
        lambda s: s.feedback in ("truth", "vision"),
        lambda s: "with feedback: vision_ekf the controllers fly on the EKF's state, not the truth sampler's",
    ),
    (
        "vision.velocity_filter_hz",
        lambda s: s.feedback == "vision",
        lambda s: f"with feedback: {s.feedback} the velocity comes from the EKF (ekf.*)",
    ),
    (
        "vision.yaw_filter",
        lambda s: s.feedback == "vision",
        lambda s: (
            "with feedback: vision_ekf the EKF fuses each frame's yaw (ekf.yaw_noise_rad), not the filtered one"
        ),
    ),
    *(
        (
            f,
            _smoothed,
            lambda s: (
                "with position_source: ekf the controllers read the EKF's position, which fuses each frame "
                "unsmoothed (its noise is ekf.position_noise_m)"
            ),
        )
        for f in SMOOTHING
    ),
    (
        "vision.moving_average_order",
        lambda s: s.vision.smoothing == "moving_average",
        lambda s: f"vision.smoothing is {s.vision.smoothing}",
    ),
    (
        "vision.low_pass_cutoff_hz",
        lambda s: s.vision.smoothing == "low_pass",
        lambda s: f"vision.smoothing is {s.vision.smoothing}",
    ),
    (
        "camera.feature_noise_px",
        lambda s: not _image(s),
        lambda s: "with camera.mode: image the noise is the rendered image's (camera.read_noise_dn, ...)",
    ),
    *(
        (
            f,
            _image,
            lambda s: "with camera.mode: features there is no image (camera.feature_noise_px is the noise)",
        )
        for f in IMAGE_ONLY
    ),
    *((f, _escalates, _no_escalation) for f in ESCALATION),
    ("baro.noise_m", lambda s: s.baro.rate_hz > 0, lambda s: "baro.rate_hz is 0 (no barometer)"),
    ("baro.bandwidth_rad_s", lambda s: s.baro.rate_hz > 0, lambda s: "baro.rate_hz is 0 (no barometer)"),
    (
        "wind",
        lambda s: s.vehicle.has_drag(),
        lambda s: (
            "the vehicle has no drag (vehicle.rotor_drag_per_s, vehicle.body_drag_area_m2), so no wind acts"
        ),
    ),
    (
        "wind.correlation_time_s",
        lambda s: any(v != 0 for v in s.wind.turbulence_sigma_mps),
        lambda s: "wind.turbulence_sigma_mps is zero",
    ),
    *(
        (f"target.{f}", lambda s: s.target.motion != "static", lambda s: "target.motion is static")
        for f in ("stroke_m", "v_max_mps", "a_max_mps2", "dwell_s", "start_s")
    ),
    (
        "vision.tracking_window_half_px",
        lambda s: s.vision.tracking,
        lambda s: "vision.tracking is false (every frame is searched in full)",
    ),
    (
        "camera.spurious_peak_dn",
        lambda s: s.camera.spurious_spots_per_frame > 0,
        lambda s: "camera.spurious_spots_per_frame is 0 (no reflections)",
    ),
    (
        "controller.velocity_derivative_cutoff_hz",
        lambda s: any(k != 0 for k in s.controller.kd_velocity),
        lambda s: "controller.kd_velocity is zero (no D term to filter)",
    ),
    (
        "controller.rate_integrator_limit",
        lambda s: any(k != 0 for k in s.controller.ki_rate),
        lambda s: "controller.ki_rate is zero (no I term to limit)",
    ),
    *((f, _vision, lambda s: "feedback: truth has no camera") for f in CAMERA_UNCERTAINTY),
    *((f, _ekf, _no_clock) for f in CLOCK_OFFSET),
    *(
        (
            f,
            _ekf,
            lambda s: (
                "with feedback: vision the rate loop reads the IMU's gyro alone (imu.gyro_*); "
                "only vision_ekf's EKF reads the accelerometer"
            ),
        )
        for f in ACCELEROMETER
    ),
    ("uncertainty.imu_rotation_deg", _imu, lambda s: f"feedback: {s.feedback} has no IMU"),
    ("uncertainty.imu_rotation_sigma_deg", _imu, lambda s: f"feedback: {s.feedback} has no IMU"),
)


# (a list field, the list field its entry i acts through, what it acts on): entry i acts
# only where that field's entry i is not zero (the rate loop's integrator on an axis
# whose I gain is zero stays at zero, and its limit clamps nothing).
PER_AXIS: tuple[tuple[str, str, str], ...] = (
    ("controller.rate_integrator_limit", "controller.ki_rate", "no I term on that axis to limit"),
)


def _entry_reason(scenario, field: str, index: int) -> str | None:
    """Why entry `index` of the list field `field` has no effect (`PER_AXIS`), or None."""
    for target, through, what in PER_AXIS:
        if target == field:
            section, name = through.split(".")
            gains = getattr(getattr(scenario, section), name)
            if 0 <= index < len(gains) and gains[index] == 0:
                default = _default(scenario, field)[index]
                return f"{through}[{index}] is zero ({what}); leave it at its default {default:g}"
    return None


def _default(scenario, field: str):
    """The default value of the field `section.name` of `scenario`."""
    section, name = field.split(".")
    f = next(f for f in dc.fields(getattr(scenario, section)) if f.name == name)
    return f.default_factory() if f.default is dc.MISSING else f.default


def inactive_entries(scenario, path: str, skip: Iterable[str] = ()) -> Iterator[tuple[str, str]]:
    """The entries of a whole per-axis field `path` (`PER_AXIS`) that have no effect in
    `scenario` although written away from their defaults, as (``path[i]``, why); those
    named in `skip` are left out (they are checked under their own name).

    Parameters
    ----------
    scenario : Scenario
        The configuration the field is set in.
    path : str
        The field, as a file names it (no index: an indexed path is `inactive_reason`'s).
    skip : iterable of str, optional
        Entry paths not to yield.

    Yields
    ------
    (str, str)
        The entry's path and one clause saying why it has no effect.
    """
    if not any(target == path for target, _, _ in PER_AXIS):
        return
    section, name = path.split(".")
    values, default, skip = getattr(getattr(scenario, section), name), _default(scenario, path), set(skip)
    for i, (value, base) in enumerate(zip(values, default)):
        reason = _entry_reason(scenario, path, i)
        if value != base and reason is not None and f"{path}[{i}]" not in skip:
            yield f"{path}[{i}]", reason


def inactive_reason(scenario, path: str) -> str | None:
    """Why the field `path` (``section.field``, an index allowed: ``x.y[2]``) has no effect
    in `scenario`, or None when it acts.

    Parameters
    ----------
    scenario : Scenario
        The configuration the field would be set in.
    path : str
        The field, as a file or `--param` names it.

    Returns
    -------
    str or None
        One clause saying why not and what acts instead, or None.
    """
    field, _, index = path.partition("[")
    section = field.split(".", 1)[0]
    for target, acts, why in RULES:
        if target in (field, section) and not acts(scenario):
            return why(scenario)
    if index.endswith("]") and index[:-1].isdigit():  # one entry: its own rule (`PER_AXIS`)
        return _entry_reason(scenario, field, int(index[:-1]))
    return None


def check_active(scenario, paths: Iterable[str], where: str = "") -> None:
    """ConfigError naming the first of `paths` (or of their entries, `inactive_entries`)
    that has no effect in `scenario`."""
    for path in paths:
        reason = inactive_reason(scenario, path)
        if reason is not None:
            raise ConfigError(f"{where}{path} has no effect here: {reason}")
        entry = next(inactive_entries(scenario, path), None)
        if entry is not None:
            raise ConfigError(f"{where}{entry[0]} has no effect here: {entry[1]}")


def check_user_set(scenario) -> None:
    """ConfigError naming the first field the user wrote (`Scenario.user_set`: in the file,
    or by an earlier `--param`) that has no effect in `scenario`, and where it was written:
    a `--param` or grid value that switches a field off is refused as the same edit in the
    file would be. Defaults the user did not write are not checked, nor entries of a
    per-axis field left at their defaults (`inactive_entries`)."""
    written = [p for p, _ in scenario.user_set]
    for path, where in scenario.user_set:
        reason = inactive_reason(scenario, path)
        if reason is not None:
            raise ConfigError(f"{path} (set in {where}) has no effect here: {reason}")
        entry = next(inactive_entries(scenario, path, skip=written), None)
        if entry is not None:
            raise ConfigError(f"{entry[0]} (set in {where}) has no effect here: {entry[1]}")


def set_paths(raw: object) -> list[str]:
    """The `section.field` paths a raw scenario mapping sets (top-level fields as named)."""
    if not isinstance(raw, dict):
        return []
    out = []
    for key, value in raw.items():
        if isinstance(value, dict):
            out.extend(f"{key}.{sub}" for sub in value)
        else:
            out.append(str(key))
    return out
