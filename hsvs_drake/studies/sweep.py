"""Parameter sweeps: any scalar scenario field (numbers, booleans, strings such as
`vision.smoothing`) × seeds, on local processes or a Dask cluster through one
`concurrent.futures` executor interface.

Each finished run is appended to `results.csv` at once (one line, flushed), so an
interrupted sweep resumes without redoing or losing runs: on start, the (value, seed)
pairs already in the table are skipped. Every run builds its own diagram in its worker
process, and the worker collects garbage between runs (Drake's C++ memory is invisible
to Python's GC otherwise).
"""

from __future__ import annotations

import copy
import csv
import dataclasses as dc
import gc
import hashlib
import io
import json
import os
import sys
import threading
import time
import typing
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Executor, ProcessPoolExecutor, wait
from contextlib import contextmanager
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hsvs_drake import __version__
from hsvs_drake.config import ConfigError, Scenario, load_scenario, validate
from hsvs_drake.io.plots import new_figure, save_figure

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


def parse_param(text: str) -> tuple[str, list[str]]:
    """'camera.rate_hz=30,60,120' → ('camera.rate_hz', ['30', '60', '120']).

    Parameters
    ----------
    text : str
        The --param argument, FIELD=V1,V2,... (spaces around the values and empty values
        are dropped).

    Returns
    -------
    field : str
        The field's dotted path.
    values : list of str
        Its values, as text, in the given order.

    Raises
    ------
    ConfigError
        If there is no "=", no field, or no value.
    """
    if "=" not in text:
        raise ConfigError(f"--param {text!r}: expected FIELD=V1,V2,... (e.g. camera.rate_hz=30,120,350)")
    field, values = text.split("=", 1)
    items = [v.strip() for v in values.split(",") if v.strip()]
    if not field.strip() or not items:
        raise ConfigError(f"--param {text!r}: expected FIELD=V1,V2,... with at least one value")
    return field.strip(), items


def _field_type(scenario: Scenario, path: str) -> tuple[object, str | int, type]:
    """(container, key, type) of a scalar field; `a.b[i]` picks one entry of a list field
    (a gain of one axis, say)."""
    index = None
    if path.endswith("]") and "[" in path:
        path, _, idx = path[:-1].partition("[")
        try:
            index = int(idx)
        except ValueError:
            raise ConfigError(f"--param {path}[{idx}]: the index must be an integer") from None
    node: object = scenario
    parts = path.split(".")
    for part in parts[:-1]:
        if not dc.is_dataclass(node) or part not in {f.name for f in dc.fields(node)}:
            raise ConfigError(f"--param {path}: no such scenario section {part!r}")
        node = getattr(node, part)
    name = parts[-1]
    if not dc.is_dataclass(node):
        raise ConfigError(f"--param {path}: not a scenario field")
    hints = typing.get_type_hints(type(node))
    if name not in hints:
        allowed = ", ".join(f.name for f in dc.fields(node))
        raise ConfigError(f"--param {path}: unknown field {name!r}; fields here: {allowed}")
    tp = hints[name]
    if index is not None:
        if typing.get_origin(tp) is not list:
            raise ConfigError(f"--param {path}[{index}]: {path} is not a list")
        values = getattr(node, name)
        if not 0 <= index < len(values):
            raise ConfigError(f"--param {path}[{index}]: index out of range 0..{len(values) - 1}")
        return values, index, typing.get_args(tp)[0]
    if path == "simulation.seed":
        raise ConfigError("--param simulation.seed: seeds are swept with --seeds, not --param")
    if tp not in (int, float, bool, str):
        raise ConfigError(
            f"--param {path}: is {tp}, not a scalar; sweeps take int, float, bool or str fields"
        )
    return node, name, tp


