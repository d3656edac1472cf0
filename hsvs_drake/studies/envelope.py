"""The design envelope (`hsvs envelope`): which recognition rate, latency, smoothing and
plate size meet a requirement, over a grid (`envelope_grid`) judged against the
requirement's bounds (`envelope_require`).

Every cell is simulated with N seeds and gets the model's margins (`margins`, derived
from the blocks that run, so a `--blocks` file changes them too); with `confirm`, a cell
whose model margin is near a margin bound gets the measured margins too
(`measured_margins`, minutes per cell), else that bound is uncertain there.

What runs is resumed by identity, as a sweep is: ``envelope.csv`` is the run table (a row
per cell and seed, checksummed, `hsvs_drake.studies.table`), ``margins.csv`` the table of
each cell's margins; a row whose identity matches the run asked for is reused, so a rerun
that changes only the requirement simulates nothing. The verdict columns of envelope.csv
(margins, status, why) are of the last requirement, written for the cells asked for and
left empty on the table's other rows. Jobs run through `executor` (local processes or a
Dask cluster), each row written as it finishes; rows that a table cannot take mid-study
(its folder gone or read-only) go to one folder elsewhere for both tables (`RowWriter`),
and the study stops with `TableRescued` saying where, once the batch is done.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path

from hsvs_drake.config import Scenario
from hsvs_drake.io.files import replace_file
from hsvs_drake.studies.envelope_grid import Cell, Grid, margins_identity, margins_job, measured_job, run_job
from hsvs_drake.studies.envelope_require import (
    MARGIN_COLUMNS,
    METRIC_COLUMNS,
    Bound,
    Verdict,
    answer,
    judge_cell,
    mean_interval,
    near_bound,
)
from hsvs_drake.studies.executor import checked_seeds, executor, progress_bar, wait_all
from hsvs_drake.studies.identity import scenario_identity
from hsvs_drake.studies.table import RowWriter, load_table, rewrite_table

TABLE_FILE, MARGINS_FILE = "envelope.csv", "margins.csv"
ANSWER_FILE, FIGURE_FILE = "envelope.json", "envelope.png"
CELL_COLUMNS = ("rate_hz", "latency_s", "smoothing", "plate_scale")
KEY_COLUMNS = (*CELL_COLUMNS, "seed", "identity")
VERDICT_COLUMNS = (*MARGIN_COLUMNS, "margins_from", "status", "status_why")
TIMES = ("build_time_s", "job_time_s")
RUN_COLUMNS = (
    *KEY_COLUMNS,
    "cell_identity",
    "run_status",
    "run_status_reason",
    *METRIC_COLUMNS,
    *TIMES,
    *VERDICT_COLUMNS,
)
COHERENCE_COLUMNS = ("min_coherence_x", "min_coherence_y", "min_coherence_z")
MARGIN_TABLE_COLUMNS = ("cell_identity", "kind", *MARGIN_COLUMNS, *COHERENCE_COLUMNS, "error", "job_time_s")
_NUMERIC = (*METRIC_COLUMNS, *TIMES, *MARGIN_COLUMNS, *COHERENCE_COLUMNS)


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def _hex16(text: str) -> bool:
    return len(text) == 16 and all(c in "0123456789abcdef" for c in text)


def _row_problem(row: dict) -> str | None:
    """Why a checksummed row of either table cannot be used (None if it can)."""
    seed = row.get("seed", "0")
    if not (seed.isdigit() and seed.isascii() and int(seed) < 2**32):
        return "with a seed that is not a 32-bit integer"
    if not all(_hex16(row[k]) for k in ("identity", "cell_identity") if k in row):
        return "without a run identity"
    bad = next((c for c in _NUMERIC if row.get(c) and not _is_number(row[c])), None)
    return f"with a {bad} that is not a number" if bad else None


def _load(
    path: Path, columns: tuple[str, ...], key: tuple[str, ...], warn: Callable[[str], None]
) -> list[dict]:
    read = load_table(path, columns, key, _row_problem, volatile=(*TIMES, *VERDICT_COLUMNS, "wall_time_s"))
    note = read.note(path)
    if note:
        warn(note)
    return read.rows


@dataclass
class Tables:
    """The envelope's two run tables in `out`, and what they hold that is asked for."""

    out: Path
    warn: Callable[[str], None]
    runs: dict[str, dict] = field(default_factory=dict)  # run identity -> row
    margins: dict[tuple[str, str], dict] = field(default_factory=dict)  # (cell identity, kind) -> row
    all_runs: list[dict] = field(default_factory=list)

    def load(self) -> Tables:
        """Read both tables (rows that cannot be trusted are set aside, `load_table`)."""
        self.all_runs = _load(self.out / TABLE_FILE, RUN_COLUMNS, ("identity",), self.warn)
        self.runs = {r["identity"]: r for r in self.all_runs}
        rows = _load(self.out / MARGINS_FILE, MARGIN_TABLE_COLUMNS, ("cell_identity", "kind"), self.warn)
        self.margins = {(r["cell_identity"], r["kind"]): r for r in rows}
        return self


