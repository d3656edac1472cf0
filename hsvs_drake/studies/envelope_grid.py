"""The design envelope's grid: recognition rate × latency × smoothing × plate scale, each
value checked before anything runs, and one scenario (and identity) per cell; and the
jobs a worker runs for a cell (one seed's simulation, the model's margins, the measured
margins).

The latency is the field that acts in the scenario's feedback mode
(`hsvs_drake.config.activity`): ``link.delay_s`` with ``feedback: vision_ekf``,
``vision.transport_delay_s`` with ``feedback: vision``; ``feedback: truth`` has neither
(nor a camera) and has no envelope. The plate scale multiplies ``target.led_positions_m``
about LED 1 (LED 1 stays where it is: the setpoint is relative to it).
"""

from __future__ import annotations

import copy
import gc
import hashlib
import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from hsvs_drake.config import ConfigError, Scenario
from hsvs_drake.config.overrides import apply_value, normalize_value
from hsvs_drake.config.rules import short
from hsvs_drake.config.validation import validate
from hsvs_drake.studies.envelope_require import AXES, AXIS_METRICS, MARGINS, SCALAR_METRICS, column
from hsvs_drake.studies.identity import scenario_identity

RATE_FIELD = "camera.rate_hz"
SMOOTHING_FIELD = "vision.smoothing"
PLATE_FIELD = "target.led_positions_m"
LATENCY_FIELDS = {"vision_ekf": "link.delay_s", "vision": "vision.transport_delay_s"}
DEFAULT_RATES = "30,60,120,240,350,500,1000"
DEFAULT_LATENCIES = "0.002,0.01,0.02,0.05,0.1,0.2"


def latency_field(scenario: Scenario) -> str:
    """The field that is the loop's latency in this feedback mode; ConfigError (one line)
    for ``feedback: truth``."""
    if scenario.feedback not in LATENCY_FIELDS:
        raise ConfigError(
            f"feedback: {scenario.feedback} has no camera and no link to vary; an envelope needs "
            "feedback: vision (latency vision.transport_delay_s) or vision_ekf (link.delay_s)"
        )
    return LATENCY_FIELDS[scenario.feedback]


@dataclass(frozen=True)
class Cell:
    """One point of the grid, each value in its canonical text."""

    rate: str
    latency: str
    smoothing: str
    plate_scale: str

    @property
    def choice(self) -> tuple[str, str]:
        """(smoothing, plate scale): the panel of the figure and the answer it belongs to."""
        return self.smoothing, self.plate_scale

    @property
    def key(self) -> tuple[float, float]:
        """(rate in Hz, latency in s) as numbers."""
        return float(self.rate), float(self.latency)

    def columns(self) -> dict:
        """The cell's table columns."""
        return {
            "rate_hz": self.rate,
            "latency_s": self.latency,
            "smoothing": self.smoothing,
            "plate_scale": self.plate_scale,
        }


def scaled_plate(leds: Sequence[Sequence[float]], scale: float) -> list[list[float]]:
    """The LED positions scaled by `scale` about LED 1 (the first)."""
    p = np.asarray(leds, float)
    return (p[0] + scale * (p - p[0])).tolist()


def _values(scenario: Scenario, field: str, texts: Sequence[str], option: str, example: str) -> list[str]:
    """Canonical texts of an option's values (duplicates dropped), each checked as a run
    would be (each distinct text once); ConfigError naming the option."""
    texts = list(dict.fromkeys(t.strip() for t in texts if t.strip()))
    if not texts:
        raise ConfigError(f"{option}: empty; give {example}")
    out = []
    for t in texts:
        try:
            out.append(normalize_value(scenario, field, t))
        except ConfigError as e:
            raise ConfigError(str(e).replace(f"--param {field}=", f"{option} ", 1)) from None
    return list(dict.fromkeys(out))


