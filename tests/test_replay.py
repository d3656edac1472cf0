"""The 3-D replay: its scene and animation, the file `hsvs simulate` writes, and what a
real browser shows of it (headless Chromium, skipped with the reason where it is missing)."""

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from pydrake.geometry import Meshcat, MeshcatParams

from hsvs_drake.config import load_scenario
from hsvs_drake.io.replay import FRAMES_PER_SECOND, ROOT, build_replay, replay_frames, write_replay
from hsvs_drake.sim.simulate import run

from conftest import DIAGRAMS

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def short_tracking():
    s = load_scenario(DIAGRAMS / "tracking_fast.yaml")
    s.feedback = "truth"
    s.simulation.duration_s = 4.0
    s.evaluation.start_s = 1.0
    return run(s)


def test_replay_frames_cover_the_run_at_the_replay_rate():
    t = np.arange(0.0, 2.0 + 1e-9, 0.004)
    k = replay_frames(t)
    assert len(k) == 2 * FRAMES_PER_SECOND + 1
    assert k[0] == 0 and k[-1] == len(t) - 1
    assert np.all(np.diff(k) > 0)
    np.testing.assert_allclose(t[k], np.arange(len(k)) / FRAMES_PER_SECOND, atol=0.004)


def test_scene_has_vehicle_rotors_plate_leds_frustum_setpoint_and_trails(short_tracking):
    meshcat = Meshcat(MeshcatParams(host="localhost"))
    animation = build_replay(short_tracking, meshcat)
    for path in (
        "quadrotor/body",
        *(f"quadrotor/rotor{i}" for i in range(1, 5)),
        "quadrotor/camera",
        "target/plate",
        *(f"target/led{i}" for i in range(1, 5)),
        "setpoint/body",
        "trail/vehicle",
        "trail/target",
    ):
        assert meshcat.HasPath(f"{ROOT}/{path}"), path
    assert animation.frames_per_second() == FRAMES_PER_SECOND


def test_the_log_carries_a_unit_attitude_quaternion(short_tracking):
    q = np.column_stack([short_tracking.log[f"q_WB_{a}"] for a in "wxyz"])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)


def test_cli_writes_the_replay_and_no_replay_turns_it_off(tmp_path):
    scenario = tmp_path / "s.yaml"
    scenario.write_text("feedback: truth\nsimulation: {duration_s: 1.0}\nevaluation: {start_s: 0.5}\n")
    for flag, expected in (([], True), (["--no-replay"], False)):
        out = tmp_path / ("with" if expected else "without")
        proc = subprocess.run(
            [sys.executable, "-m", "hsvs_drake.cli", "simulate", str(scenario), "--out", str(out), *flag],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert proc.returncode == 0, proc.stderr
        assert (out / "replay.html").exists() == expected
        assert "Meshcat listening" not in proc.stdout + proc.stderr
    html = (tmp_path / "with" / "replay.html").read_text()
    # Self-contained: Meshcat's JavaScript is inlined, nothing is loaded by URL.
    assert len(html) > 500_000 and "<script src=" not in html.replace(" ", "")


def _screenshot(html_path, png_path, tmp_path) -> None:
    """Headless Chromium's screenshot of the file; a second try with a fresh profile if
    the first hangs (a headless browser start can stall on a loaded machine)."""
    for attempt in range(2):
        try:
            _chromium(html_path, png_path, tmp_path / f"profile{attempt}")
            return
        except subprocess.TimeoutExpired:
            if attempt == 1:
                raise


def _chromium(html_path, png_path, profile) -> None:
    subprocess.run(
        [
            CHROMIUM,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-dev-shm-usage",
            f"--user-data-dir={profile}",
            "--window-size=1024,768",
            "--virtual-time-budget=5000",
            f"--screenshot={png_path}",
            f"file://{html_path}",
        ],
        capture_output=True,
        timeout=60,
        check=True,
        env={**os.environ, "HOME": str(profile)},
    )


@pytest.mark.slow
@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium not installed (apt-get install chromium)")
def test_chromium_shows_the_scene_from_the_file(short_tracking, tmp_path):
    """Loaded from disk with no server, the page draws the scene: the blue airframe,
    the black plate and the yellow frustum are on screen, not only the background."""
    import cv2

    html = write_replay(short_tracking, tmp_path / "replay.html")
    png = tmp_path / "shot.png"
    _screenshot(html, png, tmp_path)
    image = cv2.imread(str(png))  # BGR
    assert image is not None and image.shape[:2] == (768, 1024)
    b, g, r = (image[:, :, i].astype(int) for i in range(3))
    assert image.std() > 10  # not a blank page
    blue = (b > r + 60) & (b > g + 30)  # the airframe (and its trail)
    black = (r < 40) & (g < 40) & (b < 40)  # the plate, on a light grey background
    yellow = (r > 180) & (g > 130) & (b < 90)  # the frustum's edges
    assert blue.sum() > 300, blue.sum()
    assert black.sum() > 1000, black.sum()
    assert yellow.sum() > 100, yellow.sum()
