"""The loop model's periodic blocks and its linearization rules (`studies.loop_model`,
`studies.leaf_linear`), against a time-domain steady state and a Drake simulation."""

import math

import numpy as np
import pytest
import scipy.sparse
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.framework import LeafSystem
from pydrake.systems.primitives import ZeroOrderHold
from test_studies import _chain_response

from hsvs_drake.studies.leaf_linear import leaf_model
from hsvs_drake.studies.loop_model import _periodic_at, _periodic_parts, _resolvent


def _periodic_resolvent(ticks, C, z, read):
    return _periodic_at(_periodic_parts(ticks, C), z, read)


def _steady_state(ticks, C, z, read, periods=1000):
    """C mean_k ξ_k by running x_{k+1} = A_k x_k + B_k z^k read_k until the start is
    forgotten (every map contracts), then averaging C x_k z^-k over one period."""
    N, n, nu = len(ticks), len(ticks[0][0]), ticks[0][1].shape[1]
    out = np.zeros((C.shape[0], nu), dtype=complex)
    for m in range(nu):
        x = np.zeros(n, dtype=complex)
        acc = np.zeros(C.shape[0], dtype=complex)
        for k in range(periods * N):
            if k >= (periods - 1) * N:
                acc += C @ x * z ** (-k)
            A, B = ticks[k % N]
            x = A @ x + B[:, m] * z**k * read[k % N, m]
        out[:, m] = acc / N
    return out


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), N=st.integers(1, 5), w=st.floats(0.05, 3.0))
def test_the_periodic_response_is_the_steady_state_of_the_ticks(seed, N, w):
    rng = np.random.default_rng(seed)
    n, nu, ny = 4, 2, 3
    # Each map's norm below 0.9: the steady state is reached to 1e-40 in 1000 periods.
    ticks = []
    for _ in range(N):
        A = rng.standard_normal((n, n))
        ticks.append((0.9 * A / np.linalg.norm(A, 2), rng.standard_normal((n, nu))))
    C = rng.standard_normal((ny, n))
    z = np.array([np.exp(1j * w)])
    read = np.exp(1j * rng.uniform(-1, 1, (1, N, nu)))
    got = _periodic_resolvent(ticks, C, z, read)[0]
    np.testing.assert_allclose(got, _steady_state(ticks, C, z[0], read[0]), atol=1e-9)


def test_one_repeated_map_is_the_time_invariant_resolvent():
    rng = np.random.default_rng(3)
    A, B, C = 0.3 * rng.standard_normal((5, 5)), rng.standard_normal((5, 2)), rng.standard_normal((3, 5))
    z = np.exp(1j * np.array([0.1, 1.0, 2.5]))
    for N in (1, 4):
        got = _periodic_resolvent([(A, B)] * N, C, z, np.ones((3, N, 2)))
        np.testing.assert_allclose(got, _resolvent(A, B, C, z), atol=1e-12)


class EveryOtherTick(LeafSystem):
    """x += k (u - x) at the ticks where its 250 Hz clock's phase is 0: a block that
    reads a 125 Hz source (an EKF fusing only the ticks with a new sample)."""

    def __init__(self, gain: float = 0.5, period: float = 1 / 250):
        super().__init__()
        self.gain = gain
        self.DeclareVectorInputPort("u", 1)
        state = self.DeclareDiscreteState(2)  # [x, phase]
        self.DeclareStateOutputPort("y", state)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    def _update(self, context, xd):
        x, phase = context.get_discrete_state_vector().CopyToVector()
        if phase % 1.0:  # a count: perturbed, it is no signal
            raise ValueError(f"phase {phase!r} is not whole")
        u = self.get_input_port(0).Eval(context)[0]
        xd.get_mutable_vector().SetFromVector([x + self.gain * (u - x) if phase == 0 else x, 1 - phase])


@pytest.mark.parametrize("hz", [3.1, 7.3, 20.0])
def test_a_block_acting_at_every_other_tick_matches_its_simulation(hz):
    """Its two ticks' maps differ: the periodic model with each step read at its age is
    exact (the fit's 1e-4); the mean of the two maps read at every tick was 2 ms early
    (2.2° at 3.1 Hz, 14° at 20 Hz)."""
    simulated, modelled = _chain_response([ZeroOrderHold(1 / 125, 1), EveryOtherTick()], 2 * math.pi * hz)
    ratio = modelled / simulated
    assert abs(20 * math.log10(abs(ratio))) < 0.002
    assert abs(math.degrees(np.angle(ratio))) < 0.03


class Gate(LeafSystem):
    """x⁺ = [u · (s >= 0.5), s, P]: a threshold on a state entry (a time stamp selecting a
    buffered sample), and an entry P it declares its gain's schedule."""

    def __init__(self):
        super().__init__()
        self.DeclareVectorInputPort("u", 1)
        self._x = self.DeclareDiscreteState(3)
        self.DeclareStateOutputPort("y", self._x)
        self.DeclarePeriodicDiscreteUpdateEvent(0.01, 0.0, self._update)

    def scheduled_discrete_state(self):
        return [(int(self._x), slice(2, 3))]

    def _update(self, context, xd):
        _, s, p = context.get_discrete_state_vector().CopyToVector()
        u = self.get_input_port(0).Eval(context)[0]
        xd.get_mutable_vector().SetFromVector([p * u * (s >= 0.5), s, p * p])