def _plate_scales(scenario: Scenario, texts: Sequence[str]) -> list[str]:
    """Canonical texts of the plate scales, each a positive number whose plate passes the
    plate rule (each distinct text once); ConfigError naming --plate-scale."""
    texts = list(dict.fromkeys(t.strip() for t in texts if t.strip()))
    if not texts:
        raise ConfigError("--plate-scale: empty; give scales of the plate such as 0.5,1,2")
    out = []
    for t in texts:
        try:
            k = float(t)
        except ValueError:
            k = math.nan
        if not (math.isfinite(k) and k > 0):
            raise ConfigError(
                f"--plate-scale {short(t, 30)}: must be a positive number (1: the scenario's plate)"
            )
        s = copy.deepcopy(scenario)
        s.target.led_positions_m = scaled_plate(s.target.led_positions_m, k)
        try:
            validate(s)
        except ConfigError as e:
            raise ConfigError(f"--plate-scale {t}: {e}") from None
        out.append(repr(k))
    return list(dict.fromkeys(out))


@dataclass
class Grid:
    """The checked grid and the scenario of every cell."""

    latency_field: str
    rates: list[str]
    latencies: list[str]
    smoothings: list[str]
    plate_scales: list[str]
    scenarios: dict[Cell, Scenario]

    @property
    def cells(self) -> list[Cell]:
        """Every cell: choices, then latencies, then rates (the order the runs go in)."""
        return list(self.scenarios)

    @property
    def choices(self) -> list[tuple[str, str]]:
        """(smoothing, plate scale) of each panel, in the order given."""
        return [(m, k) for m in self.smoothings for k in self.plate_scales]


def make_grid(
    scenario: Scenario,
    rates: Sequence[str],
    latencies: Sequence[str],
    smoothings: Sequence[str] | None = None,
    plate_scales: Sequence[str] = ("1",),
) -> Grid:
    """The grid over `scenario`, every value and every cell checked now.

    Parameters
    ----------
    scenario : Scenario
        The base scenario (feedback vision or vision_ekf).
    rates, latencies : sequence of str
        Recognition rates (Hz) and latencies (s), as text.
    smoothings : sequence of str, optional
        `vision.smoothing` choices (default: the scenario's, taken as it is, so that a
        scenario where the smoothing has no effect has an envelope).
    plate_scales : sequence of str
        Scales of `target.led_positions_m` about LED 1.

    Returns
    -------
    Grid
        ConfigError (one line naming the option) for an empty option, a value its field
        refuses (a latency below 0 or above its field's bound, say), or a cell whose
        scenario is not valid.
    """
    field = latency_field(scenario)
    rates = _values(scenario, RATE_FIELD, rates, "--rates", "rates in Hz such as 30,120,350")
    latencies = _values(
        scenario, field, latencies, "--latencies", f"latencies in s ({field}) such as 0.002,0.02,0.2"
    )
    # Without --smoothing the scenario's own is the only choice, and is not set again: where
    # it has no effect (position_source: ekf) only a --smoothing given is refused.
    smoothings = (
        _values(scenario, SMOOTHING_FIELD, smoothings, "--smoothing", "none,moving_average,low_pass")
        if smoothings
        else [scenario.vision.smoothing]
    )
    scales = _plate_scales(scenario, plate_scales)
    cells = {}
    for m in smoothings:
        for k in scales:
            for d in latencies:
                for r in rates:
                    cell = Cell(r, d, m, k)
                    cells[cell] = cell_scenario(scenario, cell, field)
    return Grid(field, rates, latencies, smoothings, scales, cells)


def cell_scenario(scenario: Scenario, cell: Cell, field: str) -> Scenario:
    """The scenario of one cell (validated; ConfigError naming the cell if it is not)."""
    try:
        s = apply_value(scenario, RATE_FIELD, cell.rate)
        s = apply_value(s, field, cell.latency)
        if cell.smoothing != s.vision.smoothing:  # the scenario's own is not set (see `make_grid`)
            s = apply_value(s, SMOOTHING_FIELD, cell.smoothing)
        s.target.led_positions_m = scaled_plate(s.target.led_positions_m, float(cell.plate_scale))
        validate(s)
    except ConfigError as e:
        where = f"{cell.rate} Hz, {field} {cell.latency} s, {cell.smoothing}, plate ×{cell.plate_scale}"
        raise ConfigError(f"envelope cell {where}: {e}") from None
    return s


