"""Error budget: a scenario run ideal, with each non-zero source of its `wind:` and
`uncertainty:` sections alone, and with all of them, over seeds.

Each run is appended to `budget_runs.csv` at once with the identity of what made it (a
hash of the case's resolved scenario, the seed, the package version) and a checksum of
its cells, so an interrupted budget resumes, and an edited scenario reruns only what
changed; a row that does not parse or whose checksum fails is set aside to
`budget_runs.rejected.csv` and its run redone (`hsvs_drake.studies.table.load_table`). `budget.csv` has a row
per case (means over the seeds), `budget.png` the contributions per axis and source
with the all-sources total beside the root-sum-square of the singles.
"""

from __future__ import annotations

import copy
import dataclasses as dc
import gc
import math
import os
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from hsvs_drake.config import Scenario, UncertaintyConfig, WindConfig, load_scenario, validate
from hsvs_drake.io.plots import new_figure, save_figure
from hsvs_drake.studies.executor import checked_seeds, executor, progress_bar, wait_all
from hsvs_drake.studies.identity import scenario_identity
from hsvs_drake.studies.table import RowWriter, load_table, rewrite_table

RUNS_FILE = "budget_runs.csv"
BUDGET_FILE = "budget.csv"
AXES = "xyz"
RUN_COLUMNS = (
    "case",
    "seed",
    "identity",
    "status",
    *(f"truth_mean_{a}_mm" for a in AXES),
    *(f"truth_rms_{a}_mm" for a in AXES),
    *(f"truth_signed_{a}_mm" for a in AXES),
    *(f"truth_std_{a}_mm" for a in AXES),
    *(f"est_mean_{a}_mm" for a in AXES),
    *(f"est_std_{a}_mm" for a in AXES),
    "yaw_truth_mean_deg",
    "yaw_est_mean_deg",
    "wall_time_s",
)


def _source_groups() -> list[tuple[str, str, tuple[str, ...]]]:
    """(source name, section, its fields): a fixed offset and its `_sigma` twin are one
    source; the wind's mean and its turbulence are two."""
    groups = [("wind_mean", "wind", ("mean_mps",)), ("turbulence", "wind", ("turbulence_sigma_mps",))]
    names = [f.name for f in dc.fields(UncertaintyConfig)]
    seen: dict[str, list[str]] = {}
    for n in names:
        base = n.replace("_sigma", "")
        for suffix in ("_deg", "_mm", "_percent", "_px", "_ms"):
            base = base.removesuffix(suffix)
        seen.setdefault(base, []).append(n)
    groups += [(base, "uncertainty", tuple(fields)) for base, fields in seen.items()]
    return groups


def _is_zero(value) -> bool:
    return all(v == 0 for v in value) if isinstance(value, list) else value == 0


def ideal(scenario: Scenario) -> Scenario:
    """The scenario with still air and the world exactly as the model (drag, gains and
    everything else as they are).

    Parameters
    ----------
    scenario : Scenario
        The scenario to idealise (not modified).

    Returns
    -------
    Scenario
        A deep copy with zero mean wind and turbulence (the turbulence's correlation time,
        rate and the air density kept) and a default (all-zero) `uncertainty:` section.
    """
    s = copy.deepcopy(scenario)
    s.wind = dc.replace(
        WindConfig(), **{k: getattr(s.wind, k) for k in ("correlation_time_s", "rate_hz", "air_density_kgm3")}
    )
    s.uncertainty = UncertaintyConfig()
    s.controller.rate_gyro = "ideal"
    return s


