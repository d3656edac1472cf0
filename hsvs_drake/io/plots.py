"""Figures, drawn with matplotlib's object API (no pyplot state, no backend switched at
import): the paper-style run figures (paper Fig 12, 15-17) and the helpers the studies use.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from matplotlib.figure import Figure

from hsvs_drake.io.files import default_file_mode, temporary_prefix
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
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=temporary_prefix(path.stem), suffix=path.suffix)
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


def plot_loop_responses(
    title: str,
    model: dict[str, tuple],
    out_dir: Path,
    measured: dict[str, tuple] | None = None,
) -> list[Path]:
    """Bode and Nyquist plots of open loops per axis: the model's as lines, a measured
    response (if given) as markers of the same colour.

    Parameters
    ----------
    title : str
        The Bode plot's title (a scenario's name is escaped).
    model : dict of str to (ndarray, ndarray)
        Per axis label, (ω in rad/s, L(jω) complex) of the model.
    out_dir : Path
        Output directory (created if missing).
    measured : dict of str to (ndarray, ndarray), optional
        Per axis label, (ω in rad/s, L(jω) complex) as measured.

    Returns
    -------
    list of Path
        bode.png and nyquist.png, in that order.
    """
    import numpy as np
    from matplotlib.patches import Circle

    out = Path(out_dir)
    fig = new_figure(figsize=(8, 7))
    ax_m, ax_p = fig.subplots(2, 1, sharex=True)
    bode_colors = {}
    for axis, (omega, L) in model.items():
        (line,) = ax_m.semilogx(omega, 20 * np.log10(np.abs(L)), label=f"{axis} model")
        ax_p.semilogx(omega, np.degrees(np.unwrap(np.angle(L))), color=line.get_color())
        bode_colors[axis] = line.get_color()
    for axis, (omega, L) in (measured or {}).items():
        phase = np.degrees(np.unwrap(np.angle(L)))
        # The measured phase on the model's branch (unwrapping starts at each one's first ω).
        m_omega, m_L = model[axis]
        near = np.degrees(np.unwrap(np.angle(m_L)))[np.argmin(np.abs(m_omega - omega[0]))]
        phase += 360.0 * np.round((near - phase[0]) / 360.0)
        style = dict(color=bode_colors.get(axis), marker="o", ms=3, ls="none")
        ax_m.semilogx(omega, 20 * np.log10(np.abs(L)), label=f"{axis} measured", **style)
        ax_p.semilogx(omega, phase, **style)
    ax_m.axhline(0, color="k", lw=0.8)
    ax_p.axhline(-180, color="k", lw=0.8)
    ax_m.set_ylabel("|L| [dB]")
    ax_p.set_ylabel("phase [deg]")
    ax_p.set_xlabel("ω [rad/s]")
    ax_m.legend(ncol=2 if measured else 1)
    ax_m.set_title(_title(title))
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
    bode = save_figure(fig, out / "bode.png")
    fig = new_figure(figsize=(6, 6))
    ax = fig.subplots()
    for axis, (_, L) in model.items():
        keep = np.abs(L) < 10
        ax.plot(L.real[keep], L.imag[keep], color=bode_colors[axis], label=f"{axis} model")
    for axis, (_, L) in (measured or {}).items():
        ax.plot(L.real, L.imag, "o", ms=3, color=bode_colors.get(axis), label=f"{axis} measured")
    ax.plot([-1], [0], "r+", ms=12)
    ax.add_patch(Circle((0, 0), 1, fill=False, ls=":", color="0.5"))
    ax.set_xlim(-3, 1.5)
    ax.set_ylim(-3, 1.5)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title("Nyquist (model: |L| < 10)")
    return [bode, save_figure(fig, out / "nyquist.png")]
