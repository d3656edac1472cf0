"""The linear model of one leaf system from its own code: central differences through a
Context of its own (`leaf_model`; `leaf_models` at the ticks of a beat, only the columns
of the inputs and of the states they reach), and the mean of a leaf's models over the
ticks of a beat between rates as one periodic model (`periodic_model`).

A discrete leaf is taken just before a tick, its inputs fixed to their values there:
x⁺ = A x + B u from its periodic update, y = C x⁺ + D u from its vector outputs after
the update (what it holds until its next tick: a filter whose output takes a new
sample in when it is newer than its memory gives, before its update, the derivative of
a different map); a feedthrough leaf gives D alone. The entries a leaf names in
``scheduled_discrete_state()`` (a filter's covariance: its gain's schedule, not a
signal) are held at their operating values; an entry that jumps within the step (a
time stamp selecting another buffered sample) is no derivative and is left 0
(`_central_difference`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from pydrake.systems.analysis import InitializeParams, Simulator
from pydrake.systems.framework import Context, PortDataType, System

# Central-difference step: h = STEP · max(1, |v|), relative where values are large
# (pixels: 0.003 px). The PnP is linear only below ~0.1 px per pixel entry: at 1e-3 (0.3
# px, one pixel moved alone) its refinement's answer bent (p_BT z 6.5 % over the rigid
# move's, yaw 0.3 rad/m), and z's loop came out 0.5 dB over the measured one. At 0.003 px
# the pose moves ~1e-5 m, still past the refinement's 1e-6 m stop; truncation O(h²) ~1e-10.
STEP = 1e-5
# An entry whose forward and backward quotients differ by more than KINK of their sum
# (and KINK_FLOOR, in its own units per unit: far above the rounding of f/h) is a jump.
KINK, KINK_FLOOR = 0.25, 1e-6
Port = tuple[str, int]  # (leaf path name, port index)

# The order in which Drake handles the updates of one tick: unrestricted, then discrete.
UNRESTRICTED, DISCRETE = 0, 1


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
    # A periodic leaf (`periodic_model`): (A_k, B_k) at each tick of its beat, in order;
    # A and B are then their mean (the structure), empty for a time-invariant leaf.
    ticks: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    start: float = 0.0  # s, the time of the first tick of its beat (discrete)
    beat: int = 1  # ticks of its beat: the period of what it reads (`linearize.beat_ticks`)


def _vector_ports(system: System, kind: str) -> list[int]:
    n = system.num_input_ports() if kind == "input" else system.num_output_ports()
    get = system.get_input_port if kind == "input" else system.get_output_port
    return [i for i in range(n) if get(i).get_data_type() == PortDataType.kVectorValued and get(i).size() > 0]


class LeafProbe:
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
        # Entries the leaf declares its gain's schedule (a filter's covariance): held.
        self.held = np.zeros(len(self.x0), dtype=bool)
        starts = np.cumsum([0, *self.groups])
        for g, where in getattr(system, "scheduled_discrete_state", lambda: [])():
            self.held[starts[g] : starts[g + 1]][where] = True
        self.fast = (
            system.GetUniquePeriodicDiscreteUpdateAttribute() is not None
            and self.base.num_abstract_states() == 0
        )
        self.period = 0.0
        self.after: Context | None = None  # the context after the tick at the operating point
        self.after_x0 = self.x0  # its discrete state there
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

    def _outputs(self) -> np.ndarray:
        y = [
            np.array(self.system.get_output_port(i).Eval(self.context), dtype=float) for i, _ in self.outputs
        ]
        return np.concatenate(y) if y else np.zeros(0)

    def _tick(self) -> np.ndarray:
        """Run the leaf's update on the probe's context; its discrete state after."""
        if self.fast:
            values = self.system.EvalUniquePeriodicDiscreteUpdate(self.context)
            x = [values.get_vector(g).value() for g in range(len(self.groups))]
            self._set_x(np.concatenate(x))
            return np.concatenate(x)
        t = self.context.get_time()
        self.simulator.Initialize(InitializeParams(suppress_initialization_events=True))
        self.simulator.AdvanceTo(t + 0.5 * self.period)
        d = self.context.get_discrete_state()
        return np.concatenate([d.get_vector(g).value() for g in range(len(self.groups))])

    def evaluate(self, x: np.ndarray, u: np.ndarray, update: bool) -> tuple[np.ndarray, np.ndarray]:
        """(outputs y, state after the tick x⁺) at state `x` and inputs `u`; y before the
        update (`output_after` gives the outputs the leaf holds after it)."""
        self.reset(u)
        self._set_x(x)
        y = self._outputs()
        if not update or not self.groups:
            return y, x
        return y, self._tick()

    def output_after(self, x_after: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The outputs the leaf holds after its tick, its state set to `x_after` there
        (the rest of its state, abstract included, as the update at the operating point
        left it) and its inputs at `u`."""
        if self.after is None:
            self.reset()
            self._set_x(self.x0)
            self._tick()
            self.after = self.system.CreateDefaultContext()
            self.after.SetTimeStateAndParametersFrom(self.context)
        self.context.SetTimeStateAndParametersFrom(self.after)
        k = 0
        for i, n in self.inputs:
            self.system.get_input_port(i).FixValue(self.context, u[k : k + n])
            k += n
        self._set_x(x_after)
        return self._outputs()


