"""Typed seams: every vector port of the loop carries a named layout, and the loop's
assembly refuses a connection that joins two different ones.

Drake checks only that two connected vector ports have the same size, and several of
our 13-vectors have the same size but not the same meaning (the plant's state
[q_WB, p_WB, w_WB, v_WB] and the controllers' relative state [p_BT, v_TB, q_TB, w_B]).
A port's layout is named by its port name — the name is the interface blocks are
swapped by — with a few overrides for Drake's own blocks, whose port names are generic
(the plant's ``state``, a sensor's ``measurement``). Pass-through blocks (holds, delays)
carry the layout of what feeds them.

`Wiring` wraps a DiagramBuilder: `add` adds a system by name, `connect` checks the two
ports' layouts before connecting, `export_input` / `export_output` keep the port's name.
The check fails closed: a port with a layout may only be fed by a port whose layout is
known and the same; a generic Drake output that feeds one (a source, a gain) is given its
layout with `declare`. Only connections between two ports without a layout (Drake's own
blocks among themselves) go unchecked.
"""

from __future__ import annotations

from pydrake.systems.framework import Diagram, DiagramBuilder, InputPort, OutputPort, System

# Port name -> layout name. The same name on two systems means the same vector.
PORT_LAYOUTS: dict[str, str] = {
    "plant_state": "plant_state",  # [q_WB, p_WB (m), w_WB (rad/s), v_WB (m/s)], in W
    "target_state": "target_state",  # [p_WO (m), v_WO (m/s), a_WO (m/s²)], in W
    "relative_state": "relative_state",  # [p_BT (m), v_TB (m/s), q_TB, w_B (rad/s)]
    "truth_state": "relative_state",
    "features": "features",
    "frame_info": "frame_info",
    "snapshot": "snapshot",
    "sample": "sample",  # one frame's PnP result (vision.estimator.SAMPLE)
    "measurement": "measurement",  # the smoothed vision measurement (vision.smoothing.MEASUREMENT)
    "vision": "measurement",
    "counters": "counters",
    "imu": "imu",  # [f_B (m/s²), w_B (rad/s)]
    "estimate": "ekf_nominal",  # the EKF's nominal state [p, v, q, b_a, b_g] in T
    "velocity_W": "velocity_W",
    "baro": "height",
    "height": "height",
    "setpoint": "setpoint",
    "attitude_setpoint": "attitude_setpoint",
    "rate_setpoint": "rate_setpoint",
    "body_rates": "body_rates",
    "rate_gyro": "body_rates",
    "gyro": "body_rates",
    "rotor_thrust_cmd": "rotor_thrust",
    "target_lost": "target_lost",
    "thrust_T": "thrust_T",
    "wind_W": "wind_W",
    "specific_force": "specific_force",
    "angular_velocity": "body_rates",
}

# Drake's blocks name their ports generically: (system type, port name) -> layout name.
TYPE_OVERRIDES: dict[tuple[str, str], str] = {
    ("MultibodyPlant", "state"): "plant_state",
    ("Gyroscope", "measurement"): "body_rates",
    ("Accelerometer", "measurement"): "specific_force",
    ("FirstOrderLowPassFilter", "u0"): "rotor_thrust",  # the motor lag
}

# Blocks whose output carries the layout of their (single) input.
PASS_THROUGH = frozenset({"ZeroOrderHold", "DiscreteTimeDelay", "PassThrough"})


class WiringError(ValueError):
    """A connection that joins ports of different layouts."""


def _type_name(system: System) -> str:
    return type(system).__name__.split("_[")[0]  # Drake's templates print as Name_[float]


def _describe(port: InputPort | OutputPort) -> str:
    return f"{port.get_system().get_name()}.{port.get_name()}"


def _key(port: InputPort | OutputPort) -> tuple[str, int]:
    # By name (unique within a builder): pydrake may hand a C++ system back as a new object.
    return port.get_system().get_name(), int(port.get_index())


class Wiring:
    """A DiagramBuilder whose connections are checked for matching layouts."""

    def __init__(self, builder: DiagramBuilder | None = None):
        self.builder = builder or DiagramBuilder()
        self._declared: dict[tuple[str, int], str] = {}  # outputs given a layout: (system, port) -> layout

    def add(self, name: str, system: System) -> System:
        """Add `system` under `name` (every system of the loop is named)."""
        return self.builder.AddNamedSystem(name, system)

    def layout_of(self, port: InputPort | OutputPort) -> str | None:
        """The port's layout name, or None for a port that carries no named layout."""
        system, name = port.get_system(), port.get_name()
        if isinstance(port, OutputPort) and _key(port) in self._declared:
            return self._declared[_key(port)]
        if _type_name(system) == "MultibodyPlant" and name.endswith("state"):
            return "plant_state"  # `state` and the model instance's `..._state`: one free body
        return TYPE_OVERRIDES.get((_type_name(system), name)) or PORT_LAYOUTS.get(name)

    def declare(self, port: OutputPort, layout: str) -> OutputPort:
        """Give a generic output (a Drake source, gain or hold) the layout it carries."""
        self._declared[_key(port)] = layout
        return port

    def connect(self, src: OutputPort, dst: InputPort) -> None:
        """Connect `src` to `dst`; raise WiringError if they carry different layouts."""
        a, b = self.layout_of(src), self.layout_of(dst)
        if b is not None and a != b:
            what = f"({a})" if a else "(no named layout: give it one with Wiring.declare)"
            raise WiringError(
                f"cannot connect {_describe(src)} {what} to {_describe(dst)} ({b}): they carry different vectors"
            )
        self.builder.Connect(src, dst)
        system = dst.get_system()
        if a is not None and _type_name(system) in PASS_THROUGH:
            self.declare(system.get_output_port(0), a)

    def export_input(
        self, port: InputPort, name: str | None = None, also: tuple[InputPort, ...] = ()
    ) -> None:
        """Export `port` of the diagram being built (under its own name by default), and
        feed the same input to the ports `also`, which must carry the same layout."""
        name = name or port.get_name()
        for other in also:
            if self.layout_of(other) != self.layout_of(port):
                raise WiringError(
                    f"cannot feed {_describe(port)} ({self.layout_of(port)}) and {_describe(other)} "
                    f"({self.layout_of(other)}) from one input {name!r}"
                )
        self.builder.ExportInput(port, name)
        for other in also:
            self.builder.ConnectInput(name, other)

    def export_output(self, port: OutputPort, name: str | None = None) -> None:
        """Export `port` of the diagram being built, under its own name by default."""
        self.builder.ExportOutput(port, name or port.get_name())

    def build_into(self, diagram: Diagram) -> None:
        """Build the sub-diagram into `diagram` (a Diagram subclass's __init__)."""
        self.builder.BuildInto(diagram)
