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

import itertools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from hsvs_drake.config import VisionConfig
from hsvs_drake.geometry.frames import wrap_angle

# Sections around C, in the paper's LED order: 1 top-left, 2 top-right, 3 bottom-left,
# 4 bottom-right as the camera sees the upright plate (O_x right, O_y down).
N_LEDS = 4


# Directions of the LEDs from the plate's centre as the camera sees it upright (px, v
# down): atan2(±0.075, ±0.105). The four sections around C are the sectors nearest to
# these directions, turned by the plate's in-image rotation (0 for a first acquisition).
NOMINAL_ANGLES = np.arctan2([-0.075, -0.075, 0.075, 0.075], [-0.105, 0.105, -0.105, 0.105])
# A point further than this from its section's direction breaks the layout.
_ORDER_TOLERANCE = math.radians(30.0)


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


def section_of(u: np.ndarray, v: np.ndarray, centre: np.ndarray, rotation: float = 0.0) -> np.ndarray:
    """Section index 0..3 (LED 1..4) of pixels around the centre.

    With no rotation these are the quadrants (top-left, top-right, bottom-left,
    bottom-right); with one, the sectors turn with the plate.

    Parameters
    ----------
    u : (N,) array_like
        Pixel columns, px.
    v : (N,) array_like
        Pixel rows (v down), px.
    centre : (2,) array_like
        The centre C [u, v] the sections are around, px.
    rotation : float, optional
        In-image rotation of the plate, rad (see `pattern_rotation`).

    Returns
    -------
    (N,) ndarray of int
        For each pixel, the section (0..3, i.e. LED 1..4) whose direction is nearest to it.
    """
    a = np.arctan2(np.asarray(v, float) - centre[1], np.asarray(u, float) - centre[0])
    d = np.abs(wrap_angle(a[:, None] - NOMINAL_ANGLES[None, :] - rotation))
    return np.argmin(d, axis=1)


_NOMINAL = NOMINAL_ANGLES.tolist()


def _angles_about_mean(points) -> list[float]:
    p = points.tolist() if isinstance(points, np.ndarray) else points
    cu = (p[0][0] + p[1][0] + p[2][0] + p[3][0]) * 0.25
    cv = (p[0][1] + p[1][1] + p[2][1] + p[3][1]) * 0.25
    return [math.atan2(v - cv, u - cu) for u, v in p]


def _turns(points) -> tuple[list[float], float]:
    """Each point's angle about their mean minus its LED's nominal direction, and the
    circular mean of those: the plate's in-image rotation."""
    d = [a - n for a, n in zip(_angles_about_mean(points), _NOMINAL)]
    return d, math.atan2(sum(map(math.sin, d)), sum(map(math.cos, d)))


def pattern_rotation(points: np.ndarray) -> float:
    """In-image rotation (rad) of four points in LED order, relative to the upright plate.

    Parameters
    ----------
    points : (4, 2) array_like
        Image points [u, v] (px) of LEDs 1-4, in order.

    Returns
    -------
    float
        Circular mean of the points' angles about their mean minus the LEDs' nominal
        directions, rad in [-π, π] (0 for the upright plate).
    """
    return _turns(points)[1]


# DN above the window's background below which a pixel gets no centroid weight.
_FLOOR_DN = 3.0


def intensity_centroid(image: np.ndarray, u: float, v: float, half: int, floor_dn: float = _FLOOR_DN):
    """Background-subtracted intensity centroid (m10/m00, m01/m00) in a window; None if empty.

    The background is the mean of the window's border; pixels within `floor_dn` of it
    get no weight, so background noise does not pull the centroid to the window centre.

    Parameters
    ----------
    image : (H, W) ndarray
        Grey image, DN.
    u, v : float
        Window centre (px): column and row, rounded to the nearest pixel.
    half : int
        Window half-size, px: the window is (2 half + 1) px square, clipped to the image.
    floor_dn : float, optional
        Margin above the background below which a pixel gets no weight, DN.

    Returns
    -------
    (float, float) or None
        The centroid (u, v) in image pixels, px; None if the clipped window is narrower
        than 3 px or no pixel rises above the floor.
    """
    h, w = image.shape
    x0, x1 = max(int(round(u)) - half, 0), min(int(round(u)) + half + 1, w)
    y0, y1 = max(int(round(v)) - half, 0), min(int(round(v)) + half + 1, h)
    if x1 - x0 < 3 or y1 - y0 < 3:
        return None
    win = image[y0:y1, x0:x1].astype(np.float32)
    total = float(win.sum())
    n_border = win.size - (win.shape[0] - 2) * (win.shape[1] - 2)
    background = (total - float(win[1:-1, 1:-1].sum())) / n_border
    win -= background + floor_dn
    np.maximum(win, 0.0, out=win)
    cols = win.sum(axis=0)  # projections give m00, m10, m01 in two dot products
    rows = win.sum(axis=1)
    m00 = float(cols.sum())
    if m00 <= 0:
        return None
    return x0 + float(cols @ _RAMP[: cols.size]) / m00, y0 + float(rows @ _RAMP[: rows.size]) / m00


