"""Throughput of `hsvs track` on a 648×488 MJPG video, one core, decode time apart.

Renders a few seconds of the paper's position hold (`--video`, 350 Hz, rendered images),
then tracks it `--repeat` times and prints the median frames per second with and without
the video decoding (and the decode rate alone).

    .venv/bin/python benchmarks/footage.py [--seconds 4] [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

import cv2

from hsvs_drake.config import load_scenario
from hsvs_drake.io.footage import parse_camera_pose, track
from hsvs_drake.io.frames import frame_times, open_frames
from hsvs_drake.sensors.calibration import load_calibration
from hsvs_drake.sim.simulate import run

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    cv2.setNumThreads(1)  # one core
    with tempfile.TemporaryDirectory() as d:
        s = load_scenario(ROOT / "diagrams" / "position_hold_vision.yaml")
        s.camera.mode = "image"
        s.simulation.duration_s = args.seconds
        s.evaluation.start_s = min(s.evaluation.start_s, args.seconds / 2)
        video = Path(d) / "camera.avi"
        run(s, video=video)
        camera = load_calibration(Path(d) / "camera_calibration.yaml")
        pose = parse_camera_pose(",".join(map(str, s.camera.p_BC_m)))
        results = []
        for _ in range(args.repeat):
            frames = open_frames(video)
            times = frame_times(frames.count, s.camera.rate_hz, None)
            results.append(track(frames, camera, times, pose=pose).summary)
        print(f"hsvs track, {results[0]['frames']} frames of {camera.width}x{camera.height} MJPG, one core:")
        total = statistics.median(r["fps"] for r in results)
        without = statistics.median(r["fps_without_decode"] for r in results)
        decode = statistics.median(r["frames"] / r["decode_s"] for r in results)
        print(f"  with decoding      {total:7.0f} frames/s (median of {args.repeat})")
        print(f"  without decoding   {without:7.0f} frames/s (detect + PnP + smoothing + CSV row)")
        print(f"  decoding alone     {decode:7.0f} frames/s")
        print(f"  valid frames       {results[0]['valid']} of {results[0]['frames']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
