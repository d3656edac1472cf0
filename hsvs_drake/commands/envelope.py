"""`hsvs envelope`: which recognition rate, latency, smoothing and plate size meet a
requirement (`hsvs_drake.studies.envelope`): every input checked before anything runs,
the answer printed and written to envelope.json, with envelope.csv and envelope.png."""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

from hsvs_drake.commands.common import (
    EXIT_RUN_FAILED,
    add_blocks_option,
    add_run_options,
    add_scenario_command,
    check_run_options,
    checked_blocks,
    study_dir,
)
from hsvs_drake.config import ConfigError, Scenario, load_scenario

GRID_OPTIONS = {
    "camera.rate_hz": "--rates",
    "vision.smoothing": "--smoothing",
    "target.led_positions_m": "--plate-scale",
}


def _split(text: str | None) -> list[str]:
    return [] if text is None else text.split(",")


def _overridden(scenario: Scenario, params: list[str], latency_field: str) -> Scenario:
    """The scenario with each --param FIELD=VALUE set (one value each; not a grid field).
    Each is checked as a file's value would be; one that is valid only once another is
    set (a shorter simulation.duration_s after an earlier evaluation.start_s) is set
    after it, whatever the order given."""
    from hsvs_drake.config.overrides import apply_value, parse_param

    grid = GRID_OPTIONS | {latency_field: "--latencies"}
    left = []
    for text in params:
        name, values = parse_param(text)
        if name.split("[")[0] in grid:
            raise ConfigError(f"--param {name}: the envelope sets it with {grid[name.split('[')[0]]}")
        if len(values) != 1:
            raise ConfigError(
                f"--param {text}: one value per --param here (the grid is --rates, --latencies, ...)"
            )
        left.append((name, values[0]))
    while left:
        failed, first = [], None
        for name, value in left:
            try:
                scenario = apply_value(scenario, name, value)
            except ConfigError as e:
                failed.append((name, value))
                first = first or e
        if len(failed) == len(left):
            raise first
        left = failed
    return scenario


def _check_grid_size(args: argparse.Namespace) -> None:
    """The study's size before any value is checked (each cell is a scenario built, so a
    grid of 100000 cells took minutes and memory): the distinct texts of each option,
    multiplied, times the seeds, at most `MAX_RUNS` (normalizing can only merge more)."""
    from hsvs_drake.commands.studies import _check_seed_count

    sizes = {
        option: len(dict.fromkeys(t.strip() for t in _split(text) if t.strip())) or 1
        for option, text in (
            ("--rates", args.rates),
            ("--latencies", args.latencies),
            ("--smoothing", args.smoothing),
            ("--plate-scale", args.plate_scale),
        )
    }
    cells = math.prod(sizes.values())
    _check_seed_count(args.seeds, cells, "grid cells: " + " × ".join(f"{n} {o}" for o, n in sizes.items()))


def _check_seeds(args: argparse.Namespace, bounds: list, cells: int) -> None:
    """A simulated bound needs 2 seeds for an interval; --seeds N runs seeds 0..N-1."""
    from hsvs_drake.commands.studies import _check_seed_count

    if args.seeds < 2 and any(not b.is_margin for b in bounds):
        raise ConfigError(f"--seeds {args.seeds}: a 95% interval of the seeds' mean needs at least 2 seeds")
    _check_seed_count(args.seeds, cells)


def _print_answers(outcome, grid, counts: dict, out: Path) -> None:
    """The answer, one block per smoothing and plate scale."""
    for a in outcome.answers:
        statuses = [c["status"] for c in a["cells"]]
        tally = ", ".join(f"{statuses.count(s)} {s}" for s in ("met", "failed", "uncertain"))
        print(
            f"envelope of {a['scenario']}, vision.smoothing {a['smoothing']}, plate ×{a['plate_scale']:g}"
            f" ({tally}): {', '.join(a['requirement'])}"
        )
        for e in a["by_latency"]:
            rate = "none on this grid" if e["lowest_rate_hz"] is None else f"{e['lowest_rate_hz']:g} Hz"
            print(f"  {grid.latency_field} {e['latency_s']:g} s: lowest rate {rate}")
        for e in a["by_rate"]:
            lat = "none on this grid" if e["largest_latency_s"] is None else f"{e['largest_latency_s']:g} s"
            print(f"  camera.rate_hz {e['rate_hz']:g} Hz: largest latency {lat}")
        c = a["cheapest"]
        print(
            "  cheapest: "
            + (
                "nothing on this grid meets it"
                if c is None
                else f"{c['rate_hz']:g} Hz at {c['latency_s']:g} s"
            )
        )
    print(
        f"  runs: {counts.get('runs_ran', 0)} simulated, {counts.get('runs_reused', 0)} reused; model margins:"
        f" {counts.get('margins_ran', 0)} computed, {counts.get('margins_reused', 0)} reused; measured:"
        f" {counts.get('measured_ran', 0)}"
    )
    for name in ("envelope.json", "envelope.csv", "envelope.png"):
        print(f"  wrote {out / name}")


