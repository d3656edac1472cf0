"""`hsvs sweep` and `hsvs budget`: the studies of a scenario that run it many times (a
field over values and seeds, the error budget of its noise sources), with the user's
own blocks if --blocks names a file. (`hsvs margins` is in `hsvs_drake.commands.margins`.)

A study stopped by SIGINT, SIGTERM or SIGHUP (`stop_on_signals`, `_interruptible`, which
`hsvs envelope` uses too) kills its workers at once and keeps every finished row."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from hsvs_drake.commands.common import (
    EXIT_RUN_FAILED,
    add_blocks_option,
    add_run_options,
    add_scenario_command,
    check_run_options,
    checked_blocks,
    study_dir,
    write_or_rescue,
)
from hsvs_drake.config import ConfigError, load_scenario
from hsvs_drake.config.rules import short


class Terminated(SystemExit):
    """SIGTERM or SIGHUP received (`stop_on_signals`; `signum` says which): a SystemExit
    with code 128 + signum (143, 129), so a caller that does not catch it exits with that
    code and no traceback."""

    def __init__(self, signum: int = signal.SIGTERM) -> None:
        super().__init__(128 + signum)
        self.signum = signal.Signals(signum)


@contextmanager
def stop_on_signals() -> Iterator[None]:
    """While inside: SIGTERM and SIGHUP (a closed terminal) raise `Terminated` in the main
    thread (as SIGINT raises KeyboardInterrupt), so a study unwinds, its executor kills
    its workers and the rows finished so far are kept. A signal ignored on entry (`nohup`
    ignores SIGHUP) stays ignored. The previous handlers are restored on exit; off the
    main thread (where Python cannot set handlers) nothing changes.

    Yields
    ------
    None
        Use as ``with stop_on_signals(): ...``; catch KeyboardInterrupt (exit 130) and
        `Terminated` (exit 128 + its signum) around it.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def terminated(signum: int, frame: object) -> None:
        raise Terminated(signum)

    stops = [s for s in (signal.SIGTERM, signal.SIGHUP) if signal.getsignal(s) is not signal.SIG_IGN]
    previous = {s: signal.signal(s, terminated) for s in stops}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _interruptible(study: str, table: Callable[[], Path], counts: dict) -> Callable:
    """Decorate a study command: inside `stop_on_signals`, SIGINT gives exit 130, SIGTERM
    143 and SIGHUP 129, a worker that died abruptly (`WorkerDied`) exit 3, each with one
    line saying how many runs finished and where they are kept (the executor has killed
    its workers by then). A table that could not take the rows (`TableRescued`: they are
    elsewhere), or a file or cluster that failed once runs had finished, is exit 3 too:
    exit 2 is bad input, found before anything runs."""

    def wrap(run: Callable[[], int]) -> int:
        from hsvs_drake.studies.executor import STOP_SIGNALS, WorkerDied
        from hsvs_drake.studies.table import TableRescued

        try:
            with stop_on_signals():
                return run()
        except TableRescued as e:  # the output folder could not take the rows: kept elsewhere
            print(f"hsvs: {e}", file=sys.stderr)
            return EXIT_RUN_FAILED
        except (ConfigError, OSError) as e:
            n = counts.get("finished")
            if not n or isinstance(e, BrokenPipeError):  # before any run: bad input, exit 2 (main's)
                raise
            why = str(e) if isinstance(e, ConfigError) else f"{e.filename}: {e.strerror or type(e).__name__}"
            print(
                f"hsvs: {why} (after {n} run{'s' * (n != 1)} of this {study} had finished)", file=sys.stderr
            )
            return EXIT_RUN_FAILED
        except WorkerDied as e:
            n, path = counts.get("finished"), table()
            now = "the runs finished before it" if n is None else f"{n} finished run{'s' * (n != 1)}"
            kept = f"{now} kept in {path} with the earlier ones"
            if not path.exists():
                kept = f"no run had finished, nothing written ({path} does not exist)"
            print(f"hsvs: {e}; {kept}; rerun the same command to resume", file=sys.stderr)
            return EXIT_RUN_FAILED
        except (KeyboardInterrupt, Terminated) as e:
            for s in STOP_SIGNALS:  # stopping already: a second signal changes nothing
                signal.signal(s, signal.SIG_IGN)
            stopped = e.signum if isinstance(e, Terminated) else signal.SIGINT
            n, path = counts.get("finished"), table()
            now = "every run finished" if n is None else f"{n} run{'s' * (n != 1)} finished now"
            kept = f"{now} kept in {path} with the earlier ones; run the same command to resume"
            if not path.exists():  # stopped before any run finished: name no table that is not there
                kept = f"no run had finished, nothing written ({path} does not exist); run the same command to start"
            print(f"hsvs: {study} stopped by {stopped.name}: workers stopped, {kept}", file=sys.stderr)
            return 128 + stopped

    return wrap