def budget_cases(scenario: Scenario) -> dict[str, Scenario]:
    """{case name: scenario}: "ideal", each non-zero source alone, and "all".

    Parameters
    ----------
    scenario : Scenario
        The scenario whose `wind:` and `uncertainty:` sources are budgeted (not modified).

    Returns
    -------
    dict of str to Scenario
        Independent copies, in order: "ideal" (`ideal`), one per source with a non-zero
        field (the ideal scenario with that source's fields restored), and "all" (the
        scenario as given).
    """
    base = ideal(scenario)
    cases = {"ideal": base}
    for name, section, fields in _source_groups():
        if all(_is_zero(getattr(getattr(scenario, section), f)) for f in fields):
            continue
        s = copy.deepcopy(base)
        for f in fields:
            setattr(getattr(s, section), f, copy.deepcopy(getattr(getattr(scenario, section), f)))
        cases[name] = s
    if scenario.controller.rate_gyro != base.controller.rate_gyro:
        s = copy.deepcopy(base)
        s.controller.rate_gyro = scenario.controller.rate_gyro
        cases["rate_gyro"] = s  # the rate loop on the IMU's gyro (noise, biases, mounting)
    cases["all"] = copy.deepcopy(scenario)
    return cases


def run_case(case: str, scenario: Scenario, seed: int, blocks: Mapping | None = None) -> dict:
    """One budget run → one row (a failed run is a row too, with its status).

    Parameters
    ----------
    case : str
        The case's name (see `budget_cases`).
    scenario : Scenario
        The case's scenario (not modified; the seed is set on a copy).
    seed : int
        Seed of the run.
    blocks : mapping of str to callable, optional
        The user's own blocks (in the run and its identity).

    Returns
    -------
    dict
        "case", "seed", "identity" (`scenario_identity`) and "status" ("ok", or "failed: ..."
        with nothing else); when ok, the truth error's mean, RMS and signed mean and the
        estimate's mean error per axis (mm), the yaw errors' means (deg) and the wall time
        (s), under the names of RUN_COLUMNS.
    """
    from hsvs_drake.sim.simulate import run_reusing

    s = copy.deepcopy(scenario)
    s.simulation.seed = seed
    row = {"case": case, "seed": seed, "identity": scenario_identity(scenario, seed, blocks)}
    try:
        m = run_reusing(s, blocks)[0].metrics
    except Exception as e:  # a diverged run can throw; record it and go on
        row["status"] = f"failed: {type(e).__name__}: {str(e).splitlines()[0][:200]}"
        return row
    for i, a in enumerate(AXES):
        row[f"truth_mean_{a}_mm"] = m["pos_error_mean_mm"][i]
        row[f"truth_rms_{a}_mm"] = m["pos_error_rms_mm"][i]
        row[f"truth_signed_{a}_mm"] = m["pos_error_signed_mean_mm"][i]
        row[f"truth_std_{a}_mm"] = m["pos_error_std_mm"][i]
        row[f"est_mean_{a}_mm"] = m["est_pos_error_mean_mm"][i]
        row[f"est_std_{a}_mm"] = m["est_pos_error_std_mm"][i]
    row.update(
        status=m["status"],
        yaw_truth_mean_deg=m["yaw_error_mean_deg"],
        yaw_est_mean_deg=m["est_yaw_error_mean_deg"],
        wall_time_s=m["wall_time_s"],
    )
    gc.collect()
    return row


