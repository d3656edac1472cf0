"""Drake-correct state and randomness: every stateful system keeps its state in the
Context (a context and its clone advanced side by side agree with a straight run), the
EKF starts through an initialization event, and one built diagram serves many seeds."""

import copy

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import InitializeParams, Simulator

from hsvs_drake.config import (
    CameraConfig,
    ControllerConfig,
    EkfConfig,
    ImuConfig,
    VehicleConfig,
    VisionConfig,
    load_scenario,
)
from hsvs_drake.control import PositionController, RateController
from hsvs_drake.estimation.ekf_system import EKF_STATS, EkfSystem
from hsvs_drake.feedback.vision_feedback import VisionFeedback
from hsvs_drake.geometry.frames import GRAVITY
from hsvs_drake.loop.diagram import build_diagram
from hsvs_drake.sim.simulate import configured_simulator, run, run_built
from hsvs_drake.vision.estimator import SAMPLE
from hsvs_drake.vision.smoothing import MEASUREMENT, SmoothingFilter

from conftest import DIAGRAMS

C, V = ControllerConfig(), VehicleConfig()


def _measurement(seq=1.0):
    m = np.zeros(MEASUREMENT.size)
    m[MEASUREMENT.valid], m[MEASUREMENT.seq], m[MEASUREMENT.time] = 1.0, seq, 0.001
    m[MEASUREMENT.p_BT] = m[MEASUREMENT.p_BT_raw] = [0.62, 0.08, 0.1]
    return m


def _sample():
    s = np.zeros(SAMPLE.size)
    s[SAMPLE.valid], s[SAMPLE.p_BT], s[SAMPLE.yaw], s[SAMPLE.time], s[SAMPLE.seq] = (
        1.0,
        [0.6, 0.1, 0.1],
        0.01,
        0.001,
        1.0,
    )
    return s


def _relative(p_BT=(0.65, 0.05, 0.12)):
    return np.array([*p_BT, 0.1, 0, 0, 1, 0, 0, 0, 0.2, 0, 0])


SYSTEMS = {
    "position_controller": (
        lambda: PositionController(C, V),
        {"relative_state": _relative(), "setpoint": [0.6, 0.1, 0.1, 0.0]},
    ),
    "rate_controller": (
        lambda: RateController(C, V),
        {"rate_setpoint": [0.3, -0.2, 0.1, V.hover_thrust_n()], "body_rates": [0.1, 0.0, -0.05]},
    ),
    "vision_feedback": (
        lambda: VisionFeedback(250, 4.0, 0.1),
        {"measurement": _measurement(), "truth_state": _relative()},
    ),
    "smoothing_filter": (
        lambda: SmoothingFilter(VisionConfig(), 350),
        {"sample": _sample()},
    ),
    "ekf": (
        lambda: EkfSystem(ImuConfig(), EkfConfig(), 0.02),
        {"imu": [0.05, -0.02, GRAVITY + 0.1, 0.01, 0.0, 0.02], "vision": _measurement()},
    ),
}


def _simulator(system, context, inputs):
    for name, value in inputs.items():
        system.GetInputPort(name).FixValue(context, value)
    return Simulator(system, context)


def _state(system, context) -> np.ndarray:
    return np.concatenate(
        [context.get_discrete_state(i).value() for i in range(context.num_discrete_state_groups())]
    )


