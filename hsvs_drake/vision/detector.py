"""LED detector (paper §4.1-4.2, eq 1-3, Fig 4): Harris features, 4 sections, moments.

A frame is searched for bright pixels (the LEDs are the brightest things in view), and
those are classified into four sections around the previous centre C(t−1). In each
section the Harris response (eq 1-2, OpenCV) is computed around the LED candidate,
thresholded, and the centroid of the features by image moments (eq 3) seeds a
background-subtracted intensity centroid, which gives sub-pixel points.

Tracking mode uses temporal continuity: only windows around the previous points are
searched; when an LED is not found there, the frame is searched whole again.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from hsvs_drake.config import VisionConfig

# Sections around C, in the paper's LED order: 1 top-left, 2 top-right, 3 bottom-left,
# 4 bottom-right as the camera sees the upright plate (O_x right, O_y down).
N_LEDS = 4


@dataclass
class Detection:
    """Four LED points in order 1-4 (px; NaN where not found) and whether all were found."""

    points: np.ndarray  # (4, 2) px
    valid: bool
    centre: np.ndarray  # (2,) px, C(t) for the next frame's sections
    mode: str = "full"  # "full" or "tracking"
    candidates: int = 0  # bright pixels examined
    found: np.ndarray = field(default_factory=lambda: np.zeros(N_LEDS, dtype=bool))


def section_of(u: np.ndarray, v: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Section index 0..3 (LED 1..4) of pixels around the centre."""
    return (u > centre[0]).astype(np.int64) + 2 * (v > centre[1]).astype(np.int64)


def intensity_centroid(image: np.ndarray, u: float, v: float, half: int, floor_dn: float = 3.0):
    """Background-subtracted intensity centroid (m10/m00, m01/m00) in a window; None if empty.

    The background is the mean of the window's border; pixels within `floor_dn` of it
    get no weight, so background noise does not pull the centroid to the window centre.
    """
    h, w = image.shape
    x0, x1 = max(int(round(u)) - half, 0), min(int(round(u)) + half + 1, w)
    y0, y1 = max(int(round(v)) - half, 0), min(int(round(v)) + half + 1, h)
    if x1 - x0 < 3 or y1 - y0 < 3:
        return None
    win = image[y0:y1, x0:x1].astype(np.float32)
    border = np.concatenate([win[0], win[-1], win[1:-1, 0], win[1:-1, -1]])
    weight = win - (float(border.mean()) + floor_dn)
    np.maximum(weight, 0.0, out=weight)
    m = cv2.moments(weight)
    if m["m00"] <= 0:
        return None
    return x0 + m["m10"] / m["m00"], y0 + m["m01"] / m["m00"]


def harris_features(image: np.ndarray, u: float, v: float, half: int, config: VisionConfig):
    """Eq 1-3 in a window: Harris response, threshold, centroid of the features by moments."""
    h, w = image.shape
    pad = config.harris_block_size // 2 + config.harris_aperture // 2 + 1
    x0, x1 = max(int(round(u)) - half - pad, 0), min(int(round(u)) + half + pad + 1, w)
    y0, y1 = max(int(round(v)) - half - pad, 0), min(int(round(v)) + half + pad + 1, h)
    if x1 - x0 < 2 * pad + 1 or y1 - y0 < 2 * pad + 1:
        return None
    win = np.ascontiguousarray(image[y0:y1, x0:x1], dtype=np.float32)
    R = cv2.cornerHarris(win, config.harris_block_size, config.harris_aperture, config.harris_k)
    r_max = float(R.max())
    if r_max <= 0:
        return None
    features = (R > config.harris_relative_threshold * r_max).astype(np.uint8)
    m = cv2.moments(features, binaryImage=True)
    if m["m00"] == 0:
        return None
    return x0 + m["m10"] / m["m00"], y0 + m["m01"] / m["m00"]


def _locate(image: np.ndarray, u: float, v: float, config: VisionConfig):
    """Harris features around a candidate pixel, then the refined intensity centroid."""
    seed = harris_features(image, u, v, config.window_half_px, config)
    if seed is None:
        return None
    point = seed
    for _ in range(2):  # recentre the window on the blob, then measure
        refined = intensity_centroid(image, point[0], point[1], config.window_half_px)
        if refined is None:
            return None
        point = refined
    return point


