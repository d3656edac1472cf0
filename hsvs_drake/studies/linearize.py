"""Linear models of the built loop's blocks, each taken from its own system at an
operating point (the frequency response that joins them is `loop_model`).

The operating point is the scenario's own diagram (feature-level camera), started at
rest at the setpoint and run until every filter's gain schedule has converged
(`SETTLE_S`: the EKF's covariance is its gain's), every buffer holding real values.
The diagram is flattened into leaf systems and the connections between their ports;
then every leaf yields a linear model from its own code:

- a discrete leaf (a periodic update: a controller, a filter, a hold, a delay), by
  central differences through a Context of its own holding the leaf's state at its next
  tick (inputs fixed to their values there): x⁺ = A x + B u from its periodic update,
  y = C x + D u from its vector outputs, at its own period and offset;
- a feedthrough leaf (no state that moves: a gain, a multiplexer, the IMU sampler), D
  by the same differences;
- the continuous group (the leaves with continuous state and those joined to them by
  abstract ports: the plant, propellers, motor lag, the Drake sensors), Drake's
  `Linearize` on a diagram of clones of those very systems at their operating state.

Entries a block only compares (a frame index, a sequence number) give meaningless
differences; they do not depend on the vehicle's motion, so the frequency response, which
follows only what an excitation of the loop reaches, never uses them.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, replace
from fractions import Fraction

import numpy as np
from pydrake.systems.analysis import InitializeParams, Simulator
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, PortDataType, System
from pydrake.systems.primitives import Demultiplexer, Linearize, Multiplexer

from hsvs_drake.config import Scenario
from hsvs_drake.io.dot import _sinks, _source
from hsvs_drake.studies.leaf_linear import (
    DISCRETE,
    SAME_MAP,
    UNRESTRICTED,
    Jacobian,
    LeafModel,
    LeafProbe,
    Port,
    leaf_model,
    leaf_models,
    periodic_model,
)

# Operating point: run this long from rest at the setpoint, s. Long enough for the gains
# the filters schedule to converge: the EKF's gyro-bias sigma is 1.8 mrad/s at 0.5 s and
# 0.23 at 3 s, and its gain is the model's. At 0.3 s the realistic hold's model was
# 0.58 dB off the measured loop on x at 1 rad/s; at 2 s its y phase 3.3 deg; at 5 s
# every axis of it within 0.14 dB and 2.3 deg (a run of ~4 s wall in feature mode).
SETTLE_S = 5.0
SHORT_SETTLE_S = 0.3  # s, for a loop that does not hold SETTLE_S (its gains unconverged)


@dataclass
class FlatDiagram:
    """Leaf systems by path name and where each leaf input port's signal comes from."""

    leaves: dict[str, System]
    sources: dict[Port, Port]  # leaf input port -> leaf output port feeding it


def _leaves(diagram: Diagram, out: dict[str, System]) -> dict[str, System]:
    for s in diagram.GetSystems():
        if isinstance(s, Diagram):
            _leaves(s, out)
        else:
            out[s.GetSystemPathname()] = s
    return out


def _connections(diagram: Diagram, sources: dict[Port, Port]) -> None:
    for (dst, dst_port), (src, src_port) in diagram.connection_map().items():
        leaf_src, out = _source(src, int(src_port))
        for leaf_dst, inp in _sinks(dst, int(dst_port)):
            sources[(leaf_dst.GetSystemPathname(), inp)] = (leaf_src.GetSystemPathname(), out)
    for s in diagram.GetSystems():
        if isinstance(s, Diagram):
            _connections(s, sources)


def flatten(diagram: Diagram) -> FlatDiagram:
    """The leaf systems of `diagram` and their connections, sub-diagrams resolved.

    Parameters
    ----------
    diagram : Diagram
        The built loop (or any diagram without exported inputs).

    Returns
    -------
    FlatDiagram
        Leaves by path name; for each connected leaf input port, the leaf output port
        that feeds it.
    """
    sources: dict[Port, Port] = {}
    _connections(diagram, sources)
    return FlatDiagram(_leaves(diagram, {}), sources)


# --- the operating point ---------------------------------------------------------------


@dataclass
class OperatingPoint:
    """The loop's diagram at rest at the setpoint after `SETTLE_S`, and a simulator
    that can go on from there (its pending events not yet handled)."""

    built: object  # loop.diagram.BuiltDiagram
    simulator: Simulator
    flat: FlatDiagram