@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_a_context_and_its_clone_advanced_side_by_side_agree_with_a_straight_run(name):
    make, inputs = SYSTEMS[name]
    system = make()
    # Split and stop between ticks (no period divides these times): a simulator started
    # on a tick would re-run that tick's events.
    end = 0.2013
    straight = _simulator(system, system.CreateDefaultContext(), inputs)
    straight.Initialize()
    straight.AdvanceTo(end)

    first = _simulator(system, system.CreateDefaultContext(), inputs)
    first.Initialize()
    first.AdvanceTo(0.1013)
    second = _simulator(system, first.get_context().Clone(), inputs)
    second.Initialize(InitializeParams(suppress_initialization_events=True))
    for t in np.arange(0.1063, end + 1e-9, 0.005):  # interleaved: state on `self` would mix
        first.AdvanceTo(t)
        second.AdvanceTo(t)
    ref = _state(system, straight.get_context())
    assert np.any(ref != _state(system, system.CreateDefaultContext()))  # the state moved
    np.testing.assert_array_equal(_state(system, first.get_context()), ref)
    np.testing.assert_array_equal(_state(system, second.get_context()), ref)


def _full_state(context) -> np.ndarray:
    """Every discrete and continuous state of the whole diagram (abstract state shows
    through the discrete states and outputs it drives)."""
    discrete = [context.get_discrete_state(i).value() for i in range(context.num_discrete_state_groups())]
    return np.concatenate([context.get_continuous_state_vector().CopyToVector(), *discrete])


def _stateful_systems(system) -> list[str]:
    """Names of every leaf system with state, sub-diagrams walked."""
    from pydrake.systems.framework import Diagram

    if isinstance(system, Diagram):
        return [n for s in system.GetSystems() for n in _stateful_systems(s)]
    ctx = system.CreateDefaultContext()
    has = ctx.num_discrete_state_groups() + ctx.num_abstract_states() + ctx.num_continuous_states()
    return [system.get_name()] if has else []


WHOLE = {
    "vision_ekf_features": ("position_hold.yaml", "features"),
    "vision_ekf_images": ("position_hold.yaml", "image"),
    "vision": ("position_hold_vision.yaml", "features"),
    "realistic": ("tracking_fast_realistic.yaml", "features"),
}


@pytest.mark.parametrize("case", sorted(WHOLE))
def test_the_whole_diagram_and_its_clone_advanced_side_by_side_agree_with_a_straight_run(case):
    """Every system with state at once (camera, estimator, smoothing, IMU, barometer, EKF,
    feedback, controllers, wind, plant): state kept on `self` would mix the two runs."""
    from hsvs_drake.loop.diagram import set_initial_conditions
    from hsvs_drake.seeding import seed_all

    name, mode = WHOLE[case]
    s = load_scenario(DIAGRAMS / name)
    s.camera.mode = mode
    built = build_diagram(s)
    stateful = _stateful_systems(built.diagram)
    for required in (
        "camera",
        "vision_estimator",
        "smoothing_filter",
        "position_controller",
        "rate_controller",
    ):
        assert required in stateful

    def started():
        # The runs' fixed-step integrator: an error-controlled one keeps its step-size
        # estimate on the integrator, not in the Context, so a clone would step differently.
        sim = configured_simulator(built.diagram, s.simulation)
        seed_all(built.diagram, sim.get_mutable_context(), 3)
        set_initial_conditions(built, s, sim.get_mutable_context())
        sim.Initialize()
        return sim

    # Every run stops at the same times (the plant is integrated: a stop is a step
    # boundary), between ticks of every rate.
    stops = np.arange(0.1063, 0.3013 + 1e-9, 0.005)
    straight = started()
    straight.AdvanceTo(0.1013)
    for t in stops:
        straight.AdvanceTo(t)
    first = started()
    first.AdvanceTo(0.1013)
    # Configured before it takes the clone: ApplySimulatorConfig puts the time back to 0.
    second = configured_simulator(built.diagram, s.simulation)
    second.reset_context(first.get_context().Clone())
    second.Initialize(InitializeParams(suppress_initialization_events=True))
    for t in stops:
        first.AdvanceTo(t)
        second.AdvanceTo(t)
    ref = _full_state(straight.get_context())
    np.testing.assert_array_equal(_full_state(first.get_context()), ref)
    np.testing.assert_array_equal(_full_state(second.get_context()), ref)