def _bright_pixels(image: np.ndarray, threshold: float) -> np.ndarray:
    _, mask = cv2.threshold(image, threshold, 255, cv2.THRESH_BINARY)
    pts = cv2.findNonZero(mask)
    return np.empty((0, 2), np.int32) if pts is None else pts.reshape(-1, 2)


def _ordered(points: np.ndarray) -> bool:
    """The points keep the plate's layout: each lies in its own section around their mean."""
    c = points.mean(axis=0)
    return bool(np.all(section_of(points[:, 0], points[:, 1], c) == np.arange(N_LEDS)))


def _detect_full(image: np.ndarray, centre: np.ndarray | None, config: VisionConfig) -> Detection:
    pts = _bright_pixels(image, config.bright_threshold_dn)
    detection = _classify(image, pts, centre, config)
    if not detection.valid and centre is not None and len(pts):
        # The plate moved too far for C(t-1) to separate its LEDs: acquire afresh.
        detection = _classify(image, pts, None, config)
    return detection


def _classify(
    image: np.ndarray, pts: np.ndarray, centre: np.ndarray | None, config: VisionConfig
) -> Detection:
    empty = np.full((N_LEDS, 2), np.nan)
    n = len(pts)
    if n == 0 or n > config.max_bright_pixels:
        return Detection(empty, False, centre if centre is not None else np.full(2, np.nan), "full", n)
    u, v = pts[:, 0].astype(np.float64), pts[:, 1].astype(np.float64)
    c = np.array([u.mean(), v.mean()]) if centre is None or not np.all(np.isfinite(centre)) else centre
    sec = section_of(u, v, c)
    values = image[pts[:, 1], pts[:, 0]]
    points = empty.copy()
    found = np.zeros(N_LEDS, dtype=bool)
    for i in range(N_LEDS):
        idx = np.flatnonzero(sec == i)
        if idx.size == 0:
            continue
        j = idx[np.argmax(values[idx])]  # the section's brightest pixel: its LED candidate
        p = _locate(image, float(u[j]), float(v[j]), config)
        if p is not None:
            points[i] = p
            found[i] = True
    valid = bool(found.all()) and _ordered(points)
    new_centre = points.mean(axis=0) if valid else c
    return Detection(points, valid, new_centre, "full", n, found)


def _detect_tracking(image: np.ndarray, previous: Detection, config: VisionConfig) -> Detection | None:
    half = config.tracking_window_half_px
    h, w = image.shape
    points = np.full((N_LEDS, 2), np.nan)
    examined = 0
    for i, (pu, pv) in enumerate(previous.points):
        x0, x1 = max(int(pu) - half, 0), min(int(pu) + half + 1, w)
        y0, y1 = max(int(pv) - half, 0), min(int(pv) + half + 1, h)
        if x1 <= x0 or y1 <= y0:
            return None
        win = image[y0:y1, x0:x1]
        ys, xs = np.nonzero(win > config.bright_threshold_dn)
        examined += xs.size
        if xs.size == 0:
            return None
        # The bright pixel nearest to where the LED was: temporal continuity.
        k = np.argmin((xs + x0 - pu) ** 2 + (ys + y0 - pv) ** 2)
        p = _locate(image, float(xs[k] + x0), float(ys[k] + y0), config)
        if p is None:
            return None
        points[i] = p
    if not _ordered(points):
        return None
    return Detection(points, True, points.mean(axis=0), "tracking", examined, np.ones(N_LEDS, dtype=bool))


def detect_leds(
    image: np.ndarray, previous: Detection | None = None, config: VisionConfig | None = None
) -> Detection:
    """The four LED points of one frame, in order 1-4, and a validity flag.

    With a valid `previous` detection and `config.tracking`, only windows around its
    points are searched; when that fails (or without one) the whole frame is, with the
    sections taken around the previous centre (first acquisition: the bright pixels' mean).
    """
    config = config or VisionConfig()
    image = np.asarray(image)
    if image.ndim == 3:
        image = image[:, :, 0]
    if previous is not None and previous.valid and config.tracking:
        tracked = _detect_tracking(image, previous, config)
        if tracked is not None:
            return tracked
    centre = previous.centre if previous is not None else None
    return _detect_full(image, centre, config)
