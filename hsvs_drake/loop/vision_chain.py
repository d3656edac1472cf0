"""The vision chain of the paper's Figure 7 as one sub-diagram: camera → LED detection and
PnP → smoothing (eq 5) → transport delay to the flight controller's side.

    .. pydrake_system::

        name: VisionChain
        input_ports:
        - plant_state
        - target_state
        output_ports:
        - measurement
        - counters
        - image
        - features
        - frame_info
        - snapshot

``measurement`` is the smoothed vision measurement (`hsvs_drake.vision.smoothing.MEASUREMENT`:
p_BT in T (m), yaw (rad), capture time, …) after the transport delay; ``counters`` the
estimator's frame counters; the camera's own outputs (``image`` in image mode) are
exported for the video recorder. Blocks: ``camera`` (the true camera: true mounting,
intrinsics and LEDs), ``vision_estimator`` and ``smoothing_filter`` (the nominal model),
``transport_delay`` (C++ `DiscreteTimeDelay`, absent for no delay).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from pydrake.systems.framework import Diagram

from hsvs_drake.config import Scenario
from hsvs_drake.loop.blocks import BlockFactory, make_block
from hsvs_drake.loop.link import add_transport_delay
from hsvs_drake.loop.ports import Wiring
from hsvs_drake.sensors.camera import Camera, TrueCamera
from hsvs_drake.vision.estimator import VisionEstimator
from hsvs_drake.vision.smoothing import SmoothingFilter
from hsvs_drake.world.uncertainty import TrueWorld


class VisionChain(Diagram):
    """Camera, vision estimator, smoothing filter and transport delay (see the module
    docstring for the ports); `camera`, `estimator` and `smoothing` are the blocks."""

    def __init__(
        self,
        scenario: Scenario,
        R_WO: np.ndarray,
        world: TrueWorld,
        blocks: Mapping[str, BlockFactory] | None = None,
    ):
        super().__init__()
        cam_cfg, vis = scenario.camera, scenario.vision
        true_camera = TrueCamera(
            world.camera_model,
            np.asarray(world.camera.p_BC_m),
            world.R_BC,
            world.led_positions_O,
            # Only the EKF reads a frame's stamp against its own clock; the vision-only
            # path reads stamp differences, which a constant offset leaves as they are
            # but for rounding (config.activity refuses the field there).
            world.camera_time_offset_s if scenario.feedback == "vision_ekf" else 0.0,
        )
        w = Wiring()
        stock = Camera(cam_cfg, R_WO, scenario.simulation.seed, true_camera)
        self.camera = w.add("camera", make_block("camera", scenario, stock, blocks))
        stock = VisionEstimator(cam_cfg, vis, np.asarray(scenario.target.led_positions_m, float))
        self.estimator = w.add("vision_estimator", make_block("vision_estimator", scenario, stock, blocks))
        stock = SmoothingFilter(vis, cam_cfg.rate_hz)
        self.smoothing = w.add("smoothing_filter", make_block("smoothing_filter", scenario, stock, blocks))
        view = "image" if cam_cfg.mode == "image" else "features"
        w.connect(self.camera.GetOutputPort(view), self.estimator.GetInputPort(view))
        w.connect(self.camera.GetOutputPort("frame_info"), self.estimator.GetInputPort("frame_info"))
        w.connect(self.estimator.GetOutputPort("sample"), self.smoothing.GetInputPort("sample"))
        measurement = add_transport_delay(
            w, "transport_delay", self.smoothing.GetOutputPort("measurement"), vis.transport_delay_s
        )
        for name in ("plant_state", "target_state"):
            w.export_input(self.camera.GetInputPort(name), name)
        w.export_output(measurement, "measurement")
        w.export_output(self.estimator.GetOutputPort("counters"), "counters")
        for i in range(self.camera.num_output_ports()):
            w.export_output(self.camera.get_output_port(i))
        w.build_into(self)
