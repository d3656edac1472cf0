"""`hsvs margins`: the position loop's gain, phase and delay margins per axis, from the
model (the built diagram's own blocks, `hsvs_drake.studies.margins`) and, with
--measured, from the loop response measured on the whole nonlinear diagram
(`hsvs_drake.studies.measured`); written to DIR/margins.json with the Bode and Nyquist
plots of both.

margins.json holds only finite numbers or null: a margin that does not exist (no phase
crossover: an infinite gain margin; no gain crossover: no phase or delay margin) is null,
with a key saying why (``"no_phase_crossover": true``, ``"no_gain_crossover": true``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from hsvs_drake.commands.common import (
    EXIT_RUN_FAILED,
    add_blocks_option,
    add_scenario_command,
    checked_blocks,
    writable_dir,
    write_or_rescue,
)
from hsvs_drake.config import ConfigError, Scenario, load_scenario

MARGIN_KEYS = (
    "gain_margin_db",
    "phase_margin_deg",
    "crossover_rad_s",
    "phase_crossover_rad_s",
    "delay_margin_s",
)


def _finite_or_none(value: object) -> object:
    """A float that is not finite as None; lists element by element; anything else as is."""
    if isinstance(value, list):
        return [_finite_or_none(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def axis_record(values: dict) -> dict:
    """One axis of margins.json: `values` (margins under `MARGIN_KEYS`, and for a measured
    axis the coherence and the response per frequency) with every number finite or null.

    Parameters
    ----------
    values : dict
        The margins (dB, deg, rad/s, s) and any further entries (floats or lists).

    Returns
    -------
    dict
        The same keys as plain floats or None; ``no_phase_crossover`` (the gain margin is
        infinite), ``no_gain_crossover`` (|L| never crosses 1: no phase or delay margin)
        and ``no_bins_in_band`` (no measured bin within 0.3-3 ω_c) say why a null is one.
    """
    out = {
        k: (float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v)
        for k, v in values.items()
    }
    if not math.isfinite(out["gain_margin_db"]):
        out["no_phase_crossover"] = True
        out["gain_margin_db"] = out["phase_crossover_rad_s"] = None
    if not (math.isfinite(out["crossover_rad_s"]) and math.isfinite(out["phase_margin_deg"])):
        out["no_gain_crossover"] = True  # delay_margin_s is then no margin at all
        out["crossover_rad_s"] = out["phase_margin_deg"] = out["delay_margin_s"] = None
    if "min_coherence" in out and not math.isfinite(out["min_coherence"]):
        out["no_bins_in_band"] = True
    return {k: _finite_or_none(v) for k, v in out.items()}


def margins_document(scenario: Scenario, model: list, measured: dict | None, blocks: object = None) -> dict:
    """The content of margins.json.

    Parameters
    ----------
    scenario : Scenario
        The scenario analysed.
    model : list of AxisMargins
        The model's margins, x, y, z.
    measured : dict of str to MeasuredAxis, optional
        The measured ones by axis.
    blocks : BlocksFile, optional
        The user's blocks (their file and SHA-256 are recorded).

    Returns
    -------
    dict
        {"scenario", "identity", ["blocks"], "model": {axis: record}, ["measured": {axis:
        record}]}, each record from `axis_record`; strict JSON (no NaN or Infinity).
    """
    from hsvs_drake.studies.identity import scenario_identity

    doc = {"scenario": scenario.name, "identity": scenario_identity(scenario, None, blocks)}
    if blocks:
        doc["blocks"] = {"file": str(blocks.path), "sha256": blocks.sha256, "names": sorted(blocks)}
    doc["model"] = {m.axis: axis_record({k: getattr(m, k) for k in MARGIN_KEYS}) for m in model}
    if measured is not None:
        doc["measured"] = {a: axis_record(m.as_dict()) for a, m in measured.items()}
        for record in doc["measured"].values():
            record["seed"] = scenario.simulation.seed
    json.dumps(doc, allow_nan=False)  # ValueError here, not a file strict readers refuse
    return doc


def summary_line(label: str, r: dict) -> str:
    """One axis's margins (an `axis_record`) in one line."""
    gm = (
        "no phase crossover (gain margin unbounded)"
        if r.get("no_phase_crossover")
        else f"gain margin {r['gain_margin_db']:.1f} dB at {r['phase_crossover_rad_s']:.2f} rad/s"
    )
    if r.get("no_gain_crossover"):
        pm = "no gain crossover (|L| < 1: no phase or delay margin)"
    else:
        pm = (
            f"phase margin {r['phase_margin_deg']:.1f} deg at crossover {r['crossover_rad_s']:.2f} rad/s,"
            f" delay margin {1000 * r['delay_margin_s']:.0f} ms"
        )
    coherence = ""
    if "min_coherence" in r:
        c = r["min_coherence"]
        coherence = "; no bin in 0.3-3 ω_c" if c is None else f"; coherence ≥ {c:.3f} in 0.3-3 ω_c"
    return f"  {label}: {gm}, {pm}{coherence}"


def _varied(scenario: Scenario, args: argparse.Namespace) -> list[tuple[str, str, Scenario]]:
    """(field, value, scenario) of every --rates and --delays value, each checked now."""
    from hsvs_drake.config.overrides import apply_value

    out = []
    for field, option, text in (
        ("camera.rate_hz", "--rates", args.rates),
        ("link.delay_s", "--delays", args.delays),
    ):
        if text is None:
            continue
        values = [v.strip() for v in text.split(",")]
        if not all(values):
            example = "30,120,350" if option == "--rates" else "0.004,0.02"
            raise ConfigError(
                f"{option} {text!r}: an empty value; give comma-separated values, e.g. {option} {example}"
            )
        for value in values:
            try:
                out.append((field, value, apply_value(scenario, field, value)))
            except ConfigError as e:
                raise ConfigError(str(e).replace("--param", option, 1)) from None
    return out


