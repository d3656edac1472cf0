"""`hsvs track`: the simulation's estimator on recorded footage, poses.csv out and, with
--mavlink, VISION_POSITION_ESTIMATE to a flight controller.

The library (`hsvs_drake.io.frames`, `hsvs_drake.io.footage`,
`hsvs_drake.sensors.calibration`) names the input that is wrong (the calibration file,
the fps, the target, ...); this command says it by the option that gave it.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from hsvs_drake.commands.common import EXIT_RUN_FAILED, writable_dir, write_or_rescue
from hsvs_drake.config import ConfigError

if TYPE_CHECKING:  # imported where they run: `hsvs --help` and the other commands skip OpenCV
    from hsvs_drake.io.footage import CameraPose
    from hsvs_drake.io.frames import FootageError, FrameSource
    from hsvs_drake.sensors.calibration import CalibrationError
    from hsvs_drake.sensors.camera_model import CameraModel
    from hsvs_drake.vision.pnp import PnpResult

# The input a library error names -> the argument of `hsvs track` that gave it.
OPTION_OF_INPUT = {
    "calibration": "--calibration",
    "target": "--target",
    "camera pose": "--camera-pose",
    "fps": "--fps",
    "timestamps": "--timestamps",
    "frames": "FRAMES",
}


def _by_option(e: CalibrationError | FootageError) -> ConfigError:
    """The library's one-line error with the input named by the option that gave it."""
    option = OPTION_OF_INPUT.get(e.what)
    return e if option is None else ConfigError(f"{option} {e.subject}: {e.problem}")


def _mavlink_sender(
    args: argparse.Namespace, camera: CameraModel, leds_O: np.ndarray, pose: CameraPose
) -> tuple:
    """(MavlinkOut, on_pose callback) for `hsvs track --mavlink URL`."""
    from hsvs_drake.config import EkfConfig
    from hsvs_drake.io.footage import position_covariance_T
    from hsvs_drake.io.mavlink import MavlinkOut, pose_covariance
    from hsvs_drake.vision.pnp import relative_pose

    try:
        out = MavlinkOut(args.mavlink, pace=not args.no_pace)
    except Exception as e:  # pymavlink raises what its transport raises (OSError, serial, ValueError)
        raise ConfigError(f"--mavlink {args.mavlink}: cannot open it ({type(e).__name__}: {e})") from None
    angle_sigma = EkfConfig().yaw_noise_rad  # the vision angle sigma the EKF assumes

    def on_pose(row: dict, result: PnpResult, estimate: tuple) -> None:
        """Send the accepted frame's pose, with eq 17's position covariance."""
        p_BT, _, R_TB = relative_pose(result.R_CO, result.tvec, pose.p_BC, pose.R_BC)
        cov = position_covariance_T(result, camera, pose, leds_O, args.pixel_sigma)
        out.send(
            row["time_s"],
            -p_BT,
            R_TB,
            pose_covariance(cov if np.all(np.isfinite(cov)) else None, angle_sigma),
        )

    return out, on_pose


def _track(args: argparse.Namespace) -> int:
    """`hsvs track FRAMES ...`: 0, or `EXIT_RUN_FAILED` if --out could not take the
    outputs (they are written elsewhere); bad input as a ConfigError naming the option."""
    from hsvs_drake.io.frames import FootageError
    from hsvs_drake.sensors.calibration import CalibrationError

    try:
        return _track_footage(args)
    except (CalibrationError, FootageError) as e:
        raise _by_option(e) from None


def _track_footage(args: argparse.Namespace) -> int:
    """Check every input, then create --out, run `track` over the frames, write poses.csv
    and say what it found."""
    from hsvs_drake.config import VisionConfig
    from hsvs_drake.io.footage import track, write_poses

    inputs = _inputs(args)
    sender, on_pose = (None, None)
    if args.mavlink is not None:
        sender, on_pose = _mavlink_sender(args, inputs.camera, inputs.leds_O, inputs.pose)
    on_frame: Callable[[float], None] | None = sender.frame if sender else None
    try:
        out = writable_dir(args.out)  # the last check, so that bad input creates no folder
        frames = inputs.frames
        result = track(
            frames, inputs.camera, inputs.times, VisionConfig(), inputs.leds_O, inputs.pose, on_pose, on_frame
        )
        delivery = sender.delivery() if sender is not None else ""
    finally:
        if sender is not None:
            sender.close()
    paths, unwritten = write_or_rescue(
        lambda folder: write_poses(result, folder, with_body=args.camera_pose is not None), out, "track"
    )
    if (
        inputs.target is not None and args.target is None
    ):  # said once the run is through: errors stay one line
        print(
            f"hsvs track: used the plate of {inputs.target}, found beside FRAMES (--target overrides it)",
            file=sys.stderr,
        )
    s = result.summary
    rejected = ", ".join(f"{k} {v}" for k, v in s["rejected"].items()) or "none"
    print(
        f"{frames.path.name}: {s['frames']} frames, {s['valid']} valid, rejected: {rejected};"
        f" {s['fps']:.0f} frames/s ({s['fps_without_decode']:.0f} without decoding)"
        + (f"; {delivery}" if delivery else "")
    )
    for p in paths:
        print(f"  wrote {p}")
    if inputs.claimed is not None:
        print(
            f"hsvs track: FRAMES {frames.path}: the file ended early after {frames.count} of the"
            f" {inputs.claimed} frames its header says (truncated?); poses.csv has those {frames.count}",
            file=sys.stderr,
        )
    if s["frames"] and not s["valid"]:
        print(
            f"hsvs track: every frame was rejected ({rejected}); check --calibration and --target",
            file=sys.stderr,
        )
    if unwritten:
        print(f"hsvs track: {unwritten}", file=sys.stderr)
        return EXIT_RUN_FAILED
    return 0