def test_a_jump_is_no_derivative_and_a_schedule_is_held():
    g = Gate()
    context = g.CreateDefaultContext()
    context.SetDiscreteState([0.0, 0.5, 2.0])  # s on the threshold
    g.get_input_port(0).FixValue(context, [3.0])
    model, _ = leaf_model("gate", g, context, (0.01, 0.0, 1))
    # ∂x⁺/∂u = P (2), ∂x⁺/∂s is a jump (u P / h one side, 0 the other): 0; P held.
    np.testing.assert_allclose(model.B[:, 0], [2.0, 0.0, 0.0], atol=1e-8)
    np.testing.assert_allclose(model.A, np.diag([0.0, 1.0, 0.0]), atol=1e-8)


class FrameSampler(LeafSystem):
    """A vision estimator's timing without its vision: at 350 Hz, 0.5 ms after each
    capture (an unrestricted update, as the estimator's), a `SAMPLE` vector whose p_BT x
    is its input then, with the next sequence number."""

    def __init__(self, period: float = 1 / 350, offset: float = 0.0005):
        super().__init__()
        from hsvs_drake.vision.estimator import SAMPLE

        self._layout = SAMPLE
        self.DeclareVectorInputPort("u", 1)
        self._x = self.DeclareDiscreteState(2)  # [u at the last frame, seq]
        self.DeclareVectorOutputPort("sample", SAMPLE.size, self._calc, {self.discrete_state_ticket(self._x)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, offset, self._update)

    def _update(self, context, state):
        u = self.get_input_port(0).Eval(context)[0]
        seq = context.get_discrete_state(self._x).value()[1]
        state.get_mutable_discrete_state(self._x).SetFromVector([u, seq + 1])

    def _calc(self, context, output):
        u, seq = context.get_discrete_state(self._x).value()
        y = np.zeros(self._layout.size)
        y[self._layout.valid], y[self._layout.seq] = 1.0, seq
        y[self._layout.p_BT] = [u, 0.0, 0.0]
        output.SetFromVector(y)


@pytest.mark.parametrize("order", [1, 3])
def test_a_filter_that_takes_the_newest_sample_in_matches_its_simulation(order):
    """The smoothing filter's output takes a new frame in when it is newer than its
    memory, which takes it in at the same tick: differentiated before its tick its
    output counted the newest frame twice and dropped the oldest (0.57° early at 1.1 Hz
    with m = 1); after it, as the filter holds it, the model is exact."""
    from hsvs_drake.config import VisionConfig
    from hsvs_drake.vision.smoothing import MEASUREMENT, SmoothingFilter

    vision = VisionConfig(smoothing="moving_average", moving_average_order=order)
    for hz in (1.1, 7.3):
        simulated, modelled = _chain_response(
            [FrameSampler(), SmoothingFilter(vision, 350)], 2 * math.pi * hz, MEASUREMENT.p_BT.start
        )
        ratio = modelled / simulated
        assert abs(20 * math.log10(abs(ratio))) < 0.01, (hz, ratio)
        assert abs(math.degrees(np.angle(ratio))) < 0.05, (hz, ratio)


@pytest.mark.parametrize("shape", ["upper", "lower", "full", "components"])
def test_the_resolvent_is_the_direct_solve_for_every_form(shape):
    """A triangular A (a delay line's shift, in either order), a full one, and one whose
    strong components (one-state, with and without a self-loop, and larger) are shuffled
    (an EKF's hyperperiod map): C (wI - A)⁻¹ B as numpy's dense solve."""
    from hsvs_drake.studies.loop_model import ShiftedSolver

    rng = np.random.default_rng(3)
    n = 60
    A = 0.3 * rng.standard_normal((n, n))
    if shape == "components":
        A = np.triu(A, 1)
        A[10:26, 10:26] = 0.2 * rng.standard_normal((16, 16))  # a 16-state component
        A[30:35, 30:35] = 0.2 * rng.standard_normal((5, 5))
        A[np.arange(40, 50), np.arange(40, 50)] = 0.5  # one-state components with a self-loop
        order = rng.permutation(n)
        A = A[np.ix_(order, order)]
    else:
        A = {"upper": np.triu(A), "lower": np.tril(A), "full": A}[shape]
    B, C = rng.standard_normal((n, 2)), rng.standard_normal((3, n))
    w = np.exp(1j * np.array([0.01, 0.7, 2.0]))
    expected = np.array([C @ np.linalg.solve(wk * np.eye(n) - A, B) for wk in w])
    np.testing.assert_allclose(_resolvent(A, B, C, w), expected, rtol=1e-9, atol=1e-12)
    levels = len(ShiftedSolver(A).steps)
    assert levels == {"upper": n, "lower": n, "full": 1}.get(shape, levels)  # solved by components
    if shape == "components":
        assert 1 < levels < n


def test_an_input_that_reaches_no_output_through_a_delay_line_has_a_zero_response():
    """A nilpotent block whose input reaches none of its outputs through A has no Markov
    parameters (H of shape (0, ny, nu)): its response is zero, not a reshape error
    (`hsvs margins` on a position_source: ekf scenario stopped on it)."""
    from hsvs_drake.studies.loop_model import _markov, _time_invariant

    A = scipy.sparse.csr_matrix(np.diag([1.0, 1.0], k=-1))  # a 3-state shift register
    B = np.array([[0.0], [0.0], [1.0]])  # fed at its last state, which feeds nothing
    C = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # reads the first two
    lags, H = _markov(A, B, C)
    assert lags.size == 0 and H.shape == (0, 2, 1)
    w = np.exp(1j * np.linspace(0.1, 3.0, 5))
    np.testing.assert_array_equal(_time_invariant(("fir", lags, H), w), np.zeros((5, 2, 1)))
