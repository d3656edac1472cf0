"""A worked example for `--blocks`: the stock rate controller reading its gyro through a
notch and a low-pass filter (as PX4's IMU_GYRO_NF0_FRQ and IMU_GYRO_CUTOFF filter the
rates its rate PID reads, the D term included).

    hsvs simulate diagrams/position_hold_truth.yaml --blocks examples/notch_rate_controller.py --out out/
    hsvs margins diagrams/position_hold_truth.yaml --blocks examples/notch_rate_controller.py --out out/

The block is a Diagram: a discrete-time Drake `LinearSystem` at the rate controller's
own period (a 2nd-order Butterworth low-pass at `CUTOFF_HZ` in series with a notch at
`NOTCH_HZ`, the same filter on each body axis) between the ``body_rates`` input and the
stock controller; ``rate_setpoint`` and ``rotor_thrust_cmd`` are the stock's own. The
margins come from the filter's own state-space model, as the loop runs it.
"""

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder, System
from pydrake.systems.primitives import LinearSystem
from scipy import signal

CUTOFF_HZ = 80.0  # Hz, the low-pass's -3 dB frequency
NOTCH_HZ = 150.0  # Hz, the notch's centre (a frame or rotor mode, say)
NOTCH_Q = 3.0  # -, the notch's quality factor (centre / -3 dB width)
AXES = 3  # body rates: roll, pitch, yaw


def gyro_filter(rate_hz: float) -> LinearSystem:
    """The low-pass and notch in series on each of the three body rates, sampled at rate_hz.

    Parameters
    ----------
    rate_hz : float
        The rate controller's rate, Hz (the filter's sample rate).

    Returns
    -------
    LinearSystem
        Discrete-time, period 1/rate_hz, 3 inputs (rad/s) to 3 outputs (rad/s), unit DC gain.
    """
    b_lp, a_lp = signal.butter(2, CUTOFF_HZ, fs=rate_hz)
    b_n, a_n = signal.iirnotch(NOTCH_HZ, NOTCH_Q, fs=rate_hz)
    A, B, C, D = signal.tf2ss(np.convolve(b_lp, b_n), np.convolve(a_lp, a_n))
    eye = np.eye(AXES)
    return LinearSystem(np.kron(eye, A), np.kron(eye, B), np.kron(eye, C), np.kron(eye, D), 1.0 / rate_hz)


def notch_rate_controller(scenario, stock: System) -> Diagram:
    """The stock rate controller with its ``body_rates`` through `gyro_filter`.

    Parameters
    ----------
    scenario : Scenario
        The scenario the loop is built for (its rate controller's rate samples the filter).
    stock : System
        The stock rate controller built for it.

    Returns
    -------
    Diagram
        With the stock controller's input and output ports, by name.
    """
    b = DiagramBuilder()
    controller = b.AddNamedSystem("stock", stock)
    gyro = b.AddNamedSystem("gyro_filter", gyro_filter(scenario.controller.rate_rate_hz))
    b.Connect(gyro.get_output_port(), controller.GetInputPort("body_rates"))
    b.ExportInput(gyro.get_input_port(), "body_rates")
    for i in range(controller.num_input_ports()):
        port = controller.get_input_port(i)
        if port.get_name() != "body_rates":
            b.ExportInput(port, port.get_name())
    for i in range(controller.num_output_ports()):
        port = controller.get_output_port(i)
        b.ExportOutput(port, port.get_name())
    return b.Build()


BLOCKS = {"rate_controller": notch_rate_controller}
