"""Linear models of the built loop's blocks, each taken from its own system at an
operating point (the frequency response that joins them is `loop_model`).

The operating point is the scenario's own diagram (feature-level camera), started at
rest at the setpoint and run a short time so every filter and buffer holds real values.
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
from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import InitializeParams, Simulator
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, PortDataType, System
from pydrake.systems.primitives import Demultiplexer, Linearize, Multiplexer

from hsvs_drake.config import Scenario
from hsvs_drake.io.dot import _sinks, _source

# Central-difference step: h = STEP · max(1, |v|), relative where values are large
# (pixels). Large enough that the PnP's refinement, which stops once a step moves the pose
# less than 1e-6 m, moves ~100 times more (0.3 px ≈ 3e-4 m at 0.6 m); the truncation
# error, O(h²) relative, stays ~1e-6.
STEP = 1e-3
SETTLE_S = 0.3  # operating point: run this long from rest at the setpoint, s

Port = tuple[str, int]  # (leaf path name, port index)


@dataclass
class LeafModel:
    """The linear model of one leaf (or of the continuous group, `kind` "continuous").

    x⁺ = A x + B u at each tick (discrete) or ẋ = A x + B u (continuous); y = C x + D u.
    u stacks the vector inputs `inputs` (in order), y the vector outputs `outputs`.
    """

    name: str
    kind: str  # "discrete", "feedthrough" or "continuous"
    inputs: list[tuple[Port, int]]  # (input port, size)
    outputs: list[tuple[Port, int]]  # (output port, size)
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    period: float = 0.0  # s (discrete)
    offset: float = 0.0  # s, ticks at offset + k period
    order: int = 1  # of its update within a tick: 0 unrestricted, 1 discrete (Drake's order)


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
    from hsvs_drake.loop.diagram import build_diagram
    from hsvs_drake.sim.simulate import simulate

    s = copy.deepcopy(scenario)
    s.camera.mode = "features"
    s.simulation.initial_offset_m = [0.0, 0.0, 0.0]
    s.simulation.initial_yaw_offset_deg = 0.0
    s.simulation.duration_s = settle_s
    built = build_diagram(s, blocks=blocks)
    run = simulate(s, built)
    if run.failure:
        raise RuntimeError(f"{scenario.name}: the operating point did not settle: {run.failure}")
    return OperatingPoint(built, run.simulator, flatten(built.diagram))


# --- which leaf is what -----------------------------------------------------------------


def _vector_ports(system: System, kind: str) -> list[int]:
    n = system.num_input_ports() if kind == "input" else system.num_output_ports()
    get = system.get_input_port if kind == "input" else system.get_output_port
    return [i for i in range(n) if get(i).get_data_type() == PortDataType.kVectorValued and get(i).size() > 0]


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


# The order in which Drake handles the updates of one tick: unrestricted, then discrete.
UNRESTRICTED, DISCRETE = 0, 1


def _timing(system: System, sub: Context) -> tuple[float, float, int] | None:
    """(period, offset, order) of the leaf's periodic update (s, s, `UNRESTRICTED` or
    `DISCRETE`), or None if it has none.

    A unique periodic discrete update is asked of Drake; otherwise (unrestricted
    updates) the leaf is run alone, its inputs fixed, and its event times are read."""
    attribute = system.GetUniquePeriodicDiscreteUpdateAttribute()
    if attribute is not None:
        return attribute.period_sec(), attribute.offset_sec(), DISCRETE
    probe = _Probe(system, sub)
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


class _Probe:
    """A leaf in a Context of its own: its state and parameters copied from `sub`, its
    connected inputs fixed to their values there; `evaluate(x, u)` gives its outputs
    and its state after one tick of its periodic update."""

    def __init__(self, system: System, sub: Context):
        self.system = system
        self.simulator = Simulator(system, system.CreateDefaultContext())
        self.context = self.simulator.get_mutable_context()
        self.base = system.CreateDefaultContext()
        self.base.SetTimeStateAndParametersFrom(sub)
        self.inputs, values = [], []
        for i in range(system.num_input_ports()):
            port = system.get_input_port(i)
            if not port.HasValue(sub):
                continue
            if port.get_data_type() == PortDataType.kVectorValued:
                self.inputs.append((i, port.size()))
                values.append(np.array(port.Eval(sub), dtype=float))
            else:
                port.FixValue(self.context, port.EvalAbstract(sub).Clone())
        self.u0 = np.concatenate(values) if values else np.zeros(0)
        self.outputs = [(i, system.get_output_port(i).size()) for i in _vector_ports(system, "output")]
        self.groups = [
            self.base.get_discrete_state(g).size() for g in range(self.base.num_discrete_state_groups())
        ]
        self.x0 = np.concatenate(
            [self.base.get_discrete_state(g).value() for g in range(len(self.groups))] or [np.zeros(0)]
        )
        self.fast = (
            system.GetUniquePeriodicDiscreteUpdateAttribute() is not None
            and self.base.num_abstract_states() == 0
        )
        self.period = 0.0
        self.reset()

    def reset(self, u: np.ndarray | None = None) -> None:
        """Back to the copied state, the inputs at `u` (default: their values)."""
        self.context.SetTimeStateAndParametersFrom(self.base)
        u = self.u0 if u is None else u
        k = 0
        for i, n in self.inputs:
            self.system.get_input_port(i).FixValue(self.context, u[k : k + n])
            k += n

    def _set_x(self, x: np.ndarray) -> None:
        k = 0
        for g, n in enumerate(self.groups):
            self.context.SetDiscreteState(g, x[k : k + n])
            k += n

    def evaluate(self, x: np.ndarray, u: np.ndarray, update: bool) -> tuple[np.ndarray, np.ndarray]:
        """(outputs y, state after the tick x⁺) at state `x` and inputs `u`."""
        self.reset(u)
        self._set_x(x)
        y = [
            np.array(self.system.get_output_port(i).Eval(self.context), dtype=float) for i, _ in self.outputs
        ]
        y = np.concatenate(y) if y else np.zeros(0)
        if not update or not self.groups:
            return y, x
        if self.fast:
            values = self.system.EvalUniquePeriodicDiscreteUpdate(self.context)
            return y, np.concatenate([values.get_vector(g).value() for g in range(len(self.groups))])
        t = self.context.get_time()
        self.simulator.Initialize(InitializeParams(suppress_initialization_events=True))
        self.simulator.AdvanceTo(t + 0.5 * self.period)
        d = self.context.get_discrete_state()
        return y, np.concatenate([d.get_vector(g).value() for g in range(len(self.groups))])


def _central_difference(probe: _Probe, j: int, h: float, update: bool, size: int) -> np.ndarray:
    """∂[x⁺, y]/∂v_j ≈ (f(v + h e_j) - f(v - h e_j)) / 2h, v = [x, u]; zeros where the
    leaf's code refuses the perturbed value (a count or an index off its integer, which
    is bookkeeping, not a signal of the loop)."""
    nx = len(probe.x0)
    f = []
    for sign in (1.0, -1.0):
        x, u = probe.x0.copy(), probe.u0.copy()
        if j < nx:
            x[j] += sign * h
        else:
            u[j - nx] += sign * h
        try:
            y, xp = probe.evaluate(x, u, update)
        except Exception:  # noqa: BLE001 - any refusal means the same: not differentiable
            return np.zeros(size)
        f.append(np.concatenate([xp, y]))
    return (f[0] - f[1]) / (2.0 * h)


def _differences(probe: _Probe, update: bool) -> tuple[np.ndarray, ...]:
    """A, B, C, D of the leaf in `probe` by central differences at its copied state."""
    x0, u0 = probe.x0, probe.u0
    nx = len(x0)
    J0 = np.concatenate(probe.evaluate(x0, u0, update)[::-1])  # [x⁺, y] at the point itself
    columns = []
    for j in range(nx + len(u0)):
        v = x0[j] if j < nx else u0[j - nx]
        h = STEP * max(1.0, abs(v))
        columns.append(_central_difference(probe, j, h, update, len(J0)))
    J = np.column_stack(columns) if columns else np.zeros((len(J0), 0))
    J[~np.isfinite(J)] = 0.0
    return J[:nx, :nx], J[:nx, nx:], J[nx:, :nx], J[nx:, nx:]


def _leaf_model(name: str, system: System, sub: Context, timing: tuple | None) -> tuple[LeafModel, _Probe]:
    """The leaf's linear model from its own code, its state taken from `sub` (and the
    probe that took it)."""
    probe = _Probe(system, sub)
    if timing is not None:
        probe.period = timing[0]
    A, B, C, D = _differences(probe, timing is not None)
    model = LeafModel(
        name,
        "discrete" if timing is not None else "feedthrough",
        [((name, i), n) for i, n in probe.inputs],
        [((name, i), n) for i, n in probe.outputs],
        A,
        B,
        C,
        D,
        *(timing or (0.0, 0.0, DISCRETE)),
    )
    return model, probe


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


def linearize_loop(op: OperatingPoint) -> list[LeafModel]:
    """Every leaf's linear model (and the continuous group's), from the operating point.

    Each discrete leaf is taken just before its first tick after the operating point's
    time (the root simulator is advanced there: `op` is used up).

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
    pending = []
    t_now = root.get_time()
    for name in sorted((read & fed) - group):
        system = flat.leaves[name]
        timing = _timing(system, system.GetMyContextFromRoot(root))
        if timing is None:
            models.append(_leaf_model(name, system, system.GetMyContextFromRoot(root), None)[0])
            continue
        period, offset, order = timing
        n = np.ceil((t_now + 2 * BEFORE_TICK_S - offset) / period)
        pending.append((offset + n * period, order, name, timing))
    ticks = sorted({p[0] for p in pending})
    for tick in ticks:
        sim.AdvanceTo(max(root.get_time(), tick - BEFORE_TICK_S))
        work = root.Clone()  # this tick's unrestricted updates applied as they are taken
        for _, order, name, timing in sorted(p for p in pending if p[0] == tick):
            system = flat.leaves[name]
            sub = system.GetMyMutableContextFromRoot(work)
            model, probe = _leaf_model(name, system, sub, timing)
            models.append(model)
            if order == UNRESTRICTED:
                # Drake handles a tick's unrestricted updates before its discrete ones:
                # the discrete updates of the same tick read what this one wrote.
                probe.evaluate(probe.x0, probe.u0, True)
                sub.SetStateAndParametersFrom(probe.context)
    return models
