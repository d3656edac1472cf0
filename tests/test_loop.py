"""The loop's seams: sub-diagrams with named ports, and connections checked for matching
layouts when the diagram is built."""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ZeroOrderHold

from hsvs_drake.config import ControllerConfig, Scenario, VehicleConfig, load_scenario
from hsvs_drake.control import PositionController
from hsvs_drake.loop.diagram import build_diagram
from hsvs_drake.loop.ports import Wiring, WiringError
from hsvs_drake.world.plant import add_quadrotor

from conftest import DIAGRAMS


def test_plant_state_into_the_position_controllers_relative_state_raises():
    """Both are 13-vectors, so Drake alone would connect them."""
    w = Wiring(DiagramBuilder())
    quad = add_quadrotor(w.builder, VehicleConfig())
    position = w.add("position_controller", PositionController(ControllerConfig(), VehicleConfig()))
    src, dst = quad.plant.get_state_output_port(), position.GetInputPort("relative_state")
    assert src.size() == dst.size() == 13
    with pytest.raises(
        WiringError, match=r"plant\.state \(plant_state\) to position_controller\.relative_state"
    ):
        w.connect(src, dst)


def test_a_hold_carries_the_layout_of_what_feeds_it():
    w = Wiring(DiagramBuilder())
    quad = add_quadrotor(w.builder, VehicleConfig())
    hold = w.add("hold", ZeroOrderHold(0.004, 13))
    w.connect(quad.plant.get_state_output_port(), hold.get_input_port())
    position = w.add("position_controller", PositionController(ControllerConfig(), VehicleConfig()))
    with pytest.raises(WiringError, match="plant_state"):
        w.connect(hold.get_output_port(), position.GetInputPort("relative_state"))


def test_a_replaced_block_that_miswires_fails_when_the_diagram_is_built():
    """A replacement position controller without the stock block's ports is refused when
    the diagram is built, naming the block and the port."""
    from hsvs_drake.config import ConfigError

    def wrong(scenario, stock):
        return ZeroOrderHold(0.004, 5)  # none of the controller's ports

    with pytest.raises(ConfigError, match="blocks.position_controller: no input port"):
        build_diagram(Scenario(), blocks={"position_controller": wrong})


@pytest.mark.parametrize(
    "name, blocks",
    [
        ("position_hold_truth.yaml", {"cascade"}),
        ("position_hold_vision.yaml", {"vision_chain", "state_estimator", "cascade"}),
        ("position_hold.yaml", {"vision_chain", "serial_link", "state_estimator", "cascade"}),
    ],
)
def test_the_paper_blocks_are_named_sub_diagrams(name, blocks):
    built = build_diagram(load_scenario(DIAGRAMS / name))
    names = {s.get_name() for s in built.diagram.GetSystems()}
    assert blocks <= names
    for sub in blocks:
        inner = built.diagram.GetSubsystemByName(sub)
        assert inner.num_input_ports() >= 1 and inner.num_output_ports() >= 1


def test_sub_diagram_ports_are_the_blocks_port_names():
    built = build_diagram(load_scenario(DIAGRAMS / "position_hold.yaml"))
    chain = built.diagram.GetSubsystemByName("vision_chain")
    assert chain.GetOutputPort("measurement").size() == built.smoothing.GetOutputPort("measurement").size()
    cascade = built.diagram.GetSubsystemByName("cascade")
    for port in ("relative_state", "target_lost", "body_rates"):
        assert cascade.HasInputPort(port)
    np.testing.assert_equal(cascade.GetOutputPort("rotor_thrust_cmd").size(), 4)


def test_no_two_random_streams_of_the_loop_coincide():
    """numpy pads a SeedSequence with zeros ([s, 416] is [s, 416, 0]); `stream` keys each
    use by its label and the number of keys, so a frame index cannot hit another stream."""
    from hsvs_drake.seeding import stream

    draws = {}
    labels = [
        "camera/capture",
        "camera/render",
        "camera/read_noise",
        "imu/white",
        "imu/walk",
        "barometer/noise",
    ]
    for label in labels:
        for k in (0, 1, 2, 416, 0x1A0, 0xBA0C):
            draws[(label, k)] = tuple(stream(7, label, k).standard_normal(4))
    draws[("imu/white", None)] = tuple(stream(7, "imu/white").standard_normal(4))
    draws[("true_world", None)] = tuple(stream(7, "true_world").standard_normal(4))
    assert len(set(draws.values())) == len(draws)
    # Two systems of one kind, by their names, draw differently.
    assert stream(7, "camera_a/capture", 3).random() != stream(7, "camera_b/capture", 3).random()