def test_ekf_starts_from_the_context_at_initialization():
    """No set_initial_state: the initialization event starts the filter from the default
    estimate (at rest at T's origin) instead of doing nothing."""
    ekf = EkfSystem(ImuConfig(), EkfConfig(), 0.02)
    vision = _measurement()
    vision[MEASUREMENT.p_BT_raw] = [0.03, 0.0, 0.0]  # within the gate of a filter at T's origin
    sim = _simulator(ekf, ekf.CreateDefaultContext(), {"imu": [0, 0, GRAVITY, 0, 0, 0], "vision": vision})
    sim.Initialize()
    sim.AdvanceTo(0.5)
    stats = ekf.GetOutputPort("stats").Eval(sim.get_context())
    assert stats[EKF_STATS.fused] == 1 and stats[EKF_STATS.gated] == 0  # the filter ran and fused it
    est = ekf.GetOutputPort("estimate").Eval(sim.get_context())
    assert est[0] < -0.01  # pulled from 0 towards the vision position p_TB = -0.03


def test_ekf_set_initial_state_is_where_it_starts():
    ekf = EkfSystem(ImuConfig(), EkfConfig(), 0.02)
    ctx = ekf.CreateDefaultContext()
    x0 = np.zeros(16)
    x0[0:3], x0[6] = [-0.6, -0.1, -0.1], 1.0
    ekf.set_initial_state(ctx, x0)
    sim = _simulator(ekf, ctx, {"imu": [0, 0, GRAVITY, 0, 0, 0], "vision": np.zeros(MEASUREMENT.size)})
    sim.Initialize()
    sim.AdvanceTo(0.1)
    est = ekf.GetOutputPort("estimate").Eval(sim.get_context())
    np.testing.assert_allclose(est[0:3], [-0.6, -0.1, -0.1], atol=1e-6)


def _ekf_at_a_tick():
    """An EKF run to 0.1013 s (one vision sample fused early, the horizon buffer full),
    its context moved to its next tick, 0.104 s, and the simulator that ran it."""
    ekf = EkfSystem(ImuConfig(), EkfConfig(), 0.02)
    vision = _measurement()
    vision[MEASUREMENT.p_BT_raw] = [0.03, 0.0, 0.0]
    inputs = {"imu": [0.05, -0.02, GRAVITY + 0.1, 0.01, 0.0, 0.02], "vision": vision}
    sim = _simulator(ekf, ekf.CreateDefaultContext(), inputs)
    sim.Initialize()
    sim.AdvanceTo(0.1013)
    at_tick = sim.get_context().Clone()
    at_tick.SetTime(26 * (1 / 250))  # as the simulator times the tick: n · period
    return ekf, sim, at_tick


def _next(system, context):
    """The system's discrete state after its tick from `context` (forced update)."""
    xd = system.AllocateDiscreteVariables()
    system.CalcForcedDiscreteVariableUpdate(context, xd)
    return xd


def test_ekf_state_is_only_discrete_and_round_trips_through_a_context():
    """No abstract state: the EKF's vectors copied into a fresh context carry the whole
    filter, which then runs on bit for bit as the original."""
    ekf, sim, _ = _ekf_at_a_tick()
    ctx = sim.get_context()
    assert ctx.num_abstract_states() == 0
    assert (
        ctx.get_discrete_state(ekf.group("filter")).value()[ekf.filter_layout.counters][0] > 0
    )  # it has run
    fresh = ekf.CreateDefaultContext()
    fresh.SetTime(ctx.get_time())
    for i in range(ctx.num_discrete_state_groups()):
        fresh.SetDiscreteState(i, ctx.get_discrete_state(i).value().copy())
    for port in ("imu", "vision"):
        ekf.GetInputPort(port).FixValue(fresh, ekf.GetInputPort(port).Eval(ctx))
    other = Simulator(ekf, fresh)
    other.Initialize(InitializeParams(suppress_initialization_events=True))
    sim.AdvanceTo(0.3013)
    other.AdvanceTo(0.3013)
    np.testing.assert_array_equal(_state(ekf, fresh), _state(ekf, sim.get_context()))