def _failures(outcome) -> int:
    """0, or 3 with one line on stderr when a cell's model margins failed (its margin
    bounds are then uncertain: the answer is not the model's, and must not pass unseen)."""
    cells = [c for a in outcome.answers for c in a["cells"]]
    failed = [w for c in cells for w in c["why"] if w.startswith("model margins failed")]
    if not failed:
        return 0
    print(
        f"hsvs: envelope: the model margins failed in {len(failed)} of {len(cells)} cells, their margin"
        f" bounds uncertain (first: {failed[0].split(': ', 1)[1]}); the rest is written",
        file=sys.stderr,
    )
    return EXIT_RUN_FAILED


def _envelope(args: argparse.Namespace) -> int:
    """`hsvs envelope SCENARIO --require ...`: 0 (130 on SIGINT, 143 on SIGTERM, 129 on
    SIGHUP, the finished runs kept)."""
    from hsvs_drake.commands.studies import _interruptible
    from hsvs_drake.studies.envelope import TABLE_FILE, cost_line, envelope
    from hsvs_drake.studies.envelope_grid import latency_field, make_grid
    from hsvs_drake.studies.envelope_require import parse_requirement

    start, load = time.perf_counter(), os.getloadavg()
    check_run_options(args)
    _check_grid_size(args)
    bounds = parse_requirement(args.require)
    base = load_scenario(args.scenario)
    scenario = _overridden(base, args.param or [], latency_field(base))
    grid = make_grid(
        scenario,
        _split(args.rates),
        _split(args.latencies),
        args.smoothing and _split(args.smoothing),
        _split(args.plate_scale),
    )
    _check_seeds(args, bounds, len(grid.cells))
    blocks = checked_blocks(args, scenario)  # before --out is created
    out = Path(args.out or f"results/envelope/{Path(args.scenario).stem}")
    counts: dict = {}

    def run() -> int:
        outcome = envelope(
            scenario,
            grid,
            range(args.seeds),
            bounds,
            out,
            args.workers,
            args.scheduler,
            blocks,
            args.confirm,
            counts,
        )
        _print_answers(outcome, grid, counts, out)
        print(f"  cost: {cost_line(counts, time.perf_counter() - start)}")
        print(
            f"  load average {load[0]:.1f} at the start, {os.getloadavg()[0]:.1f} at the end ({os.cpu_count()} cores)"
        )
        return _failures(outcome)

    with study_dir(out) as out:  # a refusal found later (--scheduler) leaves no new folder
        return _interruptible("envelope", lambda: out / TABLE_FILE, counts)(run)


def add_envelope_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register `hsvs envelope` in the subcommands `sub`; returns its parser."""
    from hsvs_drake.studies.envelope_grid import DEFAULT_LATENCIES, DEFAULT_RATES

    p = add_scenario_command(
        sub,
        "envelope",
        "which recognition rate, latency, smoothing and plate size meet a requirement",
        _envelope,
    )
    p.add_argument(
        "--require",
        required=True,
        help="NAME<=VALUE or NAME>=VALUE, comma-separated: a metric of metrics.json or a margin of margins.json,"
        " an axis as [0], [1], [2] (none: every axis), e.g. 'pos_error_mean_mm[2]<=150,phase_margin_deg>=45'",
    )
    p.add_argument(
        "--rates", default=DEFAULT_RATES, help=f"camera.rate_hz values, Hz (default {DEFAULT_RATES})"
    )
    p.add_argument(
        "--latencies",
        default=DEFAULT_LATENCIES,
        help="the loop's latency, s: link.delay_s with feedback: vision_ekf, vision.transport_delay_s with"
        f" feedback: vision (default {DEFAULT_LATENCIES}); from about 0.05 s on a cell's model margins take"
        " minutes (the linear loop holds the 1 ms delay line)",
    )
    p.add_argument(
        "--smoothing",
        help="vision.smoothing choices, e.g. none,moving_average,low_pass (default: the scenario's)",
    )
    p.add_argument(
        "--plate-scale",
        default="1",
        help="scales of target.led_positions_m about LED 1, e.g. 0.5,1,2 (default 1)",
    )
    p.add_argument(
        "--param",
        action="append",
        help="FIELD=VALUE set on the scenario first (repeatable), e.g. camera.mode=features",
    )
    p.add_argument(
        "--confirm",
        action="store_true",
        help="measure the loop response of each cell whose model margin is within 5 deg (or 10%%) of a margin bound"
        " (minutes per cell); without it such a bound is uncertain there",
    )
    add_run_options(p, seeds=3, out_help="results directory (default results/envelope/<scenario>)")
    add_blocks_option(p)
    return p
