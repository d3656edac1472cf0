"""Sub-pixel LED points (paper §4.2, eq 1-3): Harris features, then image moments.

Around a candidate pixel the Harris response (eq 1-2, OpenCV) is thresholded and the
centroid of the features by image moments (eq 3) seeds a background-subtracted intensity
centroid, which gives the sub-pixel point (`locate`); `locate_batch` does it for all
candidates of a frame with one OpenCV call.
"""

from __future__ import annotations

import cv2
import numpy as np

from hsvs_drake.config import VisionConfig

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
        The frame, grey levels in DN.
    u, v : float
        The candidate pixel's column and row (px), rounded: the window's centre.
    half : int
        Half-size of the window (px), padded for the Harris filters' support and clipped
        to the image.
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


def locate(image: np.ndarray, u: float, v: float, config: VisionConfig) -> tuple[float, float] | None:
    """One LED's sub-pixel point: the Harris features around a candidate pixel (u, v),
    then the intensity centroid around them; None where either finds nothing."""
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
    """`locate` for K candidate pixels at once: (K, 2) points, NaN where none is found.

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
            p = locate(image, u, v, config)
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