_RAMP = np.arange(1024, dtype=np.float32)


def harris_features(image: np.ndarray, u: float, v: float, half: int, config: VisionConfig):
    """Eq 1-3 in a window: Harris response, threshold, centroid of the features by moments.

    Parameters
    ----------
    image : (H, W) ndarray
        Grey image, DN.
    u, v : float
        Window centre (px): column and row, rounded to the nearest pixel.
    half : int
        Window half-size, px (padded for the Harris filters' support, clipped to the image).
    config : VisionConfig
        Harris block size, aperture, k and relative threshold.

    Returns
    -------
    (float, float) or None
        Centroid (u, v) of the thresholded features in image pixels, px; None if the clipped
        window is too small, the response has no positive maximum or no feature survives.
    """
    h, w = image.shape
    pad = config.harris_block_size // 2 + config.harris_aperture // 2 + 1
    x0, x1 = max(int(round(u)) - half - pad, 0), min(int(round(u)) + half + pad + 1, w)
    y0, y1 = max(int(round(v)) - half - pad, 0), min(int(round(v)) + half + pad + 1, h)
    if x1 - x0 < 2 * pad + 1 or y1 - y0 < 2 * pad + 1:
        return None
    win = image[y0:y1, x0:x1].astype(np.float32)
    R = cv2.cornerHarris(win, config.harris_block_size, config.harris_aperture, config.harris_k)
    r_max = cv2.minMaxLoc(R)[1]
    if r_max <= 0:
        return None
    _, features = cv2.threshold(R, config.harris_relative_threshold * r_max, 1.0, cv2.THRESH_BINARY)
    m = cv2.moments(features, binaryImage=True)
    if m["m00"] == 0:
        return None
    return x0 + m["m10"] / m["m00"], y0 + m["m01"] / m["m00"]


# Half-size of the Harris window around a candidate: the blobs are a few px across.
HARRIS_HALF_PX = 3


def _locate(image: np.ndarray, u: float, v: float, config: VisionConfig):
    """Harris features around a candidate pixel, then the intensity centroid around them."""
    seed = harris_features(image, u, v, HARRIS_HALF_PX, config)
    if seed is None:
        return None
    return intensity_centroid(image, seed[0], seed[1], config.window_half_px)


def _stack_windows(image: np.ndarray, centres: list[tuple[int, int]], half: int) -> np.ndarray | None:
    """(K, 2 half + 1, 2 half + 1) float32 windows centred on integer pixels; None if one
    would leave the image."""
    h, w = image.shape
    tiles = []
    for x, y in centres:
        if x - half < 0 or y - half < 0 or x + half >= w or y + half >= h:
            return None
        tiles.append(image[y - half : y + half + 1, x - half : x + half + 1])
    return np.stack(tiles).astype(np.float32)


