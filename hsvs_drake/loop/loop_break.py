"""The loop broken at the position measurement: an excitation added to one axis of p_BT
between the feedback and the cascade, with both sides of the break logged.

    .. pydrake_system::

        name: LoopBreak
        input_ports:
        - relative_state
        output_ports:
        - relative_state

``relative_state`` in is what the feedback (state estimator or truth sampler) returns,
[p_BT (m), v_TB (m/s), q_TB, w_B (rad/s)]; ``relative_state`` out is the same vector with
the excitation e(t) added to p_BT[axis] (everything else passed through), into the
cascade. All C++ blocks: the excitation (``excitation``, a `TrajectorySource` of a
piecewise-linear e(t)), ``excitation_into_state`` (a `MatrixGain` that puts it on the
axis), ``break_sum`` (an `Adder`), and the two sides of the break picked by `MatrixGain`s
and logged by `VectorLogSink`s at a given period: ``log_returned`` (y = p_BT[axis] from the
feedback) and ``log_leaving`` (u = y + e, what the cascade reads).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Context, Diagram
from pydrake.systems.primitives import Adder, MatrixGain, TrajectorySource, VectorLogSink
from pydrake.trajectories import PiecewisePolynomial

from hsvs_drake.geometry.frames import REL_P_BT, RELATIVE_STATE_SIZE
from hsvs_drake.loop.ports import Wiring


class LoopBreak(Diagram):
    """Adds `excitation` (a scalar trajectory, m) to p_BT[axis] of the relative state and
    logs both sides of the break every `log_period_s` (see the module docstring).

    Parameters
    ----------
    excitation : PiecewisePolynomial
        e(t), m, one row.
    axis : int
        0, 1 or 2: the entry of p_BT (in T) the excitation is added to.
    log_period_s : float
        Period of the two logs, s (the position controller's, so each logged sample is
        what the controller reads at its tick).
    """

    def __init__(self, excitation: PiecewisePolynomial, axis: int, log_period_s: float):
        super().__init__()
        w = Wiring()
        entry = REL_P_BT.start + axis
        onto_axis = np.zeros((RELATIVE_STATE_SIZE, 1))
        onto_axis[entry, 0] = 1.0
        pick = np.zeros((1, RELATIVE_STATE_SIZE))
        pick[0, entry] = 1.0
        source = w.add("excitation", TrajectorySource(excitation))
        into_state = w.add("excitation_into_state", MatrixGain(onto_axis))
        total = w.add("break_sum", Adder(2, RELATIVE_STATE_SIZE))
        returned = w.add("pick_returned", MatrixGain(pick))
        leaving = w.add("pick_leaving", MatrixGain(pick))
        self.returned_log = w.add("log_returned", VectorLogSink(1, log_period_s))
        self.leaving_log = w.add("log_leaving", VectorLogSink(1, log_period_s))
        w.connect(source.get_output_port(), into_state.get_input_port())
        w.connect(into_state.get_output_port(), total.get_input_port(1))
        w.export_input(total.get_input_port(0), "relative_state")
        w.builder.ConnectInput("relative_state", returned.get_input_port())
        w.connect(total.get_output_port(), leaving.get_input_port())
        w.connect(returned.get_output_port(), self.returned_log.get_input_port())
        w.connect(leaving.get_output_port(), self.leaving_log.get_input_port())
        w.export_output(total.get_output_port(), "relative_state")
        w.build_into(self)

    def logged(self, root_context: Context) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The two sides of the break as logged.

        Parameters
        ----------
        root_context : Context
            The context of the diagram the break is in, after a simulation.

        Returns
        -------
        t : (N,) ndarray
            Sample times, s.
        returned : (N,) ndarray
            y, p_BT[axis] from the feedback, m.
        leaving : (N,) ndarray
            u = y + e, into the cascade, m.
        """
        y_log = self.returned_log.FindLog(root_context)
        u_log = self.leaving_log.FindLog(root_context)
        return y_log.sample_times(), y_log.data()[0], u_log.data()[0]
