"""The photometric renderer: LED blobs, read and shot noise, an 8-bit grey frame.

Each LED is a Gaussian blob whose size and brightness follow from the LED's radius and
its depth (`led_blob_sigma`, `led_blob_peak`), smeared over the exposure for motion
blur; the background is the black level plus read noise (`NoiseBank`), the blobs carry
shot noise (`render_blobs`). `render_frame` draws a frame of the plate from a seed.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from hsvs_drake.config import CameraConfig
from hsvs_drake.seeding import stream
from hsvs_drake.sensors.camera_model import CameraModel

_NOISE_BANK_FRAMES = 8
_NOISE_PAD = 32
# Around each blob the background is drawn afresh at every frame: the bank's crops
# repeat (8 frames × 32 × 32 offsets are 8192 backgrounds, and a 20 s hold at 350 Hz
# draws 7000), so what the detector reads near an LED would recur. Within this many px
# of a blob's path lie the windows whose pixels set an LED's point: the Harris window
# (±6 px of the brightest pixel) and the centroid's (±6 px of the Harris centroid);
# the tracking search reads ±16 px but only for its brightest pixel, the LED's
# (tests/test_camera_noise.py).
FRESH_NOISE_HALF_PX = 12


@dataclass(frozen=True)
class Blob:
    """One light source in the image: where it is over the exposure, how big and bright."""

    uv_start: tuple[float, float]  # px, at the start of the exposure
    uv_end: tuple[float, float]  # px, at the capture time (end of the exposure)
    sigma: float  # px
    peak: float  # DN above the black level, before saturation


def led_blob_sigma(depth_m: float, c: CameraConfig, f_px: float) -> float:
    """Blob sigma (px): the LED disc's image (radius/2 as a Gaussian sigma) with the optics' blur.

    Parameters
    ----------
    depth_m : float
        Depth of the LED along the optical axis C_z, m (floored at 1 mm).
    c : CameraConfig
        LED radius `led_radius_m` (m) and optical blur `psf_sigma_px` (px).
    f_px : float
        Focal length, px.

    Returns
    -------
    float
        Gaussian sigma of the blob, px: sqrt(psf_sigma_px² + (f_px led_radius_m / (2 depth))²).
    """
    disc = 0.5 * f_px * c.led_radius_m / max(depth_m, 1e-3)
    return math.sqrt(c.psf_sigma_px**2 + disc * disc)


def led_blob_peak(depth_m: float, sigma: float, c: CameraConfig, f_px: float) -> float:
    """Peak DN: the LED's flux falls as 1/depth², spread over the blob's area.

    Parameters
    ----------
    depth_m : float
        Depth of the LED along the optical axis C_z, m.
    sigma : float
        The blob's Gaussian sigma at that depth (`led_blob_sigma`), px.
    c : CameraConfig
        Peak brightness `led_peak_dn` (DN) at the reference depth `led_ref_depth_m` (m).
    f_px : float
        Focal length, px.

    Returns
    -------
    float
        Peak of the blob above the black level, DN, before saturation:
        led_peak_dn (led_ref_depth_m / depth)² (sigma at the reference depth / sigma)².
    """
    ref_sigma = led_blob_sigma(c.led_ref_depth_m, c, f_px)
    return c.led_peak_dn * (c.led_ref_depth_m / depth_m) ** 2 * (ref_sigma / sigma) ** 2


def led_blobs(
    p_CL: np.ndarray, uv_start: np.ndarray, uv_end: np.ndarray, visible, c: CameraConfig, f_px: float
) -> list[Blob]:
    """The visible LEDs' blobs: where each is over the exposure, its size and brightness.

    Parameters
    ----------
    p_CL : (N, 3) ndarray
        The LEDs expressed in C, m (the depth z sets size and brightness).
    uv_start : (N, 2) ndarray
        Their pixels [u, v] at the start of the exposure, px.
    uv_end : (N, 2) ndarray
        Their pixels [u, v] at the capture (end of the exposure), px.
    visible : (N,) ndarray of bool
        Which LEDs get a blob.
    c : CameraConfig
        LED radius, optical blur, peak brightness and its reference depth.
    f_px : float
        Focal length, px.

    Returns
    -------
    list of Blob
        One blob per visible LED, in LED order.
    """
    blobs = []
    for i in np.flatnonzero(visible):
        depth = float(p_CL[i, 2])
        sigma = led_blob_sigma(depth, c, f_px)
        blobs.append(Blob(tuple(uv_start[i]), tuple(uv_end[i]), sigma, led_blob_peak(depth, sigma, c, f_px)))
    return blobs


class NoiseBank:
    """Pre-drawn background frames (black level + read noise), so a frame costs a copy.

    A frame picks one of a few padded noise frames and a random crop offset from its
    own seeded generator; near the LEDs the noise is drawn afresh (`fresh_noise_around`).
    """

    def __init__(self, width: int, height: int, black_dn: float, read_dn: float, seed: int, label: str):
        rng = stream(seed, label)
        shape = (_NOISE_BANK_FRAMES, height + _NOISE_PAD, width + _NOISE_PAD)
        frames = black_dn + read_dn * rng.standard_normal(shape, dtype=np.float32)
        self._frames = np.clip(np.rint(frames), 0, 255).astype(np.uint8)
        self._w, self._h = width, height

    def background(self, rng: np.random.Generator, out: np.ndarray | None = None) -> np.ndarray:
        """A background frame: a new array, or written into `out` (H, W) and returned."""
        k, dy, dx = rng.integers(0, (_NOISE_BANK_FRAMES, _NOISE_PAD, _NOISE_PAD))
        crop = self._frames[k, dy : dy + self._h, dx : dx + self._w]
        if out is None:
            return crop.copy()
        np.copyto(out, crop)
        return out


@functools.lru_cache(maxsize=4)
def noise_bank(width: int, height: int, black_dn: float, read_dn: float, seed: int, label: str) -> NoiseBank:
    """The `NoiseBank` of an image size, noise level, seed and stream label, built once
    (LRU of 4)."""
    return NoiseBank(width, height, black_dn, read_dn, seed, label)


def fresh_noise_around(
    image: np.ndarray,
    blobs: list[Blob],
    black_dn: float,
    read_dn: float,
    rng: np.random.Generator,
    half: int = FRESH_NOISE_HALF_PX,
) -> np.ndarray:
    """Redraw the background (black level + read noise) within `half` px of each blob's
    path, in place, from `rng`; returns `image`.

    Parameters
    ----------
    image : (H, W) ndarray of uint8
        The background frame (before the blobs are added), DN; modified in place.
    blobs : list of Blob
        The light sources about to be drawn; those with a non-finite pixel are skipped.
    black_dn : float
        Black level, DN.
    read_dn : float
        Read-noise sigma, DN.
    rng : numpy.random.Generator
        Source of the fresh noise (its own stream: the frame's other draws are unchanged).
    half : int, optional
        Margin around the path from uv_start to uv_end, px.

    Returns
    -------
    (H, W) ndarray of uint8
        `image` itself: DN = clip(rint(black_dn + read_dn n), 0, 255), n ~ N(0, 1), in
        each window (clipped to the image).
    """
    h, w = image.shape
    windows = []
    for b in blobs:
        (u0, v0), (u1, v1) = b.uv_start, b.uv_end
        if not all(math.isfinite(x) for x in (u0, v0, u1, v1)):
            continue
        x0, x1 = max(int(min(u0, u1)) - half, 0), min(int(max(u0, u1)) + half + 2, w)
        y0, y1 = max(int(min(v0, v1)) - half, 0), min(int(max(v0, v1)) + half + 2, h)
        if x0 < x1 and y0 < y1:
            windows.append((y0, y1, x0, x1))
    sizes = [(y1 - y0) * (x1 - x0) for y0, y1, x0, x1 in windows]
    # One draw for all windows, in blob order.
    noise = black_dn + read_dn * rng.standard_normal(sum(sizes), dtype=np.float32)
    dn = np.clip(np.rint(noise), 0, 255).astype(np.uint8)
    start = 0
    for (y0, y1, x0, x1), n in zip(windows, sizes):
        image[y0:y1, x0:x1] = dn[start : start + n].reshape(y1 - y0, x1 - x0)
        start += n
    return image


def render_blobs(
    background: np.ndarray,
    blobs: list[Blob],
    rng: np.random.Generator,
    conversion_gain: float,
    motion_blur: bool = True,
) -> np.ndarray:
    """Add Gaussian blobs (with shot noise) to a background image in place; returns it.

    Parameters
    ----------
    background : (H, W) ndarray of uint8
        Background frame (black level and read noise), DN; modified in place.
    blobs : list of Blob
        Light sources to add; those with a non-finite pixel are skipped.
    rng : numpy.random.Generator
        Source of the shot noise.
    conversion_gain : float
        Sensor conversion gain, e-/DN (shot-noise sigma = sqrt(signal / gain), DN).
    motion_blur : bool, optional
        Smear each blob from uv_start to uv_end (up to 16 sub-steps); otherwise draw it
        at uv_end only.

    Returns
    -------
    (H, W) ndarray of uint8
        `background` itself, with the blobs, clipped to 0-255 DN.
    """
    h, w = background.shape
    for b in blobs:
        (u0, v0), (u1, v1) = b.uv_start, b.uv_end
        if not all(math.isfinite(x) for x in (u0, v0, u1, v1)):
            continue
        steps = max(1, min(16, int(math.ceil(math.hypot(u1 - u0, v1 - v0) / 0.5)))) if motion_blur else 1
        r = int(math.ceil(3.5 * b.sigma + (abs(u1 - u0) + abs(v1 - v0) if motion_blur else 0.0)))
        uc, vc = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
        x0, x1 = max(int(uc) - r, 0), min(int(uc) + r + 2, w)
        y0, y1 = max(int(vc) - r, 0), min(int(vc) + r + 2, h)
        if x0 >= x1 or y0 >= y1:
            continue
        xs = np.arange(x0, x1, dtype=np.float64)
        ys = np.arange(y0, y1, dtype=np.float64)
        inv = -0.5 / (b.sigma * b.sigma)
        # The blob at each sub-step along the path, summed: separable, so one product of
        # the (steps, rows) and (steps, columns) Gaussian profiles.
        a = (np.arange(steps) + 0.5) / steps if steps > 1 else np.ones(1)
        us, vs = u0 + a * (u1 - u0), v0 + a * (v1 - v0)
        signal = np.exp(inv * (ys - vs[:, None]) ** 2).T @ np.exp(inv * (xs - us[:, None]) ** 2)
        signal *= b.peak / steps
        noisy = signal + np.sqrt(signal / conversion_gain) * rng.standard_normal(signal.shape)
        patch = background[y0:y1, x0:x1].astype(np.float64) + noisy
        background[y0:y1, x0:x1] = np.clip(np.rint(patch), 0, 255).astype(np.uint8)
    return background


def render_frame(
    model: CameraModel,
    p_CL: np.ndarray,
    config: CameraConfig,
    seed: int = 0,
    visible: np.ndarray | None = None,
    p_CL_start: np.ndarray | None = None,
    extra: list[Blob] = (),
) -> np.ndarray:
    """An 8-bit frame (height, width) of LEDs at p_CL (N, 3 in C).

    `p_CL_start` are the LEDs at the start of the exposure (motion blur); `extra`
    adds other light sources (reflections). The same seed gives the same image.

    Parameters
    ----------
    model : CameraModel
        The camera that sees the LEDs (intrinsics, distortion, image size).
    p_CL : (N, 3) array_like
        The LEDs expressed in C at the capture (end of the exposure), m.
    config : CameraConfig
        LED rendering, noise and motion-blur settings.
    seed : int, optional
        Seed of the frame's noise.
    visible : (N,) ndarray of bool, optional
        Which LEDs to draw (default: those in view and more than 0.05 m in front).
    p_CL_start : (N, 3) ndarray, optional
        The LEDs in C at the start of the exposure, m (default: `p_CL`, no blur).
    extra : list of Blob, optional
        Other light sources to draw.

    Returns
    -------
    (height, width) ndarray of uint8
        The frame, DN.
    """
    rng = stream(seed, "render_frame/render")
    p_CL = np.atleast_2d(p_CL)
    uv = model.project(p_CL)
    uv0 = uv if p_CL_start is None else model.project(p_CL_start)
    if visible is None:
        visible = model.in_view(uv) & (p_CL[:, 2] > 0.05)
    blobs = [*extra, *led_blobs(p_CL, uv0, uv, visible, config, model.fx)]
    bank = noise_bank(
        model.width,
        model.height,
        config.black_level_dn,
        config.read_noise_dn,
        seed,
        "render_frame/noise_bank",
    )
    background = fresh_noise_around(
        bank.background(rng),
        blobs,
        config.black_level_dn,
        config.read_noise_dn,
        stream(seed, "render_frame/read_noise"),
    )
    return render_blobs(background, blobs, rng, config.conversion_gain_e_per_dn, config.motion_blur)
