"""The design envelope's requirement and its verdicts (pure functions, no simulation).

A requirement is a list of bounds ``NAME<=VALUE`` or ``NAME>=VALUE`` on a number of
metrics.json (simulated: one value per seed) or of margins.json (the model's margins:
one value per cell). A per-axis name takes an index as `--param` does
(``pos_error_mean_mm[2]<=30``); without one the bound holds on every axis, i.e. on its
worst axis for that bound (the largest for ``<=``, the smallest for ``>=``).

A simulated bound is judged on the 95% interval of the seeds' mean (Student's t): it is
met when it holds over the whole interval, failed when it fails over the whole interval,
uncertain otherwise. A margin bound is judged on the model's number, except that a margin
within `NEAR_DEG` degrees (angles) or `NEAR_FRACTION` of the bound (any other margin) is
uncertain unless a measured margin (the measured loop response) confirms it. A cell meets
the requirement when every bound (every axis it covers) is met, fails when one fails, and
is uncertain otherwise; a cell with a seed whose run did not end ``ok`` (diverged, failed,
target lost) fails.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from hsvs_drake.config import ConfigError
from hsvs_drake.config.rules import short

MET, FAILED, UNCERTAIN = "met", "failed", "uncertain"
AXES = ("x", "y", "z")
LEVEL = 0.95  # the interval of the seeds' mean
NEAR_DEG = 5.0  # a margin in degrees this close to its bound is confirmed or uncertain
NEAR_FRACTION = 0.10  # any other margin: this fraction of the bound

# The numbers of metrics.json (`hsvs_drake.sim.results.compute_metrics`): lists of x, y, z
# and single numbers. (Texts, the evaluation window, frame details and the seed are not
# metrics one bounds.)
AXIS_METRICS = (
    "pos_error_mean_mm",
    "pos_error_std_mm",
    "pos_error_rms_mm",
    "pos_error_max_mm",
    "est_error_rms_mm",
    "est_pos_error_mean_mm",
    "est_pos_error_std_mm",
    "pos_error_signed_mean_mm",
)
SCALAR_METRICS = (
    "yaw_error_mean_deg",
    "yaw_error_std_deg",
    "yaw_error_max_deg",
    "est_yaw_error_mean_deg",
    "est_yaw_error_std_deg",
    "settling_time_s",
    "max_tilt_deg",
    "rotor_saturation_fraction",
    "rotor_saturation_longest_s",
    "target_lost_time_s",
    "target_lost_max_distance_m",
    "frames",
    "frames_rejected",
    "recognition_rate_hz",
    "sim_time_s",
    "wall_time_s",
    "real_time_factor",
)
# margins.json's per-axis margins (`hsvs_drake.commands.margins.MARGIN_KEYS`)
MARGINS = ("gain_margin_db", "phase_margin_deg", "crossover_rad_s", "phase_crossover_rad_s", "delay_margin_s")
UNIT_SUFFIXES = ("_rad_s", "_mm", "_deg", "_db", "_hz", "_s", "_m")
# A metric a run can leave null that is an unbounded value, not an unknown one.
NULL_IS_INFINITE = ("settling_time_s",)  # null: never settled


def column(name: str, axis: int | None = None) -> str:
    """A table column of a metric or margin: one axis of a per-axis name has the axis
    before the unit (``pos_error_mean_mm``, 2 → ``pos_error_mean_z_mm``), as the sweep's
    table does; a single number is its own name."""
    if axis is None:
        return name
    suffix = next((u for u in UNIT_SUFFIXES if name.endswith(u)), "")
    return f"{name[: len(name) - len(suffix)]}_{AXES[axis]}{suffix}"


METRIC_COLUMNS = tuple(column(n, i) for n in AXIS_METRICS for i in range(3)) + SCALAR_METRICS
MARGIN_COLUMNS = tuple(column(n, i) for n in MARGINS for i in range(3))


@dataclass(frozen=True)
class Bound:
    """One bound of a requirement: `name` (a metric or a margin), the axis `index` or None
    (every axis of a per-axis name), the operator "<=" or ">=" and the bound's value."""

    name: str
    index: int | None
    op: str
    value: float

    @property
    def is_margin(self) -> bool:
        """Whether the bound is on a model margin (else on a simulated metric)."""
        return self.name in MARGINS

    @property
    def columns(self) -> tuple[str, ...]:
        """The table columns it is judged on (one per axis it covers)."""
        if self.name in SCALAR_METRICS:
            return (self.name,)
        axes = range(3) if self.index is None else (self.index,)
        return tuple(column(self.name, i) for i in axes)

    @property
    def text(self) -> str:
        """The bound as it is written: ``pos_error_mean_mm[2]<=30``."""
        index = "" if self.index is None else f"[{self.index}]"
        return f"{self.name}{index}{self.op}{self.value:g}"

    def holds(self, x: float) -> bool:
        """Whether the value `x` satisfies the bound (NaN: no)."""
        return bool(x <= self.value) if self.op == "<=" else bool(x >= self.value)

    def worst(self, values: Sequence[float]) -> float:
        """The worst of per-axis values for this bound: the largest for <=, the smallest
        for >= (NaN if any is NaN)."""
        arr = np.asarray(values, float)
        if np.isnan(arr).any():
            return math.nan
        return float(arr.max() if self.op == "<=" else arr.min())