@dataclass
class Plan:
    """What an envelope asks for: every (cell, seed) run and every cell's margins, by
    identity."""

    grid: Grid
    seeds: list[int]
    bounds: list[Bound]
    blocks: Mapping | None = None
    run_ids: dict[tuple[Cell, int], str] = field(default_factory=dict)
    cell_ids: dict[Cell, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for cell, s in self.grid.scenarios.items():
            self.cell_ids[cell] = margins_identity(s, self.blocks)
            for seed in self.seeds:
                self.run_ids[cell, seed] = scenario_identity(s, seed, self.blocks)

    def run_args(self, cell: Cell, seed: int) -> tuple:
        """The arguments of `run_job` for one seed of one cell."""
        keys = {**cell.columns(), "identity": self.run_ids[cell, seed], "cell_identity": self.cell_ids[cell]}
        return self.grid.scenarios[cell], keys, seed, self.blocks

    def near_cells(self, tables: Tables) -> list[Cell]:
        """Cells whose model margin is near a margin bound (`near_bound`)."""
        out = []
        for cell, ident in self.cell_ids.items():
            model = tables.margins.get((ident, "model"), {})
            if any(
                near_bound(b, float(model.get(c) or "nan"))
                for b in self.bounds
                if b.is_margin
                for c in b.columns
            ):
                out.append(cell)
        return out


def _run_jobs(
    pool, bar, jobs: list[tuple[Callable, tuple, Path, tuple]], counts: dict, writers: Mapping
) -> None:
    """Run (function, arguments, table, columns) jobs on `pool`, each row appended to its
    table as it finishes (through its `writers[table]`, `_writers`); on an interruption the
    rows finished before it are written too."""
    futures = {pool.submit(fn, *args): table for fn, args, table, _ in jobs}
    written: set[Future] = set()

    def write(fut: Future) -> None:
        row = fut.result()
        writers[futures[fut]].append(row)
        written.add(fut)
        counts["finished"] += 1
        counts["job_s"] += float(row.get("job_time_s") or 0.0)

    try:
        for fut in wait_all(pool, list(futures), "envelope"):
            write(fut)
            bar.update()
    finally:
        for fut in futures:
            if fut not in written and fut.done() and not fut.cancelled() and fut.exception() is None:
                write(fut)


# A cell's model margins cost more than its runs from this latency on (the loop's delay
# line and the EKF's horizon grow with it: tracking_fast's took ~1 min at 0.05 s, ~6 at 0.1).
LONG_MARGINS_S = 0.05


def _writers(out: Path) -> dict[Path, RowWriter]:
    """The writers of the envelope's two tables, by path: a table that cannot take its
    rows mid-study (its folder gone, say) sends them to one rescue folder for both."""
    runs = RowWriter(out / TABLE_FILE, RUN_COLUMNS, "envelope")
    margins = RowWriter(out / MARGINS_FILE, MARGIN_TABLE_COLUMNS, "envelope", shares=runs)
    return {runs.path: runs, margins.path: margins}


def _phase(jobs: list[tuple], label: str, where: tuple, counts: dict, writers: Mapping) -> None:
    """Run one batch of jobs on a fresh pool (`where` = (workers, scheduler)), adding to the
    counts its jobs' time and the wall time they would take spread perfectly over its
    workers ("ideal_s"); `TableRescued` once it is done if a table could not take its rows."""
    workers, scheduler = where
    n = workers or min(len(jobs), os.cpu_count() or 1)
    before = counts["job_s"]
    with executor(n, scheduler) as pool, progress_bar(len(jobs), 0, label) as bar:
        _run_jobs(pool, bar, jobs, counts, writers)
    counts["workers"] = max(counts.get("workers", 0), n)
    counts["ideal_s"] += (counts["job_s"] - before) / n
    next(iter(writers.values())).check()  # one line for both tables (they share a folder)


def _execute(plan: Plan, tables: Tables, confirm: bool, where: tuple, counts: dict) -> None:
    """Run what the tables lack, longest first (the model margins of the long latencies,
    then the runs, fastest cameras first and the seeds of a cell together, so that a
    worker reuses its diagram, then the other margins); then, with `confirm`, the
    measured margins of the cells near a margin bound."""
    out, writers = tables.out, _writers(tables.out)
    runs = [(cell, seed) for (cell, seed), ident in plan.run_ids.items() if ident not in tables.runs]
    cells = [c for c, ident in plan.cell_ids.items() if (ident, "model") not in tables.margins]
    counts.update(runs_ran=len(runs), runs_reused=len(plan.run_ids) - len(runs), margins_ran=len(cells))
    counts.update(
        margins_reused=len(plan.cell_ids) - len(cells), measured_ran=0, finished=0, job_s=0.0, ideal_s=0.0
    )
    cells.sort(key=lambda c: -float(c.latency))
    runs.sort(key=lambda cs: -float(cs[0].rate))  # stable: a cell's seeds stay together
    spec = [margins_job_spec(plan, c, margins_job, out) for c in cells]
    long = sum(float(c.latency) >= LONG_MARGINS_S for c in cells)
    jobs = (
        spec[:long]
        + [(run_job, plan.run_args(c, s), out / TABLE_FILE, RUN_COLUMNS) for c, s in runs]
        + spec[long:]
    )
    if jobs:
        _phase(jobs, "envelope", where, counts, writers)
    if not confirm:
        return
    tables.load()
    near = [c for c in plan.near_cells(tables) if (plan.cell_ids[c], "measured") not in tables.margins]
    counts["measured_ran"] = len(near)
    if near:
        _phase(
            [margins_job_spec(plan, c, measured_job, out) for c in near],
            "measured",
            where,
            counts,
            writers,
        )


def margins_job_spec(plan: Plan, cell: Cell, fn: Callable, out: Path) -> tuple:
    """A margins job (`margins_job` or `measured_job`) of one cell, for `_run_jobs`."""
    return (
        fn,
        (plan.grid.scenarios[cell], plan.cell_ids[cell], plan.blocks),
        out / MARGINS_FILE,
        MARGIN_TABLE_COLUMNS,
    )


@dataclass
class Outcome:
    """What an envelope found: every cell's verdict and the value of each bound there
    (the mean over seeds, or the model margin, on its worst axis), and the answers."""

    verdicts: dict[Cell, Verdict]
    values: dict[Cell, dict[str, float]]
    answers: list[dict]
    rows: list[dict]
    counts: dict


def bound_value(bound: Bound, runs: Sequence[Mapping], model: Mapping | None) -> float:
    """The number a bound is drawn with in a cell: its worst axis of the seeds' means (a
    metric) or of the model's margins (a margin); NaN if unknown."""
    values = []
    for col in bound.columns:
        if bound.is_margin:
            cell = (model or {}).get(col, "")
            values.append(float(cell) if cell not in ("", None) else float("nan"))
        else:
            texts = [r.get(col, "") for r in runs]
            values.append(
                mean_interval([float(t) if t not in ("", None) else float("nan") for t in texts])[0]
            )
    return bound.worst(values)


def judge(plan: Plan, tables: Tables) -> tuple[dict[Cell, Verdict], dict[Cell, dict[str, float]]]:
    """Every cell's verdict (`judge_cell`) and bound values (`bound_value`)."""
    verdicts, values = {}, {}
    for cell, ident in plan.cell_ids.items():
        runs = [tables.runs.get(plan.run_ids[cell, s], {"run_status": ""}) for s in plan.seeds]
        model = tables.margins.get((ident, "model"))
        measured = tables.margins.get((ident, "measured"))
        verdict = judge_cell(plan.bounds, runs, model, measured)
        if model is not None and model.get("error"):
            verdict.why.append(f"model margins failed: {model['error']}")
        verdicts[cell] = verdict
        values[cell] = {b.text: bound_value(b, runs, model) for b in plan.bounds}
    return verdicts, values


def answers(
    plan: Plan, verdicts: Mapping[Cell, Verdict], values: Mapping[Cell, dict], scenario_name: str
) -> list[dict]:
    """One answer per (smoothing, plate scale): envelope.json's content for it."""
    out = []
    for smoothing, scale in plan.grid.choices:
        cells = [c for c in plan.grid.cells if c.choice == (smoothing, scale)]
        a = answer({c.key: verdicts[c].status for c in cells})
        if a["cheapest"] is not None:
            a["cheapest"].update(smoothing=smoothing, plate_scale=float(scale))
        cell_list = [
            {"rate_hz": c.key[0], "latency_s": c.key[1], "status": verdicts[c].status, "why": verdicts[c].why}
            | {
                "values": {
                    k: (v if v == v and abs(v) != float("inf") else None) for k, v in values[c].items()
                }
            }
            for c in cells
        ]
        out.append(
            {"scenario": scenario_name, "smoothing": smoothing, "plate_scale": float(scale)}
            | {"requirement": [b.text for b in plan.bounds], "latency_field": plan.grid.latency_field}
            | a
            | {
                "seeds": len(plan.seeds),
                "interval": "95% of the seeds' mean (Student's t)",
                "cells": cell_list,
            }
        )
    return out


def _verdict_rows(plan: Plan, tables: Tables, verdicts: Mapping[Cell, Verdict]) -> list[dict]:
    """The run table's rows with the verdict columns of this requirement filled in for the
    runs asked for and emptied on the others."""
    asked = {ident: cell for (cell, _), ident in plan.run_ids.items()}
    rows = []
    for r in tables.all_runs:
        r = {**r, **dict.fromkeys(VERDICT_COLUMNS, "")}
        cell = asked.get(r["identity"])
        if cell is not None:
            ident = plan.cell_ids[cell]
            r.update(
                {k: v for k, v in tables.margins.get((ident, "model"), {}).items() if k in MARGIN_COLUMNS}
            )
            r["margins_from"] = "model" + ("+measured" if (ident, "measured") in tables.margins else "")
            r["status"], r["status_why"] = verdicts[cell].status, "; ".join(verdicts[cell].why)
        rows.append(r)
    return rows


def envelope(
    scenario: Scenario,
    grid: Grid,
    seeds: Sequence[int],
    bounds: list[Bound],
    out_dir: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    blocks: Mapping | None = None,
    confirm: bool = False,
    counts: dict | None = None,
    warn: Callable[[str], None] | None = None,
) -> Outcome:
    """Run the envelope (resuming what `out_dir` holds), judge it, write its files.

    Parameters
    ----------
    scenario : Scenario
        The base scenario (its name is the answers').
    grid : Grid
        The checked grid (`make_grid` on `scenario`).
    seeds : sequence of int
        The seeds of every cell (`checked_seeds`).
    bounds : list of Bound
        The requirement (`parse_requirement`).
    out_dir : str or Path
        The folder of envelope.csv, margins.csv, envelope.json and envelope.png.
    workers, scheduler : optional
        Local worker processes (default: one per core, at most one per job) or a Dask
        scheduler's tcp://HOST:PORT.
    blocks : mapping of str to callable, optional
        The user's own blocks, in every run, margin and identity.
    confirm : bool
        Measure the cells whose model margin is near a margin bound (minutes each).
    counts : dict, optional
        Filled with the runs and margins run and reused, the jobs finished and their
        time in the workers ("job_s"), and "workers".
    warn : callable, optional
        Given one line for rows set aside from a table (default: stderr).

    Returns
    -------
    Outcome
        The verdicts, values, answers (one per smoothing and plate scale) and the rows.
        `TableRescued` if a table could not take its rows mid-study (kept elsewhere).
    """
    import sys

    from hsvs_drake.studies.envelope_plot import plot_envelope

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plan = Plan(grid, checked_seeds(seeds, len(grid.cells)), bounds, blocks)
    tables = Tables(out, warn or (lambda line: print(line, file=sys.stderr, flush=True))).load()
    counts = {} if counts is None else counts
    _execute(plan, tables, confirm, (workers, scheduler), counts)
    tables.load()
    verdicts, values = judge(plan, tables)
    rows = _verdict_rows(plan, tables, verdicts)
    rewrite_table(out / TABLE_FILE, rows, RUN_COLUMNS)
    result = answers(plan, verdicts, values, scenario.name)
    doc = result[0] if len(result) == 1 else result
    replace_file(out / ANSWER_FILE, json.dumps(doc, indent=2, allow_nan=False) + "\n")
    plot_envelope(plan, verdicts, values, scenario.name, out / FIGURE_FILE)
    asked = set(plan.run_ids.values())
    return Outcome(verdicts, values, result, [r for r in rows if r["identity"] in asked], counts)


def cost_line(counts: Mapping, wall_s: float) -> str:
    """The cost check: the wall time against 1.15 × (the jobs' own times) / workers (the
    sum over the batches, each over its own workers)."""
    if not counts.get("finished"):
        return f"{wall_s:.0f} s of wall time; nothing run: every run and margin reused from the tables"
    ideal = counts["ideal_s"]
    verdict = "within" if wall_s <= 1.15 * ideal else "over"
    return (
        f"{wall_s:.0f} s of wall time for {counts['finished']} jobs that took {counts['job_s']:.0f} s in"
        f" {counts['workers']} workers: 1.15 × {counts['job_s']:.0f} s / {counts['workers']} ="
        f" {1.15 * ideal:.0f} s, {verdict} it (wall / (sum / workers) = {wall_s / ideal:.2f})"
    )
