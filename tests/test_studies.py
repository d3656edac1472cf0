"""Margins (known analytic loops, the plant model), sweeps (resume, Dask), and the
margins-vs-simulation cross-check."""

import csv
import json
import math

import control
import numpy as np
import pytest

from hsvs_drake.cli import main
from hsvs_drake.config import ConfigError, load_scenario
from hsvs_drake.config.overrides import apply_value, parse_param
from hsvs_drake.studies.crosscheck import growth_ratio, predicted_critical_link_delay
from hsvs_drake.studies.loop_model import zoh
from hsvs_drake.studies.margins import loop_margins, margins
from hsvs_drake.studies.sweep import RESULTS_FILE, sweep
from hsvs_drake.studies.table import read_table

from conftest import DIAGRAMS
from oracles.hand_margins import GRAVITY, delay, linear_plant, moving_average_response

OMEGA = np.logspace(-3, 3, 20000)


@pytest.mark.parametrize("k, tau", [(1.0, 0.1), (2.0, 0.2), (5.0, 0.05)])
def test_integrator_with_pure_delay(k, tau):
    """L = k e^{-sτ}/s: crossover k, PM = 90° - kτ, delay margin π/2k - τ, GM at π/2τ."""
    s = 1j * OMEGA
    m = loop_margins(control.frd(k * delay(s, tau) / s, OMEGA))
    assert m.crossover_rad_s == pytest.approx(k, rel=1e-3)
    assert m.phase_margin_deg == pytest.approx(90 - math.degrees(k * tau), abs=0.05)
    assert m.delay_margin_s == pytest.approx(math.pi / (2 * k) - tau, rel=2e-3)
    assert m.phase_crossover_rad_s == pytest.approx(math.pi / (2 * tau), rel=1e-3)
    assert m.gain_margin_db == pytest.approx(20 * math.log10(math.pi / (2 * k * tau)), abs=0.01)


def test_zoh_and_moving_average_responses():
    s = 1j * np.array([1e-6, 2 * math.pi * 350 / 8])
    np.testing.assert_allclose(zoh(s[:1], 0.01), 1.0, atol=1e-6)
    # ZOH: half a period of phase lag at low frequency.
    w = 1.0
    assert np.angle(zoh(np.array([1j * w]), 0.01))[0] == pytest.approx(-w * 0.005, rel=1e-4)
    ma = moving_average_response(s, 7, 1 / 350)
    assert ma[0] == pytest.approx(1.0, abs=1e-6)
    assert abs(ma[1]) < 1e-12  # the 8-tap average nulls f_cam / 8


def test_drake_plant_gives_g_over_s_squared():
    """The linearized plant's x/θ is g/s² (the tilt model the loop assumes)."""
    p = linear_plant(load_scenario(DIAGRAMS / "position_hold.yaml"))
    w = np.array([0.3, 3.0, 30.0])
    x = np.asarray(p.x_from_torque(1j * w)).ravel()
    th = np.asarray(p.pitch_from_torque(1j * w)).ravel()
    np.testing.assert_allclose(x / th, GRAVITY / (1j * w) ** 2, rtol=1e-9)


@pytest.mark.study
def test_margins_fall_with_latency_and_rise_with_rate():
    s = load_scenario(DIAGRAMS / "tracking_fast.yaml")
    base = min(m.phase_margin_deg for m in margins(s))
    s_slow = load_scenario(DIAGRAMS / "tracking_fast_30hz.yaml")
    s_late = load_scenario(DIAGRAMS / "tracking_fast.yaml")
    s_late.link.delay_s = 0.1
    assert min(m.phase_margin_deg for m in margins(s_slow)) < base
    assert min(m.phase_margin_deg for m in margins(s_late)) < base
    assert all(m.gain_margin_db > 6 for m in margins(s))


