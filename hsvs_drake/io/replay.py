"""A run as a 3-D replay in the browser: a self-contained Meshcat recording (replay.html).

The scene is drawn from the run's log after the simulation, so it costs the run nothing
while it simulates: the quadrotor with its four rotors and the camera's frustum, the LED
plate with its LEDs, a ghost of the setpoint pose, and the trails of the vehicle and the
target; an animation plays them over the whole run. `Meshcat.StaticHtml()` inlines
Meshcat's JavaScript, so the file opens from disk with no server and no network.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
from pydrake.geometry import Box, Cylinder, Meshcat, MeshcatAnimation, MeshcatParams, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix

from hsvs_drake.config import Scenario
from hsvs_drake.geometry.frames import R_WO_from_yaw, R_WT_from_R_WO, quat_to_matrix, rot_z
from hsvs_drake.io.files import replace_file
from hsvs_drake.sensors.camera_model import R_BC, CameraModel
from hsvs_drake.sim.results import SimulationResult
from hsvs_drake.world.plant import rotor_positions

ROOT = "/hsvs"
FRAMES_PER_SECOND = 30  # replay frames per simulated second (the browser plays them in real time)
FRUSTUM_DEPTH_M = 0.35  # m, how far the drawn frustum reaches
ROTOR_RADIUS_M = 0.0635  # m, a 5" propeller disc
_ROTOR = Rgba(0.15, 0.15, 0.15, 0.6)
_BODY = Rgba(0.2, 0.35, 0.8, 1.0)
_GHOST = Rgba(0.2, 0.8, 0.3, 0.35)
_PLATE = Rgba(0.1, 0.1, 0.1, 1.0)
_LED = Rgba(1.0, 0.2, 0.1, 1.0)
_FRUSTUM = Rgba(0.95, 0.75, 0.1, 1.0)
_TRAIL = Rgba(0.2, 0.35, 0.8, 1.0)
_TARGET_TRAIL = Rgba(0.8, 0.2, 0.1, 1.0)


def _add_quadrotor(meshcat: Meshcat, path: str, scenario: Scenario, color: Rgba, frustum: bool) -> None:
    """Body, two arms and four rotor discs in B (FLU); with `frustum`, the camera's."""
    arm = scenario.vehicle.arm_length_m
    meshcat.SetObject(f"{path}/body", Box(0.09, 0.05, 0.035), color)
    for i, angle in enumerate((math.pi / 4, -math.pi / 4)):
        meshcat.SetObject(f"{path}/arm{i}", Box(2.0 * arm, 0.012, 0.008), color)
        meshcat.SetTransform(f"{path}/arm{i}", RigidTransform(RotationMatrix.MakeZRotation(angle), [0, 0, 0]))
    for i, (x, y) in enumerate(rotor_positions(arm)):
        meshcat.SetObject(
            f"{path}/rotor{i + 1}", Cylinder(ROTOR_RADIUS_M, 0.004), _ROTOR if frustum else color
        )
        meshcat.SetTransform(f"{path}/rotor{i + 1}", RigidTransform([x, y, 0.02]))
    if frustum:
        _add_frustum(meshcat, f"{path}/camera", scenario)


def _add_frustum(meshcat: Meshcat, path: str, scenario: Scenario) -> None:
    """The camera's field of view as four edges and the far rectangle, in C then placed at X_BC."""
    model = CameraModel.from_config(scenario.camera)
    corners_px = [
        (0.0, 0.0),
        (model.width - 1.0, 0.0),
        (model.width - 1.0, model.height - 1.0),
        (0.0, model.height - 1.0),
    ]
    far = np.array([[(u - model.cx) / model.fx, (v - model.cy) / model.fy, 1.0] for u, v in corners_px]).T
    far *= FRUSTUM_DEPTH_M
    starts = np.concatenate([np.zeros((3, 4)), far], axis=1)
    ends = np.concatenate([far, np.roll(far, -1, axis=1)], axis=1)
    meshcat.SetLineSegments(path, starts, ends, 2.0, _FRUSTUM)
    meshcat.SetTransform(path, RigidTransform(RotationMatrix(R_BC), list(scenario.camera.p_BC_m)))


def _add_plate(meshcat: Meshcat, path: str, leds_O: np.ndarray) -> None:
    """The plate (in O: LEDs in its xy plane, normal O_z towards the camera) and its LEDs."""
    lo, hi = leds_O.min(axis=0), leds_O.max(axis=0)
    size = hi - lo + np.array([0.05, 0.05, 0.0])
    meshcat.SetObject(f"{path}/plate", Box(size[0], size[1], 0.006), _PLATE)
    meshcat.SetTransform(f"{path}/plate", RigidTransform((lo + hi) / 2.0 - np.array([0.0, 0.0, 0.004])))
    for i, p in enumerate(leds_O):
        meshcat.SetObject(f"{path}/led{i + 1}", Sphere(0.009), _LED)
        meshcat.SetTransform(f"{path}/led{i + 1}", RigidTransform(p))


