"""Runs a Scenario's diagram and writes its outputs.

`run(scenario)` builds the diagram, simulates it and returns a `SimulationResult`
(metrics and a time-aligned log); `run_built(built, scenario, seed)` reuses a built
diagram for another seed (the seed lives in the Context, so nothing is rebuilt);
`write_outputs(result, out_dir)` writes metrics.json, log.csv, the figures and the 3-D
replay.
"""

from __future__ import annotations

import copy
import csv
import dataclasses as dc
import io
import json
import sys
import time
from collections import OrderedDict
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from tqdm import tqdm

from hsvs_drake.config import Scenario, validate
from hsvs_drake.estimation.ekf_system import EKF_STATS
from hsvs_drake.io.files import replace_file
from hsvs_drake.io.plots import plot_relative_errors, plot_trajectory
from hsvs_drake.loop.blocks import BlockFactory
from hsvs_drake.loop.diagram import BuiltDiagram, build_diagram, set_initial_conditions
from hsvs_drake.seeding import seed_all
from hsvs_drake.sensors.camera_model import CameraModel
from hsvs_drake.sim.results import SimulationResult, build_log, compute_metrics, logged_data
from hsvs_drake.studies.identity import scenario_identity
from hsvs_drake.vision.estimator import frames_summary
from hsvs_drake.world.uncertainty import has_dispersion


class Simulated(NamedTuple):
    """A finished simulation: the diagram, the simulator holding the final context, the
    wall time (s) and why it stopped early (None: it ran to the end)."""

    built: BuiltDiagram
    simulator: Simulator
    wall_s: float
    failure: str | None


def configured_simulator(diagram, simulation) -> Simulator:
    """A Simulator of `diagram` with the scenario's fixed-step integrator (`simulation`:
    scheme and max step; no error control, no real-time pacing). Configure before giving
    it a context: ApplySimulatorConfig puts the context's time back to 0."""
    simulator = Simulator(diagram)
    ApplySimulatorConfig(
        SimulatorConfig(
            integration_scheme=simulation.integration_scheme,
            max_step_size=simulation.max_step_s,
            use_error_control=False,
            target_realtime_rate=0.0,
            publish_every_time_step=False,
        ),
        simulator,
    )
    return simulator


def simulate(scenario: Scenario, built: BuiltDiagram | None = None, seed: int | None = None) -> Simulated:
    """Advance the diagram to the scenario's duration in a fresh context.

    Parameters
    ----------
    scenario : Scenario
        What to run (its `simulation` section sets the integrator and the duration).
    built : BuiltDiagram, optional
        A diagram built from this scenario (built here if not given).
    seed : int, optional
        The run's seed; default `scenario.simulation.seed`.

    Returns
    -------
    Simulated
        The diagram, the simulator holding the final context, the wall time (s), and the
        simulator's error as one line if it stopped early (None otherwise).
    """
    built = built or build_diagram(scenario)
    simulator = configured_simulator(built.diagram, scenario.simulation)
    m = scenario.simulation
    context = simulator.get_mutable_context()
    seed_all(built.diagram, context, m.seed if seed is None else seed)
    set_initial_conditions(built, scenario, context)
    start = time.perf_counter()
    # A gain that overflows (a D gain of 1e308, say) makes NaN commands: numpy's overflow
    # warnings would only repeat, unasked, what the run's status then says in one line.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        simulator.Initialize()
        failure = _advance(simulator, m.duration_s, scenario.name)
    if failure is not None:
        _judge_command(built, simulator)
    return Simulated(built, simulator, time.perf_counter() - start, failure)


def _judge_command(built: BuiltDiagram, simulator: Simulator) -> None:
    """After the simulator stopped early: a rotor command that is not finite is the loop
    diverging (the monitor then says so), not the simulator failing on its own."""
    if built.cascade is None or built.monitor is None:
        return
    context = simulator.get_mutable_context()
    port = built.cascade.GetOutputPort("rotor_thrust_cmd")
    try:
        cmd = port.Eval(built.cascade.GetMyContextFromRoot(context))
    except RuntimeError:  # the failed context may not evaluate: leave "failed" as it is
        return
    if not np.isfinite(cmd).all():
        built.monitor.trip_command_not_finite(context)


