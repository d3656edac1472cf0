"""The links between the vision computer and the flight controller: the transport delay
after the smoothing filter, and the serial link (paper §6.4: MAVLink at 120 Hz).

    .. pydrake_system::

        name: SerialLink
        input_ports:
        - measurement
        output_ports:
        - measurement

`SerialLink` holds the measurement at the link's rate (a C++ `ZeroOrderHold`,
``link_hold``) and delays it by the link's latency (a C++ `DiscreteTimeDelay`,
``link_delay``, 1 ms resolution).
"""

from __future__ import annotations

from pydrake.systems.framework import Diagram, OutputPort
from pydrake.systems.primitives import DiscreteTimeDelay, PassThrough, ZeroOrderHold

from hsvs_drake.config import LinkConfig
from hsvs_drake.loop.ports import Wiring
from hsvs_drake.vision.smoothing import MEASUREMENT

# The transport delay is a C++ DiscreteTimeDelay clocked at 1 kHz: 1 ms resolution.
TRANSPORT_TICK_S = 0.001


def add_transport_delay(wiring: Wiring, name: str, port: OutputPort, delay_s: float) -> OutputPort:
    """A C++ DiscreteTimeDelay of `delay_s` (1 ms resolution) after `port`, or the port
    itself for no delay.

    Parameters
    ----------
    wiring : Wiring
        The builder the delay is added to (named `name`).
    name : str
        The delay's name in the diagram.
    port : OutputPort
        What is delayed.
    delay_s : float
        The delay, s (rounded to the 1 ms tick).

    Returns
    -------
    OutputPort
        The delayed signal.
    """
    steps = int(round(delay_s / TRANSPORT_TICK_S))
    if steps == 0:
        return port
    delay = wiring.add(name, DiscreteTimeDelay(TRANSPORT_TICK_S, steps, port.size()))
    wiring.connect(port, delay.get_input_port())
    return delay.get_output_port()


class SerialLink(Diagram):
    """The serial link to the flight controller: hold at its rate, then its delay (see the
    module docstring for the ports)."""

    def __init__(self, link: LinkConfig):
        super().__init__()
        w = Wiring()
        if link.rate_hz > 0:
            first = w.add("link_hold", ZeroOrderHold(1.0 / link.rate_hz, MEASUREMENT.size))
        elif int(round(link.delay_s / TRANSPORT_TICK_S)) > 0:
            first = None
        else:
            first = w.add("link_pass", PassThrough(MEASUREMENT.size))
        if first is None:  # no hold: the delay takes the measurement itself
            steps = int(round(link.delay_s / TRANSPORT_TICK_S))
            first = w.add("link_delay", DiscreteTimeDelay(TRANSPORT_TICK_S, steps, MEASUREMENT.size))
            out = first.get_output_port()
        else:
            out = add_transport_delay(w, "link_delay", first.get_output_port(), link.delay_s)
        w.export_input(first.get_input_port(), "measurement")
        w.export_output(out, "measurement")
        w.build_into(self)