def _check_seed_count(seeds: int, runs_per_seed: int, per_seed: str = "") -> None:
    """--seeds N runs seeds 0..N-1: N at most 2**32 (seeds are 32-bit), and at most
    `MAX_RUNS` runs in all (`per_seed` says what the runs of a seed are, if given);
    ConfigError otherwise, before anything is built."""
    from hsvs_drake.studies.executor import MAX_RUNS, MAX_SEED

    if seeds > MAX_SEED + 1:
        raise ConfigError(f"--seeds {seeds}: seeds 0..N-1 must fit 32 bits (N at most {MAX_SEED + 1})")
    if seeds * runs_per_seed > MAX_RUNS:
        what = f" ({per_seed})" if per_seed else ""
        raise ConfigError(
            f"--seeds {seeds}: {seeds} × {runs_per_seed}{what} = {seeds * runs_per_seed} runs, "
            f"at most {MAX_RUNS} in one study; split it"
        )


def _sweep(args: argparse.Namespace) -> int:
    """`hsvs sweep SCENARIO --param FIELD=V1,V2,...`, every value over every seed: 0
    (130 on SIGINT, 143 on SIGTERM, 129 on SIGHUP, the finished runs kept)."""
    from hsvs_drake.config.overrides import normalized_values, parse_param
    from hsvs_drake.studies.sweep import RESULTS_FILE, plot_sweep, summarize, sweep

    check_run_options(args)
    if len(args.param) > 1:  # argparse would keep the last one silently
        raise ConfigError(
            f"--param given {len(args.param)} times ({', '.join(short(p, 40) for p in args.param)}): a sweep"
            " varies one field; set any other in the scenario file"
        )
    field, values = parse_param(args.param[0])
    # The study's size first, from the distinct texts given (normalizing can only merge
    # more): 20000 values were checked one by one for 45 s before the limit refused them.
    _check_seed_count(args.seeds, len(dict.fromkeys(values)), f"values of --param {field}")
    out = Path(args.out or f"results/sweeps/{Path(args.scenario).stem}_{field.replace('.', '_')}")
    scenario = load_scenario(args.scenario)
    # Every value checked before the blocks are built, each distinct text once.
    values = normalized_values(scenario, field, list(dict.fromkeys(values)))
    _check_seed_count(args.seeds, len(values), f"values of --param {field}")
    blocks = checked_blocks(args, scenario)
    start = time.perf_counter()
    counts: dict = {}

    def run() -> int:
        rows = sweep(
            args.scenario,
            field,
            values,
            range(args.seeds),
            out,
            args.workers,
            args.scheduler,
            counts=counts,
            blocks=blocks,
        )
        elapsed = time.perf_counter() - start
        problems = _print_sweep(rows, field, values, out, counts, elapsed, plot_sweep, summarize)
        if problems:  # the plot could not be written where asked, or no run ended ok
            print(f"hsvs: sweep: {'; '.join(problems)}", file=sys.stderr)
        return EXIT_RUN_FAILED if problems else 0

    with study_dir(out) as out:  # a refusal found later (--scheduler) leaves no new folder
        return _interruptible("sweep", lambda: out / RESULTS_FILE, counts)(run)


