"""The PX4-style cascaded controller of the paper's Figure 9 as one sub-diagram: setpoint →
position controller (eq 6-12) → attitude controller (eq 13-15) → rate controller and
mixer.

    .. pydrake_system::

        name: Cascade
        input_ports:
        - relative_state
        - target_lost
        - body_rates
        output_ports:
        - rotor_thrust_cmd
        - attitude_setpoint
        - thrust_T

``relative_state`` is [p_BT (m), v_TB (m/s), q_TB, w_B (rad/s)] (position and attitude
controllers read it); ``target_lost`` (1 while lost) may stay unconnected (truth
feedback); ``body_rates`` the gyro's w_B (rad/s) for the rate loop; ``rotor_thrust_cmd``
the four rotor thrusts, N. Blocks: ``setpoint`` (C++ `ConstantVectorSource`,
[p_BT (m), yaw (rad)]), ``position_controller``, ``attitude_controller``,
``rate_controller``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from pydrake.systems.framework import Diagram
from pydrake.systems.primitives import ConstantVectorSource

from hsvs_drake.config import Scenario
from hsvs_drake.control import AttitudeController, PositionController, RateController
from hsvs_drake.loop.blocks import BlockFactory, make_block
from hsvs_drake.loop.ports import Wiring


class Cascade(Diagram):
    """Setpoint, position, attitude and rate controllers (see the module docstring for
    the ports); `position`, `attitude` and `rate` are the blocks."""

    def __init__(self, scenario: Scenario, blocks: Mapping[str, BlockFactory] | None = None):
        super().__init__()
        w = Wiring()
        sp, k, v = scenario.setpoint, scenario.controller, scenario.vehicle
        setpoint = w.add("setpoint", ConstantVectorSource(np.array([*sp.p_BT_m, math.radians(sp.yaw_deg)])))
        stocks = {
            "position_controller": PositionController(k, v),
            "attitude_controller": AttitudeController(k, v.hover_thrust_n()),
            "rate_controller": RateController(k, v),
        }
        built = {
            name: w.add(name, make_block(name, scenario, stock, blocks)) for name, stock in stocks.items()
        }
        self.position = built["position_controller"]
        self.attitude = built["attitude_controller"]
        self.rate = built["rate_controller"]
        w.connect(w.declare(setpoint.get_output_port(), "setpoint"), self.position.GetInputPort("setpoint"))
        w.connect(
            self.position.GetOutputPort("attitude_setpoint"), self.attitude.GetInputPort("attitude_setpoint")
        )
        w.connect(self.attitude.GetOutputPort("rate_setpoint"), self.rate.GetInputPort("rate_setpoint"))
        # One exported input feeds both controllers that read the relative state.
        w.export_input(
            self.position.GetInputPort("relative_state"), also=(self.attitude.GetInputPort("relative_state"),)
        )
        w.export_input(self.position.GetInputPort("target_lost"))
        w.export_input(self.rate.GetInputPort("body_rates"))
        w.export_output(self.rate.GetOutputPort("rotor_thrust_cmd"))
        w.export_output(self.position.GetOutputPort("attitude_setpoint"))
        w.export_output(self.position.GetOutputPort("thrust_T"))
        w.build_into(self)
