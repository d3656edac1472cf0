"""Frames that claim a huge size in a few bytes (decompression bombs) and `hsvs track`:
a frame whose header (PNG IHDR, JPEG SOFn, BMP DIB header; a video's reported size)
gives another size than the calibration's is rejected as "size" without being decoded,
and `header_size` agrees with OpenCV's decoder on every frame that decoder reads."""

import csv
import json
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from hsvs_drake.cli import main
from hsvs_drake.io.frames import header_size, open_frames
from hsvs_drake.sensors.calibration import write_calibration
from hsvs_drake.sensors.camera_model import CameraModel


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_claiming(width: int, height: int, whole: bool = False) -> bytes:
    """A grey 8-bit PNG whose IHDR says width x height: with every row of zeros in its
    IDAT (`whole`), else the header alone (its pixel data cut off)."""
    ihdr = _chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
    if not whole:
        return b"\x89PNG\r\n\x1a\n" + ihdr
    idat = zlib.compress(bytes((width + 1) * height), 9)  # a 0 filter byte, then the row
    return b"\x89PNG\r\n\x1a\n" + ihdr + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")


def jpeg_claiming(width: int, height: int) -> bytes:
    """A JPEG cut off after its SOF0 header, which says width x height; before it an APP0
    segment, stray bytes, fill bytes and a stuffed 0xFF00, as libjpeg skips them."""
    app0 = b"\xff\xe0" + struct.pack(">H", 16) + b"JFIF\x00\x01\x01\x00\x00\x01\x00\x01\x00\x00"
    sof0 = b"\xff\xc0" + struct.pack(">HBHHB", 11, 8, height, width, 1) + b"\x01\x11\x00"
    return b"\xff\xd8" + app0 + b"junk\xff\x00more" + b"\xff\xff\xff" + sof0 + b"\xff\xd9"


def bmp_claiming(width: int, height: int) -> bytes:
    """The file and DIB headers of a top-down 8-bit BMP of width x height, no pixels."""
    dib = struct.pack("<IiiHHIIiiII", 40, width, -height, 1, 8, 0, 0, 2835, 2835, 256, 0)
    return b"BM" + struct.pack("<IHHI", 14 + 40 + 1024, 0, 0, 14 + 40 + 1024) + dib


def exif_turned_jpeg(width: int, height: int) -> bytes:
    """A JPEG of width x height whose EXIF orientation (6) turns it by 90 deg when decoded."""
    tiff = b"MM\x00\x2a\x00\x00\x00\x08" + struct.pack(">HHHIHH", 1, 0x0112, 3, 1, 6, 0) + b"\0" * 4
    app1 = b"Exif\x00\x00" + tiff
    jpeg = cv2.imencode(".jpg", np.zeros((height, width), np.uint8))[1].tobytes()
    return jpeg[:2] + b"\xff\xe1" + struct.pack(">H", len(app1) + 2) + app1 + jpeg[2:]


@pytest.fixture
def imread_calls(monkeypatch) -> list:
    """The names of the files `cv2.imread` is asked to decode (it still decodes them)."""
    calls, imread = [], cv2.imread
    monkeypatch.setattr(cv2, "imread", lambda f, *a: calls.append(Path(f).name) or imread(f, *a))
    return calls


def folder(tmp_path: Path, odd: bytes, at: int, name: str = "f{:03d}.png") -> tuple[Path, Path]:
    """Five numbered frames, 64x48 and dark, with `odd`'s bytes as frame `at`; and a
    calibration for 64x48."""
    frames = tmp_path / "frames"
    frames.mkdir(parents=True)
    for k in range(5):
        if k == at:
            (frames / name.format(k)).write_bytes(odd)
        else:
            cv2.imwrite(str(frames / f"f{k:03d}.png"), np.zeros((48, 64), np.uint8))
    calibration = write_calibration(CameraModel(64, 48, 60.0, 60.0, 31.5, 23.5), tmp_path / "c.yaml")
    return frames, calibration


def track(frames: Path, calibration: Path, out: Path) -> int:
    return main(["track", str(frames), "--calibration", str(calibration), "--fps", "350", "--out", str(out)])


BOMBS = {
    "png 30000x30000, header only": (png_claiming(30000, 30000), "f{:03d}.png"),
    "png 3000x2000, whole": (png_claiming(3000, 2000, whole=True), "f{:03d}.png"),
    "jpeg 30000x30000, header only": (jpeg_claiming(30000, 30000), "f{:03d}.jpg"),
    "jpeg 2000x1500, whole": (
        cv2.imencode(".jpg", np.zeros((1500, 2000), np.uint8))[1].tobytes(),
        "f{:03d}.jpg",
    ),
    "bmp 30000x30000 named .png": (bmp_claiming(30000, 30000), "f{:03d}.png"),
}