def _advance(simulator: Simulator, duration_s: float, name: str) -> str | None:
    """AdvanceTo in steps of a second, with a progress bar on a terminal once a run takes
    more than a few seconds; the simulator's own error (NaN state, say) is returned as one
    line and the run stops there."""
    bar = tqdm(
        total=duration_s,
        desc=name or "simulate",
        unit="sim s",
        delay=3.0,
        disable=not sys.stderr.isatty(),
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} s [{elapsed}<{remaining}]",
    )
    try:
        with bar:
            t = simulator.get_context().get_time()
            while t < duration_s - 1e-12:
                t = min(t + 1.0, duration_s)
                simulator.AdvanceTo(t)
                bar.update(t - bar.n)
    except RuntimeError as e:
        return f"the simulator stopped at t = {simulator.get_context().get_time():.3f} s: {str(e).strip().splitlines()[0][:200]}"
    return None


def _result(run: Simulated, scenario: Scenario) -> SimulationResult:
    built, context, wall = run.built, run.simulator.get_context(), run.wall_s
    t, data = logged_data(built.loggers, context)
    log = build_log(t, data, built.R_WT, scenario)
    frames = None
    if built.estimator is not None:
        ctx = built.estimator.GetMyContextFromRoot(context)
        frames = frames_summary(built.estimator.GetOutputPort("counters").Eval(ctx))
    verdict = built.monitor.GetOutputPort("divergence").Eval(built.monitor.GetMyContextFromRoot(context))
    metrics = compute_metrics(log, scenario, wall, verdict, frames, run.failure)
    if built.ekf is not None:
        stats = built.ekf.GetOutputPort("stats").Eval(built.ekf.GetMyContextFromRoot(context))
        metrics["ekf"] = {
            "vision_fused": int(stats[EKF_STATS.fused]),
            "vision_gated": int(stats[EKF_STATS.gated]),
            "resets": int(stats[EKF_STATS.resets]),
        }
    return SimulationResult(scenario, metrics, log)


def run(
    scenario: Scenario,
    out_dir: str | Path | None = None,
    replay: bool = True,
    video: str | Path | None = None,
    blocks: Mapping[str, BlockFactory] | None = None,
) -> SimulationResult:
    """Simulate the scenario; return its metrics and log (and write them to out_dir).

    The scenario is range-checked first (ConfigError), as a file would be.

    Parameters
    ----------
    scenario : Scenario
        What to run.
    out_dir : str or Path, optional
        Where to write metrics.json, log.csv and the figures (nothing is written if None).
    replay : bool
        With `out_dir`, also write replay.html.
    video : str or Path, optional
        Record the camera's frames to this .avi/.mp4, with the calibration, frame times
        and truth beside it (`hsvs_drake.io.video`); listed in the result's ``files``.
    blocks : mapping of str to callable, optional
        The user's own blocks by name (`hsvs_drake.loop.blocks`).

    Returns
    -------
    SimulationResult
        The scenario, its metrics (the metrics.json dict) and its log (column name ->
        (N,) array).
    """
    validate(scenario)
    built = build_diagram(scenario, video=video, blocks=blocks) if video or blocks else None
    done = simulate(scenario, built)
    result = _result(done, scenario)
    if done.built.video is not None:
        result.files = done.built.video.close(CameraModel.from_config(scenario.camera))
    if out_dir is not None:
        write_outputs(result, out_dir, replay)
    return result


def run_built(built: BuiltDiagram, scenario: Scenario, seed: int) -> SimulationResult:
    """Another run of an already built diagram, with another seed (Monte Carlo).

    The seeds are Context parameters, so nothing is rebuilt, except when the scenario's
    `uncertainty` has dispersions (`_sigma` fields): the true world (mass, camera
    mounting, ...) is then drawn per seed at build time, and a diagram built for another
    seed is rebuilt for this one.

    Parameters
    ----------
    built : BuiltDiagram
        A diagram built from `scenario` (by `build_diagram`).
    scenario : Scenario
        The scenario it was built from.
    seed : int
        This run's seed (camera frames, IMU errors, wind; and the true world's draws).

    Returns
    -------
    SimulationResult
        What `run` would return for the scenario with `simulation.seed = seed`.
    """
    seeded = _with_seed(scenario, seed)
    if built.world_seed is not None and built.world_seed != seed:
        if built.video is not None:
            raise ValueError(
                "a diagram that records video is not rebuilt for another seed: build one per seed"
            )
        built = build_diagram(seeded, blocks=built.blocks)
    return _result(simulate(scenario, built, seed), seeded)


