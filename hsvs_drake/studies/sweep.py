"""Parameter sweeps: any scalar scenario field (numbers, booleans, strings such as
`vision.smoothing`) × seeds, on local processes or a Dask cluster
(`hsvs_drake.studies.executor`).

Each finished run is appended to `results.csv` at once (`hsvs_drake.studies.table`), so
an interrupted sweep resumes without redoing or losing runs: on start, the (value, seed)
pairs already in the table with a matching identity (`run_identity`) are skipped. A worker
builds each distinct diagram once and reuses it for every seed it is given (the seed
lives in the Context; `hsvs_drake.sim.simulate.run_reusing`), unless the seed draws the
true world (dispersion), and collects garbage between runs (Drake's C++ memory is
invisible to Python's GC otherwise).
"""

import gc
import os
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import numpy as np

from hsvs_drake.config import Scenario, load_scenario
from hsvs_drake.config.overrides import apply_value, normalized_values
from hsvs_drake.io.plots import new_figure, save_figure
from hsvs_drake.studies.executor import executor, progress_bar, wait_all
from hsvs_drake.studies.identity import scenario_identity
from hsvs_drake.studies.table import append_row, drop_torn_tail, read_table, rewrite_table

RESULTS_FILE = "results.csv"
KEY_COLUMNS = ("param", "value", "seed", "identity")
METRIC_COLUMNS = (
    "pos_error_mean_x_mm",
    "pos_error_mean_y_mm",
    "pos_error_mean_z_mm",
    "pos_error_std_x_mm",
    "pos_error_std_y_mm",
    "pos_error_std_z_mm",
    "pos_error_max_mm",
    "yaw_error_mean_deg",
    "yaw_error_std_deg",
    "est_error_rms_mm",
    "frames",
    "frames_rejected",
    "settling_time_s",
    "diverged",
    "status",
    "sim_time_s",
    "wall_time_s",
)
COLUMNS = KEY_COLUMNS + METRIC_COLUMNS


def run_identity(scenario: Scenario, param: str, value: str, seed: int, blocks: Mapping | None = None) -> str:
    """What a run depends on: a hash of the scenario resolved with the override, the
    parameter, the value, the seed, the package version and the user's blocks (a blocks
    file's SHA-256; 16 hex digits)."""
    resolved = apply_value(scenario, param, value)
    return scenario_identity(resolved, seed, blocks)


def run_one(scenario: Scenario, param: str, value: str, seed: int, blocks: Mapping | None = None) -> dict:
    """One sweep run → one table row (never raises: a failure is a row too).

    Parameters
    ----------
    scenario : Scenario
        The base scenario.
    param : str
        The swept field's path (see `apply_value`).
    value : str
        Its value for this run, as text.
    seed : int
        The run's seed.
    blocks : mapping of str to callable, optional
        The user's own blocks (`hsvs_drake.loop.blocks_file.BlocksFile` pickles as its
        path: a worker loads the file itself).

    Returns
    -------
    dict
        The row: "param", "value", "seed" and the METRIC_COLUMNS (errors in mm and deg,
        times in s, "status" "ok" or "failed: ...", "diverged"); a failed run has only
        "status" and "diverged" besides the keys. "build_time_s" (not a table column) is
        the time spent building its diagram, 0 when the worker had built it already.
    """
    from hsvs_drake.sim.simulate import run_reusing

    s = apply_value(scenario, param, value)
    s.simulation.seed = seed
    row = {
        "param": param,
        "value": value,
        "seed": seed,
        "identity": run_identity(scenario, param, value, seed, blocks),
    }
    try:
        result, row["build_time_s"] = run_reusing(s, blocks)
        m = result.metrics
        err_max = max(m["pos_error_max_mm"])
        row.update(
            {
                **{f"pos_error_mean_{a}_mm": m["pos_error_mean_mm"][i] for i, a in enumerate("xyz")},
                **{f"pos_error_std_{a}_mm": m["pos_error_std_mm"][i] for i, a in enumerate("xyz")},
                "pos_error_max_mm": err_max,
                "yaw_error_mean_deg": m["yaw_error_mean_deg"],
                "yaw_error_std_deg": m["yaw_error_std_deg"],
                "est_error_rms_mm": float(np.linalg.norm(m["est_error_rms_mm"])),
                "frames": m["frames"],
                "frames_rejected": m["frames_rejected"],
                "settling_time_s": m["settling_time_s"],
                "diverged": m["status"] in ("diverged", "failed"),
                "status": m["status"],
                "sim_time_s": m["sim_time_s"],
                "wall_time_s": m["wall_time_s"],
            }
        )
    except Exception as e:  # a diverged simulation can throw; record it and go on
        row.update(
            {"status": f"failed: {type(e).__name__}: {str(e).splitlines()[0][:200]}", "diverged": True}
        )
    gc.collect()
    return row