def locate_batch(image: np.ndarray, seeds: np.ndarray, config: VisionConfig) -> np.ndarray:
    """`_locate` for K candidate pixels at once: (K, 2) points, NaN where none is found.

    The K Harris windows are laid side by side in one mosaic, so OpenCV is called once;
    the 2-px rim of each tile, where the filters see the neighbouring tile, is ignored.
    The intensity centroids are computed for all windows with the same numpy calls.
    Windows that would leave the image are done one by one.

    Parameters
    ----------
    image : (H, W) ndarray
        Grey image, DN.
    seeds : (K, 2) ndarray
        Candidate pixels [u, v], px (rounded to whole pixels).
    config : VisionConfig
        Harris parameters and the centroid window half-size (`window_half_px`).

    Returns
    -------
    (K, 2) ndarray
        Sub-pixel points [u, v] (px), one row per seed; NaN rows where none is found.
    """
    k = len(seeds)
    out = np.full((k, 2), np.nan)
    if k == 0:
        return out
    pad = config.harris_block_size // 2 + config.harris_aperture // 2 + 1
    hh = HARRIS_HALF_PX + pad
    centres = [(int(round(u)), int(round(v))) for u, v in seeds.tolist()]
    tiles = _stack_windows(image, centres, hh)
    if tiles is None:
        for i, (u, v) in enumerate(seeds.tolist()):
            p = _locate(image, u, v, config)
            if p is not None:
                out[i] = p
        return out
    n = 2 * hh + 1
    mosaic = np.ascontiguousarray(tiles.transpose(1, 0, 2).reshape(n, k * n))
    R = cv2.cornerHarris(mosaic, config.harris_block_size, config.harris_aperture, config.harris_k)
    R = R.reshape(n, k, n).transpose(1, 0, 2)
    rim = pad - 1
    R[:, :rim, :] = 0.0
    R[:, -rim:, :] = 0.0
    R[:, :, :rim] = 0.0
    R[:, :, -rim:] = 0.0
    r_max = R.reshape(k, -1).max(axis=1)
    features = R > (config.harris_relative_threshold * r_max)[:, None, None]
    features &= (r_max > 0)[:, None, None]
    count = features.sum(axis=(1, 2))
    ramp = _RAMP[:n]
    fx = (features.sum(axis=1) @ ramp) / np.maximum(count, 1)
    fy = (features.sum(axis=2) @ ramp) / np.maximum(count, 1)
    seed_x = np.array([c[0] for c in centres]) - hh + fx
    seed_y = np.array([c[1] for c in centres]) - hh + fy
    half = config.window_half_px
    refined = [(int(round(x)), int(round(y))) for x, y in zip(seed_x.tolist(), seed_y.tolist())]
    wins = _stack_windows(image, refined, half)
    if wins is None:
        for i in range(k):
            if count[i] > 0:
                p = intensity_centroid(image, seed_x[i], seed_y[i], half)
                if p is not None:
                    out[i] = p
        return out
    m = 2 * half + 1
    total = wins.sum(axis=(1, 2))
    inner = wins[:, 1:-1, 1:-1].sum(axis=(1, 2))
    background = (total - inner) / (m * m - (m - 2) * (m - 2))
    wins -= (background + _FLOOR_DN)[:, None, None]
    np.maximum(wins, 0.0, out=wins)
    cols = wins.sum(axis=1)
    rows = wins.sum(axis=2)
    m00 = cols.sum(axis=1)
    ok = (count > 0) & (m00 > 0)
    safe = np.where(ok, m00, 1.0)
    cx = np.array([c[0] for c in refined]) - half + (cols @ _RAMP[:m]) / safe
    cy = np.array([c[1] for c in refined]) - half + (rows @ _RAMP[:m]) / safe
    out[ok, 0] = cx[ok]
    out[ok, 1] = cy[ok]
    return out


def _bright_pixels(image: np.ndarray, threshold: float) -> np.ndarray:
    _, mask = cv2.threshold(image, threshold, 255, cv2.THRESH_BINARY)
    pts = cv2.findNonZero(mask)
    return np.empty((0, 2), np.int32) if pts is None else pts.reshape(-1, 2)


def _ordered(points: np.ndarray) -> bool:
    """The points keep the plate's layout: after the common rotation, each lies within
    30° of its LED's direction from their mean."""
    return _layout_rotation(points) is not None


def _layout_rotation(points: np.ndarray) -> float | None:
    """`pattern_rotation` of points that keep the plate's layout (`_ordered`), else None:
    both from one pass over the points."""
    p = points.tolist()
    if not all(math.isfinite(c) for row in p for c in row):
        return None
    d, rot = _turns(p)
    return rot if all(abs(wrap_angle(x - rot)) < _ORDER_TOLERANCE for x in d) else None


def _assign_four(peaks: np.ndarray, prior_rotation: float = 0.0) -> np.ndarray | None:
    """Exactly four blobs at any rotation: the cyclic shift of their angular order that
    matches the plate's layout, as LED-ordered peaks; None if none fits. The rectangle
    looks the same turned by 180°: of the shifts that fit, the one nearest the prior
    rotation wins (upright for a first acquisition)."""
    c = peaks.mean(axis=0)
    a = np.arctan2(peaks[:, 1] - c[1], peaks[:, 0] - c[0])
    by_angle = np.argsort(a)
    led_by_angle = np.argsort(NOMINAL_ANGLES)  # LEDs 1, 2, 4, 3 going round
    best, best_turn = None, np.inf
    for shift in range(4):
        order = np.empty(4, dtype=int)
        order[led_by_angle] = np.roll(by_angle, shift)
        candidate = peaks[order]
        if not _ordered(candidate):
            continue
        turn = abs(wrap_angle(pattern_rotation(candidate) - prior_rotation))
        if turn < best_turn:
            best, best_turn = candidate, turn
    return best


# Of more blobs than LEDs, the subsets of the brightest this many are tried.
_MAX_SUBSET_BLOBS = 8
# How far four points may be from a parallelogram (the plate's image at moderate
# perspective): |p1 + p4 - p2 - p3| against the mean diagonal.
_PARALLELOGRAM_TOLERANCE = 0.25