def _print_sweep(
    rows: list[dict],
    field: str,
    values: list[str],
    out: Path,
    counts: dict,
    elapsed: float,
    plot_sweep: Callable,
    summarize: Callable,
) -> list[str]:
    """Draw sweep.png and print the summary, both of exactly `rows` (the runs asked for):
    one line per value, in the order asked. Returns what makes the sweep exit 3: sweep.png
    not written in `out` (`write_or_rescue`: where it is), no run ended ok."""
    with warnings.catch_warnings():  # no run ended ok: nothing to label; the summary says so
        warnings.filterwarnings("ignore", "No artists with labels found", UserWarning)
        drawn, unwritten = write_or_rescue(
            lambda at: [plot_sweep(rows, field, at / "sweep.png")], out, "sweep"
        )
    plot = drawn[0] if drawn else "not written"
    print(
        f"{len(rows)} runs of {field} in {out / 'results.csv'}: {counts['ran']} run now, {counts['reused']} reused"
        + (
            f", {counts['stale']} rows of these runs made by another scenario or version not used (kept in the file)"
            if counts["stale"]
            else ""
        )
        + f" ({elapsed:.0f} s); plot {plot}"
    )
    if counts["ran"]:
        print(
            f"  {counts['built']} diagrams built ({counts['build_s']:.1f} s) for {counts['ran']} runs"
            f" ({counts['run_s']:.1f} s simulating): each worker reuses a diagram across seeds"
        )
    stats = summarize(rows, "pos_error_mean_z_mm")
    for value in values:
        # Runs that did not end ok are left out of the statistics, never out of sight.
        bad = [r for r in rows if r["value"] == value and r["status"] != "ok"]
        status = ", ".join(
            f"{sum(r['status'] == k for r in bad)} {k}" for k in sorted({r["status"] for r in bad})
        )
        seeds = sum(r["value"] == value for r in rows)
        note = f"; {status} of {seeds} runs left out" if bad else ""
        if value in stats:
            mean, std, lo, hi = stats[value]
            print(f"  {field}={value}: z error {mean:.2f} ± {std:.2f} mm (seeds {lo:.2f}..{hi:.2f}){note}")
        elif bad:
            print(f"  {field}={value}: no run ended ok ({status} of {seeds})")
    problems = [unwritten] if unwritten else []
    failed = [r for r in rows if r["status"] == "diverged" or r["status"].startswith("failed")]
    if rows and len(failed) == len(rows):  # as `hsvs simulate` of a run that fails: exit 3
        problems.append(f"no run ended ok ({len(rows)} of {len(rows)} failed or diverged, above)")
    return problems


def _budget(args: argparse.Namespace) -> int:
    """`hsvs budget SCENARIO`: ideal, each wind/uncertainty source alone, all: 0 (130 on
    SIGINT, 143 on SIGTERM, 129 on SIGHUP, the finished runs kept)."""
    from hsvs_drake.studies.budget import RUNS_FILE, budget, budget_cases

    check_run_options(args)
    scenario = load_scenario(args.scenario)
    _check_seed_count(args.seeds, len(budget_cases(scenario)), "budget cases")
    out = Path(args.out or f"results/budget/{Path(args.scenario).stem}")
    blocks = checked_blocks(args, scenario)
    start = time.perf_counter()
    counts: dict = {}

    def run() -> int:
        rows, done = budget(scenario, range(args.seeds), out, args.workers, args.scheduler, blocks=blocks)
        counts.update(done)
        _print_budget(rows, done, Path(args.scenario).name, out, time.perf_counter() - start)
        return 0

    with study_dir(out) as out:  # a refusal found later (--scheduler) leaves no new folder
        return _interruptible("budget", lambda: out / RUNS_FILE, counts)(run)


def _print_budget(rows: list[dict], counts: dict, name: str, out: Path, elapsed: float) -> None:
    """Print the budget's summary: one line per case."""
    print(
        f"budget of {name}: {counts['ran']} runs, {counts['reused']} reused"
        + (f", {counts['stale']} stale rows dropped (scenario or version changed)" if counts["stale"] else "")
        + f" ({elapsed:.0f} s); {out / 'budget.csv'}, {out / 'budget.png'}"
    )
    for r in rows:
        if "truth_mean_x_mm" in r:
            truth = " / ".join(f"{r[f'truth_mean_{a}_mm']:.2f}" for a in "xyz")
            est = " / ".join(f"{r[f'est_mean_{a}_mm']:.2f}" for a in "xyz")
            print(
                f"  {r['case']:>24}: truth {truth} mm, estimate {est} mm, yaw {r['yaw_truth_mean_deg']:.3f} deg"
            )


def add_sweep_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register `hsvs sweep` in the subcommands `sub`; returns its parser."""
    p = add_scenario_command(sub, "sweep", "sweep one scalar scenario field over values and seeds", _sweep)
    p.add_argument(
        "--param",
        required=True,
        action="append",
        help="FIELD=V1,V2,... e.g. camera.rate_hz=30,60,120,240,350,500,1000; once: a sweep varies"
        " one field (set any other in the scenario file)",
    )
    add_run_options(p, seeds=10, out_help="results directory (default results/sweeps/<scenario>_<field>)")
    add_blocks_option(p)
    return p


def add_budget_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register `hsvs budget` in the subcommands `sub`; returns its parser."""
    p = add_scenario_command(
        sub, "budget", "error budget: ideal, each wind/uncertainty source alone, all", _budget
    )
    add_run_options(p, seeds=5, out_help="results directory (default results/budget/<scenario>)")
    add_blocks_option(p)
    return p
