"""A long delay line in the loop model (`studies.loop_model`, `studies.linearize`): its
model is the closed-form delay e^{-jωτ}, exactly, whether Drake's `DiscreteTimeDelay` or
a user's own Python shift register (recognised by its linearization, not its class),
and it stays small (its Markov parameters, one lag per lane, no n×n matrix per
frequency); a leaf's states that no input reaches are not differentiated."""

import math

import control
import numpy as np
import pytest
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import (
    DiscreteTimeDelay,
    LinearSystem,
    LogVectorOutput,
    MatrixGain,
    ZeroOrderHold,
)
from test_studies import _chain_response

from hsvs_drake.config import load_scenario
from hsvs_drake.studies.leaf_linear import Jacobian, LeafProbe, leaf_model, leaf_models
from hsvs_drake.studies.linearize import OperatingPoint, flatten, linearize_loop
from hsvs_drake.studies.loop_model import LoopModel
from hsvs_drake.studies.margins import loop_margins

from conftest import DIAGRAMS

STEP_S = 0.001  # the delay lines' tick (the link's, `loop.link`)
OMEGA = np.array([0.5, 2.0, 13.0, 90.0, 400.0])  # rad/s


class ShiftRegister(LeafSystem):
    """A user's own delay line: `steps` slots of `width`, x⁺ = [x[width:], u], y = x[:width]
    (after its tick: u delayed `steps - 1` ticks), nothing Drake knows as a delay."""

    def __init__(self, steps: int, width: int = 1, period: float = STEP_S):
        super().__init__()
        self.width = width
        self.DeclareVectorInputPort("u", width)
        state = self.DeclareDiscreteState(steps * width)
        self.DeclareVectorOutputPort("y", width, self._output, {self.discrete_state_ticket(state)})
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    def _update(self, context, xd):
        x = context.get_discrete_state_vector().CopyToVector()
        u = self.get_input_port(0).Eval(context)
        xd.get_mutable_vector().SetFromVector(np.concatenate([x[self.width :], u]))

    def _output(self, context, out: BasicVector):
        out.SetFromVector(context.get_discrete_state_vector().CopyToVector()[: self.width])