_BOUND = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(\[[^\]]*\])?\s*([<>=!]+)\s*(.*?)\s*$")
REQUIRE_EXAMPLE = "pos_error_mean_mm[2]<=30,phase_margin_deg>=45"


def parse_bound(text: str, option: str = "--require") -> Bound:
    """One bound from its text; ConfigError (one line) naming what is wrong and what is
    allowed: no operator or another than <= and >=, an unknown name, an index on a single
    number or outside 0..2, a value that is not a finite number."""
    where = f"{option} {short(text.strip(), 60)}"
    m = _BOUND.match(text)
    if not m:
        raise ConfigError(f"{where}: expected NAME<=VALUE or NAME>=VALUE (e.g. {REQUIRE_EXAMPLE})")
    name, index_text, op, value_text = m.groups()
    if op not in ("<=", ">="):
        raise ConfigError(f"{where}: operator {op!r} is not allowed; a bound is NAME<=VALUE or NAME>=VALUE")
    if name not in AXIS_METRICS + SCALAR_METRICS + MARGINS:
        raise ConfigError(
            f"{where}: unknown metric {name!r}; metrics.json has {', '.join(AXIS_METRICS + SCALAR_METRICS)};"
            f" margins.json has {', '.join(MARGINS)}"
        )
    index = None
    if index_text is not None:
        if name in SCALAR_METRICS:
            raise ConfigError(f"{where}: {name} is one number, not one per axis; give it without an index")
        inner = index_text[1:-1].strip()
        if not (inner.isdigit() and inner.isascii() and int(inner) < 3):
            raise ConfigError(f"{where}: the index must be 0, 1 or 2 (the x, y or z axis)")
        index = int(inner)
    try:
        value = float(value_text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise ConfigError(f"{where}: the bound {short(value_text, 30)} is not a finite number")
    return Bound(name, index, op, value)


def parse_requirement(text: str | None, option: str = "--require") -> list[Bound]:
    """The bounds of a comma-separated requirement (`parse_bound` each); ConfigError if
    there is none, or if one bound is given twice (as parsed: ``x<=40`` and ``x <= 40.0``
    are one bound), which would be judged and reported twice."""
    items = [t for t in (text or "").split(",") if t.strip()]
    if not items:
        raise ConfigError(f"{option}: empty; give bounds such as {REQUIRE_EXAMPLE}")
    bounds = [parse_bound(t, option) for t in items]
    for k, bound in enumerate(bounds):
        if bound in bounds[:k]:
            first = items[bounds.index(bound)].strip()
            raise ConfigError(
                f"{option}: {first!r} and {items[k].strip()!r} are the same bound; give each bound once"
            )
    return bounds


def mean_interval(values: Sequence[float], level: float = LEVEL) -> tuple[float, float, float]:
    """The mean of the seeds' values and its `level` interval (Student's t, n − 1 degrees
    of freedom): (mean, low, high). One value: the interval is unbounded; none or a NaN
    among them: NaN."""
    from scipy.stats import t as student_t

    x = np.asarray(values, float)
    if x.size == 0 or np.isnan(x).any():
        return math.nan, math.nan, math.nan
    mean = float(x.mean())
    if x.size == 1:
        return mean, -math.inf, math.inf
    if np.isinf(x).any():
        return mean, float(x.min()), float(x.max())
    half = float(student_t.ppf(0.5 + level / 2, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return mean, mean - half, mean + half


def interval_verdict(bound: Bound, low: float, high: float) -> str:
    """MET if the bound holds over the whole interval [low, high], FAILED if it fails over
    the whole of it, UNCERTAIN otherwise (or when it is unknown: NaN)."""
    if math.isnan(low) or math.isnan(high):
        return UNCERTAIN
    if bound.op == "<=":
        return MET if high <= bound.value else FAILED if low > bound.value else UNCERTAIN
    return MET if low >= bound.value else FAILED if high < bound.value else UNCERTAIN


def near_bound(bound: Bound, margin: float) -> bool:
    """Whether a model margin is close enough to its bound to need confirming: within
    `NEAR_DEG` degrees for an angle, within `NEAR_FRACTION` of the bound otherwise."""
    if not math.isfinite(margin):
        return False
    if bound.name.endswith("_deg"):
        return abs(margin - bound.value) <= NEAR_DEG
    return abs(margin - bound.value) <= NEAR_FRACTION * abs(bound.value)


def margin_verdict(bound: Bound, model: float, measured: float | None = None) -> tuple[str, str]:
    """(verdict, why) of a margin bound on one axis: the model's margin decides, unless it
    is near the bound (`near_bound`): then the measured margin decides if there is one, and
    the cell is UNCERTAIN if not. A NaN margin is UNCERTAIN."""
    if math.isnan(model):
        return UNCERTAIN, "no model margin"
    if not near_bound(bound, model):
        return (MET if bound.holds(model) else FAILED), f"model {model:.3g}"
    if measured is None or math.isnan(measured):
        return UNCERTAIN, f"model {model:.3g} near the bound, not measured"
    return (MET if bound.holds(measured) else FAILED), f"model {model:.3g}, measured {measured:.3g}"


def _number(cell: object, name: str) -> float:
    """A table cell as a float: empty is NaN (or +inf where null means unbounded)."""
    if cell in ("", None):
        return math.inf if name in NULL_IS_INFINITE else math.nan
    return float(cell)


@dataclass
class Verdict:
    """A cell's verdict: MET, FAILED or UNCERTAIN, and one clause per bound axis that is
    not met (why)."""

    status: str
    why: list[str]


def combine(verdicts: Sequence[str]) -> str:
    """FAILED if any verdict is, MET if all are, UNCERTAIN otherwise."""
    if FAILED in verdicts:
        return FAILED
    return MET if all(v == MET for v in verdicts) else UNCERTAIN


def judge_cell(
    bounds: Sequence[Bound],
    runs: Sequence[Mapping],
    model: Mapping[str, object] | None,
    measured: Mapping[str, object] | None = None,
) -> Verdict:
    """The verdict of one cell.

    Parameters
    ----------
    bounds : sequence of Bound
        The requirement.
    runs : sequence of mapping
        The cell's runs, one per seed: "run_status" and the `METRIC_COLUMNS` (text or
        numbers; empty is null).
    model, measured : mapping, optional
        The cell's model margins and measured margins (`MARGIN_COLUMNS`), or None.

    Returns
    -------
    Verdict
        FAILED if a run did not end ok or a bound fails; MET if every bound holds on every
        axis it covers; UNCERTAIN otherwise.
    """
    bad = [r for r in runs if r.get("run_status") != "ok"]
    if bad:
        return Verdict(
            FAILED, [f"{len(bad)} of {len(runs)} seeds ended {bad[0].get('run_status') or 'unrun'}"]
        )
    verdicts, why = [], []
    for b in bounds:
        for col in b.columns:
            if b.is_margin:
                m = _number((model or {}).get(col, ""), col)
                meas = (measured or {}).get(col, "")
                v, note = margin_verdict(b, m, None if meas in ("", None) else float(meas))
            else:
                _, low, high = mean_interval([_number(r.get(col, ""), b.name) for r in runs])
                v, note = interval_verdict(b, low, high), f"95% interval [{low:.4g}, {high:.4g}]"
            verdicts.append(v)
            if v != MET:
                why.append(f"{col} {v}: {note} against {b.op}{b.value:g}")
    return Verdict(combine(verdicts), why)


def lowest_rate(status_by_rate: Mapping[float, str]) -> float | None:
    """The lowest grid rate at which this and every higher grid rate meet (None if the
    highest does not)."""
    answer = None
    for rate in sorted(status_by_rate, reverse=True):
        if status_by_rate[rate] != MET:
            break
        answer = rate
    return answer


def largest_latency(status_by_latency: Mapping[float, str]) -> float | None:
    """The largest grid latency at which this and every smaller grid latency meet (None
    if the smallest does not)."""
    answer = None
    for latency in sorted(status_by_latency):
        if status_by_latency[latency] != MET:
            break
        answer = latency
    return answer


def answer(status: Mapping[tuple[float, float], str]) -> dict:
    """The envelope's answer over a rate × latency grid of verdicts.

    Parameters
    ----------
    status : mapping of (rate_hz, latency_s) to str
        Every cell's verdict.

    Returns
    -------
    dict
        {"by_latency": [{"latency_s", "lowest_rate_hz"}], "by_rate": [{"rate_hz",
        "largest_latency_s"}], "cheapest": {"rate_hz", "latency_s"} or None}: the lowest
        rates (`lowest_rate`) and largest latencies (`largest_latency`); the cheapest is
        the lowest of the lowest rates, at the largest latency that has it.
    """
    rates = sorted({r for r, _ in status})
    latencies = sorted({d for _, d in status})
    by_latency = [
        {"latency_s": d, "lowest_rate_hz": lowest_rate({r: status[r, d] for r in rates})} for d in latencies
    ]
    by_rate = [
        {"rate_hz": r, "largest_latency_s": largest_latency({d: status[r, d] for d in latencies})}
        for r in rates
    ]
    found = [(e["lowest_rate_hz"], -e["latency_s"]) for e in by_latency if e["lowest_rate_hz"] is not None]
    cheapest = None
    if found:
        rate, neg_latency = min(found)
        cheapest = {"rate_hz": rate, "latency_s": -neg_latency}
    return {"by_latency": by_latency, "by_rate": by_rate, "cheapest": cheapest}