def operating_point(scenario: Scenario, blocks=None, settle_s: float = SETTLE_S) -> OperatingPoint:
    """Build the scenario's loop (feature-level camera), start it at rest at the
    setpoint and run it `settle_s`.

    Parameters
    ----------
    scenario : Scenario
        The scenario (not modified).
    blocks : mapping of str to callable, optional
        The user's own blocks (`hsvs_drake.loop.blocks`).
    settle_s : float, optional
        How long to run before linearizing, s.

    Returns
    -------
    OperatingPoint
        The built diagram, its simulator at `settle_s` and the flattened diagram.
    """
    from hsvs_drake.config.latency import vision_age_on_arrival_s
    from hsvs_drake.loop.diagram import build_diagram
    from hsvs_drake.sim.simulate import simulate

    s = copy.deepcopy(scenario)
    s.camera.mode = "features"
    s.simulation.initial_offset_m = [0.0, 0.0, 0.0]
    s.simulation.initial_yaw_offset_deg = 0.0
    # A loop unstable enough to leave in `settle_s` is linearized near its start, once
    # vision has reached the EKF (a 0.3 s link delivers nothing before 0.31 s).
    short = max(SHORT_SETTLE_S, vision_age_on_arrival_s(s) + 0.1)
    for settle in dict.fromkeys((settle_s, min(settle_s, short))):
        s.simulation.duration_s = settle
        built = build_diagram(s, blocks=blocks)
        run = simulate(s, built)
        if not run.failure and not _unusable(built, run.simulator.get_context()):
            return OperatingPoint(built, run.simulator, flatten(built.diagram))
    raise RuntimeError(
        f"{scenario.name}: the operating point did not settle: {run.failure or 'diverged or lost its vision'}"
    )


def _unusable(built, context: Context) -> bool:
    """Whether the run is no operating point to linearize: its divergence monitor
    (`sim.monitor`) has tripped, or its vision path is cut (the target lost, or the last
    frame rejected). A loop that oscillates out of the camera's view without tripping
    the monitor (tracking_fast with a 0.3 s link, at 5 s: LED 4 out of view) has no
    vision path left to linearize, so it is taken near its start too."""
    from hsvs_drake.sim.monitor import MONITOR
    from hsvs_drake.vision.estimator import SAMPLE

    if built.monitor is not None:
        verdict = built.monitor.GetOutputPort("divergence").Eval(built.monitor.GetMyContextFromRoot(context))
        if verdict[MONITOR.tripped]:
            return True
    estimator, cascade = built.estimator, built.cascade
    if estimator is not None and estimator.HasOutputPort("sample"):
        sample = estimator.GetOutputPort("sample").Eval(estimator.GetMyContextFromRoot(context))
        if sample[SAMPLE.valid] < 0.5:
            return True
    if cascade is not None and cascade.HasInputPort("target_lost"):
        port, mine = cascade.GetInputPort("target_lost"), cascade.GetMyContextFromRoot(context)
        return bool(port.HasValue(mine) and port.Eval(mine)[0] > 0.5)  # unwired with truth feedback
    return False


# --- which leaf is what -----------------------------------------------------------------


def _continuous_group(flat: FlatDiagram, root_context: Context) -> set[str]:
    """Path names of the leaves with continuous state and of every leaf joined to one of
    them by an abstract connection (transitively): the plant, propellers, Drake sensors."""
    group = {
        name
        for name, s in flat.leaves.items()
        if s.GetMyContextFromRoot(root_context).num_continuous_states() > 0
    }
    abstract = [
        (dst[0], src[0])
        for dst, src in flat.sources.items()
        if flat.leaves[dst[0]].get_input_port(dst[1]).get_data_type() == PortDataType.kAbstractValued
    ]
    grown = True
    while grown:
        grown = False
        for a, b in abstract:
            if (a in group) != (b in group):
                group |= {a, b}
                grown = True
    return group


def _timing(system: System, sub: Context) -> tuple[float, float, int] | None:
    """(period, offset, order) of the leaf's periodic update (s, s, `UNRESTRICTED` or
    `DISCRETE`), or None if it has none.

    A unique periodic discrete update is asked of Drake; otherwise (unrestricted
    updates) the leaf is run alone, its inputs fixed, and its event times are read."""
    attribute = system.GetUniquePeriodicDiscreteUpdateAttribute()
    if attribute is not None:
        return attribute.period_sec(), attribute.offset_sec(), DISCRETE
    probe = LeafProbe(system, sub)
    times: list[float] = []
    sim = probe.simulator
    sim.set_monitor(lambda c: times.append(c.get_time()) or None)
    t0 = sub.get_time()
    for horizon in (0.05, 1.0):
        probe.reset()
        times.clear()
        sim.Initialize(InitializeParams(suppress_initialization_events=True))
        sim.AdvanceTo(t0 + horizon)
        events = sorted({round(t, 12) for t in times if t0 + 1e-12 < t < t0 + horizon - 1e-12})
        if len(events) >= 3:
            period = float(np.median(np.diff(events)))
            return period, float(events[0] % period), UNRESTRICTED
    return None