def _central_difference(probe: LeafProbe, j: int, h: float, update: bool, f0: np.ndarray) -> np.ndarray:
    """∂[x⁺, y]/∂v_j ≈ (f(v + h e_j) - f(v - h e_j)) / 2h, v = [x, u], where the leaf is
    smooth at the scale of h; zeros elsewhere.

    Zeros where the leaf's code refuses the perturbed value (a count or an index off its
    integer, which is bookkeeping, not a signal of the loop), and in each entry whose
    forward and backward quotients (f(v ± h e_j) - f(v)) / ±h disagree by more than
    `KINK`: a jump in the leaf's code within ±h (a time stamp that selects another
    buffered sample, a gate's threshold), whose quotient grows as 1/h and is no
    derivative. Of a smooth entry they differ by h f'' (~1e-5 of f' here)."""
    nx = len(probe.x0)
    f = []
    for sign in (1.0, -1.0):
        x, u = probe.x0.copy(), probe.u0.copy()
        if j < nx:
            x[j] += sign * h
        else:
            u[j - nx] += sign * h
        try:
            f.append(_point(probe, x, u, update, j, sign * h))
        except Exception:  # noqa: BLE001 - any refusal means the same: not differentiable
            return np.zeros(len(f0))
    forward, backward = (f[0] - f0) / h, (f0 - f[1]) / h
    central = 0.5 * (forward + backward)
    kink = np.abs(forward - backward) > KINK * (np.abs(forward) + np.abs(backward)) + KINK_FLOOR
    return np.where(kink, 0.0, central)


def _point(probe: LeafProbe, x: np.ndarray, u: np.ndarray, update: bool, j: int, dv: float) -> np.ndarray:
    """[x⁺, y] with v_j moved by dv: x⁺ of the tick from (x, u); y the outputs held after
    the operating point's tick, its state entry j moved by dv there (j < len(x)) or the
    inputs at u. A leaf with no update, or no vector state, gives y at (x, u)."""
    y, xp = probe.evaluate(x, u, update)
    if update and probe.groups:
        after = probe.after_x0.copy()
        if j < len(x):
            after[j] += dv
        y = probe.output_after(after, u)
    return np.concatenate([xp, y])


class Jacobian:
    """∂[x⁺, y]/∂[x, u] of the leaf in `probe` at its copied state by central differences
    (`_central_difference`), column by column as they are asked for (`take`; a column
    not taken is 0): x⁺ = A x + B u at the tick, y = C x⁺ + D u after it."""

    def __init__(self, probe: LeafProbe, update: bool):
        self.probe, self.update = probe, update
        self.nx = len(probe.x0)
        if update and probe.groups:
            probe.after_x0 = probe.evaluate(probe.x0, probe.u0, True)[1]
        self.f0 = _point(probe, probe.x0, probe.u0, update, -1, 0.0)  # [x⁺, y] at the point itself
        self.J = np.zeros((len(self.f0), self.nx + len(probe.u0)))
        self.taken = np.zeros(self.J.shape[1], dtype=bool)

    def take(self, columns: np.ndarray) -> None:
        """Differentiate along the entries `columns` of [x, u] not taken yet."""
        probe, nx = self.probe, self.nx
        for j in columns:
            if self.taken[j]:
                continue
            self.taken[j] = True
            if j < nx and probe.held[j]:
                continue  # held: no deviation
            v = probe.x0[j] if j < nx else probe.u0[j - nx]
            column = _central_difference(probe, j, STEP * max(1.0, abs(v)), self.update, self.f0)
            column[~np.isfinite(column)] = 0.0
            column[:nx][probe.held] = 0.0  # held: x⁺ = x at the operating value, no deviation
            self.J[:, j] = column

    def matrices(self) -> tuple[np.ndarray, ...]:
        """A, B, C, D (views of the columns taken)."""
        J, nx = self.J, self.nx
        return J[:nx, :nx], J[:nx, nx:], J[nx:, :nx], J[nx:, nx:]