def test_a_sub_diagram_with_its_own_set_seed_seeds_its_systems_itself():
    from pydrake.systems.framework import Diagram

    from hsvs_drake.config import BaroConfig
    from hsvs_drake.seeding import seed_all
    from hsvs_drake.sensors.baro import Barometer

    class Pair(Diagram):
        def __init__(self):
            super().__init__()
            b = DiagramBuilder()
            self.a = b.AddNamedSystem("a", Barometer(BaroConfig(), 0))
            self.b = b.AddNamedSystem("b", Barometer(BaroConfig(), 0))
            b.ExportInput(self.a.GetInputPort("plant_state"), "a_state")
            b.ExportInput(self.b.GetInputPort("plant_state"), "b_state")
            b.BuildInto(self)

        def set_seed(self, context, seed):
            self.a.set_seed(context, seed)
            self.b.set_seed(context, seed + 1000)

    pair = Pair()
    context = pair.CreateDefaultContext()
    seed_all(pair, context, 7)
    assert pair.a.get_seed(pair.a.GetMyContextFromRoot(context)) == 7
    assert pair.b.get_seed(pair.b.GetMyContextFromRoot(context)) == 1007


def _plant_and_controller():
    w = Wiring(DiagramBuilder())
    quad = add_quadrotor(w.builder, VehicleConfig())
    position = w.add("position_controller", PositionController(ControllerConfig(), VehicleConfig()))
    return w, quad, position


def test_the_model_instance_state_port_is_the_plant_state_too():
    w, quad, position = _plant_and_controller()
    port = quad.plant.get_state_output_port(quad.body.model_instance())
    with pytest.raises(WiringError, match="plant_state"):
        w.connect(port, position.GetInputPort("relative_state"))


def test_a_pass_through_carries_the_layout_of_what_feeds_it():
    from pydrake.systems.primitives import PassThrough

    w, quad, position = _plant_and_controller()
    through = w.add("through", PassThrough(13))
    w.connect(quad.plant.get_state_output_port(), through.get_input_port())
    with pytest.raises(WiringError, match="plant_state"):
        w.connect(through.get_output_port(), position.GetInputPort("relative_state"))


def test_a_generic_output_into_a_typed_port_must_be_declared():
    """Fails closed: a gain's output has no layout until the loop says which it is."""
    from pydrake.systems.primitives import MatrixGain

    w, quad, position = _plant_and_controller()
    gain = w.add("gain", MatrixGain(np.eye(13)))
    w.connect(quad.plant.get_state_output_port(), gain.get_input_port())
    with pytest.raises(WiringError, match="no named layout"):
        w.connect(gain.get_output_port(), position.GetInputPort("relative_state"))
    w.declare(gain.get_output_port(), "relative_state")
    w.connect(gain.get_output_port(), position.GetInputPort("relative_state"))


def test_the_motor_lag_takes_rotor_thrusts_only():
    from hsvs_drake.control import AttitudeController

    w, quad, _ = _plant_and_controller()
    attitude = w.add("attitude_controller", AttitudeController(ControllerConfig(), 8.6))
    with pytest.raises(WiringError, match="rate_setpoint"):
        w.connect(attitude.GetOutputPort("rate_setpoint"), quad.motor_lag.get_input_port())


def test_one_exported_input_feeds_only_ports_of_its_layout():
    from hsvs_drake.control import AttitudeController

    w, _, position = _plant_and_controller()
    attitude = w.add("attitude_controller", AttitudeController(ControllerConfig(), 8.6))
    with pytest.raises(WiringError, match="from one input"):
        w.export_input(
            position.GetInputPort("relative_state"), also=(attitude.GetInputPort("attitude_setpoint"),)
        )


def test_a_user_block_is_kept_when_a_dispersed_world_is_rebuilt_for_another_seed():
    """Monte Carlo over a dispersed world rebuilds the diagram per seed: with the blocks."""
    from hsvs_drake.sim.simulate import run_built

    calls = []

    def soft(scenario, stock):
        calls.append(scenario.simulation.seed)
        return PositionController(
            dc.replace(scenario.controller, kp_position=[0.5, 0.5, 0.5]), scenario.vehicle
        )

    s = load_scenario(DIAGRAMS / "position_hold_realistic.yaml")
    s.camera.mode, s.simulation.duration_s = "features", 1.0
    s.evaluation.start_s = 0.5
    built = build_diagram(s, blocks={"position_controller": soft})
    run_built(built, s, 2)
    assert len(calls) == 2  # built once for the scenario's seed, rebuilt with the block for seed 2


@pytest.mark.parametrize(
    "blocks, message",
    [
        ({"kamera": lambda s, st: st}, "no block named 'kamera'"),
        ({"camera": lambda s, st: st}, "feedback: truth has no camera"),
        ({"rate_controller": 3}, "is not a factory"),
        ({"rate_controller": lambda s, st: 1 / 0}, "the factory raised ZeroDivisionError"),
        ({"rate_controller": lambda s, st: None}, "not a Drake System"),
    ],
)
def test_bad_blocks_are_one_line_naming_the_block(blocks, message):
    from hsvs_drake.config import ConfigError

    with pytest.raises(ConfigError, match=message):
        build_diagram(load_scenario(DIAGRAMS / "position_hold_truth.yaml"), blocks=blocks)