def _continuous_model(flat: FlatDiagram, group: set[str], root: Context) -> LeafModel:
    """Drake's `Linearize` of the continuous group: clones of its leaves, wired as in the
    loop, their inputs from outside stacked into one port and the outputs the rest of the
    loop reads stacked into another, at the leaves' operating state."""
    builder = DiagramBuilder()
    names = sorted(group)
    clones = {n: builder.AddSystem(flat.leaves[n].Clone()) for n in names}
    inputs: list[Port] = []
    for dst, src in sorted(flat.sources.items()):
        if dst[0] not in group:
            continue
        if src[0] in group:
            builder.Connect(clones[src[0]].get_output_port(src[1]), clones[dst[0]].get_input_port(dst[1]))
        else:
            inputs.append(dst)
    outputs = sorted({src for dst, src in flat.sources.items() if src[0] in group and dst[0] not in group})
    size_in = [flat.leaves[n].get_input_port(i).size() for n, i in inputs]
    size_out = [flat.leaves[n].get_output_port(i).size() for n, i in outputs]
    demux = builder.AddSystem(Demultiplexer(size_in))
    mux = builder.AddSystem(Multiplexer(size_out))
    for k, (n, i) in enumerate(inputs):
        builder.Connect(demux.get_output_port(k), clones[n].get_input_port(i))
    for k, (n, i) in enumerate(outputs):
        builder.Connect(clones[n].get_output_port(i), mux.get_input_port(k))
    builder.ExportInput(demux.get_input_port(), "u")
    builder.ExportOutput(mux.get_output_port(), "y")
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    context.SetTime(root.get_time())
    for n in names:
        clone_context = clones[n].GetMyMutableContextFromRoot(context)
        clone_context.SetStateAndParametersFrom(flat.leaves[n].GetMyContextFromRoot(root))
    u0 = [flat.leaves[n].get_input_port(i).Eval(flat.leaves[n].GetMyContextFromRoot(root)) for n, i in inputs]
    diagram.get_input_port().FixValue(context, np.concatenate(u0))
    # Near hover, not at an equilibrium (noise, drag): the Taylor terms are what is wanted.
    lin = Linearize(diagram, context, equilibrium_check_tolerance=math.inf)
    return LeafModel(
        "continuous",
        "continuous",
        list(zip(inputs, size_in)),
        list(zip(outputs, size_out)),
        lin.A(),
        lin.B(),
        lin.C(),
        lin.D(),
    )


BEFORE_TICK_S = 1e-7  # a discrete leaf is taken this long before its tick (s): nothing of it handled
MAX_BEAT_TICKS = 100  # the most ticks a leaf's model is averaged over


def _upstream_periods(flat: FlatDiagram, timings: dict, group: set[str]) -> dict[str, set[float]]:
    """For each leaf, the periods of the discrete leaves its inputs come from, through any
    chain of leaves outside the continuous group (which resamples everything)."""
    feeds: dict[str, set[str]] = {}
    for dst, src in flat.sources.items():
        if src[0] not in group:
            feeds.setdefault(dst[0], set()).add(src[0])
    out = {}
    for name in timings:
        seen, todo = set(), list(feeds.get(name, ()))
        while todo:
            leaf = todo.pop()
            if leaf not in seen:
                seen.add(leaf)
                todo.extend(feeds.get(leaf, ()))
        out[name] = {timings[leaf][0] for leaf in seen if timings.get(leaf)}
    return out


def beat_ticks(period: float, upstream: set[float]) -> int:
    """Ticks of a leaf of `period` in one beat with the rates upstream of it: the least
    common multiple of the periods (as fractions of a second), over `period`; at most
    `MAX_BEAT_TICKS`.

    Parameters
    ----------
    period : float
        The leaf's period, s.
    upstream : set of float
        The periods of the discrete leaves upstream, s.

    Returns
    -------
    int
        lcm(period, *upstream) / period, between 1 and `MAX_BEAT_TICKS`.
    """

    def fraction(T: float) -> Fraction:
        return Fraction(T).limit_denominator(1_000_000)

    beat = fraction(period)
    for T in upstream:
        f = fraction(T)
        # lcm(a/b, c/d) = lcm(a, c) / gcd(b, d)
        beat = Fraction(math.lcm(beat.numerator, f.numerator), math.gcd(beat.denominator, f.denominator))
    return max(1, min(MAX_BEAT_TICKS, round(beat / fraction(period))))