def test_cli_margins_and_plots(tmp_path, capsys):
    assert main(["margins", str(DIAGRAMS / "position_hold.yaml"), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "phase margin" in out and "delay margin" in out
    assert (tmp_path / "bode.png").exists() and (tmp_path / "nyquist.png").exists()
    doc = json.loads((tmp_path / "margins.json").read_text(), parse_constant=lambda name: 1 / 0)
    stock = {m.axis: m for m in margins(load_scenario(DIAGRAMS / "position_hold.yaml"))}
    for axis, record in doc["model"].items():
        assert record["delay_margin_s"] == stock[axis].delay_margin_s
        assert record["phase_margin_deg"] == stock[axis].phase_margin_deg


@pytest.mark.slow
@pytest.mark.study
def test_cli_margins_against_rates_and_delays(tmp_path, capsys):
    argv = ["margins", str(DIAGRAMS / "position_hold.yaml"), "--out", str(tmp_path)]
    assert main([*argv, "--delays", "0.004,0.1"]) == 0
    out = capsys.readouterr().out
    assert "link.delay_s=0.004:" in out and "link.delay_s=0.1:" in out
    assert main([*argv, "--delays", "0.004,-1"]) == 2  # every value checked before computing
    assert "--delays" in capsys.readouterr().err


# --- sweeps ----------------------------------------------------------------------------


def short_truth(tmp_path):
    text = (DIAGRAMS / "position_hold_truth.yaml").read_text()
    text = text.replace("duration_s: 15.0", "duration_s: 2.0").replace("start_s: 3.0", "start_s: 1.0")
    path = tmp_path / "short.yaml"
    path.write_text(text)
    return path


def test_parse_and_apply_param():
    s = load_scenario(DIAGRAMS / "position_hold.yaml")
    assert parse_param("camera.rate_hz=30,60") == ("camera.rate_hz", ["30", "60"])
    assert apply_value(s, "camera.rate_hz", "60").camera.rate_hz == 60
    assert apply_value(s, "link.delay_s", "0.01").link.delay_s == 0.01
    assert apply_value(s, "controller.kp_position[2]", "1.5").controller.kp_position == [2.0, 2.0, 1.5]
    with pytest.raises(ConfigError, match="index out of range"):
        apply_value(s, "controller.kp_position[3]", "1.5")
    for bad, msg in [
        ("camera.rate_hz", "expected FIELD=V1"),
    ]:
        with pytest.raises(ConfigError, match=msg):
            parse_param(bad)
    with pytest.raises(ConfigError, match="unknown field"):
        apply_value(s, "camera.rate", "30")
    with pytest.raises(ConfigError, match="not a valid int"):
        apply_value(s, "camera.rate_hz", "fast")
    with pytest.raises(ConfigError, match="camera.rate_hz: -5 is not allowed"):
        apply_value(s, "camera.rate_hz", "-5")
    with pytest.raises(ConfigError, match="not a scalar"):
        apply_value(s, "setpoint.p_BT_m", "1")


def test_cli_sweep_bad_param_exit_2(tmp_path, capsys):
    code = main(
        [
            "sweep",
            str(DIAGRAMS / "position_hold.yaml"),
            "--param",
            "camera.rate_hz=30,x",
            "--out",
            str(tmp_path),
        ]
    )
    assert code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a valid int" in err
    assert not (tmp_path / RESULTS_FILE).exists()


@pytest.mark.slow
def test_interrupted_sweep_resumes_without_loss_or_repeat(tmp_path):
    scenario = short_truth(tmp_path)
    out = tmp_path / "sweep"
    values = ["0.8", "0.88", "0.95"]
    first = sweep(scenario, "vehicle.mass_kg", values, range(2), out, workers=2, stop_after=3)
    assert len(first) == 3
    # A crash mid-write leaves a torn line: it is dropped, not counted.
    with (out / RESULTS_FILE).open("a") as f:
        f.write("vehicle.mass_kg,0.95,1,0.1")
    rows = sweep(scenario, "vehicle.mass_kg", values, range(2), out, workers=2)
    keys = [(r["value"], int(r["seed"])) for r in rows]
    assert sorted(keys) == sorted((v, s) for v in values for s in range(2))
    assert len(set(keys)) == len(keys) == 6
    assert all(r["status"] == "ok" for r in rows)
    # The first three rows were not redone: they are still the first three lines.
    assert [(r["value"], r["seed"]) for r in rows[:3]] == [(r["value"], r["seed"]) for r in first]


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_table(tmp_path):
    from distributed import LocalCluster

    scenario = short_truth(tmp_path)
    values = ["0.8", "0.95"]
    local = sweep(scenario, "vehicle.mass_kg", values, range(2), tmp_path / "local", workers=2)
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        remote = sweep(
            scenario,
            "vehicle.mass_kg",
            values,
            range(2),
            tmp_path / "dask",
            scheduler=cluster.scheduler_address,
        )

    def table(rows):
        skip = {"wall_time_s"}
        return sorted(tuple((k, v) for k, v in r.items() if k not in skip) for r in rows)

    assert table(local) == table(remote)
    assert len(local) == 4


@pytest.mark.slow
def test_cli_sweep_writes_table_and_plot(tmp_path, capsys):
    scenario = short_truth(tmp_path)
    out = tmp_path / "cli"
    assert (
        main(
            [
                "sweep",
                str(scenario),
                "--param",
                "truth_feedback.rate_hz=100,250",
                "--seeds",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert (out / "sweep.png").exists()
    with (out / RESULTS_FILE).open() as f:
        assert len(list(csv.DictReader(f))) == 2
    assert len(read_table(out / RESULTS_FILE)) == 2


def _crosscheck_scenario(variant: str):
    """position_hold from a small offset; "slow_rates": a 90 Hz camera, a 60 Hz link and
    20 ms on it; "soft_gains": lower position, velocity and integral gains."""
    s = load_scenario(DIAGRAMS / "position_hold.yaml")
    s.simulation.initial_offset_m = [0.05, -0.05, 0.05]
    s.simulation.initial_yaw_offset_deg = 0.0
    if variant == "slow_rates":
        s.camera.rate_hz, s.link.rate_hz, s.link.delay_s = 90, 60, 0.02
    elif variant == "soft_gains":
        s.controller.kp_position = [1.2, 1.2, 1.5]
        s.controller.kp_velocity = [4.0, 4.0, 5.0]
        s.controller.ki_velocity = [2.0, 2.0, 3.0]
    return s


@pytest.mark.study
@pytest.mark.parametrize("variant", ["position_hold", "slow_rates", "soft_gains"])
def test_margins_predict_the_simulated_instability_within_10_percent(variant):
    """The link delay at which the model's margins predict instability, τ* (today's
    delay + the smallest delay margin): the nonlinear loop is stable at 0.9 τ* and
    unstable at 1.1 τ*, on three loops of different gains, rates and latency."""
    s = _crosscheck_scenario(variant)
    tau = predicted_critical_link_delay(s)
    assert 0.2 < tau < 2.0
    assert growth_ratio(s, 0.9 * tau) < 1.0
    assert growth_ratio(s, 1.1 * tau) > 1.0


def test_the_seed_is_swept_with_seeds_not_param():
    with pytest.raises(ConfigError, match="--param simulation.seed: seeds are swept with --seeds"):
        apply_value(load_scenario(DIAGRAMS / "position_hold_truth.yaml"), "simulation.seed", "5")


def test_values_are_normalised_and_deduplicated():
    from hsvs_drake.config.overrides import normalized_values

    s = load_scenario(DIAGRAMS / "tracking_fast.yaml")
    assert normalized_values(s, "camera.rate_hz", ["120", "120", "0120", "350"]) == ["120", "350"]
    assert normalized_values(s, "link.delay_s", ["0.004", "4e-3", ".004"]) == ["0.004"]
    assert normalized_values(s, "vision.tracking", ["True", "1", "false"]) == ["true", "false"]
    assert normalized_values(s, "vision.smoothing", ["none", "none", "low_pass"]) == ["none", "low_pass"]


def test_identity_follows_the_resolved_scenario():
    from hsvs_drake.studies.sweep import run_identity

    s = load_scenario(DIAGRAMS / "position_hold_truth.yaml")
    a = run_identity(s, "vehicle.mass_kg", "0.9", 0)
    assert a == run_identity(
        load_scenario(DIAGRAMS / "position_hold_truth.yaml"), "vehicle.mass_kg", "0.9", 0
    )
    assert a != run_identity(s, "vehicle.mass_kg", "0.9", 1)
    assert a != run_identity(s, "vehicle.mass_kg", "0.91", 0)
    s.simulation.duration_s = 12.0
    assert a != run_identity(s, "vehicle.mass_kg", "0.9", 0)


@pytest.mark.slow
def test_resume_after_a_scenario_edit_reruns_what_changed(tmp_path):
    scenario = short_truth(tmp_path)
    out = tmp_path / "sweep"
    counts: dict = {}

    def resume() -> dict:
        return {k: counts[k] for k in ("reused", "ran", "stale")}

    sweep(scenario, "vehicle.mass_kg", ["0.8", "0.9"], range(1), out, workers=2, counts=counts)
    assert resume() == {"reused": 0, "ran": 2, "stale": 0}
    sweep(scenario, "vehicle.mass_kg", ["0.8", "0.90", "0.9"], range(1), out, workers=2, counts=counts)
    assert resume() == {"reused": 2, "ran": 0, "stale": 0}  # 0.90 is 0.9: nothing new
    text = scenario.read_text()
    scenario.write_text(text.replace("duration_s: 2.0", "duration_s: 2.5"))
    rows = sweep(scenario, "vehicle.mass_kg", ["0.8", "0.9"], range(1), out, workers=2, counts=counts)
    assert resume() == {"reused": 0, "ran": 2, "stale": 2}
    assert len(rows) == 2 and all(float(r["sim_time_s"]) == 2.5 for r in rows)


def test_wait_all_gives_up_on_a_pool_left_with_no_worker(monkeypatch):
    """The watchdog asks the pool (`Pool.alive`) while no run finishes: a pool with no
    worker ends the wait with one line, after yielding what had finished."""
    from concurrent.futures import Future, ThreadPoolExecutor

    import hsvs_drake.studies.executor as ex

    monkeypatch.setattr(ex, "WORKER_WAIT_S", 0.0)
    got = []
    with ThreadPoolExecutor(1) as inner:
        pool = ex.Pool(inner, lambda: False)
        runs = [pool.submit(int, "7"), Future()]  # the second never finishes
        with pytest.raises(ConfigError, match="test: no worker for 0 s, 1 runs left undone"):
            for fut in ex.wait_all(pool, runs, "test"):
                got.append(fut.result())
        assert list(pool.map(abs, [-1, 2, -3])) == [1, 2, 3]  # the inner executor's map
    assert got == [7]


def test_a_table_is_appended_to_and_rewritten_whole(tmp_path):
    from hsvs_drake.studies.table import append_row, read_table, rewrite_table

    path, columns = tmp_path / "t.csv", ("a", "status")
    append_row(path, {"a": 1, "status": "ok"}, columns)
    append_row(path, {"a": None, "status": "failed", "extra": 5}, columns)
    assert read_table(path) == [{"a": "1", "status": "ok"}, {"a": "", "status": "failed"}]
    rewrite_table(path, [{"a": 3, "status": "ok"}], columns)
    assert read_table(path) == [{"a": "3", "status": "ok"}]
    assert [p.name for p in tmp_path.iterdir()] == ["t.csv"]  # no temporary file left


# --- the margins derived from the diagram's own blocks (issue 18) ------------------------


def _chain_response(blocks, w: float, entry: int = 0) -> tuple[complex, complex]:
    """(simulated, modelled) fundamental response of a chain of holds/delays driven by
    sin(ωt): the simulation's output (entry `entry` of the last block's) Fourier
    coefficient over whole periods after 0.5 s, and `LoopModel.response` injected at the
    chain's first input."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import LogVectorOutput, Sine

    from hsvs_drake.studies.linearize import OperatingPoint, flatten, linearize_loop
    from hsvs_drake.studies.loop_model import LoopModel

    builder = DiagramBuilder()
    port = builder.AddNamedSystem("sine", Sine(1.0, w, 0.0, 1)).get_output_port(0)
    added = []
    for i, block in enumerate(blocks):
        added.append(builder.AddNamedSystem(f"b{i}", block))
        builder.Connect(port, added[-1].get_input_port())
        port = added[-1].get_output_port()
    log = LogVectorOutput(port, builder, 1e-5)
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(2.0)
    data = log.FindLog(sim.get_context())
    t, y = data.sample_times(), data.data()[entry]
    end = 0.5 + math.floor(1.5 * w / (2 * math.pi)) * 2 * math.pi / w
    k = (t >= 0.5) & (t < end)
    simulated = 2 * np.mean(y[k] * np.exp(-1j * w * t[k])) / -1j  # sin(ωt) has amplitude -j
    op_sim = Simulator(diagram)
    op_sim.AdvanceTo(0.5)
    flat = flatten(diagram)
    model = LoopModel(linearize_loop(OperatingPoint(None, op_sim, flat)), flat.sources)
    first, last = added[0].GetSystemPathname(), added[-1].GetSystemPathname()
    return simulated, model.response(np.array([w]), [((first, 0), 0)], model.entry((last, 0), entry))[0]


@pytest.mark.parametrize(
    "periods, delay_steps, hz, exact",
    [
        ((1 / 250, 1 / 250), 0, 7.3, True),  # two holds at one rate: read a tick late
        ((1 / 250, 1 / 1000), 0, 7.3, True),  # a 1 kHz hold reads a 250 Hz staircase exactly
        ((1 / 350, 1 / 120), 0, 3.1, False),  # 350 Hz -> 120 Hz: the sampled input ≈ U/T
        ((1 / 350,), 4, 7.3, False),  # a 4 ms DiscreteTimeDelay after a 350 Hz staircase
    ],
)
def test_the_timing_rules_match_a_simulation(periods, delay_steps, hz, exact):
    from pydrake.systems.primitives import DiscreteTimeDelay, ZeroOrderHold

    blocks = [ZeroOrderHold(T, 1) for T in periods]
    if delay_steps:
        blocks.append(DiscreteTimeDelay(0.001, delay_steps, 1))
    simulated, modelled = _chain_response(blocks, 2 * math.pi * hz)
    ratio = modelled / simulated
    # Same-rate or whole-multiple chains are exact (to the fit's 1e-4). The others read
    # each step at its age, tick by tick over the beat, also exact but for the fit: its
    # 1.5 s window leaks the aliases of the slower staircase (measured up to 0.04°).
    assert abs(20 * math.log10(abs(ratio))) < (0.002 if exact else 0.005)
    assert abs(math.degrees(np.angle(ratio))) < (0.01 if exact else 0.06)


def _hand_and_derived(scenario, blocks=None):
    from hsvs_drake.studies.margins import AXES, default_omega, loop_response

    from oracles.hand_margins import linear_plant, position_loop

    omega = default_omega()
    plant = linear_plant(scenario)
    out = []
    for axis in AXES:
        hand = position_loop(scenario, axis, omega, plant)
        derived = loop_response(scenario, axis, omega, blocks)
        out.append((axis, omega, np.asarray(hand.frdata).ravel(), derived))
    return out


@pytest.mark.parametrize(
    "name",
    [
        "position_hold_truth",
        pytest.param(
            "position_hold_vision",
            marks=pytest.mark.xfail(
                strict=True,
                reason="the hand model assumes ideal velocity; the derived loop has the "
                "alpha-beta filter (a periodic block over the beat of the 350/250 Hz rates) "
                "and agrees with the measured loop within 0.12 dB / 1.2 deg, the hand model "
                "5 dB off it (test_measured)",
            ),
        ),
        # The derived loop's EKF fuses vision, linearized with its converged gain
        # (linearize.SETTLE_S): as close to the hand model's ideal velocity as the target.
        "position_hold",
    ],
)
def test_the_derived_loop_agrees_with_the_hand_model(name):
    """Within 0.5 dB and 3° from 0.3 ω_c to 3 ω_c, margins within 3° and crossovers 5%."""
    import control

    s = load_scenario(DIAGRAMS / f"{name}.yaml")
    for axis, omega, hand, derived in _hand_and_derived(s):
        mh = loop_margins(control.frd(hand, omega))
        md = loop_margins(control.frd(derived, omega))
        band = (omega > 0.3 * mh.crossover_rad_s) & (omega < 3 * mh.crossover_rad_s)
        ratio = derived[band] / hand[band]
        assert np.abs(20 * np.log10(np.abs(ratio))).max() < 0.5, axis
        assert np.abs(np.degrees(np.angle(ratio))).max() < 3.0, axis
        assert abs(md.phase_margin_deg - mh.phase_margin_deg) < 3.0, axis
        assert md.crossover_rad_s == pytest.approx(mh.crossover_rad_s, rel=0.05), axis


def _slow_derivative(scenario, stock):
    """A position controller whose D-term filter has a 0.5 Hz cutoff (a subclass)."""
    import copy

    from hsvs_drake.control import PositionController

    class SlowDerivative(PositionController):
        def __init__(self, controller, vehicle):
            c = copy.deepcopy(controller)
            c.velocity_derivative_cutoff_hz = 0.5
            super().__init__(c, vehicle)

    return SlowDerivative(scenario.controller, scenario.vehicle)


def test_a_replaced_d_term_filter_changes_the_margins():
    """margins.py untouched: the subclass's own filter sets the loop; the change follows
    the hand model with that cutoff."""
    s = load_scenario(DIAGRAMS / "position_hold_truth.yaml")
    stock = margins(s)
    replaced = margins(s, blocks={"position_controller": _slow_derivative})
    from oracles.hand_margins import linear_plant, position_loop

    s2 = load_scenario(DIAGRAMS / "position_hold_truth.yaml")
    s2.controller.velocity_derivative_cutoff_hz = 0.5
    omega = np.logspace(-2, 3, 2000)
    plant = linear_plant(s2)
    for a, b, axis in zip(stock, replaced, "xyz"):
        hand = loop_margins(position_loop(s2, axis, omega, plant))
        assert b.phase_margin_deg == pytest.approx(hand.phase_margin_deg, abs=3.0), axis
        if s.controller.kd_velocity["xyz".index(axis)] == 0:  # no D term: nothing to change
            assert b.phase_margin_deg == pytest.approx(a.phase_margin_deg, abs=1e-6), axis
        else:
            assert abs(b.phase_margin_deg - a.phase_margin_deg) > 1.0, axis


def _delayed_position_controller(scenario, stock):
    """The stock position controller behind a 20 ms DiscreteTimeDelay on the position
    entries p_BT of its relative_state (the rest passes straight through), a Diagram
    exporting the stock's port names."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import Demultiplexer, DiscreteTimeDelay, Multiplexer

    b = DiagramBuilder()
    pc = b.AddNamedSystem("stock", stock)
    split = b.AddNamedSystem("split", Demultiplexer([3, 10]))
    join = b.AddNamedSystem("join", Multiplexer([3, 10]))
    delay_ = b.AddNamedSystem("position_delay", DiscreteTimeDelay(0.001, 20, 3))
    b.Connect(split.get_output_port(0), delay_.get_input_port())
    b.Connect(delay_.get_output_port(), join.get_input_port(0))
    b.Connect(split.get_output_port(1), join.get_input_port(1))
    b.Connect(join.get_output_port(), pc.GetInputPort("relative_state"))
    b.ExportInput(split.get_input_port(), "relative_state")
    for name in ("setpoint", "target_lost"):
        b.ExportInput(pc.GetInputPort(name), name)
    for name in ("attitude_setpoint", "thrust_T"):
        b.ExportOutput(pc.GetOutputPort(name), name)
    return b.Build()


def test_a_20_ms_delay_in_front_of_the_position_controller_lowers_the_delay_margins():
    s = load_scenario(DIAGRAMS / "position_hold_truth.yaml")
    stock = margins(s)
    delayed = margins(s, blocks={"position_controller": _delayed_position_controller})
    for a, b in zip(stock, delayed):
        assert a.delay_margin_s - b.delay_margin_s == pytest.approx(0.020, abs=0.003), a.axis


def _leaf_ratio(loop, axis: str, leaf: str, entry: int, w: np.ndarray) -> np.ndarray:
    """Response of `leaf`'s output 0 entry `entry` over the truth's p_BT[axis], the loop
    broken at `axis` (both driven by the one excitation)."""
    from hsvs_drake.geometry.frames import REL_P_BT

    model = loop.model
    k = REL_P_BT.start + "xyz".index(axis)
    inject = [(sink, k) for sink in loop.sinks]
    names = {b.model.name.rsplit("::", 1)[-1]: b.model.name for b in model.blocks}
    truth = model.response(w, inject, model.entry((names["truth_relative_state"], 0), k))
    return model.response(w, inject, model.entry((names[leaf], 0), entry)) / truth


def test_the_vision_estimator_passes_a_rigid_move_at_unit_gain():
    """The PnP's linear model against what it does: a slow move of the vehicle comes out
    of the estimator as the same move (its p_BT follows the truth's), with no yaw. (With
    0.3 px differences the PnP's answer bent: z 6.5 % over, 0.3 rad of yaw per m.)"""
    from hsvs_drake.studies.margins import derived_loop
    from hsvs_drake.vision.estimator import SAMPLE

    loop = derived_loop(load_scenario(DIAGRAMS / "position_hold.yaml"))
    w = np.array([0.3])
    for i, axis in enumerate("xyz"):
        gain = _leaf_ratio(loop, axis, "vision_estimator", SAMPLE.p_BT.start + i, w)[0]
        assert abs(gain - 1.0) < 0.005, (axis, gain)
        yaw = _leaf_ratio(loop, axis, "vision_estimator", SAMPLE.yaw, w)[0]
        assert abs(yaw) < 0.01, (axis, yaw)  # rad per m
