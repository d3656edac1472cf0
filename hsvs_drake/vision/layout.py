"""The plate's layout in the image (paper §4.1, Fig 4): the four sections and the LED order.

Seen upright (O_x to the right, O_y down the image), each LED lies in a direction from
the plate's centre; the four sections around the centre C are the sectors nearest those
directions, turned by the plate's in-image rotation. `PlateLayout.of(leds_O)` derives the
directions from the plate given (the scenario's `target.led_positions_m`), so the
sections follow any plate. Points in LED order keep the layout when, after their common
rotation, each lies within the layout's tolerance of its LED's direction. Of more blobs
than LEDs, the four kept are those nearest an affine image of the plate (`best_four`).
The configuration refuses plates these cannot separate (`hsvs_drake.config.target`).
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np

from hsvs_drake.geometry.frames import wrap_angle
from hsvs_drake.geometry.plate import (
    affine_weights,
    in_convex_position,
    led_directions,
    smallest_direction_gap,
)

N_LEDS = 4

# A point further than this from its section's direction breaks the layout (at most; a
# plate whose LED directions are closer together gets half their smallest gap).
MAX_ORDER_TOLERANCE = math.radians(30.0)
# How far four points may be from an affine image of the plate (its image at moderate
# perspective): |Σ nᵢ pᵢ| against the mean diagonal (`affine_residual`).
AFFINE_TOLERANCE = 0.25
# Of more blobs than LEDs, the subsets of the brightest this many are tried.
MAX_SUBSET_BLOBS = 8


@dataclass(frozen=True)
class PlateLayout:
    """The LEDs' directions from the plate's centre as the camera sees it upright (rad,
    image axes, v down), how far a point may turn from its own direction (rad), and the
    plate's `affine_weights` (n with Σ nᵢ = 0, Σ nᵢ pᵢ = 0: kept by its affine images)."""

    angles: tuple[float, float, float, float]
    tolerance: float
    weights: tuple[float, float, float, float]

    @staticmethod
    def of(leds_O: np.ndarray) -> PlateLayout:
        """The layout of a plate, LEDs 1-4 in O (4, 3) m (cached per plate).

        Parameters
        ----------
        leds_O : (4, 3) array_like
            The LEDs in the plate frame O, m (z = 0).

        Returns
        -------
        PlateLayout
            atan2(y − ȳ, x − x̄) of each LED about their mean, the tolerance
            min(30°, half the smallest angular gap between neighbouring directions), and
            the plate's affine weights.

        Raises
        ------
        ValueError
            An LED inside the triangle of the others (refused by the configuration's
            plate rule): its direction from the centre swings with perspective.
        """
        return _layout(tuple(map(tuple, np.asarray(leds_O, dtype=float)[:, :2].tolist())))

    @functools.cached_property
    def array(self) -> np.ndarray:
        """`angles` as a (4,) array."""
        return np.array(self.angles)

    @functools.cached_property
    def order_round(self) -> np.ndarray:
        """The LED indices sorted by direction (going round the centre)."""
        return np.argsort(self.array)


@functools.lru_cache(maxsize=16)
def _layout(leds_xy: tuple[tuple[float, float], ...]) -> PlateLayout:
    weights = affine_weights(leds_xy)
    if not in_convex_position(weights):
        raise ValueError(
            f"plate {leds_xy!r}: an LED lies inside the triangle of the others; the detector"
            " needs the corners of a convex quadrilateral (hsvs_drake.config.target.check_plate)"
        )
    angles = led_directions(np.array(leds_xy))
    tolerance = min(MAX_ORDER_TOLERANCE, 0.5 * smallest_direction_gap(angles))
    return PlateLayout(tuple(angles.tolist()), tolerance, weights)


def section_of(
    u: np.ndarray, v: np.ndarray, centre: np.ndarray, layout: PlateLayout, rotation: float = 0.0
) -> np.ndarray:
    """Section index 0..3 (LED 1..4) of pixels around the centre.

    With no rotation the sections are the sectors nearest the LEDs' upright directions
    (for the paper's plate: top-left, top-right, bottom-left, bottom-right); with one,
    the sectors turn with the plate.

    Parameters
    ----------
    u : (N,) array_like
        Pixel columns, px.
    v : (N,) array_like
        Pixel rows (v down), px.
    centre : (2,) array_like
        The centre C [u, v] the sections are around, px.
    layout : PlateLayout
        The plate's LED directions.
    rotation : float, optional
        In-image rotation of the plate, rad (see `pattern_rotation`).

    Returns
    -------
    (N,) ndarray of int
        For each pixel, the section (0..3, i.e. LED 1..4) whose direction is nearest to it.
    """
    a = np.arctan2(np.asarray(v, float) - centre[1], np.asarray(u, float) - centre[0])
    d = np.abs(wrap_angle(a[:, None] - layout.array[None, :] - rotation))
    return np.argmin(d, axis=1)