# Diagrams built in this process, by scenario without its seed (`run_reusing`): a sweep or
# budget worker builds each distinct diagram once and runs it for every seed it is given.
_BUILT: OrderedDict[str, BuiltDiagram] = OrderedDict()
_BUILT_KEPT = 4


def _build_key(scenario: Scenario, blocks: Mapping[str, BlockFactory] | None = None) -> str:
    """The scenario's identity (`scenario_identity`, the blocks' included) without its
    seed, unless the seed draws the true world (dispersion): then the diagram itself
    differs from seed to seed. The factories' object ids are part of it too (two closures
    can share a qualified name)."""
    factories = "".join(f":{name}={id(f)}" for name, f in sorted((blocks or {}).items()))
    if has_dispersion(scenario.uncertainty):
        return scenario_identity(scenario, scenario.simulation.seed, blocks) + factories
    unseeded = dc.replace(scenario, simulation=dc.replace(scenario.simulation, seed=0))
    return scenario_identity(unseeded, None, blocks) + factories


def run_reusing(
    scenario: Scenario, blocks: Mapping[str, BlockFactory] | None = None
) -> tuple[SimulationResult, float]:
    """`run(scenario)` on a diagram this process has already built for the same scenario
    with another seed, if it has one (the seeds live in the Context).

    Parameters
    ----------
    scenario : Scenario
        What to run, with its seed in ``simulation.seed``.
    blocks : mapping of str to callable, optional
        The user's own blocks by name (part of the cache's key).

    Returns
    -------
    (SimulationResult, float)
        The result (identical to `run`'s) and the time spent building a diagram for it, s
        (0 when one was reused).
    """
    validate(scenario)
    key = _build_key(scenario, blocks)
    built, build_s = _BUILT.get(key), 0.0
    if built is None:
        start = time.perf_counter()
        built = build_diagram(scenario, blocks=blocks)
        build_s = time.perf_counter() - start
        _BUILT[key] = built
        while len(_BUILT) > _BUILT_KEPT:
            _BUILT.popitem(last=False)
    else:
        _BUILT.move_to_end(key)
    return run_built(built, scenario, scenario.simulation.seed), build_s


def _with_seed(scenario: Scenario, seed: int) -> Scenario:
    s = copy.deepcopy(scenario)
    s.simulation.seed = seed
    return s


def write_outputs(result: SimulationResult, out_dir: str | Path, replay: bool = True) -> list[Path]:
    """metrics.json, log.csv, the paper-style figures and the 3-D replay; returns the
    paths written.

    Parameters
    ----------
    result : SimulationResult
        The finished run.
    out_dir : str or Path
        Output directory (created if missing).
    replay : bool
        Also write replay.html (`hsvs_drake.io.replay`).

    Returns
    -------
    list of Path
        metrics.json, log.csv, trajectory.png, relative_error.png and (with `replay`)
        replay.html, in that order.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "metrics.json", out / "log.csv"]
    # allow_nan=False: a non-finite number (none should be left) fails here, not in a reader
    replace_file(paths[0], json.dumps(result.metrics, indent=2, allow_nan=False) + "\n")
    names = list(result.log)
    cols = np.column_stack([result.log[k] for k in names])
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(names)
    writer.writerows([f"{x:.9g}" for x in row] for row in cols)
    replace_file(paths[1], buf.getvalue())
    paths.append(plot_trajectory(result, out / "trajectory.png"))
    paths.append(plot_relative_errors(result, out / "relative_error.png"))
    if replay:
        from hsvs_drake.io.replay import write_replay

        paths.append(write_replay(result, out / "replay.html"))
    return paths
