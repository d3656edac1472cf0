"""Parameter sweeps: any scalar scenario field (numbers, booleans, strings such as
`vision.smoothing`) × seeds, on local processes or a Dask cluster
(`hsvs_drake.studies.executor`).

Each finished run is appended to `results.csv` at once with a checksum of its own cells
(`hsvs_drake.studies.table`), so an interrupted sweep resumes without redoing or losing
runs: on start, the (value, seed) pairs already in the table with a matching identity
(`run_identity`) are skipped. What a sweep returns, prints and draws is exactly the runs
asked for (`requested_rows`): rows of other values, seeds, parameters or an earlier
scenario stay in the file untouched and are never shown; a row that does not parse or
whose checksum fails is set aside to `results.rejected.csv` and its run redone. A worker
builds each distinct diagram once and reuses it for every seed it is given (the seed
lives in the Context; `hsvs_drake.sim.simulate.run_reusing`), unless the seed draws the
true world (dispersion), and collects garbage between runs (Drake's C++ memory is
invisible to Python's GC otherwise).
"""

import gc
import math
import os
import sys
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import Future
from pathlib import Path

import numpy as np

from hsvs_drake.config import Scenario, load_scenario
from hsvs_drake.config.overrides import apply_value, normalized_values
from hsvs_drake.io.plots import new_figure, save_figure
from hsvs_drake.studies.executor import checked_seeds, executor, progress_bar, wait_all
from hsvs_drake.studies.identity import scenario_identity
from hsvs_drake.studies.table import RowWriter, load_table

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


def requested_identities(
    scenario: Scenario, param: str, values: list[str], seeds: list[int], blocks: Mapping | None = None
) -> dict[tuple[str, int], str]:
    """{(value, seed): identity} of every run asked for (`run_identity`, the scenario
    resolved once per value), in the order values × seeds."""
    wanted = {}
    for v in values:
        resolved = apply_value(scenario, param, v)
        wanted.update({(v, s): scenario_identity(resolved, s, blocks) for s in seeds})
    return wanted


def requested_rows(rows: list[dict], param: str, wanted: Mapping[tuple[str, int], str]) -> list[dict]:
    """Exactly the rows of the runs asked for: this parameter, one of these values and
    seeds, made by the identity each should have; nothing else (rows of another
    parameter, value, seed or scenario stay in the file and are not shown).

    Parameters
    ----------
    rows : list of dict
        Trusted table rows (`load_table`'s: no two of one key), values as text.
    param : str
        The swept field's path.
    wanted : mapping of (str, int) to str
        {(value text, seed): identity} (`requested_identities`).

    Returns
    -------
    list of dict
        The matching rows in the table's order (the order the runs finished), at most one
        per (value, seed).
    """
    by_text = {(v, str(s)): ident for (v, s), ident in wanted.items()}
    out, seen = [], set()
    for r in rows:
        k = (r.get("value"), r.get("seed"))
        if r.get("param") == param and k in by_text and r.get("identity") == by_text[k] and k not in seen:
            seen.add(k)
            out.append(r)
    return out


def _row_problem(row: dict) -> str | None:
    """Why a checksummed sweep row cannot be a run (None if it can)."""
    seed = row["seed"]
    if not (seed.isdigit() and seed.isascii() and len(seed) <= 10 and int(seed) < 2**32):
        return "with a seed that is not a 32-bit integer"
    if not row["param"] or not row["value"] or not row["status"]:
        return "without a parameter, value or status"
    if len(row["identity"]) != 16 or any(c not in "0123456789abcdef" for c in row["identity"]):
        return "without a run identity"
    for col in METRIC_COLUMNS:
        if col not in ("status", "diverged") and row[col]:
            if not _is_number(row[col]):
                return f"with a {col} that is not a number"
            if not math.isfinite(float(row[col])):  # a run writes finite numbers or nothing
                return f"with a {col} that is not finite"
    return None


def load_results(
    table: Path, warn: Callable[[str], None] | None = None, param: str | None = None
) -> list[dict]:
    """The trusted rows of a sweep's results.csv (`hsvs_drake.studies.table.load_table`):
    rows that do not parse, whose checksum fails, or that duplicate another run are set
    aside to results.rejected.csv and `warn` is given one line saying so (default: it is
    printed on stderr). A results.csv that is not a regular file: ConfigError. With
    `param`, only the rows of that parameter are returned (and held: the table is read
    line by line, the other rows stay on disk)."""
    keep = None if param is None else (lambda row: row["param"] == param)
    read = load_table(table, COLUMNS, KEY_COLUMNS, _row_problem, volatile=("wall_time_s",), keep=keep)
    note = read.note(table)
    if note:
        (warn or _print_stderr)(note)
    return read.rows