def parallelogram_residual(points: np.ndarray) -> float:
    """|p1 + p4 - p2 - p3| / mean diagonal for points in LED order: 0 for the plate seen
    square on (its diagonals bisect each other), large for a stray blob among them.

    Parameters
    ----------
    points : (4, 2) array_like
        Image points [u, v] (px) of LEDs 1-4, in order.

    Returns
    -------
    float
        The residual, dimensionless (px per px of diagonal).
    """
    p = np.asarray(points, dtype=float)
    diag = 0.5 * (np.linalg.norm(p[3] - p[0]) + np.linalg.norm(p[2] - p[1]))
    return float(np.linalg.norm(p[0] + p[3] - p[1] - p[2]) / max(diag, 1e-9))


def _best_four(peaks: np.ndarray, values: np.ndarray, prior_rotation: float) -> np.ndarray | None:
    """More blobs than LEDs (reflections): the four of the brightest that fit the plate's
    layout and are nearest a parallelogram; None if no subset fits."""
    keep = np.argsort(-values, kind="stable")[:_MAX_SUBSET_BLOBS]
    best, best_score = None, _PARALLELOGRAM_TOLERANCE
    for subset in itertools.combinations(sorted(keep.tolist()), N_LEDS):
        four = _assign_four(peaks[list(subset)], prior_rotation)
        if four is None:
            continue
        score = parallelogram_residual(four)
        if score < best_score:
            best, best_score = four, score
    return best


def _detect_full(
    image: np.ndarray, centre: np.ndarray | None, config: VisionConfig, rotation: float = 0.0
) -> Detection:
    pts = _bright_pixels(image, config.bright_threshold_dn)
    detection = _classify(image, pts, centre, config, rotation)
    if not detection.valid and centre is not None and len(pts):
        # The plate moved too far for C(t-1) to separate its LEDs: acquire afresh.
        detection = _classify(image, pts, None, config)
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
    image: np.ndarray, pts: np.ndarray, centre: np.ndarray | None, config: VisionConfig, rotation: float = 0.0
) -> Detection:
    empty = np.full((N_LEDS, 2), np.nan)
    n = len(pts)
    if n == 0 or n > config.max_bright_pixels:
        return Detection(empty, False, centre if centre is not None else np.full(2, np.nan), "full", n)
    values = image[pts[:, 1], pts[:, 0]]
    peaks = bright_clusters(pts, values, float(config.window_half_px))
    c = peaks.mean(axis=0) if centre is None or not np.all(np.isfinite(centre)) else centre
    sec = section_of(peaks[:, 0], peaks[:, 1], c, rotation)
    peak_values = image[peaks[:, 1].astype(int), peaks[:, 0].astype(int)]
    chosen = np.full((N_LEDS, 2), np.nan)
    for i in range(N_LEDS):
        idx = np.flatnonzero(sec == i)
        if idx.size:
            chosen[i] = peaks[idx[np.argmax(peak_values[idx])]]  # the section's brightest blob
    if not _ordered(chosen) and len(peaks) == N_LEDS:
        # Turned too far for the sections (large roll, or off-axis perspective).
        four = _assign_four(peaks, rotation)
        if four is not None:
            chosen = four
    elif not _ordered(chosen) and len(peaks) > N_LEDS:
        four = _best_four(peaks, peak_values, rotation)
        if four is not None:
            chosen = four
    points = empty.copy()
    have = np.isfinite(chosen).all(axis=1)
    points[have] = locate_batch(image, chosen[have], config)
    found = np.isfinite(points).all(axis=1)
    valid = bool(found.all()) and _ordered(points)
    if valid:
        return Detection(points, True, points.mean(axis=0), "full", n, found, pattern_rotation(points))
    return Detection(points, False, c, "full", n, found, rotation)


def _detect_tracking(image: np.ndarray, previous: Detection, config: VisionConfig) -> Detection | None:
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
    rotation = _layout_rotation(points)
    if rotation is None:
        return None
    (u1, v1), (u2, v2), (u3, v3), (u4, v4) = points.tolist()
    centre = np.array([(u1 + u2 + u3 + u4) * 0.25, (v1 + v2 + v3 + v4) * 0.25])
    return Detection(
        points, True, centre, "tracking", 4 * (2 * half + 1) ** 2, np.ones(N_LEDS, bool), rotation
    )


def detect_leds(
    image: np.ndarray, previous: Detection | None = None, config: VisionConfig | None = None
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

    Returns
    -------
    Detection
        ``points`` (4, 2) [u, v] px in LED order 1-4 (NaN where not found), ``valid``,
        ``centre`` (2,) px, ``mode`` ("full" or "tracking"), ``candidates`` (pixels
        examined), ``found`` (4,) bool, ``rotation`` (in-image rotation, rad).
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
    rotation = previous.rotation if previous is not None else 0.0
    return _detect_full(image, centre, config, rotation)