def sweep(
    scenario_file: str | Path,
    param: str,
    values: list[str],
    seeds: Iterable[int],
    out_dir: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    stop_after: int | None = None,
    on_row: Callable[[dict], None] | None = None,
    counts: dict | None = None,
    blocks: Mapping | None = None,
) -> list[dict]:
    """Run the sweep (resuming what `out_dir` already holds); return the whole table.

    Parameters
    ----------
    scenario_file : str or Path
        The base scenario's YAML file.
    param : str
        The swept field's path (see `apply_value`).
    values : list of str
        Its values, as text; all are checked before anything runs.
    seeds : iterable of int
        Seeds run for every value.
    out_dir : str or Path
        Directory of results.csv (created if missing).
    workers : int, optional
        Worker processes (default: the number of runs left, at most the CPU count).
    scheduler : str, optional
        Dask scheduler address, tcp://HOST:PORT (default: local processes).
    stop_after : int, optional
        Run at most this many of the runs left.
    on_row : callable, optional
        Called with each finished row, in the order the runs finish.
    counts : dict, optional
        Filled with {"reused", "ran", "stale", "built", "build_s", "run_s"}: rows reused
        because their identity (see `run_identity`) matches, runs made now, rows dropped
        because the scenario, the value or the package changed since they were made, and
        how many diagrams the workers built, in how long, against the runs' own time (s).
    blocks : mapping of str to callable, optional
        The user's own blocks, in every run and in its identity.

    Returns
    -------
    list of dict
        Every row of results.csv (earlier runs and other parameters included), values
        as the text csv.DictReader reads.
    """
    scenario = load_scenario(scenario_file)
    values = normalized_values(scenario, param, values)  # every value checked before anything runs
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table = out / RESULTS_FILE
    drop_torn_tail(table)
    seeds = list(dict.fromkeys(int(s) for s in seeds))
    wanted = {(v, s): run_identity(scenario, param, v, s, blocks) for v in values for s in seeds}
    rows = read_table(table)

    def is_stale(r: dict) -> bool:  # made by another scenario, value text or version
        if not r.get("identity"):
            return True
        key = (r["value"], int(r["seed"]))
        return r["param"] == param and key in wanted and r["identity"] != wanted[key]

    stale = [r for r in rows if is_stale(r)]
    if stale:
        rows = [r for r in rows if not is_stale(r)]
        rewrite_table(table, rows, COLUMNS)
    done = {(r["value"], int(r["seed"])) for r in rows if r["param"] == param} & set(wanted)
    todo = [key for key in wanted if key not in done]
    if stop_after is not None:
        todo = todo[:stop_after]
    if counts is not None:
        counts.update(reused=len(done), ran=len(todo), stale=len(stale), built=0, build_s=0.0, run_s=0.0)
    if not todo:
        return read_table(table)
    n = workers or min(len(todo), os.cpu_count() or 1)
    with executor(n, scheduler) as pool, progress_bar(len(done) + len(todo), len(done)) as bar:
        futures = [pool.submit(run_one, scenario, param, v, s, blocks) for v, s in todo]
        for fut in wait_all(pool, futures, "sweep"):
            row = fut.result()
            append_row(table, row, COLUMNS)
            bar.update()
            if counts is not None:
                counts["built"] += row.get("build_time_s", 0.0) > 0
                counts["build_s"] += row.get("build_time_s", 0.0)
                counts["run_s"] += row.get("wall_time_s") or 0.0
            if on_row:
                on_row(row)
    return read_table(table)


def summarize(rows: list[dict], metric: str) -> dict[str, tuple[float, float, float, float]]:
    """Per value: (mean, std, min, max) of a metric over the seeds (ok runs only).

    Parameters
    ----------
    rows : list of dict
        Table rows (`read_table`'s, or `run_one`'s); rows whose status is not "ok" or whose
        metric is empty are skipped.
    metric : str
        A metric column, e.g. "pos_error_mean_z_mm".

    Returns
    -------
    dict of str to (float, float, float, float)
        Per value (as text, in order of first appearance): mean, population std, min and
        max of the metric over its seeds, in the metric's unit.
    """
    by_value: dict[str, list[float]] = {}
    for r in rows:
        if r["status"] == "ok" and r.get(metric) not in ("", None):
            by_value.setdefault(r["value"], []).append(float(r[metric]))
    return {
        v: (float(np.mean(x)), float(np.std(x)), float(np.min(x)), float(np.max(x)))
        for v, x in by_value.items()
    }


def plot_sweep(rows: list[dict], param: str, path: Path) -> Path:
    """Mean |error| per axis against the swept value, with the seeds' min-max band;
    string values (a filter's name, say) are placed side by side in their given order.

    Parameters
    ----------
    rows : list of dict
        Table rows of one swept parameter (see `summarize`).
    param : str
        The swept field's path, for the axis label and title.
    path : Path
        Output image file.

    Returns
    -------
    Path
        The written file. Numeric values are sorted on the x axis (log scale if all are
        positive); errors are drawn in mm.
    """
    fig = new_figure(figsize=(7, 4.5))
    ax = fig.subplots()
    values = list(dict.fromkeys(r["value"] for r in rows))
    numeric = all(_is_number(v) for v in values)
    keys = sorted(values, key=float) if numeric else values
    xs = [float(k) for k in keys] if numeric else list(range(len(keys)))
    for axis in "xyz":
        stats = summarize(rows, f"pos_error_mean_{axis}_mm")
        have = [i for i, k in enumerate(keys) if k in stats]
        if not have:
            continue
        mean = [stats[keys[i]][0] for i in have]
        lo = [stats[keys[i]][2] for i in have]
        hi = [stats[keys[i]][3] for i in have]
        x = [xs[i] for i in have]
        ax.plot(x, mean, "o-", label=f"{axis}: mean over seeds")
        ax.fill_between(x, lo, hi, alpha=0.2)
    if not numeric:
        ax.set_xticks(xs, keys)
    elif all(float(v) > 0 for v in values):
        ax.set_xscale("log")
    ax.set_xlabel(param)
    ax.set_ylabel("mean |position error| [mm]")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title(f"error against {param} (band: seeds' min-max)")
    return save_figure(fig, path)


def _is_number(v: str) -> bool:
    try:
        float(v)
        return True
    except (TypeError, ValueError):
        return False
