"""`hsvs sweep`, `hsvs budget` and `hsvs margins`: the studies of a scenario (a field
over values and seeds, the error budget of its noise sources, the position loop's
stability margins)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from hsvs_drake.commands.common import add_run_options, add_scenario_command, check_run_options, writable_dir
from hsvs_drake.config import ConfigError, load_scenario


def _sweep(args: argparse.Namespace) -> int:
    """`hsvs sweep SCENARIO --param FIELD=V1,V2,...`, every value over every seed: 0."""
    from hsvs_drake.config.overrides import parse_param
    from hsvs_drake.studies.sweep import plot_sweep, summarize, sweep

    check_run_options(args)
    field, values = parse_param(args.param)
    out = writable_dir(args.out or f"results/sweeps/{Path(args.scenario).stem}_{field.replace('.', '_')}")
    start = time.perf_counter()
    counts: dict = {}
    table = sweep(
        args.scenario, field, values, range(args.seeds), out, args.workers, args.scheduler, counts=counts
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
    start = time.perf_counter()
    rows, counts = budget(args.scenario, range(args.seeds), out, args.workers, args.scheduler)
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


def _margins(args: argparse.Namespace) -> int:
    """`hsvs margins SCENARIO`, also against --rates and --delays: 0."""
    from hsvs_drake.studies.margins import margins, plot_margins

    scenario = load_scenario(args.scenario)
    if args.out:
        writable_dir(args.out)
    result = margins(scenario)
    print(f"{scenario.name}: position loop, broken at the position measurement")
    for m in result:
        print(
            f"  {m.axis}: gain margin {m.gain_margin_db:.1f} dB at {m.phase_crossover_rad_s:.2f} rad/s,"
            f" phase margin {m.phase_margin_deg:.1f} deg at crossover {m.crossover_rad_s:.2f} rad/s,"
            f" delay margin {1000 * m.delay_margin_s:.0f} ms"
        )
    for field, text in (("camera.rate_hz", args.rates), ("link.delay_s", args.delays)):
        if not text:
            continue
        from hsvs_drake.config.overrides import apply_value

        print(f"  against {field}:")
        for value in [v.strip() for v in text.split(",") if v.strip()]:
            try:
                varied = apply_value(scenario, field, value)
            except ConfigError as e:
                option = "--rates" if field == "camera.rate_hz" else "--delays"
                raise ConfigError(str(e).replace("--param", option, 1)) from None
            rows = margins(varied)
            cells = ", ".join(
                f"{m.axis} PM {m.phase_margin_deg:.1f} deg @ {m.crossover_rad_s:.2f} rad/s, DM {1000 * m.delay_margin_s:.0f} ms"
                for m in rows
            )
            print(f"    {field}={value}: {cells}")
    if args.out:
        for path in plot_margins(scenario, Path(args.out)):
            print(f"  wrote {path}")
    return 0


def add_sweep_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register `hsvs sweep` in the subcommands `sub`; returns its parser."""
    p = add_scenario_command(sub, "sweep", "sweep one scalar scenario field over values and seeds", _sweep)
    p.add_argument(
        "--param", required=True, help="FIELD=V1,V2,... e.g. camera.rate_hz=30,60,120,240,350,500,1000"
    )
    add_run_options(p, seeds=10, out_help="results directory (default results/sweeps/<scenario>_<field>)")
    return p


def add_budget_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register `hsvs budget` in the subcommands `sub`; returns its parser."""
    p = add_scenario_command(
        sub, "budget", "error budget: ideal, each wind/uncertainty source alone, all", _budget
    )
    add_run_options(p, seeds=5, out_help="results directory (default results/budget/<scenario>)")
    return p


def add_margins_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register `hsvs margins` in the subcommands `sub`; returns its parser."""
    p = add_scenario_command(sub, "margins", "gain, phase and delay margins of the position loop", _margins)
    p.add_argument("--out", help="directory for the Bode and Nyquist plots")
    p.add_argument("--rates", help="also against recognition rate, e.g. 30,60,120,350,1000")
    p.add_argument("--delays", help="also against link delay (s), e.g. 0.004,0.05,0.1,0.2")
    return p