def apply_value(scenario: Scenario, path: str, value: str) -> Scenario:
    """A copy of the scenario with one field set from text, type- and range-checked.

    Parameters
    ----------
    scenario : Scenario
        The base scenario (not modified).
    path : str
        The field's dotted path, e.g. "camera.rate_hz"; "section.field[i]" sets entry i
        of a list field. The field must be an int, float, bool or str.
    value : str
        The value as text (a bool is "true", "false", "1" or "0").

    Returns
    -------
    Scenario
        The modified copy, validated; ConfigError if the path or the value is bad.
    """
    s = copy.deepcopy(scenario)
    node, name, tp = _field_type(s, path)
    try:
        if tp is bool:
            if value.lower() not in ("true", "false", "1", "0"):
                raise ValueError(value)
            v: object = value.lower() in ("true", "1")
        elif tp is int:
            v = int(value)
        elif tp is float:
            v = float(value)
        else:
            v = value
    except ValueError:
        raise ConfigError(f"--param {path}={value}: not a valid {tp.__name__}") from None
    if isinstance(name, int):
        node[name] = v
    else:
        setattr(node, name, v)
    try:
        validate(s)
    except ConfigError as e:
        raise ConfigError(f"--param {path}={value}: {e}") from None
    return s


def normalize_value(scenario: Scenario, path: str, value: str) -> str:
    """The canonical text of a value for a field: "0120" → "120", "1e2" → "100.0" for a
    float, "True" → "true", strings as given; ConfigError if it is not valid there."""
    _, _, tp = _field_type(copy.deepcopy(scenario), path)
    apply_value(scenario, path, value)  # the same checks as a run
    if tp is bool:
        return "true" if value.lower() in ("true", "1") else "false"
    if tp is int:
        return str(int(value))
    if tp is float:
        return repr(float(value))
    return value


def normalized_values(scenario: Scenario, path: str, values: list[str]) -> list[str]:
    """Each value in canonical text, duplicates dropped, the given order kept."""
    return list(dict.fromkeys(normalize_value(scenario, path, v) for v in values))


def scenario_identity(scenario: Scenario, seed: int) -> str:
    """A short hash of the resolved scenario, the seed and the package version.

    Parameters
    ----------
    scenario : Scenario
        The case's resolved scenario.
    seed : int
        The run's seed.

    Returns
    -------
    str
        The first 16 hex digits of the SHA-256 of the JSON of all three.
    """
    payload = json.dumps(
        {"scenario": dc.asdict(scenario), "seed": seed, "version": __version__}, sort_keys=True
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def run_identity(scenario: Scenario, param: str, value: str, seed: int) -> str:
    """What a run depends on: a hash of the scenario resolved with the override, the
    parameter, the value, the seed and the package version (16 hex digits)."""
    resolved = apply_value(scenario, param, value)
    return scenario_identity(resolved, seed)


def run_one(scenario: Scenario, param: str, value: str, seed: int) -> dict:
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
        "identity": run_identity(scenario, param, value, seed),
    }
    try:
        result, row["build_time_s"] = run_reusing(s)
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


def read_table(path: Path) -> list[dict]:
    """Rows of a results table; a torn last line (interrupted mid-write) is dropped.

    Parameters
    ----------
    path : Path
        The results.csv file (missing: no rows).

    Returns
    -------
    list of dict
        One dict per row with a non-empty "status", column name to text (as
        csv.DictReader reads it).
    """
    if not path.exists():
        return []
    text = path.read_text()
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines = lines[:-1]
    rows = list(csv.DictReader(io.StringIO("".join(lines))))
    return [r for r in rows if r.get("status")]


