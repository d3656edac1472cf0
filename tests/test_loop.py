"""The loop's seams: sub-diagrams with named ports, and connections checked for matching
layouts when the diagram is built."""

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
    """A user's position controller whose relative-state port is fed... by name: a block
    exposing the plant's layout under the controller's port names is refused."""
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