def test_ekf_tick_is_a_forced_discrete_update_through_its_context():
    """`CalcForcedDiscreteVariableUpdate` is the simulator's tick, and perturbing the
    nominal velocity in the discrete state moves the next estimate by it: the filter's
    memory is in the Context, so it can be linearized numerically there."""
    from hsvs_drake.estimation.ekf import V_

    ekf, sim, at_tick = _ekf_at_a_tick()
    est = ekf.group("estimate")
    nxt = _next(ekf, at_tick)
    sim.AdvanceTo(0.1053)  # the tick at 0.104 s
    for i in range(at_tick.num_discrete_state_groups()):
        np.testing.assert_array_equal(
            nxt.get_vector(i).value(), sim.get_context().get_discrete_state(i).value()
        )
    h = 1e-4
    delayed = ekf.filter_layout.delayed_x.start
    for group, at in (("estimate", 0), ("filter", delayed)):  # now, and at the delayed time
        v = slice(at + V_.start, at + V_.stop)
        columns = []
        for axis in range(3):
            moved = at_tick.Clone()
            moved.get_mutable_discrete_state(ekf.group(group)).get_mutable_value()[v.start + axis] += h
            after = _next(ekf, moved).get_vector(ekf.group(group)).value()
            columns.append((after[v] - nxt.get_vector(ekf.group(group)).value()[v]) / h)
        # v' = v + a dt with a independent of v: ∂v'/∂v = I
        np.testing.assert_allclose(np.column_stack(columns), np.eye(3), atol=1e-8)
    moved = at_tick.Clone()
    moved.get_mutable_discrete_state(est).get_mutable_value()[V_.start] += h
    _next(ekf, moved)  # leaves the context alone...
    assert (
        moved.get_discrete_state(est).value()[V_.start]
        == at_tick.get_discrete_state(est).value()[V_.start] + h
    )
    sim2 = Simulator(ekf, moved)  # ...and a simulator from it ticks to the moved estimate
    sim2.Initialize(InitializeParams(suppress_initialization_events=True))
    sim2.AdvanceTo(0.1053)
    out = ekf.GetOutputPort("estimate").Eval(sim2.get_context())
    ref = ekf.GetOutputPort("estimate").Eval(sim.get_context())
    assert out[V_.start] - ref[V_.start] == pytest.approx(h, rel=1e-6)
    assert out[0] - ref[0] == pytest.approx(h * 0.004, rel=1e-6)  # and the position by h dt


def test_ekf_tick_refuses_a_perturbed_count():
    """A count (buffered samples, gate counters, the last sequence number) off its whole
    number is refused: a numerical linearization reads that as not differentiable
    rather than as a jump (a sample pushed twice, one dropped from the buffer)."""
    from hsvs_drake.estimation.delayed import COUNTERS

    ekf, _, at_tick = _ekf_at_a_tick()
    layout = ekf.filter_layout
    for where in (
        layout.counters.start + COUNTERS.imu_count,
        layout.counters.start + COUNTERS.resets,
        layout.last_seq,
    ):
        moved = at_tick.Clone()
        moved.get_mutable_discrete_state(ekf.group("filter")).get_mutable_value()[where] += 1e-6
        with pytest.raises(ValueError, match="not whole"):
            _next(ekf, moved)
    _next(ekf, at_tick.Clone())  # unperturbed, it ticks


def _short(name="position_hold.yaml", mode="features", duration=2.0):
    s = load_scenario(DIAGRAMS / name)
    s.camera.mode = mode
    s.simulation.duration_s = duration
    s.evaluation.start_s = 1.0
    return s


def _same_metrics(a: dict, b: dict) -> None:
    for key in a:
        if key not in ("wall_time_s", "real_time_factor"):
            assert a[key] == b[key], key