def take_reached(jacobians: list[Jacobian]) -> np.ndarray:
    """Take, in every one of a leaf's tick Jacobians, the columns of its inputs and of every
    state they reach at some tick (breadth first over the union of the ticks' maps); the
    columns of the other states stay 0.

    No excitation of the loop moves a state that no input of its leaf reaches at any
    tick, so its column never enters the loop's response (`loop_model` keeps only the
    states the inputs reach): an EKF's unused queue rows, time stamps and counters, half
    its state or more, are not differentiated.

    Parameters
    ----------
    jacobians : list of Jacobian
        One leaf's, one per tick (the same ports and sizes).

    Returns
    -------
    (nx,) ndarray of bool
        The states reached.
    """
    nx, width = jacobians[0].nx, jacobians[0].J.shape[1]
    reached = np.zeros(nx, dtype=bool)
    new = np.arange(nx, width)  # the inputs first
    while len(new):
        hit = np.zeros(nx, dtype=bool)
        for jac in jacobians:
            jac.take(new)
            hit |= (jac.J[:nx, new] != 0).any(axis=1)
        new = np.flatnonzero(hit & ~reached)
        reached |= hit
    return reached


def _model(name: str, jac: Jacobian, timing: tuple | None) -> LeafModel:
    probe = jac.probe
    return LeafModel(
        name,
        "discrete" if timing is not None else "feedthrough",
        [((name, i), n) for i, n in probe.inputs],
        [((name, i), n) for i, n in probe.outputs],
        *jac.matrices(),
        *(timing or (0.0, 0.0, DISCRETE)),
    )


def leaf_model(name: str, system: System, sub: Context, timing: tuple | None) -> tuple[LeafModel, LeafProbe]:
    """The leaf's linear model from its own code, its state taken from `sub`: every
    column (`leaf_models` takes only those the loop can use).

    Parameters
    ----------
    name : str
        The leaf's path name (its ports are named (name, index) in the model).
    system : System
        The leaf.
    sub : Context
        Its context in the loop's, just before its tick (state and inputs read there).
    timing : (float, float, int) or None
        (period s, offset s, order) of its periodic update; None for a feedthrough leaf.

    Returns
    -------
    model : LeafModel
        A, B, C, D by central differences.
    probe : LeafProbe
        The probe that took them (its context can run the tick itself).
    """
    probe = LeafProbe(system, sub)
    if timing is not None:
        probe.period = timing[0]
    jac = Jacobian(probe, timing is not None)
    jac.take(np.arange(jac.J.shape[1]))
    return _model(name, jac, timing), probe


def leaf_models(name: str, jacobians: list[Jacobian], timing: tuple | None) -> list[LeafModel]:
    """One leaf's models at the ticks of its Jacobians, each with the columns of its inputs
    and of the states they reach at some tick (`take_reached`; the others 0).

    Parameters
    ----------
    name : str
        The leaf's path name.
    jacobians : list of Jacobian
        Its Jacobians at its ticks, in order (their probes from `LeafProbe`).
    timing : (float, float, int) or None
        As for `leaf_model`.

    Returns
    -------
    list of LeafModel
        One per tick, in order.
    """
    take_reached(jacobians)
    return [_model(name, jac, timing) for jac in jacobians]


# Two ticks' maps are the same map when they differ by less than this (relative).
SAME_MAP = 1e-9


def periodic_model(models: list[LeafModel]) -> LeafModel:
    """One leaf's models at the ticks of a beat as one model: periodic when they differ.

    A leaf that reads slower or unrelated rates acts differently from tick to tick (an
    alpha-beta filter's gains with the time between frames, an EKF that pushes a vision
    sample when it is new and fuses it ticks later from its queue): the maps of one beat
    are a linear periodically time-varying system, kept as they are, in order, in
    ``ticks`` (`loop_model` takes its response at ω over the whole period). A (and B)
    then hold the mean, used for the structure only (which entry reaches which); C and D,
    which the stock blocks keep constant, are the mean.

    Parameters
    ----------
    models : list of LeafModel
        Of one leaf (the same ports and sizes), one per tick of its beat, in order.

    Returns
    -------
    LeafModel
        The first's ports and timing; ``ticks`` [(A_k, B_k)] when the maps differ.
    """
    if all(m is models[0] for m in models):  # one map, kept once (`linearize_loop`)
        return replace(models[0], beat=len(models))

    def mean(attr: str) -> np.ndarray:
        total = np.zeros_like(getattr(models[0], attr))  # a running sum: no stack of N copies
        for m in models:
            total += getattr(m, attr)
        return total / len(models)

    out = replace(models[0], A=mean("A"), B=mean("B"), C=mean("C"), D=mean("D"), beat=len(models))
    scale = 1.0 + max(np.abs(m.A).max(initial=0.0) + np.abs(m.B).max(initial=0.0) for m in models)
    varies = any(
        np.abs(m.A - models[0].A).max(initial=0.0) + np.abs(m.B - models[0].B).max(initial=0.0)
        > SAME_MAP * scale
        for m in models[1:]
    )
    if varies:
        out.ticks = [(m.A, m.B) for m in models]
    return out
