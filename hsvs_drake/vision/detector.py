"""LED detector (paper §4.1-4.2, Fig 4): the bright blobs, their sections, tracking.

A frame is searched for bright pixels (the LEDs are the brightest things in view), and
their blobs are classified into four sections around the previous centre C(t−1)
(`hsvs_drake.vision.layout`: the sections follow the plate given). Each chosen blob is
then located to sub-pixel by Harris features and moments (`hsvs_drake.vision.moments`).

Tracking mode uses temporal continuity: only windows around the previous points are
searched; when an LED is not found there, the frame is searched whole again.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from hsvs_drake.config import VisionConfig
from hsvs_drake.sensors.camera_model import default_plate
from hsvs_drake.vision.layout import (
    N_LEDS,
    PlateLayout,
    assign_four,
    best_four,
    keeps_layout,
    layout_rotation,
    pattern_rotation,
    section_of,
)
from hsvs_drake.vision.moments import locate_batch


@dataclass
class Detection:
    """Four LED points in order 1-4 (px; NaN where not found) and whether all were found."""

    points: np.ndarray  # (4, 2) px
    valid: bool
    centre: np.ndarray  # (2,) px, C(t) for the next frame's sections
    mode: str = "full"  # "full" or "tracking"
    candidates: int = 0  # bright pixels examined
    found: np.ndarray = field(default_factory=lambda: np.zeros(N_LEDS, dtype=bool))
    rotation: float = 0.0  # rad, in-image rotation of the plate (sections turn with it)


def _bright_pixels(image: np.ndarray, threshold: float) -> np.ndarray:
    _, mask = cv2.threshold(image, threshold, 255, cv2.THRESH_BINARY)
    pts = cv2.findNonZero(mask)
    return np.empty((0, 2), np.int32) if pts is None else pts.reshape(-1, 2)


def _detect_full(
    image: np.ndarray, centre: np.ndarray | None, config: VisionConfig, layout: PlateLayout, rotation: float
) -> Detection:
    pts = _bright_pixels(image, config.bright_threshold_dn)
    detection = _classify(image, pts, centre, config, layout, rotation)
    if not detection.valid and centre is not None and len(pts):
        # The plate moved too far for C(t-1) to separate its LEDs: acquire afresh.
        detection = _classify(image, pts, None, config, layout, 0.0)
    return detection


def bright_clusters(pts: np.ndarray, values: np.ndarray, radius: float, max_clusters: int = 16) -> np.ndarray:
    """Peak pixels (K, 2) of the bright blobs: repeatedly take the brightest pixel left and
    remove everything within `radius` of it. Blobs, not pixels, are then classified, so a
    large blob straddling a section boundary cannot stand for two LEDs.

    Parameters
    ----------
    pts : (N, 2) ndarray
        Integer pixel coordinates [u, v] of the bright pixels (as cv2.findNonZero gives).
    values : (N,) ndarray
        Their grey levels, DN.
    radius : float
        Distance within which pixels belong to the peak taken, px.
    max_clusters : int, optional
        At most this many peaks are taken.

    Returns
    -------
    (K, 2) ndarray
        Peak pixels [u, v] (px, float), brightest first, K <= max_clusters; (0, 2) for
        no pixels.
    """
    peaks = []
    left = np.ones(len(pts), dtype=bool)
    pts_f = pts.astype(np.float64)
    while left.any() and len(peaks) < max_clusters:
        idx = np.flatnonzero(left)
        j = idx[np.argmax(values[idx])]
        peaks.append(pts_f[j])
        d2 = ((pts_f[idx] - pts_f[j]) ** 2).sum(axis=1)
        left[idx[d2 <= radius * radius]] = False
    return np.array(peaks).reshape(-1, 2)


def _classify(
    image: np.ndarray,
    pts: np.ndarray,
    centre: np.ndarray | None,
    config: VisionConfig,
    layout: PlateLayout,
    rotation: float,
) -> Detection:
    empty = np.full((N_LEDS, 2), np.nan)
    n = len(pts)
    if n == 0 or n > config.max_bright_pixels:
        return Detection(empty, False, centre if centre is not None else np.full(2, np.nan), "full", n)
    values = image[pts[:, 1], pts[:, 0]]
    peaks = bright_clusters(pts, values, float(config.window_half_px))
    c = peaks.mean(axis=0) if centre is None or not np.all(np.isfinite(centre)) else centre
    sec = section_of(peaks[:, 0], peaks[:, 1], c, layout, rotation)
    peak_values = image[peaks[:, 1].astype(int), peaks[:, 0].astype(int)]
    chosen = np.full((N_LEDS, 2), np.nan)
    for i in range(N_LEDS):
        idx = np.flatnonzero(sec == i)
        if idx.size:
            chosen[i] = peaks[idx[np.argmax(peak_values[idx])]]  # the section's brightest blob
    if not keeps_layout(chosen, layout) and len(peaks) == N_LEDS:
        # Turned too far for the sections (large roll, or off-axis perspective).
        four = assign_four(peaks, layout, rotation)
        if four is not None:
            chosen = four
    elif not keeps_layout(chosen, layout) and len(peaks) > N_LEDS:
        four = best_four(peaks, peak_values, layout, rotation)
        if four is not None:
            chosen = four
    points = empty.copy()
    have = np.isfinite(chosen).all(axis=1)
    points[have] = locate_batch(image, chosen[have], config)
    found = np.isfinite(points).all(axis=1)
    valid = bool(found.all()) and keeps_layout(points, layout)
    if valid:
        return Detection(
            points, True, points.mean(axis=0), "full", n, found, pattern_rotation(points, layout)
        )
    return Detection(points, False, c, "full", n, found, rotation)


def _detect_tracking(
    image: np.ndarray, previous: Detection, config: VisionConfig, layout: PlateLayout
) -> Detection | None:
    half = config.tracking_window_half_px
    h, w = image.shape
    seeds = np.empty((N_LEDS, 2))
    for i, (pu, pv) in enumerate(previous.points.tolist()):
        x0, x1 = max(int(pu) - half, 0), min(int(pu) + half + 1, w)
        y0, y1 = max(int(pv) - half, 0), min(int(pv) + half + 1, h)
        if x1 - x0 < 3 or y1 - y0 < 3:
            return None
        # The brightest pixel near where the LED was: temporal continuity.
        _, peak, _, (px, py) = cv2.minMaxLoc(image[y0:y1, x0:x1])
        if peak <= config.bright_threshold_dn:
            return None
        seeds[i] = (px + x0, py + y0)
    points = locate_batch(image, seeds, config)
    rotation = layout_rotation(points, layout)
    if rotation is None:
        return None
    (u1, v1), (u2, v2), (u3, v3), (u4, v4) = points.tolist()
    centre = np.array([(u1 + u2 + u3 + u4) * 0.25, (v1 + v2 + v3 + v4) * 0.25])
    return Detection(
        points, True, centre, "tracking", 4 * (2 * half + 1) ** 2, np.ones(N_LEDS, bool), rotation
    )


def detect_leds(
    image: np.ndarray,
    previous: Detection | None = None,
    config: VisionConfig | None = None,
    leds_O: np.ndarray | None = None,
) -> Detection:
    """The four LED points of one frame, in order 1-4, and a validity flag.

    With a valid `previous` detection and `config.tracking`, only windows around its
    points are searched; when that fails (or without one) the whole frame is, with the
    sections taken around the previous centre (first acquisition: the bright pixels' mean).

    Parameters
    ----------
    image : (H, W) or (H, W, C) ndarray
        Grey frame, DN (the 8-bit frame `CameraModel.render` gives); of a 3-D array only
        channel 0 is used.
    previous : Detection, optional
        The last frame's detection: its points seed tracking, its centre and rotation the
        sections of a full search.
    config : VisionConfig, optional
        Detector settings (default: ``VisionConfig()``).
    leds_O : (4, 3) ndarray, optional
        LEDs 1-4 in the plate frame O, m: the sections follow their layout (default:
        `default_plate()`).

    Returns
    -------
    Detection
        ``points`` (4, 2) [u, v] px in LED order 1-4 (NaN where not found), ``valid``,
        ``centre`` (2,) px, ``mode`` ("full" or "tracking"), ``candidates`` (pixels
        examined), ``found`` (4,) bool, ``rotation`` (in-image rotation, rad).
    """
    config = config or VisionConfig()
    layout = PlateLayout.of(default_plate() if leds_O is None else leds_O)
    image = np.asarray(image)
    if image.ndim == 3:
        image = image[:, :, 0]
    if previous is not None and previous.valid and config.tracking:
        tracked = _detect_tracking(image, previous, config, layout)
        if tracked is not None:
            return tracked
    centre = previous.centre if previous is not None else None
    rotation = previous.rotation if previous is not None else 0.0
    return _detect_full(image, centre, config, layout, rotation)