@pytest.mark.slow
def test_one_built_diagram_serves_many_seeds():
    s = _short()
    built = build_diagram(s)
    for seed in (1, 2, 3):
        reused = run_built(built, s, seed)
        fresh_scenario = copy.deepcopy(s)
        fresh_scenario.simulation.seed = seed
        fresh = run(fresh_scenario)
        _same_metrics(reused.metrics, fresh.metrics)
        for key in fresh.log:
            np.testing.assert_array_equal(reused.log[key], fresh.log[key])
    assert (
        run_built(built, s, 1).metrics["est_error_rms_mm"]
        != run_built(built, s, 2).metrics["est_error_rms_mm"]
    )


@pytest.mark.slow
def test_a_worker_builds_each_diagram_once_and_reuses_it_across_seeds():
    """`run_reusing` (what sweep and budget workers call): the first seed builds, the
    others reuse that diagram, and every result is the one a fresh `run` gives."""
    from hsvs_drake.sim.simulate import run_reusing

    s = _short()
    s.vehicle.mass_kg = 0.8765  # a scenario no other test has built in this process
    builds = []
    for seed in (4, 5, 6):
        seeded = copy.deepcopy(s)
        seeded.simulation.seed = seed
        result, build_s = run_reusing(seeded)
        builds.append(build_s)
        _same_metrics(result.metrics, run(seeded).metrics)
    assert builds[0] > 0 and builds[1:] == [0.0, 0.0]


def test_with_dispersion_each_seed_is_its_own_diagram():
    """A seed that draws the true world (here the camera's mounting) builds its own
    diagram, and the build time says so."""
    from hsvs_drake.sim.simulate import _build_key

    s = _short()
    s.uncertainty.camera_rotation_sigma_deg = 0.5
    a, b = copy.deepcopy(s), copy.deepcopy(s)
    a.simulation.seed, b.simulation.seed = 1, 2
    assert _build_key(a) != _build_key(b)
    s.uncertainty.camera_rotation_sigma_deg = 0.0
    a, b = copy.deepcopy(s), copy.deepcopy(s)
    a.simulation.seed, b.simulation.seed = 1, 2
    assert _build_key(a) == _build_key(b)


@pytest.mark.slow
def test_images_too_are_seeded_from_the_context():
    s = _short(mode="image", duration=1.5)
    built = build_diagram(s)
    a, b = run_built(built, s, 7), run_built(built, s, 8)
    fresh = copy.deepcopy(s)
    fresh.simulation.seed = 8
    _same_metrics(b.metrics, run(fresh).metrics)
    assert a.metrics["est_error_rms_mm"] != b.metrics["est_error_rms_mm"]


def test_camera_seed_is_a_context_parameter():
    from hsvs_drake.geometry.frames import R_WO_from_yaw
    from hsvs_drake.sensors.camera import Camera

    cam = Camera(CameraConfig(mode="features"), R_WO_from_yaw(0.0), seed=3)
    ctx = cam.CreateDefaultContext()
    assert ctx.get_numeric_parameter(0).GetAtIndex(0) == 3
    cam.set_seed(ctx, 11)
    assert ctx.get_numeric_parameter(0).GetAtIndex(0) == 11
    assert cam.CreateDefaultContext().get_numeric_parameter(0).GetAtIndex(0) == 3


@settings(max_examples=50, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.text(max_size=20),
    st.lists(st.integers(0, 2**40), max_size=3),
)
def test_a_stream_is_numpys_default_rng_of_its_words(seed, label, keys):
    """`stream` seeds PCG64 from [seed, the label's two words, len(keys), *keys] exactly as
    numpy's default_rng would (a faster construction must not change a single draw)."""
    from hsvs_drake.seeding import _label_words, stream

    reference = np.random.default_rng([seed, *_label_words(label), len(keys), *keys])
    np.testing.assert_array_equal(stream(seed, label, *keys).standard_normal(6), reference.standard_normal(6))
