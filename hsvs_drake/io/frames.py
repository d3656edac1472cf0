"""Recorded frames and their capture times, the input of `hsvs track`.

Frames come from a video OpenCV can read or a folder of numbered PNG/JPEG files, grey,
with the time spent decoding them; the capture times from a frame rate or a timestamps
file. Bad footage input raises `FootageError`: one line that names the input (the
frames, the fps, the timestamps file, ...) and what is wrong with it.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
import re
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from hsvs_drake.config import ConfigError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
MAX_TIME_S = 1e10  # s: Unix time until the year 2286


class FootageError(ConfigError):
    """Bad footage, times, target or camera pose: the message is one line.

    `what` names the input ("frames", "fps", "timestamps", "target", "camera pose"),
    `subject` the file or value given (None when there is none) and `problem` what is
    wrong; the message is ``"<what> <subject>: <problem>"``. The parts are kept apart so
    that a caller can say how the input was given (the CLI names its option instead).
    """

    def __init__(self, what: str, subject: object, problem: str):
        self.what, self.subject, self.problem = what, subject, problem
        super().__init__(f"{what} {subject}: {problem}" if subject is not None else f"{what}: {problem}")


@contextlib.contextmanager
def quiet_native_stderr() -> Iterator[None]:
    """Silence what OpenCV's and FFmpeg's C code print to the process's stderr (a damaged
    container or frame makes them print lines no environment variable turns off): a bad
    video is reported once, in our own words."""
    sys.stderr.flush()
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)
    try:
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


@dataclass
class FrameSource:
    """Frames of a video or an image folder, grey, with their decode time."""

    path: Path
    count: int  # frames, as the container or the folder says
    files: list[Path] = field(default_factory=list)
    capture: cv2.VideoCapture | None = None
    decode_s: float = 0.0

    def __iter__(self) -> Iterator[tuple[int, np.ndarray | None]]:
        """(index, grey uint8 frame, or None if that frame cannot be decoded)."""
        for k in range(self.count):
            start = time.perf_counter()
            if self.files:
                with quiet_native_stderr():
                    image = cv2.imread(str(self.files[k]), cv2.IMREAD_GRAYSCALE)
            else:
                with quiet_native_stderr():
                    ok, image = self.capture.read()
                if not ok:
                    image = None
                    # A damaged frame: skip to the next one rather than end the video.
                    self.capture.set(cv2.CAP_PROP_POS_FRAMES, k + 1)
                elif image.ndim == 3:
                    image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
            self.decode_s += time.perf_counter() - start
            yield k, image


def _frame_number(p: Path) -> int:
    numbers = re.findall(r"\d+", p.stem)
    return int(numbers[-1]) if numbers else -1


def open_frames(path: str | Path) -> FrameSource:
    """A video file OpenCV can read, or a folder of numbered PNG/JPEG frames (sorted by
    the last number in their names).

    Parameters
    ----------
    path : str or Path
        The video or the folder.

    Returns
    -------
    FrameSource
        Iterable of (index, frame).

    Raises
    ------
    FootageError
        ``what == "frames"``: no such file or folder, a folder without numbered frames, or
        a video OpenCV cannot read.
    """
    path = Path(path)
    if path.is_dir():
        files = [p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES]
        if not files:
            raise FootageError("frames", path, "a folder with no .png/.jpg/.jpeg frames")
        unnumbered = [p.name for p in files if _frame_number(p) < 0]
        if unnumbered:
            raise FootageError("frames", path, f"frame {unnumbered[0]!r} has no number in its name")
        files.sort(key=lambda p: (_frame_number(p), p.name))
        return FrameSource(path, len(files), files=files)
    if not path.is_file():
        raise FootageError("frames", path, "no such video file or folder")
    with quiet_native_stderr():
        capture = cv2.VideoCapture(str(path))
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) if capture.isOpened() else 0
    if not capture.isOpened() or count <= 0:
        capture.release()
        raise FootageError(
            "frames", path, "OpenCV cannot read this video (e.g. MJPG .avi, .mp4 it can decode)"
        )
    return FrameSource(path, count, capture=capture)


def frame_times(count: int, fps: float | None, timestamps: str | Path | None) -> np.ndarray:
    """Capture time of each frame (s): index / fps, or from a timestamps file.

    Parameters
    ----------
    count : int
        Number of frames.
    fps : float, optional
        Frame rate, Hz.
    timestamps : str or Path, optional
        A CSV with a ``time_s`` column, or one number per line (one row per frame).

    Returns
    -------
    (count,) ndarray
        Times, s, increasing.

    Raises
    ------
    FootageError
        ``what`` "frame times" (neither or both given), "fps" or "timestamps".
    """
    if (fps is None) == (timestamps is None):
        raise FootageError("frame times", None, "give exactly one of a frame rate (fps) or a timestamps file")
    if fps is not None:
        if not (math.isfinite(fps) and 0.01 <= fps <= 100_000):
            raise FootageError("fps", fps, "must be a frame rate in Hz, 0.01 <= fps <= 100000")
        return np.arange(count) / fps
    return _read_timestamps(Path(timestamps), count)


def _read_timestamps(path: Path, count: int) -> np.ndarray:
    """One time (s) per frame from a CSV's time_s column or a list of numbers."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise FootageError("timestamps", path, f"cannot read it ({type(e).__name__})") from None
    rows = [r for r in csv.reader(io.StringIO(text)) if r]
    column = 0
    if rows and "time_s" in rows[0]:
        column = rows[0].index("time_s")
        rows = rows[1:]
    try:
        t = np.array([float(r[column]) for r in rows])
    except (ValueError, IndexError):
        raise FootageError("timestamps", path, "every row needs a number (s) in its time column") from None
    if len(t) != count:
        raise FootageError("timestamps", path, f"{len(t)} times for {count} frames; need one per frame")
    # MAVLink stamps are unsigned microseconds: times before 0 or past 1e10 s cannot be sent.
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0) or np.any(t < 0) or np.any(t > MAX_TIME_S):
        raise FootageError(
            "timestamps",
            path,
            f"times must be increasing, in 0..{MAX_TIME_S:g} s (e.g. since the first frame, or Unix time)",
        )
    return t
