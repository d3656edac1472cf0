"""The envelope's figure (envelope.png): per smoothing choice and plate scale, a heat map
over recognition rate × latency (both on log axes) of the first required metric, the
contour of each bound labelled with it, the cells that meet the requirement outlined as
one region, the uncertain ones hatched, and each cell marked met (✓), failed (✗) or
uncertain (?) with its value."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.colors import Normalize
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from hsvs_drake.io.plots import new_figure, save_figure
from hsvs_drake.studies.envelope_require import FAILED, MET, UNCERTAIN, Bound

SYMBOL = {MET: "✓", FAILED: "✗", UNCERTAIN: "?"}
CONTOUR_COLOURS = ("tab:red", "tab:orange", "tab:pink", "tab:cyan", "white")


def _edges(values: list[float]) -> np.ndarray:
    """Cell edges on a log axis: the geometric midpoints, and half a step beyond the ends."""
    logs = np.log10(values)
    if len(logs) == 1:
        return 10 ** np.array([logs[0] - 0.15, logs[0] + 0.15])
    mids = (logs[1:] + logs[:-1]) / 2
    return 10 ** np.concatenate([[logs[0] - (mids[0] - logs[0])], mids, [logs[-1] + (logs[-1] - mids[-1])]])


def _what(bound: Bound) -> str:
    """What the heat map of a bound's name shows, in words."""
    if bound.is_margin:
        source = "model margin"
    else:
        source = "mean over seeds"
    axis = "" if bound.index is not None or bound.columns == (bound.name,) else ", worst axis"
    index = "" if bound.index is None else f"[{bound.index}]"
    return f"{bound.name}{index} ({source}{axis})"


def _outline(ax, met: np.ndarray, xe: np.ndarray, ye: np.ndarray) -> None:
    """Draw the border of the met cells: every side of a met cell whose neighbour is not met."""
    rows, cols = met.shape
    for j in range(rows):
        for i in range(cols):
            if not met[j, i]:
                continue
            sides = [
                (j == 0 or not met[j - 1, i], [xe[i], xe[i + 1]], [ye[j], ye[j]]),
                (j == rows - 1 or not met[j + 1, i], [xe[i], xe[i + 1]], [ye[j + 1], ye[j + 1]]),
                (i == 0 or not met[j, i - 1], [xe[i], xe[i]], [ye[j], ye[j + 1]]),
                (i == cols - 1 or not met[j, i + 1], [xe[i + 1], xe[i + 1]], [ye[j], ye[j + 1]]),
            ]
            for draw, x, y in sides:
                if draw:
                    ax.plot(x, y, color="black", lw=3.5, solid_capstyle="projecting", zorder=5)


def _contours(ax, bounds: list[Bound], grids: list[np.ndarray], rates, lat_ms) -> list[str]:
    """Each bound's contour at its value, labelled with it; returns a note per bound for
    the legend ("" when drawn)."""
    notes = []
    for k, (b, z) in enumerate(zip(bounds, grids)):
        colour = CONTOUR_COLOURS[k % len(CONTOUR_COLOURS)]
        finite = z[np.isfinite(z)]
        crossed = finite.size and finite.min() < b.value < finite.max()
        if not crossed:
            notes.append(" (not crossed on this grid)")
            continue
        if z.shape[0] < 2 or z.shape[1] < 2:
            _crossings(ax, b, z, rates, lat_ms, colour)
            notes.append("")
            continue
        masked = np.ma.masked_invalid(np.clip(z, -1e300, 1e300))
        cs = ax.contour(
            rates, lat_ms, masked, levels=[b.value], colors=[colour], linewidths=2.2, linestyles="--"
        )
        centres = np.log10([[x, y] for y in lat_ms for x in rates])
        _label(ax, cs, b.text, colour, centres)
        notes.append("")
    return notes