def margins_identity(scenario: Scenario, blocks: Mapping | None = None) -> str:
    """What a cell's margins depend on: its scenario without a seed, the blocks and the
    frequencies they are read on (16 hex digits)."""
    from hsvs_drake.studies.envelope_margins import METHOD

    payload = json.dumps([scenario_identity(scenario, None, blocks), METHOD])
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def metric_cells(metrics: Mapping) -> dict:
    """A run's metrics.json as table cells: per-axis lists spread over x, y, z columns."""
    row = {}
    for name in AXIS_METRICS:
        values = metrics.get(name) or [None] * 3
        row.update({column(name, i): values[i] for i in range(3)})
    row.update({name: metrics.get(name) for name in SCALAR_METRICS})
    row["run_status"] = metrics.get("status")
    row["run_status_reason"] = metrics.get("status_reason") or ""
    return row


def _failure(e: BaseException) -> str:
    return f"{type(e).__name__}: {(str(e).splitlines() or [''])[0][:200]}"


def run_job(scenario: Scenario, keys: dict, seed: int, blocks: Mapping | None = None) -> dict:
    """One seed of one cell → its table row (never raises: a failed run is a row too).

    Parameters
    ----------
    scenario : Scenario
        The cell's scenario.
    keys : dict
        The row's cell columns, run "identity" and "cell_identity".
    seed : int
        The run's seed.
    blocks : mapping of str to callable, optional
        The user's blocks (a `BlocksFile` pickles as its path).

    Returns
    -------
    dict
        `keys`, the seed, the metrics (`metric_cells`), "build_time_s" and "job_time_s"
        (the whole job in the worker, s).
    """
    from hsvs_drake.sim.simulate import run_reusing

    start = time.perf_counter()
    s = copy.deepcopy(scenario)
    s.simulation.seed = seed
    row = {**keys, "seed": seed}
    try:
        result, row["build_time_s"] = run_reusing(s, blocks)
        row.update(metric_cells(result.metrics))
    except Exception as e:  # a diverged simulation can throw; record it and go on
        row.update(run_status="failed", run_status_reason=_failure(e))
    gc.collect()
    row["job_time_s"] = time.perf_counter() - start
    return row


def margins_job(scenario: Scenario, cell_identity: str, blocks: Mapping | None = None) -> dict:
    """The model's margins of one cell (`envelope_margins.cell_margins`) → a margins-table
    row, kind "model"; never raises. The cell's linear loop is dropped after (a worker
    would otherwise keep every cell's, `hsvs_drake.studies.margins` caches them)."""
    from hsvs_drake.studies import margins as loop_margins
    from hsvs_drake.studies.envelope_margins import cell_margins

    start = time.perf_counter()
    row = {"cell_identity": cell_identity, "kind": "model"}
    try:
        for m in cell_margins(scenario, blocks):
            row.update({column(k, AXES.index(m.axis)): float(getattr(m, k)) for k in MARGINS})
    except Exception as e:  # recorded: its bounds are then uncertain
        row["error"] = _failure(e)
    loop_margins._CACHE.clear()
    gc.collect()
    row["job_time_s"] = time.perf_counter() - start
    return row


def measured_job(scenario: Scenario, cell_identity: str, blocks: Mapping | None = None) -> dict:
    """The measured margins of one cell (`hsvs_drake.studies.measured.measured_margins`,
    its runs one after another in this worker) → a margins-table row, kind "measured",
    with each axis's smallest coherence in band; never raises."""
    from hsvs_drake.studies.measured import measured_margins

    start = time.perf_counter()
    row = {"cell_identity": cell_identity, "kind": "measured"}
    try:
        for axis, m in measured_margins(scenario, blocks=blocks, workers=1).items():
            i = AXES.index(axis)
            row.update({column(k, i): float(getattr(m.margins, k)) for k in MARGINS})
            row[f"min_coherence_{axis}"] = m.min_coherence
    except Exception as e:
        row["error"] = _failure(e)
    row["job_time_s"] = time.perf_counter() - start
    return row