def _check_measurement(scenario: Scenario, args: argparse.Namespace) -> None:
    """ConfigError (one line) for --amplitude-mm or --workers the measurement refuses."""
    if not args.measured:
        for option, value in (("--amplitude-mm", args.amplitude_mm), ("--workers", args.workers)):
            if value is not None:
                raise ConfigError(f"{option}: only with --measured (it sets the measurement)")
        return
    from hsvs_drake.studies.measured import AXES, DEFAULT_AMPLITUDE_MM, check_amplitude, plan

    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers {args.workers}: must be a positive integer")
    amplitude = DEFAULT_AMPLITUDE_MM if args.amplitude_mm is None else args.amplitude_mm
    try:
        p = plan(scenario, amplitude)
        for axis in AXES:
            check_amplitude(scenario, axis, p.excitation, amplitude)
    except ConfigError as e:
        raise ConfigError(str(e).replace("amplitude_mm:", "--amplitude-mm", 1)) from None


def _measure(scenario: Scenario, args: argparse.Namespace, blocks: object) -> dict:
    """The measured margins, printed one line per axis with the time they took."""
    from hsvs_drake.studies.measured import DEFAULT_AMPLITUDE_MM, measured_margins

    amplitude = DEFAULT_AMPLITUDE_MM if args.amplitude_mm is None else args.amplitude_mm
    options = {"amplitude_mm": amplitude} | ({"workers": args.workers} if args.workers else {})
    start = time.perf_counter()
    measured = measured_margins(scenario, blocks=blocks, **options)
    wall = time.perf_counter() - start
    print(
        f"  measured on the whole nonlinear diagram ({amplitude:g} mm RMS multisine, one axis at a time)"
        f" in {wall:.0f} s:"
    )
    for axis, m in measured.items():
        print(summary_line(f"{axis} measured", axis_record(m.as_dict())))
    return measured


def _margins(args: argparse.Namespace) -> int:
    """`hsvs margins SCENARIO [--measured] [--blocks FILE.py] --out DIR`: 0, or
    `EXIT_RUN_FAILED` if DIR could not take the outputs (they are written elsewhere)."""
    from hsvs_drake.io.files import replace_file
    from hsvs_drake.studies.margins import margins, plot_margins

    scenario = load_scenario(args.scenario)
    varied = _varied(scenario, args)  # every argument checked before anything is computed or created
    _check_measurement(scenario, args)
    blocks = checked_blocks(args, scenario)
    out = writable_dir(args.out or f"results/margins/{Path(args.scenario).stem}")
    model = margins(scenario, blocks=blocks)
    broken = "broken at the position measurement" + (f", with the blocks of {args.blocks}" if blocks else "")
    print(f"{scenario.name}: position loop, {broken}")
    for m in model:
        print(summary_line(m.axis, axis_record({k: getattr(m, k) for k in MARGIN_KEYS})))
    fields, done = dict.fromkeys(field for field, _, _ in varied), 0
    for field in fields:
        print(f"  against {field}:")
        for value, s in [(v, s) for f, v, s in varied if f == field]:
            # A long link delay is a long delay line in the model: one value's margins
            # can cost minutes, so say which one is being computed (stderr: stdout holds
            # the results).
            done += 1
            print(
                f"hsvs margins: {field}={value} ({done} of {len(varied)}): computing its model margins...",
                file=sys.stderr,
                flush=True,
            )
            cells = ", ".join(
                f"{m.axis} PM {m.phase_margin_deg:.1f} deg @ {m.crossover_rad_s:.2f} rad/s, DM {1000 * m.delay_margin_s:.0f} ms"
                for m in margins(s, blocks=blocks)
            )
            print(f"    {field}={value}: {cells}")
    measured = _measure(scenario, args, blocks) if args.measured else None
    doc = margins_document(scenario, model, measured, blocks)
    points = {a: (m.loop.omega, m.loop.L) for a, m in measured.items()} if measured else None

    def write(folder: Path) -> list[Path]:
        replace_file(folder / "margins.json", json.dumps(doc, indent=2, allow_nan=False) + "\n")
        return [folder / "margins.json", *plot_margins(scenario, folder, blocks=blocks, measured=points)]

    paths, unwritten = write_or_rescue(write, out, "margins")
    for path in paths:
        print(f"  wrote {path}")
    if unwritten:
        print(f"hsvs: {unwritten}", file=sys.stderr)
        return EXIT_RUN_FAILED
    return 0


def add_margins_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register `hsvs margins` in the subcommands `sub`; returns its parser."""
    p = add_scenario_command(sub, "margins", "gain, phase and delay margins of the position loop", _margins)
    p.add_argument(
        "--out",
        help="directory of margins.json and the Bode and Nyquist plots (default results/margins/<scenario>)",
    )
    p.add_argument("--rates", help="also against recognition rate, e.g. 30,60,120,350,1000")
    p.add_argument("--delays", help="also against link delay (s), e.g. 0.004,0.05,0.1,0.2")
    p.add_argument(
        "--measured",
        action="store_true",
        help="also measure the loop response of the whole nonlinear diagram (a multisine at the break; minutes)",
    )
    p.add_argument(
        "--amplitude-mm", type=float, help="with --measured: the excitation's RMS, mm (default 10)"
    )
    p.add_argument("--workers", type=int, help="with --measured: worker processes (default one per run)")
    add_blocks_option(p)
    return p