def _crossings(ax, b: Bound, z: np.ndarray, rates: np.ndarray, lat_ms: np.ndarray, colour: str) -> None:
    """On a grid of one latency (or one rate) the bound's contour is where the values
    cross it between neighbouring cells (interpolated on the log axis): a line across."""
    along, values = (rates, z[0]) if z.shape[0] == 1 else (lat_ms, z[:, 0])
    for i in range(len(along) - 1):
        a, c = values[i] - b.value, values[i + 1] - b.value
        if not (np.isfinite(a) and np.isfinite(c)) or a * c > 0 or a == c:
            continue
        at = 10 ** (np.log10(along[i]) + a / (a - c) * (np.log10(along[i + 1]) - np.log10(along[i])))
        line = ax.axvline if z.shape[0] == 1 else ax.axhline
        line(at, color=colour, lw=2.2, ls="--", zorder=5)
        box = {"facecolor": "white", "alpha": 0.9, "pad": 1.5, "edgecolor": colour}
        x, y = (at, lat_ms[0] * 1.25) if z.shape[0] == 1 else (rates[0] * 1.1, at)
        ax.text(x, y, b.text, fontsize=8, ha="center", va="center", bbox=box, zorder=7)


def _label(ax, cs, text: str, colour: str, centres: np.ndarray) -> None:
    """Write `text` on a contour, level and boxed: on its longest piece (lengths on the
    log axes), at the point of its middle 70% farthest from every cell's centre (where
    the cell's value is written)."""
    pieces = [np.log10(p) for p in cs.allsegs[0] if len(p) > 1 and (p > 0).all()]
    if not pieces:
        return
    arcs = [np.r_[0.0, np.cumsum(np.hypot(*np.diff(q, axis=0).T))] for q in pieces]
    k = int(np.argmax([arc[-1] for arc in arcs]))
    at = np.linspace(0.15, 0.85, 29) * arcs[k][-1]
    points = np.column_stack([np.interp(at, arcs[k], pieces[k][:, i]) for i in (0, 1)])
    clearance = np.min(np.linalg.norm(points[:, None, :] - centres[None, :, :], axis=2), axis=1)
    x, y = (10 ** points[int(np.argmax(clearance))]).tolist()
    box = {"facecolor": "white", "alpha": 0.9, "pad": 1.5, "edgecolor": colour}
    ax.text(x, y, text, fontsize=8, color="black", ha="center", va="center", bbox=box, zorder=7)


def _cells(ax, status: np.ndarray, z: np.ndarray, xe, ye, norm: Normalize, cmap) -> None:
    """Each cell's symbol and value, and the hatching of the uncertain ones."""
    for j in range(status.shape[0]):
        for i in range(status.shape[1]):
            x, y = math.sqrt(xe[i] * xe[i + 1]), math.sqrt(ye[j] * ye[j + 1])
            v = z[j, i]
            rgb = cmap(norm(v))[:3] if np.isfinite(v) else (0.8, 0.8, 0.8)
            dark = 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2] <= 0.5
            text = f"{SYMBOL[status[j, i]]}\n{v:.3g}" if np.isfinite(v) else SYMBOL[status[j, i]]
            unsure = status[j, i] == UNCERTAIN
            box = {"facecolor": "white", "alpha": 0.8, "pad": 1.0, "edgecolor": "none"} if unsure else None
            ink = "white" if dark and not unsure else "black"
            ax.text(x, y, text, ha="center", va="center", fontsize=8, color=ink, zorder=6, bbox=box)
            if unsure:
                w, h = xe[i + 1] - xe[i], ye[j + 1] - ye[j]
                hatch = "0.85" if dark else "0.2"
                ax.add_patch(
                    Rectangle((xe[i], ye[j]), w, h, fill=False, hatch="///", edgecolor=hatch, lw=0, zorder=4)
                )


