"""Stability margins of the position loop, per axis, from the built diagram's own blocks.

The loop is the scenario's diagram as `build_diagram` builds it (a user's own blocks
included): each block's linear model comes from its own system at the operating point
(`linearize`), and the loop's frequency response is assembled from them with each
block's rate and hold (`loop_model`). The loop is broken at the position measurement,
entry p_BT[axis] of the cascade's ``relative_state`` input, and L(jω) = -(what returns
there) / (what leaves). `stability_margins` (python-control, on an `frd`) gives gain and
phase margins; the delay margin is PM/ω_c. Nothing here restates a controller, filter
or hold.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import control
import numpy as np
from pydrake.systems.framework import Diagram

from hsvs_drake.config import Scenario
from hsvs_drake.geometry.frames import REL_P_BT
from hsvs_drake.io.dot import _sinks
from hsvs_drake.io.plots import plot_loop_responses
from hsvs_drake.studies.identity import scenario_identity
from hsvs_drake.studies.linearize import Port, linearize_loop, operating_point
from hsvs_drake.studies.loop_model import LoopModel

AXES = ("x", "y", "z")
# The break: the cascade's input that carries the position measurement.
BREAK_SYSTEM, BREAK_PORT = "cascade", "relative_state"


@dataclass
class DerivedLoop:
    """The loop's linear model and where it is broken (sinks of the break's input)."""

    model: LoopModel
    sinks: list[tuple[str, int]]  # leaf input ports the cascade's relative_state feeds
    source: tuple[str, int]  # the leaf output port that feeds them
    # L(jω) by (axis, ω): `hsvs margins` reads the margins and draws the plots on one grid.
    responses: dict[tuple[str, bytes], np.ndarray] = field(default_factory=dict)


_CACHE: dict[tuple, DerivedLoop] = {}


def _exported_input_sinks(diagram: Diagram, subsystem: str, port: str) -> list[Port]:
    """The leaf input ports a sub-diagram's exported input `port` feeds.

    Parameters
    ----------
    diagram : Diagram
        The root diagram.
    subsystem : str
        The sub-diagram's name in `diagram` (e.g. "cascade").
    port : str
        The exported input's name (e.g. "relative_state").

    Returns
    -------
    list of (str, int)
        (leaf path name, input port index) of every leaf input it reaches.
    """
    system = next(s for s in diagram.GetSystems() if s.get_name() == subsystem)
    index = int(system.GetInputPort(port).get_index())
    return [(leaf.GetSystemPathname(), p) for leaf, p in _sinks(system, index)]


def derived_loop(scenario: Scenario, blocks: Mapping | None = None) -> DerivedLoop:
    """The scenario's loop, linearized block by block (cached per scenario identity and
    blocks).

    Parameters
    ----------
    scenario : Scenario
        The scenario.
    blocks : mapping of str to callable, optional
        The user's own blocks (`hsvs_drake.loop.blocks`).

    Returns
    -------
    DerivedLoop
        The loop model and its break.
    """
    key = (scenario_identity(scenario, None), tuple(sorted((k, id(v)) for k, v in (blocks or {}).items())))
    if key not in _CACHE:
        op = operating_point(scenario, blocks)
        sinks = _exported_input_sinks(op.built.diagram, BREAK_SYSTEM, BREAK_PORT)
        source = op.flat.sources[sinks[0]]
        model = LoopModel(linearize_loop(op), op.flat.sources)
        _CACHE[key] = DerivedLoop(model, sinks, source)
    return _CACHE[key]


def loop_response(
    scenario: Scenario, axis: str, omega: np.ndarray, blocks: Mapping | None = None
) -> np.ndarray:
    """L(jω) of one position loop: -(p_BT[axis] returning) / (p_BT[axis] leaving).

    Parameters
    ----------
    scenario : Scenario
        The scenario.
    axis : str
        "x", "y" or "z" (of T).
    omega : (K,) ndarray
        Frequencies, rad/s.
    blocks : mapping of str to callable, optional
        The user's own blocks.

    Returns
    -------
    (K,) ndarray of complex
        L(jω), dimensionless (m per m).
    """
    loop = derived_loop(scenario, blocks)
    omega = np.asarray(omega, float)
    key = (axis, omega.tobytes())
    if key not in loop.responses:
        k = REL_P_BT.start + AXES.index(axis)
        inject = [(sink, k) for sink in loop.sinks]
        loop.responses[key] = -loop.model.response(omega, inject, loop.model.entry(loop.source, k))
    return loop.responses[key].copy()


def position_loop(
    scenario: Scenario, axis: str, omega: np.ndarray, blocks: Mapping | None = None
) -> control.FrequencyResponseData:
    """The open position loop L(jω) of one axis as a python-control FRD.

    Parameters
    ----------
    scenario, axis, omega, blocks
        As for `loop_response`.

    Returns
    -------
    control.FrequencyResponseData
        L(jω) at `omega`, dimensionless (m per m), broken at the position measurement.
    """
    return control.frd(loop_response(scenario, axis, omega, blocks), omega)


@dataclass
class AxisMargins:
    axis: str
    gain_margin_db: float
    phase_margin_deg: float
    crossover_rad_s: float
    phase_crossover_rad_s: float
    delay_margin_s: float


def loop_margins(L: control.FrequencyResponseData, axis: str = "") -> AxisMargins:
    """Gain, phase and delay margins of an open loop given as an FRD (python-control).

    Parameters
    ----------
    L : control.FrequencyResponseData
        The open loop.
    axis : str, optional
        Label stored in the result.

    Returns
    -------
    AxisMargins
        Gain margin (dB; inf if none), phase margin (deg), gain and phase crossover
        frequencies (rad/s), delay margin PM/ω_c (s; 0 when the PM or ω_c is not positive).
    """
    gm, pm, _, wpc, wgc, _ = control.stability_margins(L, returnall=False)
    return AxisMargins(
        axis,
        20 * math.log10(gm) if np.isfinite(gm) and gm > 0 else math.inf,
        float(pm),
        float(wgc),
        float(wpc),
        math.radians(pm) / wgc if wgc > 0 and pm > 0 else 0.0,
    )


OMEGA_MIN_RAD_S = 0.2  # a tenth of the paper loop's crossovers (~2 rad/s)


def default_omega() -> np.ndarray:
    """The frequencies the margins are read on: 2000 log-spaced from `OMEGA_MIN_RAD_S`
    to 1e3 rad/s. Not lower: the measured response (`measured`) reaches down to 0.5
    rad/s, so below that the model is not checked against the loop; and well below the
    crossover the slow parts of the EKF (its bias states, learned over tens of seconds)
    would set the margins of a loop that no flight holds long enough to show them."""
    return np.logspace(math.log10(OMEGA_MIN_RAD_S), 3, 2000)


def margins(
    scenario: Scenario, omega: np.ndarray | None = None, blocks: Mapping | None = None
) -> list[AxisMargins]:
    """Margins of the x, y and z position loops of a scenario.

    Parameters
    ----------
    scenario : Scenario
        The scenario whose loops are analysed.
    omega : (K,) ndarray, optional
        Frequencies, rad/s (default: `default_omega`).
    blocks : mapping of str to callable, optional
        The user's own blocks.

    Returns
    -------
    list of AxisMargins
        One per axis, in the order x, y, z.
    """
    omega = omega if omega is not None else default_omega()
    return [loop_margins(position_loop(scenario, axis, omega, blocks), axis) for axis in AXES]


def value_text(value) -> str:
    """A field's value as `apply_value` takes it: a whole float as an integer (350.0 is
    "350", for an integer field such as camera.rate_hz), anything else as `str` gives it."""
    return str(int(value)) if isinstance(value, float) and value.is_integer() else str(value)


def margins_against(
    scenario: Scenario, field: str, values: list, blocks: Mapping | None = None
) -> list[float]:
    """Smallest phase margin over the axes (deg) for each value of a `section.name` field.

    Parameters
    ----------
    scenario : Scenario
        The base scenario (not modified; each value is set on a copy).
    field : str
        Any scalar field a sweep takes (e.g. "camera.rate_hz", "controller.kp_position[2]").
    values : list
        Values of the field as text or numbers (a whole float is taken as an integer).
    blocks : mapping of str to callable, optional
        The user's own blocks.

    Returns
    -------
    list of float
        The smallest phase margin of the x, y, z loops per value, deg.

    Raises
    ------
    ConfigError
        A value the field does not allow (range-checked as in a sweep).
    """
    from hsvs_drake.config.overrides import apply_value

    out = []
    for v in values:
        varied = apply_value(scenario, field, value_text(v))
        out.append(min(m.phase_margin_deg for m in margins(varied, blocks=blocks)))
    return out


def position_feed(scenario: Scenario) -> str:
    """What the position loop is fed, for a label.

    Parameters
    ----------
    scenario : Scenario
        The scenario.

    Returns
    -------
    str
        The smoothing filter's name (``vision.smoothing``) where the controllers read the
        smoothed vision position; "ekf position" with ``feedback: vision_ekf`` and
        ``position_source: ekf`` and "true position" with ``feedback: truth``, where the
        smoothing is not in the loop (its fields are refused there, `config.activity`).
    """
    from hsvs_drake.config.activity import inactive_reason

    if inactive_reason(scenario, "vision.smoothing") is None:  # the smoothing is in the loop
        return scenario.vision.smoothing
    return "true position" if scenario.feedback == "truth" else "ekf position"


def plot_margins(
    scenario: Scenario,
    out_dir: str | Path,
    omega: np.ndarray | None = None,
    blocks: Mapping | None = None,
    measured: dict[str, tuple] | None = None,
) -> list[Path]:
    """Bode and Nyquist plots of the three position loops (`io.plots.plot_loop_responses`);
    returns the paths.

    Parameters
    ----------
    scenario : Scenario
        The scenario whose loops are drawn.
    out_dir : str or Path
        Output directory (created if missing).
    omega : (K,) ndarray, optional
        Frequencies, rad/s (default: `default_omega`).
    blocks : mapping of str to callable, optional
        The user's own blocks.
    measured : dict of str to (ndarray, ndarray), optional
        Per axis, (ω in rad/s, L(jω)) as measured, drawn with the model's.

    Returns
    -------
    list of Path
        bode.png and nyquist.png, in that order.
    """
    omega = omega if omega is not None else default_omega()
    model = {a: (omega, loop_response(scenario, a, omega, blocks)) for a in AXES}
    what = f"from the diagram's blocks, {position_feed(scenario)}" + ("; and measured" if measured else "")
    return plot_loop_responses(f"{scenario.name}: position loop ({what})", model, Path(out_dir), measured)
