"""The event-schedule floor of the paper's full loop: how fast the same diagram could run
if every Python system cost nothing.

The floor keeps what is C++ in the real diagram — the MultibodyPlant with its Propellers
and motor lag, the target trajectory, the truth feedback's hold, the link's hold and
delay, the IMU's Accelerometer and Gyroscope, the log sinks — and puts in place of each
Python system (camera, estimator, smoothing filter, IMU sampler, EKF, vision feedback,
position, attitude and rate controllers) a C++ ZeroOrderHold with that system's period
and offset and output size, fed by a constant, the rotor thrusts at hover. Same plant,
same integrator, same event times; no Python work. It prints the floor's real-time
factor; `benchmarks/realtime_loop.py` prints the real loop's beside it as a ratio. It
also prints the dispatch floor: the same places taken by Python systems whose periodic
discrete update reads one input and does nothing else, which shows what Drake's dispatch
of plain Python ticks costs (not the abstract-state copies of unrestricted updates, nor
Python output calculations).

    .venv/bin/python benchmarks/floor.py [--duration 10] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, ZeroOrderHold

from hsvs_drake.config import Scenario, load_scenario
from hsvs_drake.estimation.ekf import NOMINAL_SIZE
from hsvs_drake.loop.link import add_transport_delay
from hsvs_drake.loop.ports import Wiring
from hsvs_drake.sensors.camera import FEATURES, FRAME_INFO, SNAPSHOT
from hsvs_drake.sensors.imu import IMU
from hsvs_drake.sim.simulate import configured_simulator
from hsvs_drake.vision.estimator import COUNTERS, SAMPLE
from hsvs_drake.vision.smoothing import MEASUREMENT
from hsvs_drake.world.plant import add_quadrotor

ROOT = Path(__file__).resolve().parents[1]


def python_system_schedule(s: Scenario) -> list[tuple[str, float, float, int]]:
    """(name, period s, offset s, output size) of each Python system of the full loop."""
    c, v, ctl = s.camera, s.vision, s.controller
    cam, imu = 1.0 / c.rate_hz, 1.0 / s.imu.rate_hz
    return [
        ("camera", cam, 0.0, FEATURES.size + FRAME_INFO.size + SNAPSHOT.size),
        ("vision_estimator", cam, v.processing_delay_s, SAMPLE.size + COUNTERS.size),
        ("smoothing_filter", cam, v.processing_delay_s, MEASUREMENT.size),
        ("imu", imu, 0.0, IMU.size),
        ("ekf", imu, 0.0, 2 * NOMINAL_SIZE + 3),
        ("vision_ekf_feedback", 1.0 / ctl.position_rate_hz, 0.0, 16),
        ("position_controller", 1.0 / ctl.position_rate_hz, 0.0, 8),
        ("attitude_controller", 1.0 / ctl.attitude_rate_hz, 0.0, 3),
        ("rate_controller", 1.0 / ctl.rate_rate_hz, 0.0, 4),
    ]


class PythonNoOp(LeafSystem):
    """A Python system that does nothing on a periodic tick but read its input: what
    Drake's dispatch of a Python callback costs, without the callback's work."""

    def __init__(self, period: float, offset: float, initial: np.ndarray):
        super().__init__()
        self._u = self.DeclareVectorInputPort("u", len(initial))
        self._x = self.DeclareDiscreteState(np.asarray(initial, dtype=float))
        self.DeclareStateOutputPort("y", self._x)
        self.DeclarePeriodicDiscreteUpdateEvent(period, offset, self._tick)

    def _tick(self, context, discrete_state) -> None:
        self._u.Eval(context)


def build_floor(s: Scenario, python: bool = False):
    """The floor diagram for scenario `s` (see the module docstring); with `python`, each
    Python system's place is taken by a `PythonNoOp` instead of a C++ hold (the dispatch
    floor: Python no-op ticks in the same places)."""
    builder = DiagramBuilder()
    quad = add_quadrotor(builder, s.vehicle)
    hover = np.full(4, s.vehicle.hover_thrust_per_rotor_n())
    holds = {}
    for name, period, offset, size in python_system_schedule(s):
        value = hover if name == "rate_controller" else np.zeros(size)
        source = builder.AddSystem(ConstantVectorSource(value))
        hold = builder.AddNamedSystem(
            name, PythonNoOp(period, offset, value) if python else ZeroOrderHold(period, size, offset)
        )
        builder.Connect(source.get_output_port(), hold.get_input_port())
        holds[name] = hold
    builder.Connect(holds["rate_controller"].get_output_port(), quad.motor_lag.get_input_port())
    # The link as in the real diagram: its C++ hold and transport delay.
    port = holds["smoothing_filter"].get_output_port()
    if s.link.rate_hz > 0:
        link_hold = builder.AddNamedSystem("link_hold", ZeroOrderHold(1.0 / s.link.rate_hz, MEASUREMENT.size))
        builder.Connect(port, link_hold.get_input_port())
        port = link_hold.get_output_port()
    add_transport_delay(Wiring(builder), "link_delay", port, s.link.delay_s)
    truth = builder.AddNamedSystem("truth_feedback", ZeroOrderHold(1.0 / s.truth_feedback.rate_hz, 13))
    builder.Connect(
        builder.AddSystem(ConstantVectorSource(np.zeros(13))).get_output_port(), truth.get_input_port()
    )
    period = 1.0 / s.simulation.log_rate_hz
    LogVectorOutput(quad.plant.get_state_output_port(), builder, period)
    for name in ("vision_ekf_feedback", "position_controller", "rate_controller", "ekf"):
        LogVectorOutput(holds[name].get_output_port(), builder, period)
    return builder.Build()


def real_time_factor(diagram, s: Scenario, duration: float) -> float:
    simulator = configured_simulator(diagram, s.simulation)
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(duration)
    return duration / (time.perf_counter() - start)


def floor_factor(duration: float, repeats: int, python: bool = False) -> float:
    """Median real-time factor of the floor of `diagrams/position_hold.yaml` (with
    `python`, of the dispatch floor)."""
    s = load_scenario(ROOT / "diagrams" / "position_hold.yaml")
    return statistics.median(real_time_factor(build_floor(s, python), s, duration) for _ in range(repeats))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rtf = floor_factor(args.duration, args.repeats)
    print(f"event-schedule floor of the full loop (C++ plant, no Python work): {rtf:.1f}x real time")
    rtf_py = floor_factor(args.duration, args.repeats, python=True)
    print(
        f"dispatch floor (Python no-op ticks in the same places): {rtf_py:.1f}x real time; "
        f"{rtf / rtf_py:.2f}x the floor's time"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