class _Inputs(NamedTuple):
    """What `hsvs track` reads before it runs, each input checked."""

    camera: CameraModel
    target: Path | None
    leds_O: np.ndarray
    pose: CameraPose
    frames: FrameSource
    times: np.ndarray
    claimed: int | None  # the frames the video's header says, when it holds fewer


def _inputs(args: argparse.Namespace) -> _Inputs:
    """Read and check every input of `hsvs track` (nothing is created yet)."""
    from hsvs_drake.io.footage import CameraPose, claimed_frame_count, load_target, parse_camera_pose
    from hsvs_drake.io.frames import check_paced, first_frame_size, open_frames
    from hsvs_drake.sensors.calibration import load_calibration

    if not (args.pixel_sigma > 0 and args.pixel_sigma < 100):
        raise ConfigError(f"--pixel-sigma {args.pixel_sigma}: must be a pixel noise in px, 0 < sigma < 100")
    if args.mavlink is not None and not args.mavlink.strip():
        raise ConfigError("--mavlink: empty; give a URL such as udpout:127.0.0.1:14550")
    camera = load_calibration(args.calibration)
    target = args.target if args.target is not None else _target_beside(args.frames)
    leds_O = load_target(target)
    pose = parse_camera_pose(args.camera_pose) if args.camera_pose else CameraPose.default()
    frames = open_frames(args.frames)
    size = first_frame_size(frames)
    if size is not None and size != (camera.width, camera.height):
        raise ConfigError(
            f"FRAMES {frames.path}: frames are {size[0]}x{size[1]} px, the calibration is for"
            f" {camera.width}x{camera.height}"
        )
    claimed = claimed_frame_count(frames)
    claimed = claimed if claimed is not None and claimed > frames.count else None
    times = _frame_times(frames.count, claimed, args)
    if args.mavlink is not None and not args.no_pace:
        check_paced(times, args.fps, args.timestamps)
    return _Inputs(camera, target, leds_O, pose, frames, times, claimed)


def _frame_times(count: int, claimed: int | None, args: argparse.Namespace) -> np.ndarray:
    """The times of the `count` frames the video holds; for a video that ends early
    (its header says `claimed`) with --timestamps for every frame the header says, the
    first `count` of those."""
    from hsvs_drake.io.frames import MAX_FRAMES, FootageError, frame_times

    try:
        return frame_times(count, args.fps, args.timestamps)
    except FootageError as e:
        if claimed is None or args.timestamps is None or claimed > MAX_FRAMES:
            raise
        error = e  # the times may be those of every frame the header says
    try:
        return frame_times(claimed, None, args.timestamps)[:count]
    except FootageError:
        raise error from None


def _target_beside(frames: str) -> Path | None:
    """The `<stem>_target.yaml` that `hsvs simulate --video` writes beside FRAMES (a
    video or a folder of frames), or None (then the paper's plate is used)."""
    from hsvs_drake.io.video import companion_paths

    path = Path(frames).absolute()
    beside = companion_paths(path)["target"] if path.name else None
    return beside if beside is not None and beside.is_file() else None


def add_track_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register `hsvs track` in the subcommands `sub`; returns its parser."""
    p = sub.add_parser(
        "track", help="run the estimator on recorded footage; write poses.csv (and send MAVLink)"
    )
    p.add_argument("frames", help="a video OpenCV can read, or a folder of numbered PNG/JPEG frames")
    p.add_argument("--calibration", required=True, help="OpenCV FileStorage YAML (camera_matrix, ...)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument(
        "--target",
        help="target YAML with led_positions_m (default: FRAMES' <stem>_target.yaml beside it, else the paper's plate)",
    )
    times = p.add_mutually_exclusive_group(required=True)
    times.add_argument("--fps", type=float, help="frame rate, Hz (frame k at k / fps)")
    times.add_argument("--timestamps", help="CSV with a time_s column (or one time per line), s")
    p.add_argument(
        "--camera-pose",
        help="X,Y,Z[,ROLL,PITCH,YAW]: the camera in the body (m, deg); adds p_BT columns (write --camera-pose=-0.08,0,0.02 when X is negative)",
    )
    p.add_argument(
        "--mavlink", help="send VISION_POSITION_ESTIMATE to this pymavlink URL, e.g. udpout:127.0.0.1:14550"
    )
    p.add_argument(
        "--no-pace", action="store_true", help="with --mavlink: send as fast as frames are processed"
    )
    p.add_argument("--pixel-sigma", type=float, default=0.05, help="pixel noise for eq 17's covariance, px")
    p.set_defaults(func=_track)
    return p
