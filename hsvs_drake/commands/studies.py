"""`hsvs sweep` and `hsvs budget`: the studies of a scenario that run it many times (a
field over values and seeds, the error budget of its noise sources), with the user's
own blocks if --blocks names a file. (`hsvs margins` is in `hsvs_drake.commands.margins`.)"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from hsvs_drake.commands.common import (
    add_blocks_option,
    add_run_options,
    add_scenario_command,
    check_run_options,
    checked_blocks,
    writable_dir,
)
from hsvs_drake.config import load_scenario


def _sweep(args: argparse.Namespace) -> int:
    """`hsvs sweep SCENARIO --param FIELD=V1,V2,...`, every value over every seed: 0."""
    from hsvs_drake.config.overrides import normalized_values, parse_param
    from hsvs_drake.studies.sweep import plot_sweep, summarize, sweep

    check_run_options(args)
    field, values = parse_param(args.param)
    out = writable_dir(args.out or f"results/sweeps/{Path(args.scenario).stem}_{field.replace('.', '_')}")
    scenario = load_scenario(args.scenario)
    normalized_values(scenario, field, values)  # every value checked before the blocks are built
    blocks = checked_blocks(args, scenario)
    start = time.perf_counter()
    counts: dict = {}
    table = sweep(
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
    rows = [r for r in table if r["param"] == field]  # another --param's rows are not this summary's
    plot = plot_sweep(rows, field, out / "sweep.png")
    print(
        f"{len(rows)} runs of {field} in {out / 'results.csv'}: {counts['ran']} run now, {counts['reused']} reused"
        + (
            f", {counts['stale']} stale rows rerun (scenario, value or version changed)"
            if counts["stale"]
            else ""
        )
        + f" ({time.perf_counter() - start:.0f} s); plot {plot}"
    )
    if counts["ran"]:
        print(
            f"  {counts['built']} diagrams built ({counts['build_s']:.1f} s) for {counts['ran']} runs"
            f" ({counts['run_s']:.1f} s simulating): each worker reuses a diagram across seeds"
        )
    for value, (mean, std, lo, hi) in summarize(rows, "pos_error_mean_z_mm").items():
        print(f"  {field}={value}: z error {mean:.2f} ± {std:.2f} mm (seeds {lo:.2f}..{hi:.2f})")
    return 0


def _budget(args: argparse.Namespace) -> int:
    """`hsvs budget SCENARIO`: ideal, each wind/uncertainty source alone, all: 0."""
    from hsvs_drake.studies.budget import budget

    check_run_options(args)
    out = writable_dir(args.out or f"results/budget/{Path(args.scenario).stem}")
    scenario = load_scenario(args.scenario)
    blocks = checked_blocks(args, scenario)
    start = time.perf_counter()
    rows, counts = budget(scenario, range(args.seeds), out, args.workers, args.scheduler, blocks=blocks)
    print(
        f"budget of {Path(args.scenario).name}: {counts['ran']} runs, {counts['reused']} reused"
        + (f", {counts['stale']} stale rows dropped (scenario or version changed)" if counts["stale"] else "")
        + f" ({time.perf_counter() - start:.0f} s); {out / 'budget.csv'}, {out / 'budget.png'}"
    )
    for r in rows:
        if "truth_mean_x_mm" in r:
            truth = " / ".join(f"{r[f'truth_mean_{a}_mm']:.2f}" for a in "xyz")
            est = " / ".join(f"{r[f'est_mean_{a}_mm']:.2f}" for a in "xyz")
            print(
                f"  {r['case']:>24}: truth {truth} mm, estimate {est} mm, yaw {r['yaw_truth_mean_deg']:.3f} deg"
            )
    return 0


def add_sweep_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register `hsvs sweep` in the subcommands `sub`; returns its parser."""
    p = add_scenario_command(sub, "sweep", "sweep one scalar scenario field over values and seeds", _sweep)
    p.add_argument(
        "--param", required=True, help="FIELD=V1,V2,... e.g. camera.rate_hz=30,60,120,240,350,500,1000"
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