def _drop_torn_tail(path: Path) -> None:
    """Cut an unterminated last line (a run interrupted mid-write) off the table, so the
    next row does not get glued to it."""
    if not path.exists():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        with path.open("r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)


def rewrite_table(path: Path, rows: list[dict], columns: tuple[str, ...] = COLUMNS) -> None:
    """Replace a results table by these rows, through a temporary file and a rename."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in columns})
    tmp = path.with_suffix(".tmp")
    tmp.write_text(buf.getvalue())
    os.replace(tmp, path)


def append_row(path: Path, row: dict, columns: tuple[str, ...] = COLUMNS) -> None:
    """Append one row to a results table at once (a header first if it is new), flushed
    and synced, so an interrupted run loses at most the row being written."""
    new = not path.exists() or path.stat().st_size == 0
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore")
    if new:
        writer.writeheader()
    writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in columns})
    with path.open("a", newline="") as f:
        f.write(buf.getvalue())
        f.flush()
        os.fsync(f.fileno())


@contextmanager
def executor(workers: int | None = None, scheduler: str | None = None) -> Iterator[Executor]:
    """A `concurrent.futures.Executor`: local spawn processes, or a Dask cluster's
    client executor when `scheduler` (tcp://HOST:PORT) is given.

    Parameters
    ----------
    workers : int, optional
        Local worker processes (default: the CPU count); unused with a scheduler.
    scheduler : str, optional
        Address of a Dask scheduler, tcp://HOST:PORT.

    Yields
    ------
    context manager of concurrent.futures.Executor
        Use as ``with executor(...) as pool``; the pool (or the Dask client) is shut
        down on exit. ConfigError if the scheduler cannot be reached.
    """
    if scheduler:
        from distributed import Client

        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as e:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect ({type(e).__name__})") from None
        with client:
            try:
                client.wait_for_workers(1, timeout=WORKER_WAIT_S)
            except (TimeoutError, OSError):
                raise ConfigError(
                    f"--scheduler {scheduler}: no worker joined in {WORKER_WAIT_S:.0f} s; start dask workers"
                ) from None
            # A task whose worker dies is rerun elsewhere (retries); a cluster left with
            # no worker at all is noticed by `wait_all`.
            pool = client.get_executor(pure=False, retries=2)
            pool.alive = lambda: bool(client.scheduler_info().get("workers"))
            yield pool
        return
    # spawn, not fork: the parent has pydrake (and maybe threads) loaded already. The
    # workers end with their parent, even one killed with SIGKILL.
    with ProcessPoolExecutor(
        max_workers=workers or os.cpu_count() or 1,
        mp_context=get_context("spawn"),
        initializer=_end_with_parent,
        initargs=(os.getpid(),),
    ) as pool:
        pool.alive = lambda: True
        yield pool


WORKER_WAIT_S = 45.0  # s, how long a Dask cluster may have no worker (with start-up: a reply within 60 s)


def _end_with_parent(parent_pid: int) -> None:
    """In a worker process: exit as soon as the parent is gone (a killed parent's pool
    would otherwise leave its workers running, re-parented)."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def wait_all(pool: Executor, futures: list, what: str):
    """Yield each future as it finishes; ConfigError if the pool has had no worker for
    `WORKER_WAIT_S` while runs are left (the rows finished so far are kept)."""
    pending = set(futures)
    idle_since = None
    while pending:
        finished, pending = wait(pending, timeout=5.0, return_when=FIRST_COMPLETED)
        yield from finished
        if finished or pool.alive():
            idle_since = None
        elif idle_since is None:
            idle_since = time.monotonic()
        elif time.monotonic() - idle_since > WORKER_WAIT_S:
            raise ConfigError(
                f"{what}: no worker for {WORKER_WAIT_S:.0f} s, {len(pending)} runs left undone; "
                "the finished ones are in the table: rerun to resume"
            )


def progress_bar(total: int, done: int, what: str = "sweep"):
    """A tqdm bar on stderr (in a log, refreshed at most every 10 s).

    Parameters
    ----------
    total : int
        Number of runs in all.
    done : int
        Runs already done (the bar's starting count).
    what : str, optional
        The bar's label.

    Returns
    -------
    tqdm
        The bar, to use as a context manager and `update()` once per finished run;
        refreshed at most every 0.5 s on a terminal.
    """
    tty = sys.stderr.isatty()
    return tqdm(
        total=total, initial=done, desc=what, unit="run", file=sys.stderr, mininterval=0.5 if tty else 10.0
    )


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
    _drop_torn_tail(table)
    seeds = list(dict.fromkeys(int(s) for s in seeds))
    wanted = {(v, s): run_identity(scenario, param, v, s) for v in values for s in seeds}
    rows = read_table(table)

    def is_stale(r: dict) -> bool:  # made by another scenario, value text or version
        if not r.get("identity"):
            return True
        key = (r["value"], int(r["seed"]))
        return r["param"] == param and key in wanted and r["identity"] != wanted[key]

    stale = [r for r in rows if is_stale(r)]
    if stale:
        rows = [r for r in rows if not is_stale(r)]
        rewrite_table(table, rows)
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
        futures = [pool.submit(run_one, scenario, param, v, s) for v, s in todo]
        for fut in wait_all(pool, futures, "sweep"):
            row = fut.result()
            append_row(table, row)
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