def _angles_about_mean(points) -> list[float]:
    p = points.tolist() if isinstance(points, np.ndarray) else points
    cu = (p[0][0] + p[1][0] + p[2][0] + p[3][0]) * 0.25
    cv = (p[0][1] + p[1][1] + p[2][1] + p[3][1]) * 0.25
    return [math.atan2(v - cv, u - cu) for u, v in p]


def _turns(points, layout: PlateLayout) -> tuple[list[float], float]:
    """Each point's angle about their mean minus its LED's direction, and the circular
    mean of those: the plate's in-image rotation."""
    d = [a - n for a, n in zip(_angles_about_mean(points), layout.angles)]
    return d, math.atan2(sum(map(math.sin, d)), sum(map(math.cos, d)))


def pattern_rotation(points: np.ndarray, layout: PlateLayout) -> float:
    """In-image rotation (rad) of four points in LED order, relative to the upright plate.

    Parameters
    ----------
    points : (4, 2) array_like
        Image points [u, v] (px) of LEDs 1-4, in order.
    layout : PlateLayout
        The plate's LED directions seen upright.

    Returns
    -------
    float
        Circular mean of the points' angles about their mean minus the LEDs' upright
        directions, rad in [-π, π] (0 for the upright plate).
    """
    return _turns(points, layout)[1]


def layout_rotation(points: np.ndarray, layout: PlateLayout) -> float | None:
    """`pattern_rotation` of points that keep the plate's layout, else None: each point,
    after the common rotation, within the layout's tolerance of its LED's direction."""
    p = points.tolist()
    if not all(math.isfinite(c) for row in p for c in row):
        return None
    d, rot = _turns(p, layout)
    return rot if all(abs(wrap_angle(x - rot)) < layout.tolerance for x in d) else None


def keeps_layout(points: np.ndarray, layout: PlateLayout) -> bool:
    """Whether four points in LED order keep the plate's layout (`layout_rotation`)."""
    return layout_rotation(points, layout) is not None


def assign_four(peaks: np.ndarray, layout: PlateLayout, prior_rotation: float = 0.0) -> np.ndarray | None:
    """Exactly four blobs at any rotation: the cyclic shift of their angular order that
    matches the plate's layout, as LED-ordered peaks; None if none fits. A symmetric
    plate looks the same turned (a rectangle by 180°): of the shifts that fit, the one
    nearest the prior rotation wins (upright for a first acquisition)."""
    c = peaks.mean(axis=0)
    a = np.arctan2(peaks[:, 1] - c[1], peaks[:, 0] - c[0])
    by_angle = np.argsort(a)
    best, best_turn = None, np.inf
    for shift in range(4):
        order = np.empty(4, dtype=int)
        order[layout.order_round] = np.roll(by_angle, shift)
        candidate = peaks[order]
        if not keeps_layout(candidate, layout):
            continue
        turn = abs(wrap_angle(pattern_rotation(candidate, layout) - prior_rotation))
        if turn < best_turn:
            best, best_turn = candidate, turn
    return best


def affine_residual(points: np.ndarray, weights: tuple[float, float, float, float]) -> float:
    """How far four image points in LED order are from an affine image of the plate:
    |Σ nᵢ pᵢ| / mean diagonal, n the plate's `affine_weights` (0 for any affine image;
    for a parallelogram with LEDs 1 and 4 opposite, |p1 + p4 - p2 - p3| / mean diagonal),
    large for a stray blob among them.

    Parameters
    ----------
    points : (4, 2) array_like
        [u, v] of LEDs 1, 2, 3, 4 (px), in that order.
    weights : tuple of 4 floats
        The plate's affine weights, two positive (one diagonal's corners, n₁ > 0) and two
        negative (the other's): a plate in convex position, as the configuration asks.

    Returns
    -------
    float
        |Σ nᵢ pᵢ| over the mean length of the two diagonals (px per px).
    """
    p = np.asarray(points, dtype=float)
    i, j = (k for k in range(4) if weights[k] > 0.0)
    m, n = (k for k in range(4) if weights[k] < 0.0)
    # Σ nᵢ pᵢ, one diagonal's corners added, the other's taken away
    s = weights[i] * p[i] + weights[j] * p[j] + weights[m] * p[m] + weights[n] * p[n]
    diag = 0.5 * (np.linalg.norm(p[j] - p[i]) + np.linalg.norm(p[n] - p[m]))
    return float(np.linalg.norm(s) / max(diag, 1e-9))


def best_four(
    peaks: np.ndarray, values: np.ndarray, layout: PlateLayout, prior_rotation: float
) -> np.ndarray | None:
    """More blobs than LEDs (reflections): the four of the brightest that fit the plate's
    layout and are nearest an affine image of the plate (`affine_residual`); None if no
    subset fits."""
    keep = np.argsort(-values, kind="stable")[:MAX_SUBSET_BLOBS]
    best, best_score = None, AFFINE_TOLERANCE
    for subset in itertools.combinations(sorted(keep.tolist()), N_LEDS):
        four = assign_four(peaks[list(subset)], layout, prior_rotation)
        if four is None:
            continue
        score = affine_residual(four, layout.weights)
        if score < best_score:
            best, best_score = four, score
    return best