def budget(
    scenario_file: str | Path | Scenario,
    seeds: Iterable[int],
    out_dir: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    blocks: Mapping | None = None,
) -> tuple[list[dict], dict]:
    """Run (or resume) the error budget of a scenario.

    Parameters
    ----------
    scenario_file : path or Scenario
        The scenario (file, or already loaded) whose `wind:` and `uncertainty:` sources
        are budgeted.
    seeds : iterable of int
        Seeds of every case.
    out_dir : path
        Where `budget_runs.csv`, `budget.csv` and `budget.png` go.
    workers, scheduler
        Local worker processes, or a Dask scheduler address (tcp://HOST:PORT).
    blocks : mapping of str to callable, optional
        The user's own blocks, in every case's runs and in their identity.

    Returns
    -------
    (list of dict, dict)
        The per-case rows of budget.csv, and {"reused": n, "ran": n, "stale": n}. A
        budget_runs.csv that cannot take the rows mid-budget: `TableRescued` once the runs
        are done, every row kept in a table elsewhere (`hsvs_drake.studies.table.RowWriter`).
    """
    scenario = scenario_file if isinstance(scenario_file, Scenario) else load_scenario(scenario_file)
    validate(scenario)
    cases = budget_cases(scenario)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs_path = out / RUNS_FILE
    seeds = sorted(checked_seeds(seeds, len(cases)))
    wanted = {(c, seed): scenario_identity(s, seed, blocks) for c, s in cases.items() for seed in seeds}
    existing = load_runs(runs_path)
    kept = [r for r in existing if wanted.get((r["case"], int(r["seed"]))) == r["identity"]]
    done = {(r["case"], int(r["seed"])) for r in kept}
    stale = len(existing) - len(kept)
    if stale:
        rewrite_table(runs_path, kept, RUN_COLUMNS)  # drop rows another scenario or version made
    todo = [(c, seed) for (c, seed) in wanted if (c, seed) not in done]
    if todo:
        n = workers or min(len(todo), os.cpu_count() or 1)
        # The folder gone or read-only mid-budget: the rows go to a table elsewhere.
        table = RowWriter(runs_path, RUN_COLUMNS, "budget")
        with executor(n, scheduler) as pool, progress_bar(len(wanted), len(done), "budget") as bar:
            futures = [
                pool.submit_as(f"case {c} seed {seed}", run_case, c, cases[c], seed, blocks)
                for c, seed in todo
            ]
            written: set = set()
            try:
                for fut in wait_all(pool, futures, "budget"):
                    table.append(fut.result())
                    written.add(fut)
                    bar.update()
            finally:  # interrupted: keep what finished, then the executor stops the workers
                for fut in futures:
                    if fut not in written and fut.done() and not fut.cancelled() and fut.exception() is None:
                        table.append(fut.result())
        table.check()  # TableRescued: where the rows went if budget_runs.csv could not take them
    runs = [r for r in load_runs(runs_path) if wanted.get((r["case"], int(r["seed"]))) == r["identity"]]
    rows = summarize_budget(runs, list(cases))
    rewrite_table(out / BUDGET_FILE, rows, _summary_columns(rows), checksum=False)
    plot_budget(rows, out / "budget.png", scenario.name)
    return rows, {"reused": len(done), "ran": len(todo), "stale": stale}


def _run_problem(row: dict) -> str | None:
    """Why a checksummed budget run row cannot be used (None if it can)."""
    seed = row["seed"]
    if not (seed.isdigit() and seed.isascii() and len(seed) <= 10 and int(seed) < 2**32):
        return "with a seed that is not a 32-bit integer"
    if not row["case"] or not row["status"] or len(row["identity"]) != 16:
        return "without a case, status or identity"
    for col in RUN_COLUMNS[4:]:
        try:
            value = float(row[col]) if row[col] else 0.0
        except ValueError:
            return f"with a {col} that is not a number"
        if not math.isfinite(value):  # a run writes finite numbers or nothing
            return f"with a {col} that is not finite"
    return None


def load_runs(path: Path) -> list[dict]:
    """The trusted rows of budget_runs.csv (`hsvs_drake.studies.table.load_table`): rows
    that do not parse, whose checksum fails or that duplicate another run are set aside to
    budget_runs.rejected.csv, with one line on stderr saying so; ConfigError if the path
    is not a regular file."""
    read = load_table(
        path, RUN_COLUMNS, ("case", "seed", "identity"), _run_problem, volatile=("wall_time_s",)
    )
    note = read.note(path)
    if note:
        print(note, file=sys.stderr, flush=True)
    return read.rows


def _summary_columns(rows: list[dict]) -> tuple[str, ...]:
    """Every key of the summary rows, in first-seen order (the RSS row has fewer)."""
    return tuple(dict.fromkeys(k for r in rows for k in r)) or ("case",)