def _print_stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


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
    """Run the sweep (resuming what `out_dir` already holds); return exactly its rows.

    Parameters
    ----------
    scenario_file : str or Path
        The base scenario's YAML file.
    param : str
        The swept field's path (see `apply_value`).
    values : list of str
        Its values, as text; all are checked before anything runs.
    seeds : iterable of int
        Seeds run for every value, each 0..2**32-1 (`checked_seeds`: ConfigError else).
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
        Filled with {"reused", "ran", "stale", "finished", "built", "build_s", "run_s"}:
        rows reused because their identity (see `run_identity`) matches, runs to make
        now, rows of the runs asked for that another scenario, value text or package
        made (kept in the file, not used), runs finished and written so far (kept up to
        date, so an interrupted caller can say how many), and how many diagrams the
        workers built, in how long, against the runs' own time (s).
    blocks : mapping of str to callable, optional
        The user's own blocks, in every run and in its identity.

    Returns
    -------
    list of dict
        The rows of the runs asked for (`requested_rows`: these values × these seeds of
        this scenario, nothing else of results.csv), in the table's order, values as
        text. Rows set aside as untrustworthy (`load_results`) are redone, never used.
        On KeyboardInterrupt or SystemExit the workers are stopped at once and every run
        finished until then is in the table (see `hsvs_drake.studies.executor`). A table
        that cannot take the rows mid-sweep: `TableRescued` once the runs are done, every
        row kept in a table elsewhere (`hsvs_drake.studies.table.RowWriter`).
    """
    scenario = load_scenario(scenario_file)
    values = normalized_values(scenario, param, values)  # every value checked before anything runs
    seeds = checked_seeds(seeds, len(values))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table = out / RESULTS_FILE
    wanted = requested_identities(scenario, param, values, seeds, blocks)
    rows = load_results(table, param=param)
    done = {(r["value"], int(r["seed"])) for r in requested_rows(rows, param, wanted)}
    stale = sum(  # rows of these runs made by another scenario, value text or version
        wanted.get((r["value"], int(r["seed"]))) not in (None, r["identity"])
        for r in rows
        if r["param"] == param
    )
    todo = [key for key in wanted if key not in done][:stop_after]
    counts = {} if counts is None else counts
    counts.update(reused=len(done), ran=len(todo), stale=stale, finished=0, built=0, build_s=0.0, run_s=0.0)
    if todo:
        _run(scenario, param, todo, blocks, table, (workers, scheduler, len(done)), counts, on_row)
    return requested_rows(load_results(table, param=param), param, wanted)


def _run(
    scenario: Scenario,
    param: str,
    todo: list[tuple[str, int]],
    blocks: Mapping | None,
    table: Path,
    where: tuple[int | None, str | None, int],
    counts: dict,
    on_row: Callable[[dict], None] | None,
) -> None:
    """Run `todo` ((value, seed) pairs) on `where` = (workers, scheduler, runs already
    done), each row appended to `table` as it finishes; on an interruption, the rows of
    runs that finished before it are written too before the workers are stopped."""
    workers, scheduler, done = where
    n = workers or min(len(todo), os.cpu_count() or 1)
    written: set[Future] = set()
    rows = RowWriter(table, COLUMNS, "sweep")  # the folder gone mid-sweep: the rows kept elsewhere

    def write(fut: Future) -> None:
        row = fut.result()
        rows.append(row)
        written.add(fut)
        counts["finished"] += 1
        counts["built"] += row.get("build_time_s", 0.0) > 0
        counts["build_s"] += row.get("build_time_s", 0.0)
        counts["run_s"] += row.get("wall_time_s") or 0.0

    with executor(n, scheduler) as pool, progress_bar(done + len(todo), done) as bar:
        futures = [
            pool.submit_as(f"{param}={v} seed {s}", run_one, scenario, param, v, s, blocks) for v, s in todo
        ]
        try:
            for fut in wait_all(pool, futures, "sweep"):
                write(fut)
                bar.update()
                if on_row:
                    on_row(fut.result())
        finally:  # interrupted: keep what finished, then the executor stops the workers
            for fut in futures:
                if fut not in written and fut.done() and not fut.cancelled() and fut.exception() is None:
                    write(fut)
    rows.check()  # TableRescued: where the rows went if the table could not take them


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