def _grids(plan, verdicts: Mapping, values: Mapping, choice) -> tuple[np.ndarray, list[np.ndarray]]:
    """(status, [value per bound]) arrays of one panel, latency × rate."""
    rates, lats = plan.grid.rates, plan.grid.latencies
    cells = {(c.rate, c.latency): c for c in plan.grid.cells if c.choice == choice}
    status = np.array([[verdicts[cells[r, d]].status for r in rates] for d in lats])
    grids = [
        np.array([[values[cells[r, d]][b.text] for r in rates] for d in lats], float) for b in plan.bounds
    ]
    return status, grids


def _legend(fig, bounds: list[Bound], notes: list[str]) -> None:
    handles = [
        Patch(facecolor="none", edgecolor="black", lw=3, label="✓ met (the feasible region, outlined)"),
        Patch(facecolor="none", edgecolor="0.6", lw=1, label="✗ failed"),
        Patch(facecolor="none", edgecolor="0.25", hatch="///", label="? uncertain (hatched)"),
    ]
    for k, (b, note) in enumerate(zip(bounds, notes)):
        colour = CONTOUR_COLOURS[k % len(CONTOUR_COLOURS)]
        handles.append(Line2D([], [], color=colour, lw=2.2, ls="--", label=f"bound {b.text}{note}"))
    fig.legend(handles=handles, loc="outside lower center", ncol=2, fontsize=9, frameon=True)


def plot_envelope(plan, verdicts: Mapping, values: Mapping, scenario_name: str, path: Path) -> Path:
    """Draw envelope.png (see the module docstring); returns its path.

    Parameters
    ----------
    plan : envelope.Plan
        The grid and the requirement.
    verdicts, values : mapping
        Per cell, its `Verdict` and {bound text: value} (`envelope.judge`).
    scenario_name : str
        For the title.
    path : Path
        The PNG to write.
    """
    choices = plan.grid.choices
    cols = min(len(choices), 2)
    rows = math.ceil(len(choices) / cols)
    fig = new_figure(figsize=(8.0 * cols + 1.5, 5.4 * rows + 1.8))
    fig.set_layout_engine("constrained")
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    rates = np.array([float(r) for r in plan.grid.rates])
    lat_ms = np.array([1000 * float(d) for d in plan.grid.latencies])
    xe, ye = _edges(list(rates)), _edges(list(lat_ms))
    panels = [_grids(plan, verdicts, values, c) for c in choices]
    first = np.concatenate([g[1][0].ravel() for g in panels])
    first = first[np.isfinite(first)]
    norm = Normalize(*(first.min(), first.max()) if first.size else (0, 1))
    cmap = colormaps["viridis"]
    notes: list[str] = []
    for ax, choice, (status, grids) in zip(axes, choices, panels):
        mesh = ax.pcolormesh(xe, ye, np.ma.masked_invalid(grids[0]), cmap=cmap, norm=norm, shading="flat")
        _cells(ax, status, grids[0], xe, ye, norm, cmap)
        _outline(ax, status == MET, xe, ye)
        notes = _contours(ax, plan.bounds, grids, rates, lat_ms)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(rates, [f"{r:g}" for r in rates])
        ax.set_yticks(lat_ms, [f"{d:g}" for d in lat_ms])
        ax.minorticks_off()
        ax.set_xlim(xe[0], xe[-1])
        ax.set_ylim(ye[0], ye[-1])
        ax.set_xlabel("recognition rate, camera.rate_hz [Hz] (log scale)")
        ax.set_ylabel(f"latency, {plan.grid.latency_field} [ms] (log scale)")
        ax.set_title(f"vision.smoothing {choice[0]}, plate ×{float(choice[1]):g}", fontsize=10)
        fig.colorbar(mesh, ax=ax, label=_what(plan.bounds[0]))
    for ax in axes[len(choices) :]:
        ax.set_visible(False)
    requirement = ", ".join(b.text for b in plan.bounds)
    fig.suptitle(
        f"{scenario_name}: where {requirement} holds\n({len(plan.seeds)} seeds per cell; a simulated bound is"
        " met when it holds over the 95% interval of the seeds' mean)",
        fontsize=11,
    )
    _legend(fig, plan.bounds, notes)
    return save_figure(fig, path)