def _column(log: dict, pattern: str, axes: str = "xyz") -> np.ndarray:
    return np.column_stack([log[pattern.format(a)] for a in axes])


def replay_frames(t: np.ndarray, frames_per_second: int = FRAMES_PER_SECOND) -> np.ndarray:
    """Indices into the log's samples nearest each replay frame, from the first to the last.

    Parameters
    ----------
    t : (N,) ndarray
        The log's sample times, s (increasing).
    frames_per_second : int
        Replay frames per simulated second.

    Returns
    -------
    (M,) ndarray of int
        For replay frame k (time t[0] + k / fps), the index of the last sample at or before it.
    """
    times = (
        t[0] + np.arange(int(math.floor((t[-1] - t[0]) * frames_per_second + 1e-9)) + 1) / frames_per_second
    )
    return np.clip(np.searchsorted(t, times + 1e-9, side="right") - 1, 0, len(t) - 1)


def build_replay(result: SimulationResult, meshcat: Meshcat) -> MeshcatAnimation:
    """Draw the run's scene on `meshcat` and set its animation; returns the animation.

    Parameters
    ----------
    result : SimulationResult
        A finished run (its log has p_WB_*, q_WB_*, p_WO_*, p_WB_sp_*).
    meshcat : Meshcat
        Where to draw (objects go under "/hsvs").

    Returns
    -------
    MeshcatAnimation
        The animation set on `meshcat` (FRAMES_PER_SECOND frames per simulated second).
    """
    scenario, log = result.scenario, result.log
    t = log["time"]
    p_WB, q_WB = _column(log, "p_WB_{}"), _column(log, "q_WB_{}", "wxyz")
    p_WO, p_WB_sp = _column(log, "p_WO_{}"), _column(log, "p_WB_sp_{}")
    R_WO = R_WO_from_yaw(math.radians(scenario.target.yaw_deg))
    R_W_sp = RotationMatrix(R_WT_from_R_WO(R_WO) @ rot_z(math.radians(scenario.setpoint.yaw_deg)))

    meshcat.Delete(ROOT)
    meshcat.SetProperty("/Grid", "visible", True)
    _add_quadrotor(meshcat, f"{ROOT}/quadrotor", scenario, _BODY, frustum=True)
    _add_quadrotor(meshcat, f"{ROOT}/setpoint", scenario, _GHOST, frustum=False)
    _add_plate(meshcat, f"{ROOT}/target", np.asarray(scenario.target.led_positions_m, float))
    meshcat.SetLine(f"{ROOT}/trail/vehicle", p_WB.T.copy(), 2.0, _TRAIL)
    meshcat.SetLine(f"{ROOT}/trail/target", p_WO.T.copy(), 2.0, _TARGET_TRAIL)

    animation = MeshcatAnimation(FRAMES_PER_SECOND)
    for frame, k in enumerate(replay_frames(t)):
        R_WB = RotationMatrix(quat_to_matrix(q_WB[k] / np.linalg.norm(q_WB[k])))
        animation.SetTransform(frame, f"{ROOT}/quadrotor", RigidTransform(R_WB, p_WB[k]))
        animation.SetTransform(frame, f"{ROOT}/setpoint", RigidTransform(R_W_sp, p_WB_sp[k]))
        animation.SetTransform(frame, f"{ROOT}/target", RigidTransform(RotationMatrix(R_WO), p_WO[k]))
    meshcat.SetAnimation(animation)
    # Look at the plate from behind and above the vehicle's start.
    centre = 0.5 * (p_WB[0] + p_WO[0])
    back = R_W_sp.matrix() @ np.array([-1.2, -0.6, 0.5])
    meshcat.SetCameraPose(centre + back, centre)
    return animation


def write_replay(result: SimulationResult, path: str | Path) -> Path:
    """Write the run's replay as one self-contained HTML file.

    Parameters
    ----------
    result : SimulationResult
        A finished run.
    path : str or Path
        The file to write (replaced atomically).

    Returns
    -------
    Path
        The file written.
    """
    # A Meshcat instance serves on loopback only while this function runs; its "listening
    # at" line would only mislead, since the replay is the file.
    drake_log = logging.getLogger("drake")
    level = drake_log.level
    drake_log.setLevel(logging.WARNING)
    try:
        meshcat = Meshcat(MeshcatParams(host="localhost", show_stats_plot=False))
    finally:
        drake_log.setLevel(level)
    build_replay(result, meshcat)
    path = Path(path)
    replace_file(path, meshcat.StaticHtml())
    return path
