"""Figures, drawn with matplotlib's object API (no pyplot state, no backend switched at
import): the paper-style run figures (paper Fig 12, 15-17) and the helpers the studies use.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from matplotlib.figure import Figure

from hsvs_drake.io.files import default_file_mode
from hsvs_drake.sim.results import SimulationResult


def new_figure(**kwargs) -> Figure:
    """A Figure not registered with pyplot, so nothing needs closing and any backend works."""
    return Figure(layout="tight", **kwargs)


def save_figure(fig: Figure, path: Path, dpi: int = 110) -> Path:
    """Write the figure (PNG by the path's suffix); returns the path.

    Parameters
    ----------
    fig : Figure
        The figure to write.
    path : Path
        Output file; its parent directories are created. The suffix picks the format.
    dpi : int, optional
        Resolution, dots per inch.

    Returns
    -------
    Path
        `path`, as a Path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Through a temporary file and a rename: a link at `path` is replaced, not followed.
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=dpi)
        os.chmod(tmp, default_file_mode())  # not mkstemp's private 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _title(text: str) -> str:
    """Scenario names are text, not mathtext: escape the dollar signs."""
    return text.replace("$", r"\$")


def plot_trajectory(result: SimulationResult, path: Path) -> Path:
    """World-frame trajectory per axis (UAV, its setpoint, the target) and relative yaw.

    Parameters
    ----------
    result : SimulationResult
        A finished run; its log columns time (s), p_WB_*, p_WB_sp_*, p_WO_* (m, in W) and
        yaw_deg, yaw_est_deg, yaw_sp_deg (deg) are drawn.
    path : Path
        The image to write (``trajectory.png`` among a run's outputs; the suffix picks the
        format).

    Returns
    -------
    Path
        `path`, holding the four panels (paper Fig 15-17 for the moving target).
    """
    log = result.log
    t = log["time"]
    fig = new_figure(figsize=(11, 7))
    axes = fig.subplots(2, 2, sharex=True)
    for ax, a in zip(axes.flat[:3], "xyz"):
        ax.plot(t, log[f"p_WB_{a}"], label=f"UAV {a}")
        ax.plot(t, log[f"p_WB_sp_{a}"], "--", label=f"{a} setpoint")
        ax.plot(t, log[f"p_WO_{a}"], ":", label=f"target {a} (LED 1)")
        ax.set_ylabel(f"{a} in W [m]")
        ax.set_title(f"Tracking result: {a} direction")
        ax.legend(loc="best", fontsize=8)
    ax = axes.flat[3]
    ax.plot(t, log["yaw_deg"], label="yaw (true)")
    ax.plot(t, log["yaw_est_deg"], alpha=0.7, label="yaw (feedback)")
    ax.plot(t, log["yaw_sp_deg"], "--", label="yaw setpoint")
    ax.set_ylabel("relative yaw [deg]")
    ax.set_title("Tracking result: yaw angle")
    ax.legend(loc="best", fontsize=8)
    for ax in axes[1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(_title(f"{result.scenario.name} ({result.scenario.feedback} feedback)"))
    return save_figure(fig, path)


def plot_relative_errors(result: SimulationResult, path: Path) -> Path:
    """Relative position error per axis (mm) and yaw error (deg) with the evaluation window.

    Parameters
    ----------
    result : SimulationResult
        A finished run; its log columns p_BT_* and p_BT_sp_* (m, in T; drawn in mm),
        yaw_deg and yaw_sp_deg (deg), and the metric "evaluation_window_s" (s) are used.
    path : Path
        The image to write (``relative_error.png`` among a run's outputs).

    Returns
    -------
    Path
        `path`, holding the four error panels (paper Fig 12 for a position hold).
    """
    log, ev = result.log, result.metrics["evaluation_window_s"]
    t = log["time"]
    fig = new_figure(figsize=(9, 9))
    axes = fig.subplots(4, 1, sharex=True)
    for ax, a in zip(axes[:3], "xyz"):
        ax.plot(t, 1000 * (log[f"p_BT_{a}"] - log[f"p_BT_sp_{a}"]))
        ax.set_ylabel(f"{a} error [mm]")
    axes[3].plot(t, log["yaw_deg"] - log["yaw_sp_deg"])
    axes[3].set_ylabel("yaw error [deg]")
    axes[3].set_xlabel("time [s]")
    for ax in axes:
        ax.axvspan(ev[0], ev[1], color="0.9", zorder=0)
        ax.grid(True, alpha=0.3)
    fig.suptitle(_title(f"{result.scenario.name}: relative pose error (shaded: evaluation window)"))
    return save_figure(fig, path)
