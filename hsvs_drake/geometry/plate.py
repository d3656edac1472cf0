"""The 4-LED plate's geometry as the detector uses it: the LEDs' directions about their
mean (the detector's sections, `hsvs_drake.vision.layout`) and the affine relation of
the four points (its filter of stray blobs). Pure functions of the plate, shared by the
configuration's plate rule (`hsvs_drake.config.target`) and the detector.
"""

from __future__ import annotations

import math

import numpy as np


def led_directions(leds_xy: np.ndarray) -> np.ndarray:
    """Each LED's direction from the LEDs' mean, rad.

    Parameters
    ----------
    leds_xy : (4, 2) array_like
        LEDs 1-4 [x, y] in the plate frame O, m.

    Returns
    -------
    (4,) ndarray
        atan2(y − ȳ, x − x̄) of each LED, rad in [-π, π].
    """
    xy = np.asarray(leds_xy, dtype=float)
    centre = xy.mean(axis=0)
    return np.arctan2(xy[:, 1] - centre[1], xy[:, 0] - centre[0])


def smallest_direction_gap(angles: np.ndarray) -> float:
    """The smallest angle between neighbouring directions going round, rad.

    Parameters
    ----------
    angles : (N,) array_like
        Directions, rad in [-π, π].

    Returns
    -------
    float
        min over neighbours of the gap between them (the last to the first across ±π);
        0 when two directions coincide.
    """
    ordered = np.sort(np.asarray(angles, dtype=float))
    gaps = np.diff(np.append(ordered, ordered[0] + 2 * math.pi))
    return float(gaps.min())


def _doubled_area(a, b, c) -> float:
    # Signed doubled area of the triangle abc: (b − a) × (c − a).
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def affine_weights(leds_xy: np.ndarray) -> tuple[float, float, float, float]:
    """The affine relation of four points in a plane: the weights n with Σ nᵢ = 0 and
    Σ nᵢ pᵢ = 0, which every affine image of the points keeps.

    By Cramer's rule nᵢ = (−1)ⁱ Dᵢ, Dᵢ the doubled signed area of the triangle of the
    other three points; scaled so that the largest |nᵢ| is 1 and n₁ > 0. The four are in
    convex position (none inside the triangle of the others) exactly when two weights
    are positive and two negative; the two of one sign are then opposite corners
    (diagonals): a parallelogram with LEDs 1 and 4 opposite has n = (1, −1, −1, 1).

    Parameters
    ----------
    leds_xy : (4, 2) array_like
        LEDs 1-4 [x, y] in the plate frame O, m (no three collinear).

    Returns
    -------
    tuple of 4 floats
        n₁..n₄.
    """
    p = [(float(x), float(y)) for x, y in np.asarray(leds_xy, dtype=float)[:, :2].tolist()]
    d = [_doubled_area(*(p[j] for j in range(4) if j != i)) for i in range(4)]
    n = [d[0], -d[1], d[2], -d[3]]
    scale = max(map(abs, n)) * (1.0 if n[0] > 0 else -1.0)
    return tuple(v / scale for v in n)


def in_convex_position(weights: tuple[float, float, float, float]) -> bool:
    """Whether four points with these `affine_weights` are in convex position: two
    weights positive and two negative (a point inside the others' triangle gives 3 : 1)."""
    return sum(w > 0.0 for w in weights) == 2 and sum(w < 0.0 for w in weights) == 2