def summarize_budget(runs: list[dict], case_order: list[str]) -> list[dict]:
    """A row per case: means over the ok seeds, and each source's contribution per axis,
    √(rms² − rms_ideal²) (independent sources add in squares).

    Parameters
    ----------
    runs : list of dict
        Run rows (`run_case`'s, or as read back from budget_runs.csv, values as strings);
        rows whose status is not "ok" are ignored.
    case_order : list of str
        Case names, in the order the rows are wanted; cases with no ok run are left out.

    Returns
    -------
    list of dict
        One row per case: "case", "seeds" (number of ok runs), the mean over them of each
        error column of RUN_COLUMNS (mm, deg) and "contribution_{x,y,z}_mm" (mm); then,
        when there are "ideal" and single-source rows, a "rss_of_singles" row with "seeds"
        and "truth_rms_{x,y,z}_mm" only.
    """
    by_case: dict[str, list[dict]] = {}
    not_ok: dict[str, int] = {}
    for r in runs:
        if r["status"] != "ok":
            not_ok[r["case"]] = not_ok.get(r["case"], 0) + 1
        if r.get("truth_mean_x_mm") not in (None, ""):  # diverged runs have metrics too: they count
            by_case.setdefault(r["case"], []).append(r)
    rows = []
    for case in case_order:
        rs = by_case.get(case, [])
        if not rs:
            continue
        row = {"case": case, "seeds": len(rs), "runs_not_ok": not_ok.get(case, 0)}
        for col in RUN_COLUMNS[4:-1]:
            row[col] = float(np.mean([float(r[col]) for r in rs]))
        rows.append(row)
    ideal_row = next((r for r in rows if r["case"] == "ideal"), None)
    for row in rows:
        for a in AXES:
            base = ideal_row[f"truth_rms_{a}_mm"] if ideal_row else 0.0
            row[f"contribution_{a}_mm"] = math.sqrt(max(row[f"truth_rms_{a}_mm"] ** 2 - base**2, 0.0))
    singles = [r for r in rows if r["case"] not in ("ideal", "all")]
    if ideal_row and singles:
        rss = {"case": "rss_of_singles", "seeds": min(r["seeds"] for r in singles)}
        for a in AXES:
            total = ideal_row[f"truth_rms_{a}_mm"] ** 2 + sum(r[f"contribution_{a}_mm"] ** 2 for r in singles)
            rss[f"truth_rms_{a}_mm"] = math.sqrt(total)
        rows.append(rss)
    return rows


def plot_budget(rows: list[dict], path: Path, name: str = "") -> Path:
    """Bars per axis and source (its RMS contribution), the all-sources total beside the
    root-sum-square of the singles.

    Parameters
    ----------
    rows : list of dict
        `summarize_budget`'s rows.
    path : Path
        Output image file.
    name : str, optional
        The scenario's name, for the title.

    Returns
    -------
    Path
        The written file.
    """
    fig = new_figure(figsize=(11, 5))
    ax_sources, ax_total = fig.subplots(1, 2, gridspec_kw={"width_ratios": [3, 1]})
    singles = [r for r in rows if r["case"] not in ("ideal", "all", "rss_of_singles")]
    width = 0.27
    x = np.arange(len(singles))
    for i, a in enumerate(AXES):
        ax_sources.bar(x + (i - 1) * width, [r[f"contribution_{a}_mm"] for r in singles], width, label=a)
    ax_sources.set_xticks(x, [r["case"] for r in singles], rotation=45, ha="right")
    ax_sources.set_ylabel("RMS truth error it adds [mm]")
    ax_sources.set_title("each source alone (over the ideal run)")
    ax_sources.legend()
    totals = [r for r in rows if r["case"] in ("ideal", "all", "rss_of_singles")]
    xt = np.arange(len(totals))
    for i, a in enumerate(AXES):
        ax_total.bar(xt + (i - 1) * width, [r[f"truth_rms_{a}_mm"] for r in totals], width, label=a)
    ax_total.set_xticks(xt, [r["case"].replace("_", " ") for r in totals], rotation=45, ha="right")
    ax_total.set_ylabel("RMS truth error [mm]")
    ax_total.set_title("totals")
    for ax in (ax_sources, ax_total):
        ax.grid(True, axis="y", alpha=0.3)
    fig.suptitle(f"{name}: error budget".replace("$", r"\$"))
    return save_figure(fig, path)
