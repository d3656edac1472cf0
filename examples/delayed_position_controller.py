"""A worked example for `--blocks`: the stock position controller behind a 20 ms delay
on the position it reads.

    hsvs simulate diagrams/position_hold_truth.yaml --blocks examples/delayed_position_controller.py --out out/
    hsvs margins diagrams/position_hold_truth.yaml --blocks examples/delayed_position_controller.py --out out/

The block is a Diagram: the ``relative_state`` input ([p_BT (3), v_TB (3), q_TB (4),
w_B (3)]) is split, its position p_BT goes through a Drake `DiscreteTimeDelay` of 20 ms
(20 steps of 1 ms) and is joined again with the rest, and the stock controller reads the
result. Every other port of the stock controller is exported under its own name, so the
loop wires this block as it wires the stock one. The model's delay margin of every axis
drops by the 20 ms (`hsvs margins` reads the delay from the block itself).
"""

from pydrake.systems.framework import Diagram, DiagramBuilder, System
from pydrake.systems.primitives import Demultiplexer, DiscreteTimeDelay, Multiplexer

DELAY_S = 0.020  # s, the delay added to the measured position
STEP_S = 0.001  # s, the delay line's sample period (20 steps)
POSITION_SIZE = 3  # p_BT, the first entries of relative_state


def delayed_position_controller(scenario, stock: System) -> Diagram:
    """The stock position controller with its relative_state's p_BT delayed by DELAY_S.

    Parameters
    ----------
    scenario : Scenario
        The scenario the loop is built for (unused: the stock block already has its gains).
    stock : System
        The stock position controller built for it.

    Returns
    -------
    Diagram
        With the stock controller's input and output ports, by name.
    """
    b = DiagramBuilder()
    controller = b.AddNamedSystem("stock", stock)
    size = controller.GetInputPort("relative_state").size()
    split = b.AddNamedSystem("split", Demultiplexer([POSITION_SIZE, size - POSITION_SIZE]))
    join = b.AddNamedSystem("join", Multiplexer([POSITION_SIZE, size - POSITION_SIZE]))
    delay = b.AddNamedSystem(
        "position_delay", DiscreteTimeDelay(STEP_S, round(DELAY_S / STEP_S), POSITION_SIZE)
    )
    b.Connect(split.get_output_port(0), delay.get_input_port())
    b.Connect(delay.get_output_port(), join.get_input_port(0))
    b.Connect(split.get_output_port(1), join.get_input_port(1))
    b.Connect(join.get_output_port(), controller.GetInputPort("relative_state"))
    b.ExportInput(split.get_input_port(), "relative_state")
    for i in range(controller.num_input_ports()):
        port = controller.get_input_port(i)
        if port.get_name() != "relative_state":
            b.ExportInput(port, port.get_name())
    for i in range(controller.num_output_ports()):
        port = controller.get_output_port(i)
        b.ExportOutput(port, port.get_name())
    return b.Build()


BLOCKS = {"position_controller": delayed_position_controller}
