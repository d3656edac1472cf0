"""Recorded frames and their capture times, the input of `hsvs track`.

Frames come from a video OpenCV can read or a folder of numbered PNG/JPEG files, grey,
with the time spent decoding them; the capture times from a frame rate or a timestamps
file. A frame's size is read from its header first (`header_size`): a file of a few
hundred kilobytes may claim 32000x32000 px, gigabytes once decoded, so a frame of
another size than the calibration's is never decoded. Bad footage input raises
`FootageError`: one line that names the input (the frames, the fps, the timestamps
file, ...) and what is wrong with it.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
import re
import struct
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np

from hsvs_drake.config import ConfigError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
MAX_TIME_S = 1e10  # s: Unix time until the year 2286
# Frames of one run of `hsvs track`: 8 hours at 350 Hz. Each frame keeps a row (about a
# kilobyte) until poses.csv is written, so this bounds the memory to some gigabytes.
MAX_FRAMES = 10_000_000
MAX_TIMESTAMPS_BYTES = 40 * MAX_FRAMES  # a time per line, at most 40 characters each
# With pacing (`hsvs track --mavlink` without --no-pace), each frame waits for its time: a
# longer pause than this between two frames is no recording played as live (one outlier
# of 1e9 s would wait for decades).
MAX_PACED_GAP_S = 10.0
# The largest side a calibration takes (`hsvs_drake.sensors.calibration`, 8..8192 px): a
# frame with a longer side can match no calibration, so it is never decoded.
MAX_FRAME_SIDE_PX = 8192
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# JPEG frame headers SOF0..SOF15 (0xC4 DHT, 0xC8 JPG and 0xCC DAC are other markers).
JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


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
        return self.read()

    def read(self, size: tuple[int, int] | None = None) -> Iterator[tuple[int, np.ndarray | None]]:
        """(index, grey uint8 frame, or None if that frame cannot be decoded).

        Parameters
        ----------
        size : (int, int), optional
            (width, height) px the frames should have (the calibration's). A frame whose
            header (`header_size`; a video's container) gives another size is not
            decoded: it comes as a read-only array of the header's shape holding no
            pixels (zero strides), for the caller to reject by its shape.
        """
        claimed = None
        if self.capture is not None and size is not None:
            claimed = container_size(self.capture)
            claimed = claimed if min(claimed) > 0 and claimed != tuple(size) else None
        for k in range(self.count):
            start = time.perf_counter()
            if claimed is not None:
                image = _no_pixels(claimed)
            elif self.files:
                image = self._read_file(self.files[k], size)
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

    @staticmethod
    def _read_file(path: Path, size: tuple[int, int] | None) -> np.ndarray | None:
        """One frame file, grey; not decoded if its header gives neither `size` nor
        `size` turned by 90 deg (an EXIF orientation turns the decoded frame)."""
        header = header_size(path) if size is not None else None
        if header is not None and header not in (tuple(size), tuple(size)[::-1]):
            return _no_pixels(header)
        with quiet_native_stderr():
            return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)


def container_size(capture: cv2.VideoCapture) -> tuple[int, int]:
    """(width, height) px a video's container reports, (0, 0) when it reports none: with
    FFmpeg the size of the first frame it decoded on opening the video (not the size a
    container header claims), turned by the stream's rotation."""
    w, h = capture.get(cv2.CAP_PROP_FRAME_WIDTH), capture.get(cv2.CAP_PROP_FRAME_HEIGHT)
    return (int(w), int(h)) if math.isfinite(w) and math.isfinite(h) else (0, 0)


def _no_pixels(size: tuple[int, int]) -> np.ndarray:
    """A read-only (height, width) uint8 array of zeros that takes no memory."""
    return np.broadcast_to(np.zeros((), np.uint8), (size[1], size[0]))


def header_size(path: str | Path) -> tuple[int, int] | None:
    """(width, height) px an image file's header gives, read without decoding it (and
    before an EXIF orientation turns it): PNG (IHDR), JPEG (its SOFn marker) or BMP (the
    DIB header), told apart by their first bytes as `cv2.imread` does, not by the name.

    Parameters
    ----------
    path : str or Path
        The image.

    Returns
    -------
    (int, int) or None
        None for another format, or a header that cannot be parsed: the decoder judges
        that file. OpenCV has no header-only read for the other formats it decodes
        (TIFF, WebP, ...); those are decoded as they are, within OpenCV's own limit of
        2**30 px (OPENCV_IO_MAX_IMAGE_PIXELS).
    """
    try:
        with open(path, "rb") as f:
            head = f.read(26)
            if head.startswith(PNG_SIGNATURE) and head[12:16] == b"IHDR":
                w, h = struct.unpack(">II", head[16:24])
                return (w, h) if 0 < w < 2**31 and 0 < h < 2**31 else None
            if head.startswith(b"\xff\xd8"):
                return _jpeg_size(f)
            if head.startswith(b"BM") and len(head) == 26:
                return _bmp_size(head)
    except OSError:
        pass
    return None


def _bmp_size(head: bytes) -> tuple[int, int] | None:
    """(width, height) from a BMP's first 26 bytes; a negative height is top-down."""
    (dib,) = struct.unpack("<I", head[14:18])
    w, h = struct.unpack("<HH", head[18:22]) if dib == 12 else struct.unpack("<ii", head[18:26])
    return (w, abs(h)) if w > 0 and 0 < abs(h) < 2**31 else None


def _jpeg_size(f: BinaryIO) -> tuple[int, int] | None:
    """(width, height) from the first frame header (SOFn) of the JPEG `f`, walking the
    marker segments that come before it; None if the scan (SOS) or the end comes first."""
    f.seek(2)
    while (marker := _next_jpeg_marker(f)) not in (None, 0xD9, 0xDA):
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:
            continue  # TEM, RSTn, SOI: no length follows
        segment = f.read(7 if marker in JPEG_SOF else 2)
        if len(segment) < 2 or int.from_bytes(segment[:2], "big") < 2:
            return None
        if marker in JPEG_SOF:
            if len(segment) < 7:
                return None
            h, w = struct.unpack(">HH", segment[3:7])  # length, precision, height, width
            return (w, h) if w > 0 and h > 0 else None  # height 0: set later by DNL
        f.seek(int.from_bytes(segment, "big") - 2, os.SEEK_CUR)
    return None


def _next_jpeg_marker(f: BinaryIO) -> int | None:
    """The code of the next marker in `f`, skipping what libjpeg skips before one (stray
    bytes, fill 0xFF bytes, a stuffed 0xFF00); None at the end of the file."""
    while True:
        start = f.tell()
        block = f.read(4096)
        i = block.find(b"\xff")
        if i < 0:
            if len(block) < 4096:
                return None
            continue
        j = i + 1
        while j < len(block) and block[j] == 0xFF:
            j += 1
        if j == len(block):  # the 0xFFs run to the block's end: go on from the last one
            if len(block) < 4096:
                return None
            f.seek(start + j - 1)
            continue
        f.seek(start + j + 1)
        if block[j] != 0:
            return block[j]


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
        if len(files) > MAX_FRAMES:
            raise FootageError(
                "frames", path, f"{len(files)} frames; at most {MAX_FRAMES}, split the footage"
            )
        unnumbered = [p.name for p in files if _frame_number(p) < 0]
        if unnumbered:
            raise FootageError("frames", path, f"frame {unnumbered[0]!r} has no number in its name")
        files.sort(key=lambda p: (_frame_number(p), p.name))
        return FrameSource(path, len(files), files=files)
    if not path.is_file():
        raise FootageError("frames", path, "no such video file or folder")
    count = _count_video_frames(path)
    with quiet_native_stderr():
        capture = cv2.VideoCapture(str(path))
    return FrameSource(path, count, capture=capture)


def _count_video_frames(path: Path) -> int:
    """The frames a video holds, counted by reading its packets (no decoding): the
    container's own count is a claim (a header may say 2147483647), not a fact."""
    with quiet_native_stderr():
        capture = cv2.VideoCapture(str(path))
        count = 0
        try:
            while capture.isOpened() and count <= MAX_FRAMES and capture.grab():
                count += 1
        finally:
            capture.release()
    if count <= 0:
        raise FootageError(
            "frames", path, "OpenCV cannot read this video (e.g. MJPG .avi, .mp4 it can decode)"
        )
    if count > MAX_FRAMES:
        raise FootageError("frames", path, f"more than {MAX_FRAMES} frames; split the footage")
    return count


def first_frame_size(source: FrameSource) -> tuple[int, int] | None:
    """(width, height) in px of the first frame of `source` that decodes, read apart from
    `source` (which is not advanced); None if no frame decodes. A frame file whose header
    gives a side longer than `MAX_FRAME_SIDE_PX` is not decoded: its header's size is
    the answer, one no calibration has. (FFmpeg decodes a video's first frame when it
    opens it: the size it reports is that frame's, whatever the container says.)

    Parameters
    ----------
    source : FrameSource
        From `open_frames`.

    Returns
    -------
    (int, int) or None
        The frame's width and height, px.
    """
    with quiet_native_stderr():
        if source.files:
            for f in source.files:
                header = header_size(f)
                if header is not None and max(header) > MAX_FRAME_SIDE_PX:
                    return header
                image = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
                if image is not None:
                    return image.shape[1], image.shape[0]
            return None
        capture = cv2.VideoCapture(str(source.path))
        try:
            for _ in range(source.count):
                ok, image = capture.read()
                if ok:
                    return image.shape[1], image.shape[0]
        finally:
            capture.release()
    return None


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
        size = path.stat().st_size
        if size > MAX_TIMESTAMPS_BYTES:
            raise FootageError(
                "timestamps", path, f"{size} bytes; a timestamps file is under {MAX_TIMESTAMPS_BYTES}"
            )
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        reason = getattr(e, "strerror", None) or type(e).__name__
        raise FootageError("timestamps", path, f"cannot read it ({reason})") from None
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


def check_paced(times: np.ndarray, fps: float | None, timestamps: str | Path | None) -> None:
    """Refuse, before anything is sent, frame times that pacing would wait on for longer
    than `MAX_PACED_GAP_S` between two frames.

    Parameters
    ----------
    times : (N,) ndarray
        The frame times, s, increasing (`frame_times`).
    fps, timestamps
        How they were given, to name the input in the message.

    Raises
    ------
    FootageError
        ``what`` "fps" or "timestamps": a gap longer than `MAX_PACED_GAP_S`.
    """
    if len(times) < 2:
        return
    gaps = np.diff(times)
    k = int(np.argmax(gaps))
    if gaps[k] <= MAX_PACED_GAP_S:
        return
    paced = "paced at the frame times (--no-pace sends at once)"
    if timestamps is None:
        raise FootageError(
            "fps", fps, f"{gaps[k]:g} s between frames; {paced}, at most {MAX_PACED_GAP_S:g} s"
        )
    raise FootageError(
        "timestamps",
        timestamps,
        f"{gaps[k]:.6g} s between frames {k} and {k + 1}; {paced}, frames are at most {MAX_PACED_GAP_S:g} s apart",
    )
