"""The controllers' state feedback as one sub-diagram: what turns the vision measurement
(and the IMU and barometer) into the relative state the cascade flies on.

With ``feedback: vision_ekf`` (the paper's loop):

    .. pydrake_system::

        name: StateEstimator (vision_ekf)
        input_ports:
        - vision
        - imu
        - baro
        output_ports:
        - relative_state
        - target_lost
        - estimate
        - velocity_W
        - stats

blocks ``ekf`` (`EkfSystem`: the error-state EKF at the IMU rate) and
``vision_ekf_feedback`` (`VisionEkfFeedback`: position from vision, velocity and attitude
from the EKF, the target-lost failsafe). ``baro`` exists only with a barometer
(``baro.rate_hz > 0``); it feeds the EKF and the failsafe's escalation.

With ``feedback: vision``: inputs ``measurement`` and ``truth_state`` (the true relative
state, from which only the body rates and attitude are taken), outputs
``relative_state`` and ``target_lost``; one block, ``vision_feedback``.
"""

from __future__ import annotations

from collections.abc import Mapping

from pydrake.systems.framework import Diagram

from hsvs_drake.config import Scenario, ekf_horizon_s
from hsvs_drake.estimation.ekf_system import EkfSystem
from hsvs_drake.feedback.failsafe import Drag
from hsvs_drake.feedback.vision_ekf_feedback import Escalation, VisionEkfFeedback
from hsvs_drake.feedback.vision_feedback import VisionFeedback
from hsvs_drake.loop.blocks import BlockFactory, make_block
from hsvs_drake.loop.ports import Wiring


class StateEstimator(Diagram):
    """EKF + vision-EKF feedback (``vision_ekf``), or the vision feedback (``vision``);
    see the module docstring for the ports. `ekf` is the EKF block (None without one)."""

    def __init__(self, scenario: Scenario, blocks: Mapping[str, BlockFactory] | None = None):
        super().__init__()
        w = Wiring()
        k = scenario.controller
        self.ekf = None
        if scenario.feedback == "vision":
            feedback = w.add(
                "vision_feedback",
                VisionFeedback(
                    k.position_rate_hz, scenario.vision.velocity_filter_hz, scenario.target_lost.timeout_s
                ),
            )
            for name in ("measurement", "truth_state"):
                w.export_input(feedback.GetInputPort(name))
        else:
            stock = EkfSystem(scenario.imu, scenario.ekf, ekf_horizon_s(scenario), scenario.baro)
            self.ekf = w.add("ekf", make_block("ekf", scenario, stock, blocks))
            feedback = w.add(
                "vision_ekf_feedback", _vision_ekf_feedback(scenario, self.ekf.HasInputPort("baro"))
            )
            w.connect(self.ekf.GetOutputPort("estimate"), feedback.GetInputPort("estimate"))
            w.connect(self.ekf.GetOutputPort("velocity_W"), feedback.GetInputPort("velocity_W"))
            # One exported input feeds both systems that read it.
            for name in ("vision", "imu"):
                w.export_input(self.ekf.GetInputPort(name), also=(feedback.GetInputPort(name),))
            if self.ekf.HasInputPort("baro"):
                w.export_input(self.ekf.GetInputPort("baro"), also=(feedback.GetInputPort("baro"),))
            for name in ("estimate", "velocity_W", "stats"):
                w.export_output(self.ekf.GetOutputPort(name))
        for name in ("relative_state", "target_lost"):
            w.export_output(feedback.GetOutputPort(name))
        w.build_into(self)


def _vision_ekf_feedback(scenario: Scenario, has_baro: bool) -> VisionEkfFeedback:
    """The vision-EKF feedback with the failsafe's drag model and, with a barometer, its
    escalation (`TargetLostConfig`, the position gains and speed limit)."""
    k, v, lost = scenario.controller, scenario.vehicle, scenario.target_lost
    drag = Drag(v.mass_kg, v, scenario.wind.air_density_kgm3) if v.has_drag() else None
    escalation = None
    if has_baro:
        escalation = Escalation(
            after_s=lost.escalate_after_s,
            descent_rate=lost.descent_rate_mps,
            safe_height=lost.safe_height_m,
            kp=tuple(k.kp_position),
            max_velocity_xy=k.max_velocity_xy_mps,
            baro_bandwidth=scenario.baro.bandwidth_rad_s,
        )
    return VisionEkfFeedback(k.position_rate_hz, scenario.position_source, lost.timeout_s, drag, escalation)