def _chain_model(delay) -> tuple[LoopModel, str, str]:
    """The loop model of a 250 Hz hold followed by `delay`, driven by a sine (its
    operating point after 0.5 s); the hold's and the delay's path names."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.primitives import Sine

    builder = DiagramBuilder()
    width = delay.get_input_port(0).size()
    sine = builder.AddNamedSystem("sine", Sine(np.ones(width), np.ones(width), np.zeros(width)))
    hold = builder.AddNamedSystem("hold", ZeroOrderHold(1 / 250, width))
    line = builder.AddNamedSystem("line", delay)
    builder.Connect(sine.get_output_port(0), hold.get_input_port())
    builder.Connect(hold.get_output_port(), line.get_input_port(0))
    LogVectorOutput(line.get_output_port(0), builder, 0.01)  # a reader: a leaf no one reads is left out
    sim = Simulator(builder.Build())
    sim.AdvanceTo(0.5)
    flat = flatten(sim.get_system())
    model = LoopModel(linearize_loop(OperatingPoint(None, sim, flat)), flat.sources)
    return model, hold.GetSystemPathname(), line.GetSystemPathname()


def _response(model: LoopModel, first: str, last: str, entry: int = 0) -> np.ndarray:
    return model.response(OMEGA, [((first, 0), entry)], model.entry((last, 0), entry))


def _fir_parts(model: LoopModel, name: str) -> list[tuple]:
    block = next(b for b in model.blocks if b.model.name == name)
    return [part for key, (_, part) in model._parts.items() if key[0] == id(block)]


@pytest.mark.parametrize("make", [lambda n: DiscreteTimeDelay(STEP_S, n, 2), lambda n: ShiftRegister(n, 2)])
def test_a_long_delay_line_is_the_closed_form_delay_and_stays_small(make):
    """300 ticks against 10: the model's ratio is e^{-jω 0.29 s} to 1e-9 (the dense
    triangular solve it replaced gave the same to 1e-12, at 3000² per frequency), held as
    one lag per lane."""
    long, hold, line = _chain_model(make(300))
    short = _chain_model(make(10))[0]
    for entry in (0, 1):
        ratio = _response(long, hold, line, entry) / _response(short, hold, line, entry)
        np.testing.assert_allclose(ratio, np.exp(-1j * OMEGA * 290 * STEP_S), rtol=1e-9, atol=0)
    # Cheap by structure: the leaf is one time-invariant map (not one per tick of its
    # beat), and its response is its Markov parameters: one lag, the identity per lane.
    leaf = next(b.model for b in long.blocks if b.model.name == line)
    assert not leaf.ticks and leaf.beat == 4
    parts = _fir_parts(long, line)
    assert len(parts) == 2  # one per lane driven
    for kind, lags, H in parts:
        assert kind == "fir" and len(lags) == 1
        assert H.shape == (1, 1, 1)  # the lane alone: the other is not on its path
        assert H[0, 0, 0] == pytest.approx(1.0, abs=1e-9)


def test_a_users_shift_register_is_the_delay_it_simulates():
    """The Python delay line, its model from its own code, against its Drake simulation
    (a 250 Hz staircase read at 1 kHz: exact but for the fit's 1e-4)."""
    for hz in (0.7, 7.3):
        simulated, modelled = _chain_response(
            [ZeroOrderHold(1 / 250, 1), ShiftRegister(120)], 2 * math.pi * hz
        )
        ratio = modelled / simulated
        assert abs(20 * math.log10(abs(ratio))) < 0.002, hz
        assert abs(math.degrees(np.angle(ratio))) < 0.01, hz


def _loop_delay_margin(delay, gain: float = 1.0) -> float:
    """Delay margin of k/(s(s+2)) sampled at 1 kHz and fed back through `delay`, the loop
    broken at the delay line's input (L = -what returns / what leaves)."""
    from pydrake.systems.analysis import Simulator

    builder = DiagramBuilder()
    plant = builder.AddNamedSystem(
        "plant", LinearSystem(np.array([[0.0, 1.0], [0.0, -2.0]]), [[0.0], [gain]], [[1.0, 0.0]], [[0.0]])
    )
    sample = builder.AddNamedSystem("sample", ZeroOrderHold(STEP_S, 1))
    line = builder.AddNamedSystem("line", delay)
    minus = builder.AddNamedSystem("minus", MatrixGain(-np.eye(1)))
    builder.Connect(plant.get_output_port(), sample.get_input_port())
    builder.Connect(sample.get_output_port(), line.get_input_port(0))
    builder.Connect(line.get_output_port(0), minus.get_input_port())
    builder.Connect(minus.get_output_port(), plant.get_input_port())
    sim = Simulator(builder.Build())
    sim.AdvanceTo(0.1)
    flat = flatten(sim.get_system())
    model = LoopModel(linearize_loop(OperatingPoint(None, sim, flat)), flat.sources)
    omega = np.logspace(-1, 2, 3000)
    L = -model.response(
        omega, [((line.GetSystemPathname(), 0), 0)], model.entry((sample.GetSystemPathname(), 0), 0)
    )
    return loop_margins(control.frd(L, omega)).delay_margin_s


def test_the_delay_margin_falls_by_exactly_the_added_delay():
    """0.3 s more of delay line (Drake's or a user's), 0.3 s less of delay margin: |L| is
    the same, its phase falls by ω·τ."""
    base = _loop_delay_margin(DiscreteTimeDelay(STEP_S, 1, 1))
    assert base > 0.4  # room for 0.3 s more
    longer = _loop_delay_margin(DiscreteTimeDelay(STEP_S, 301, 1))
    assert base - longer == pytest.approx(0.300, abs=1e-6)
    # A user's register of n slots is Drake's delay of n - 1 steps (`ShiftRegister`).
    assert _loop_delay_margin(ShiftRegister(302)) == pytest.approx(longer, abs=1e-9)


class Relay(LeafSystem):
    """x = [a, b, c, phase]: at phase 0, a⁺ = u (b held); at phase 1, b⁺ = 0.5 b + a (a
    held); always c⁺ = 0.9 c. b is reached from u only through the phase-1 map; c never."""

    def __init__(self):
        super().__init__()
        self.DeclareVectorInputPort("u", 1)
        state = self.DeclareDiscreteState(4)
        self.DeclareVectorOutputPort("y", 1, self._output, {self.discrete_state_ticket(state)})
        self.DeclarePeriodicDiscreteUpdateEvent(1 / 250, 0.0, self._update)

    def _update(self, context, xd):
        a, b, c, phase = context.get_discrete_state_vector().CopyToVector()
        if phase % 1.0:
            raise ValueError("phase is a count")
        u = self.get_input_port(0).Eval(context)[0]
        x = [u, b, 0.9 * c, 1.0] if phase == 0 else [a, 0.5 * b + a, 0.9 * c, 0.0]
        xd.get_mutable_vector().SetFromVector(x)

    def _output(self, context, out):
        _, b, c, _ = context.get_discrete_state_vector().CopyToVector()
        out.SetFromVector([b + c])


def _relay_jacobian(relay: Relay, phase: float) -> Jacobian:
    context = relay.CreateDefaultContext()
    context.SetDiscreteState([0.3, -0.2, 0.7, phase])
    relay.get_input_port(0).FixValue(context, [1.5])
    probe = LeafProbe(relay, context)
    probe.period = 1 / 250
    return Jacobian(probe, True)


def test_only_the_states_an_input_reaches_at_some_tick_are_differentiated():
    relay = Relay()
    timing = (1 / 250, 0.0, 1)
    at_0, at_1 = leaf_models("relay", [_relay_jacobian(relay, 0.0), _relay_jacobian(relay, 1.0)], timing)
    # b is reached only through tick 1's map, and its column is taken at tick 0 too.
    np.testing.assert_allclose(at_0.A, np.diag([0.0, 1.0, 0.0, 0.0]), atol=1e-8)
    np.testing.assert_allclose(at_1.A[:2, :2], [[1.0, 0.0], [1.0, 0.5]], atol=1e-8)
    np.testing.assert_allclose(at_0.B[:, 0], [1.0, 0.0, 0.0, 0.0], atol=1e-8)
    assert not at_0.A[:, 2].any() and not at_0.C[:, 2].any()  # c: never reached, not taken
    # Tick 0 alone does not reach b; every column is taken by leaf_model.
    (alone,) = leaf_models("relay", [_relay_jacobian(relay, 0.0)], timing)
    assert alone.A[1, 1] == 0.0
    context = relay.CreateDefaultContext()
    context.SetDiscreteState([0.3, -0.2, 0.7, 0.0])
    relay.get_input_port(0).FixValue(context, [1.5])
    full, _ = leaf_model("relay", relay, context, timing)
    np.testing.assert_allclose(np.diag(full.A)[:3], [0.0, 1.0, 0.9], atol=1e-8)
    np.testing.assert_allclose(full.C[0, :3], [0.0, 1.0, 1.0], atol=1e-8)


def test_a_block_with_unreached_states_matches_its_simulation():
    """The relay's model (c's column not taken) against its Drake simulation."""
    for hz in (1.3, 11.0):
        simulated, modelled = _chain_response([ZeroOrderHold(1 / 125, 1), Relay()], 2 * math.pi * hz)
        ratio = modelled / simulated
        assert abs(20 * math.log10(abs(ratio))) < 0.002, hz
        assert abs(math.degrees(np.angle(ratio))) < 0.03, hz


def test_an_operating_point_without_a_vision_path_is_not_linearized():
    """A hold whose last frame is rejected (LED 4 hidden from 0.3 s) is no operating point
    to linearize: its vision path is cut, and linearized there the loop reads as open
    (tracking_fast with a 0.3 s link oscillated LED 4 out of view by 5 s without tripping
    the divergence monitor, and `make reproduce` stopped on "the loop is open")."""
    from hsvs_drake.config import OcclusionConfig
    from hsvs_drake.loop.diagram import build_diagram
    from hsvs_drake.sim.simulate import simulate
    from hsvs_drake.studies.linearize import _unusable

    s = load_scenario(DIAGRAMS / "position_hold.yaml")
    s.camera.mode, s.simulation.duration_s = "features", 0.35
    seen = simulate(s, built := build_diagram(s))
    assert not _unusable(built, seen.simulator.get_context())  # every frame seen: a vision path
    s.camera.occlusions = [OcclusionConfig(led=4, start_s=0.3, end_s=1.0)]
    hidden = simulate(s, built := build_diagram(s))
    assert seen.failure is None and hidden.failure is None
    assert _unusable(built, hidden.simulator.get_context())
    truth = load_scenario(DIAGRAMS / "position_hold_truth.yaml")  # no vision path to cut
    truth.simulation.duration_s = 0.35
    held = simulate(truth, truth_built := build_diagram(truth))
    assert not _unusable(truth_built, held.simulator.get_context())