def _same_map(a: LeafModel, b: LeafModel) -> bool:
    """Whether two ticks' models are one map (to `SAME_MAP`, relative)."""
    scale = 1.0 + max(np.abs(getattr(a, k)).max(initial=0.0) for k in "ABCD")
    return all(np.abs(getattr(a, k) - getattr(b, k)).max(initial=0.0) <= SAME_MAP * scale for k in "ABCD")


def linearize_loop(op: OperatingPoint) -> list[LeafModel]:
    """Every leaf's linear model (and the continuous group's), from the operating point.

    Each discrete leaf is taken just before each of its ticks over one beat with the rates
    upstream of it (`beat_ticks`), from the first after the operating point's time, and
    its models kept as one periodic model (`periodic_model`): a leaf that reads slower or
    unrelated rates (an alpha-beta filter updated when a camera frame is new, an EKF that
    queues a vision sample when it arrives and fuses it ticks later) acts differently from
    tick to tick, and `loop_model` takes its response over the whole beat. Of each leaf
    only the columns of its inputs and of the states they reach at some tick are taken
    (`leaf_linear.take_reached`). A Drake C++ block (a hold, a delay line, a linear
    system: the same map at every tick) whose first two ticks give one map is kept
    once; Python leaves are taken at every tick (an EKF's maps differ only at the ticks
    it fuses). The root simulator is advanced over the beats: `op` is used up.

    Parameters
    ----------
    op : OperatingPoint
        From `operating_point`.

    Returns
    -------
    list of LeafModel
        The continuous group's first (if any), then one per leaf whose outputs something reads
        (sources, whose outputs do not move with the loop, are left out).
    """
    flat, sim = op.flat, op.simulator
    root = sim.get_context()
    group = _continuous_group(flat, root)
    models = [_continuous_model(flat, group, root)] if group else []
    read = {src[0] for src in flat.sources.values()}
    fed = {dst[0] for dst in flat.sources}
    names = sorted((read & fed) - group)
    timings = {n: _timing(flat.leaves[n], flat.leaves[n].GetMyContextFromRoot(root)) for n in names}
    upstream = _upstream_periods(flat, timings, group)
    pending = []
    t_now = root.get_time()
    for name in names:
        if timings[name] is None:
            models.append(
                leaf_model(name, flat.leaves[name], flat.leaves[name].GetMyContextFromRoot(root), None)[0]
            )
            continue
        period, offset, order = timings[name]
        n = np.ceil((t_now + 2 * BEFORE_TICK_S - offset) / period)
        for k in range(beat_ticks(period, upstream[name])):
            # Ticks of different leaves at one instant must compare equal: to 1 ns.
            pending.append((round(offset + (n + k) * period, 9), order, name))
    jacobians: dict[str, list[Jacobian]] = {}
    ticks: dict[str, int] = {}
    once: dict[str, LeafModel] = {}  # C++ blocks whose first two ticks gave one map
    for tick in sorted({p[0] for p in pending}):
        sim.AdvanceTo(max(root.get_time(), tick - BEFORE_TICK_S))
        work = root.Clone()  # this tick's unrestricted updates applied as they are taken
        for _, order, name in sorted(p for p in pending if p[0] == tick):
            ticks[name] = ticks.get(name, 0) + 1
            if name in once:
                continue
            system = flat.leaves[name]
            sub = system.GetMyMutableContextFromRoot(work)
            probe = LeafProbe(system, sub)
            probe.period = timings[name][0]
            jacobians.setdefault(name, []).append(Jacobian(probe, True))
            if order == UNRESTRICTED:
                # Drake handles a tick's unrestricted updates before its discrete ones:
                # the discrete updates of the same tick read what this one wrote.
                probe.evaluate(probe.x0, probe.u0, True)
                sub.SetStateAndParametersFrom(probe.context)
            if len(jacobians[name]) == 2 and type(system).__module__.startswith("pydrake"):
                first_two = leaf_models(name, jacobians[name], timings[name])
                if _same_map(*first_two):
                    once[name] = first_two[0]  # kept once: a delay line's map is large
                    del jacobians[name]
    first = {name: min(p[0] for p in pending if p[2] == name) for name in ticks}
    for name in names:
        if name in ticks:
            taken = [once[name]] * ticks[name] if name in once else None
            taken = taken or leaf_models(name, jacobians.pop(name), timings[name])
            models.append(replace(periodic_model(taken), start=first[name]))
    return models