@pytest.mark.parametrize("bomb", BOMBS)
def test_a_frame_whose_header_gives_another_size_is_rejected_undecoded(bomb, tmp_path, imread_calls, capsys):
    data, name = BOMBS[bomb]
    frames, calibration = folder(tmp_path, data, at=2, name=name)
    assert track(frames, calibration, tmp_path / "o") == 0, capsys.readouterr().err
    with open(tmp_path / "o" / "poses.csv", newline="") as f:
        reasons = [row["reason"] for row in csv.DictReader(f)]
    assert reasons == ["no_detection", "no_detection", "size", "no_detection", "no_detection"]
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["rejected"] == {"no_detection": 4, "size": 1}
    assert name.format(2) not in imread_calls  # its size came from its header alone
    assert imread_calls.count("f003.png") == 1  # the frames of the calibration's size are decoded


@pytest.mark.parametrize(
    "data", [png_claiming(30000, 30000), jpeg_claiming(40000, 20000)], ids=["png", "jpeg"]
)
def test_a_first_frame_claiming_a_size_no_calibration_has_is_refused_undecoded(
    data, tmp_path, imread_calls, capsys
):
    frames, calibration = folder(tmp_path, data, at=0)
    w, h = header_size(frames / "f000.png")
    assert track(frames, calibration, tmp_path / "o") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"frames are {w}x{h} px, the calibration is for 64x48" in err
    assert "f000.png" not in imread_calls and not (tmp_path / "o").exists()


def test_a_frame_an_exif_orientation_turns_to_the_calibration_s_size_is_decoded(tmp_path, imread_calls):
    frames, calibration = folder(tmp_path, exif_turned_jpeg(48, 64), at=2, name="f{:03d}.jpg")
    assert header_size(frames / "f002.jpg") == (48, 64)
    assert cv2.imread(str(frames / "f002.jpg"), cv2.IMREAD_GRAYSCALE).shape == (48, 64)  # turned
    assert track(frames, calibration, tmp_path / "o") == 0
    with open(tmp_path / "o" / "poses.csv", newline="") as f:
        assert [row["reason"] for row in csv.DictReader(f)] == ["no_detection"] * 5


def _encoded(suffix: str, width: int, height: int, colour: bool, flags: tuple = ()) -> bytes:
    rng = np.random.default_rng(width * height)
    image = rng.integers(0, 256, (height, width, 3) if colour else (height, width), dtype=np.uint8)
    ok, data = cv2.imencode(suffix, image, list(flags))
    assert ok
    return data.tobytes()


@pytest.mark.parametrize("width, height", [(17, 5), (640, 480), (1, 300), (4099, 3)])
@pytest.mark.parametrize(
    "suffix, colour, flags",
    [
        (".png", False, ()),
        (".png", True, ()),
        (".jpg", False, ()),
        (".jpg", True, (cv2.IMWRITE_JPEG_PROGRESSIVE, 1)),
        (".bmp", False, ()),
        (".bmp", True, ()),
    ],
)
def test_header_size_is_the_size_opencv_decodes(width, height, suffix, colour, flags, tmp_path):
    f = tmp_path / "frame.png"  # the bytes say which format it is, not the name
    f.write_bytes(_encoded(suffix, width, height, colour, flags))
    decoded = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
    assert header_size(f) == (decoded.shape[1], decoded.shape[0]) == (width, height)


def test_a_header_that_cannot_be_parsed_is_left_to_the_decoder(tmp_path):
    cases = {
        "text.png": b"not a png",
        "cut.png": b"\x89PNG\r\n\x1a\n not really",
        "no_sof.jpg": b"\xff\xd8\xff\xda\x00\x02",
        "zero_height.jpg": jpeg_claiming(640, 0),
        "bad_length.jpg": b"\xff\xd8\xff\xe0\x00\x01",
        "empty.png": b"",
        "tiff.png": _encoded(".tiff", 64, 48, False),
    }
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        assert header_size(tmp_path / name) is None, name
    assert cv2.imread(str(tmp_path / "tiff.png"), cv2.IMREAD_GRAYSCALE).shape == (48, 64)  # decoded as it is
    assert header_size(tmp_path / "absent.png") is None
    frames, calibration = folder(tmp_path / "run", b"not a png", at=2)
    assert track(frames, calibration, tmp_path / "run" / "o") == 0
    with open(tmp_path / "run" / "o" / "poses.csv", newline="") as f:
        assert [row["reason"] for row in csv.DictReader(f)][2] == "unreadable"  # as before


class _CountingCapture:
    """A `cv2.VideoCapture` that counts the frames read from it."""

    def __init__(self, capture):
        self.capture, self.reads = capture, 0

    def read(self):
        self.reads += 1
        return self.capture.read()

    def __getattr__(self, name):
        return getattr(self.capture, name)


def test_a_video_of_another_size_is_not_decoded(tmp_path):
    video = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30, (64, 48), False)
    for k in range(3):
        writer.write(np.full((48, 64), 40 * k, np.uint8))
    writer.release()
    for size, reads in (((32, 24), 0), ((48, 64), 0), ((64, 48), 3)):
        source = open_frames(video)
        source.capture = _CountingCapture(source.capture)
        shapes = [image.shape for _, image in source.read(size)]
        assert shapes == [(48, 64)] * 3 and source.capture.reads == reads, size
