"""Throughput of the vision estimator on 648×488 noisy frames, one core.

Prints frames per second and p50/p99 latency for: rendering a frame (the camera model),
detection alone (full frame and tracking), and detection + PnP + moving average (the
estimator's work per frame), over a sequence of frames of a slowly moving UAV. Also the
paper-faithful reference of OpenCV's cornerHarris over the whole frame.

    .venv/bin/python benchmarks/estimator.py [--frames 2000]
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import cv2
import numpy as np

from hsvs_drake.config import CameraConfig, VisionConfig
from hsvs_drake.geometry.frames import R_WO_from_yaw, rot_z
from hsvs_drake.sensors.camera_model import CameraModel, led_positions_C
from hsvs_drake.sensors.renderer import render_frame
from hsvs_drake.vision import detect_leds, moving_average, relative_pose, solve_pnp


def frames(n: int, cam: CameraConfig, model: CameraModel) -> list[np.ndarray]:
    """A UAV drifting around the hold point at 350 Hz: 1 cm and 3° circles."""
    p_WO = np.array([0.0, 0.0, 1.5])
    out = []
    for k in range(n):
        t = k / 350.0
        p_BT = np.array([0.6 + 0.01 * math.sin(t), 0.1 + 0.01 * math.cos(t), 0.1])
        R_WB = rot_z(math.radians(3) * math.sin(0.5 * t))
        p_CL = led_positions_C((R_WB, p_WO - p_BT), p_WO, R_WO_from_yaw(0.0), np.array(cam.p_BC_m))
        out.append(p_CL)
    return out


def timed(fn, items) -> np.ndarray:
    times = np.empty(len(items))
    for i, x in enumerate(items):
        t0 = time.perf_counter()
        fn(x)
        times[i] = time.perf_counter() - t0
    return times


def report(name: str, times: np.ndarray) -> None:
    print(
        f"{name:38s} {1.0 / times.mean():8.0f} fps   p50 {1e3 * np.median(times):6.3f} ms"
        f"   p99 {1e3 * np.percentile(times, 99):6.3f} ms"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2000)
    args = ap.parse_args()
    cv2.setNumThreads(1)  # one core
    cam, vision = CameraConfig(), VisionConfig()
    model = CameraModel.from_config(cam)
    scenes = frames(args.frames, cam, model)
    render_frame(model, scenes[0], cam, seed=0)  # build the noise bank outside the timing
    seeds = iter(range(10**9))
    render_times = timed(lambda p: render_frame(model, p, cam, seed=0 if False else 0), scenes)
    images = [render_frame(model, p, cam, seed=next(seeds) % 4) for p in scenes]
    print(
        f"{args.frames} frames of {cam.width_px}×{cam.height_px}, noisy (read {cam.read_noise_dn} DN + shot)"
    )
    report("render (camera model)", render_times)

    full_cfg = VisionConfig(tracking=False)
    report("detect, full frame", timed(lambda img: detect_leds(img, None, full_cfg), images))
    state = {"prev": None}

    def track(img):
        state["prev"] = detect_leds(img, state["prev"], vision)

    times = timed(track, images)
    report("detect, tracking", times)

    def pipeline(cfg):
        st = {"det": None, "pnp": None, "win": []}
        p_BC = np.array(cam.p_BC_m)

        def step(img):
            det = detect_leds(img, st["det"], cfg)
            st["det"] = det
            if not det.valid:
                return
            r = solve_pnp(det.points, model, st["pnp"], cfg.reprojection_rms_max_px)
            if not r.ok:
                return
            st["pnp"] = r
            p, yaw, _ = relative_pose(r.R_CO, r.tvec, p_BC)
            st["win"] = (st["win"] + [np.array([*p, yaw])])[-(cfg.moving_average_order + 1) :]
            moving_average(np.array(st["win"]), 3)

        return step

    report("estimator (detect+PnP+MA), full frame", timed(pipeline(full_cfg), images))
    report("estimator (detect+PnP+MA), tracking", timed(pipeline(vision), images))
    f32 = images[0].astype(np.float32)
    report(
        "reference: cornerHarris whole frame",
        timed(lambda _: cv2.cornerHarris(f32, 3, 3, 0.04), images[:300]),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
