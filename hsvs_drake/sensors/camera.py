"""The high-speed camera: a pinhole model that projects and renders the 4-LED target.

`CameraModel` is plain numpy/OpenCV: `project(p_CL)` gives pixels, `render(...)` an 8-bit
grey image with LED blobs whose size and brightness follow from the LED size and the
distance, optional motion blur over the exposure, read and shot noise, all from a seed.
`Camera` is the Drake system: at `rate_hz` it captures a frame of the target from the
current poses (or, in feature mode, only the noisy pixel points).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import NumericParameterIndex
from pydrake.systems.sensors import ImageGrey8U

from hsvs_drake.config import CameraConfig
from hsvs_drake.geometry.frames import quat_multiply_floats, quat_to_matrix, rotation_floats
from hsvs_drake.geometry.vectors import VectorLayout
from hsvs_drake.seeding import SeededSystem
from hsvs_drake.world.plant import PLANT_STATE_SIZE, STATE_P_WB, STATE_Q_WB, STATE_V_WB, STATE_W_WB
from hsvs_drake.world.target import TARGET_STATE, TARGET_STATE_SIZE

# LED positions in O (m), the paper's §3.2 numbering 1..4.
LED_POSITIONS_O = np.array([[0.0, 0.0, 0.0], [0.21, 0.0, 0.0], [0.0, 0.15, 0.0], [0.21, 0.15, 0.0]])

# Forward-looking camera: C_z = B_x (optical axis), C_x = -B_y (right), C_y = -B_z (down).
R_BC = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

_NOISE_BANK_FRAMES = 8
_NOISE_PAD = 32


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera with OpenCV's distortion model, SI units.

    The simulation's cameras use the radial k1, k2; a calibration (`hsvs track`) may give
    OpenCV's whole vector (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, τx, τy]]]]), which
    then replaces them.
    """

    width: int  # px
    height: int  # px
    fx: float  # px
    fy: float  # px
    cx: float  # px
    cy: float  # px
    k1: float = 0.0
    k2: float = 0.0
    distortion: tuple[float, ...] = ()  # OpenCV's vector (4, 5, 8, 12 or 14), if given

    @staticmethod
    def from_config(c: CameraConfig) -> CameraModel:
        f_px = c.focal_length_mm * 1e-3 / (c.pixel_pitch_um * 1e-6)
        return CameraModel(
            c.width_px,
            c.height_px,
            f_px,
            f_px,
            (c.width_px - 1) / 2.0,
            (c.height_px - 1) / 2.0,
            c.distortion_k1,
            c.distortion_k2,
        )

    # Built once (the model is frozen) and read-only: PnP asks for them at the frame rate.
    @functools.cached_property
    def K(self) -> np.ndarray:
        return _read_only(np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]]))

    @functools.cached_property
    def dist_coeffs(self) -> np.ndarray:
        if self.distortion:
            return _read_only(np.array(self.distortion, dtype=float))
        return _read_only(np.array([self.k1, self.k2, 0.0, 0.0, 0.0]))

    @property
    def horizontal_fov_deg(self) -> float:
        return math.degrees(2 * math.atan(self.width / 2 / self.fx))

    def project(self, p_C: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of points (N, 3) in C (z forward); NaN behind the camera.

        Parameters
        ----------
        p_C : (N, 3) or (3,) array_like
            Points expressed in C, m.

        Returns
        -------
        (N, 2) ndarray
            Pixel coordinates [u, v], px, distorted (k1, k2 or the whole `distortion`
            vector); NaN rows for z <= 1e-6 m.
        """
        p = np.atleast_2d(np.asarray(p_C, dtype=float))
        z = p[:, 2]
        if self.distortion:
            uv, _ = cv2.projectPoints(
                np.ascontiguousarray(p), np.zeros(3), np.zeros(3), self.K, self.dist_coeffs
            )
            uv = uv.reshape(-1, 2)
            uv[z <= 1e-6] = np.nan
            return uv
        with np.errstate(divide="ignore", invalid="ignore"):
            x, y = p[:, 0] / z, p[:, 1] / z
        r2 = x * x + y * y
        d = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
        uv = np.column_stack([self.fx * x * d + self.cx, self.fy * y * d + self.cy])
        uv[z <= 1e-6] = np.nan
        return uv

    def render(
        self,
        p_CL: np.ndarray,
        config: CameraConfig,
        seed: int = 0,
        visible: np.ndarray | None = None,
        p_CL_start: np.ndarray | None = None,
        extra: list[Blob] = (),
    ) -> np.ndarray:
        """An 8-bit frame (height, width) of LEDs at p_CL (N, 3 in C).

        `p_CL_start` are the LEDs at the start of the exposure (motion blur); `extra`
        adds other light sources (reflections). The same seed gives the same image.

        Parameters
        ----------
        p_CL : (N, 3) array_like
            The LEDs expressed in C at the capture (end of the exposure), m.
        config : CameraConfig
            LED rendering, noise and motion-blur settings.
        seed : int, optional
            Seed of the frame's noise.
        visible : (N,) ndarray of bool, optional
            Which LEDs to draw (default: those in view and more than 0.05 m in front).
        p_CL_start : (N, 3) ndarray, optional
            The LEDs in C at the start of the exposure, m (default: `p_CL`, no blur).
        extra : list of Blob, optional
            Other light sources to draw.

        Returns
        -------
        (height, width) ndarray of uint8
            The frame, DN.
        """
        rng = np.random.default_rng([seed, 1])
        p_CL = np.atleast_2d(p_CL)
        uv = self.project(p_CL)
        uv0 = uv if p_CL_start is None else self.project(p_CL_start)
        if visible is None:
            visible = self.in_view(uv) & (p_CL[:, 2] > 0.05)
        blobs = [*extra, *led_blobs(p_CL, uv0, uv, visible, config, self.fx)]
        bank = _noise_bank(self.width, self.height, config.black_level_dn, config.read_noise_dn, seed)
        return render_blobs(
            bank.background(rng), blobs, rng, config.conversion_gain_e_per_dn, config.motion_blur
        )

    def in_view(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        u, v = uv[:, 0], uv[:, 1]
        with np.errstate(invalid="ignore"):
            return (
                (u >= margin)
                & (u <= self.width - 1 - margin)
                & (v >= margin)
                & (v <= self.height - 1 - margin)
            )


@dataclass(frozen=True)
class Blob:
    """One light source in the image: where it is over the exposure, how big and bright."""

    uv_start: tuple[float, float]  # px, at the start of the exposure
    uv_end: tuple[float, float]  # px, at the capture time (end of the exposure)
    sigma: float  # px
    peak: float  # DN above the black level, before saturation


def led_blob_sigma(depth_m: float, c: CameraConfig, f_px: float) -> float:
    """Blob sigma (px): the LED disc's image (radius/2 as a Gaussian sigma) with the optics' blur.

    Parameters
    ----------
    depth_m : float
        Depth of the LED along the optical axis C_z, m (floored at 1 mm).
    c : CameraConfig
        LED radius `led_radius_m` (m) and optical blur `psf_sigma_px` (px).
    f_px : float
        Focal length, px.

    Returns
    -------
    float
        Gaussian sigma of the blob, px: sqrt(psf_sigma_px² + (f_px led_radius_m / (2 depth))²).
    """
    disc = 0.5 * f_px * c.led_radius_m / max(depth_m, 1e-3)
    return math.sqrt(c.psf_sigma_px**2 + disc * disc)


def led_blob_peak(depth_m: float, sigma: float, c: CameraConfig, f_px: float) -> float:
    """Peak DN: the LED's flux falls as 1/depth², spread over the blob's area.

    Parameters
    ----------
    depth_m : float
        Depth of the LED along the optical axis C_z, m.
    sigma : float
        The blob's Gaussian sigma at that depth (`led_blob_sigma`), px.
    c : CameraConfig
        Peak brightness `led_peak_dn` (DN) at the reference depth `led_ref_depth_m` (m).
    f_px : float
        Focal length, px.

    Returns
    -------
    float
        Peak of the blob above the black level, DN, before saturation:
        led_peak_dn (led_ref_depth_m / depth)² (sigma at the reference depth / sigma)².
    """
    ref_sigma = led_blob_sigma(c.led_ref_depth_m, c, f_px)
    return c.led_peak_dn * (c.led_ref_depth_m / depth_m) ** 2 * (ref_sigma / sigma) ** 2


def led_blobs(
    p_CL: np.ndarray, uv_start: np.ndarray, uv_end: np.ndarray, visible, c: CameraConfig, f_px: float
) -> list[Blob]:
    """The visible LEDs' blobs: where each is over the exposure, its size and brightness.

    Parameters
    ----------
    p_CL : (N, 3) ndarray
        The LEDs expressed in C, m (the depth z sets size and brightness).
    uv_start : (N, 2) ndarray
        Their pixels [u, v] at the start of the exposure, px.
    uv_end : (N, 2) ndarray
        Their pixels [u, v] at the capture (end of the exposure), px.
    visible : (N,) ndarray of bool
        Which LEDs get a blob.
    c : CameraConfig
        LED radius, optical blur, peak brightness and its reference depth.
    f_px : float
        Focal length, px.

    Returns
    -------
    list of Blob
        One blob per visible LED, in LED order.
    """
    blobs = []
    for i in np.flatnonzero(visible):
        depth = float(p_CL[i, 2])
        sigma = led_blob_sigma(depth, c, f_px)
        blobs.append(Blob(tuple(uv_start[i]), tuple(uv_end[i]), sigma, led_blob_peak(depth, sigma, c, f_px)))
    return blobs


class NoiseBank:
    """Pre-drawn background frames (black level + read noise), so a frame costs a copy.

    A frame picks one of a few padded noise frames and a random crop offset from its
    own seeded generator, so neighbouring frames do not share noise.
    """

    def __init__(self, width: int, height: int, black_dn: float, read_dn: float, seed: int):
        rng = np.random.default_rng([seed, 0xBA0C])
        shape = (_NOISE_BANK_FRAMES, height + _NOISE_PAD, width + _NOISE_PAD)
        frames = black_dn + read_dn * rng.standard_normal(shape, dtype=np.float32)
        self._frames = np.clip(np.rint(frames), 0, 255).astype(np.uint8)
        self._w, self._h = width, height

    def background(self, rng: np.random.Generator, out: np.ndarray | None = None) -> np.ndarray:
        """A background frame: a new array, or written into `out` (H, W) and returned."""
        k, dy, dx = rng.integers(0, (_NOISE_BANK_FRAMES, _NOISE_PAD, _NOISE_PAD))
        crop = self._frames[k, dy : dy + self._h, dx : dx + self._w]
        if out is None:
            return crop.copy()
        np.copyto(out, crop)
        return out


@functools.lru_cache(maxsize=4)
def _noise_bank(width: int, height: int, black_dn: float, read_dn: float, seed: int) -> NoiseBank:
    return NoiseBank(width, height, black_dn, read_dn, seed)


def render_blobs(
    background: np.ndarray,
    blobs: list[Blob],
    rng: np.random.Generator,
    conversion_gain: float,
    motion_blur: bool = True,
) -> np.ndarray:
    """Add Gaussian blobs (with shot noise) to a background image in place; returns it.

    Parameters
    ----------
    background : (H, W) ndarray of uint8
        Background frame (black level and read noise), DN; modified in place.
    blobs : list of Blob
        Light sources to add; those with a non-finite pixel are skipped.
    rng : numpy.random.Generator
        Source of the shot noise.
    conversion_gain : float
        Sensor conversion gain, e-/DN (shot-noise sigma = sqrt(signal / gain), DN).
    motion_blur : bool, optional
        Smear each blob from uv_start to uv_end (up to 16 sub-steps); otherwise draw it
        at uv_end only.

    Returns
    -------
    (H, W) ndarray of uint8
        `background` itself, with the blobs, clipped to 0-255 DN.
    """
    h, w = background.shape
    for b in blobs:
        (u0, v0), (u1, v1) = b.uv_start, b.uv_end
        if not all(math.isfinite(x) for x in (u0, v0, u1, v1)):
            continue
        steps = max(1, min(16, int(math.ceil(math.hypot(u1 - u0, v1 - v0) / 0.5)))) if motion_blur else 1
        r = int(math.ceil(3.5 * b.sigma + (abs(u1 - u0) + abs(v1 - v0) if motion_blur else 0.0)))
        uc, vc = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
        x0, x1 = max(int(uc) - r, 0), min(int(uc) + r + 2, w)
        y0, y1 = max(int(vc) - r, 0), min(int(vc) + r + 2, h)
        if x0 >= x1 or y0 >= y1:
            continue
        xs = np.arange(x0, x1, dtype=np.float64)
        ys = np.arange(y0, y1, dtype=np.float64)
        inv = -0.5 / (b.sigma * b.sigma)
        # The blob at each sub-step along the path, summed: separable, so one product of
        # the (steps, rows) and (steps, columns) Gaussian profiles.
        a = (np.arange(steps) + 0.5) / steps if steps > 1 else np.ones(1)
        us, vs = u0 + a * (u1 - u0), v0 + a * (v1 - v0)
        signal = np.exp(inv * (ys - vs[:, None]) ** 2).T @ np.exp(inv * (xs - us[:, None]) ** 2)
        signal *= b.peak / steps
        noisy = signal + np.sqrt(signal / conversion_gain) * rng.standard_normal(signal.shape)
        patch = background[y0:y1, x0:x1].astype(np.float64) + noisy
        background[y0:y1, x0:x1] = np.clip(np.rint(patch), 0, 255).astype(np.uint8)
    return background


def led_positions_C(
    X_WB: tuple[np.ndarray, np.ndarray],
    p_WO: np.ndarray,
    R_WO: np.ndarray,
    p_BC: np.ndarray,
    R_BC: np.ndarray = R_BC,
    leds_O: np.ndarray = LED_POSITIONS_O,
) -> np.ndarray:
    """The four LEDs in the camera frame (4, 3), m.

    Parameters
    ----------
    X_WB : (R_WB, p_WB)
        Pose of B in W: a (3, 3) rotation matrix and a (3,) position, m.
    p_WO : (3,) ndarray
        LED 1 (the origin of O) in W, m.
    R_WO : (3, 3) ndarray
        Orientation of the plate frame O in W.
    p_BC : (3,) ndarray
        The camera C from B, expressed in B, m.
    R_BC : (3, 3) ndarray, optional
        The camera's mounting (default: the nominal forward-looking one).
    leds_O : (4, 3) ndarray, optional
        The LEDs in O, m (default: the paper's plate).

    Returns
    -------
    (4, 3) ndarray
        p_CL of LEDs 1-4 (rows), expressed in C, m.
    """
    R_WB, p_WB = X_WB
    R_WC = R_WB @ R_BC
    p_WC = p_WB + R_WB @ p_BC
    p_WL = p_WO + leds_O @ R_WO.T
    return (p_WL - p_WC) @ R_WC  # rows: R_CW (p_WL - p_WC)


@dataclass
class TrueCamera:
    """The camera and the plate as they are, for the renderer (the estimator keeps the
    nominal model): intrinsics, mounting in B, LED positions in O, clock offset."""

    model: CameraModel
    p_BC: np.ndarray  # (3,) m, in B
    R_BC: np.ndarray  # (3, 3)
    leds_O: np.ndarray  # (4, 3) m
    clock_offset_s: float = 0.0  # s, camera clock minus the flight controller's

    @staticmethod
    def nominal(c: CameraConfig) -> TrueCamera:
        return TrueCamera(CameraModel.from_config(c), np.asarray(c.p_BC_m, float), R_BC, LED_POSITIONS_O)


@dataclass(frozen=True)
class FastProjection:
    """What `project_leds_fast` needs, as plain floats: the plate's LEDs from LED 1 in W,
    the camera mount, and the radial camera model."""

    leds_W: tuple  # 4 × (x, y, z), m: R_WO p_OL
    R_BC: tuple  # 9 floats, row by row
    p_BC: tuple  # (3,) m
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float
    k2: float
    u_max: float  # px, width - 1
    v_max: float  # px, height - 1

    @staticmethod
    def of(model: CameraModel, R_WO, p_BC, R_BC_mount, leds_O) -> FastProjection:
        leds_W = np.asarray(leds_O, float) @ np.asarray(R_WO, float).T
        return FastProjection(
            tuple(tuple(row) for row in leds_W.tolist()),
            tuple(np.asarray(R_BC_mount, float).ravel().tolist()),
            tuple(np.asarray(p_BC, float).tolist()),
            model.fx,
            model.fy,
            model.cx,
            model.cy,
            model.k1,
            model.k2,
            model.width - 1.0,
            model.height - 1.0,
        )


def project_leds_fast(
    f: FastProjection, q_WB: np.ndarray, p_WB: np.ndarray, p_WO: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 4 LEDs' pixels, visibility and camera-frame positions, in floats: what
    `led_positions_C`, `CameraModel.project` (radial k1, k2) and `in_view` with the 5 cm
    depth limit give (tests/test_fast_paths.py), at a tenth of their numpy calls.

    Parameters
    ----------
    f : FastProjection
        The plate, the mount and the camera model.
    q_WB : (4,) array_like
        Orientation of B in W [w, x, y, z] (normalised here).
    p_WB : (3,) array_like
        Position of B in W, m.
    p_WO : (3,) array_like
        LED 1 (the origin of O) in W, m.

    Returns
    -------
    uv : (4, 2) ndarray
        Pixels [u, v], px (NaN for a depth <= 1e-6 m).
    visible : (4,) ndarray of bool
        In the image and more than 0.05 m in front.
    p_CL : (4, 3) ndarray
        The LEDs in C, m.
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_floats(q_WB)
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = f.R_BC
    # R_WC = R_WB R_BC, p_WC = p_WB + R_WB p_BC.
    c00, c01, c02 = (
        r00 * b00 + r01 * b10 + r02 * b20,
        r00 * b01 + r01 * b11 + r02 * b21,
        r00 * b02 + r01 * b12 + r02 * b22,
    )
    c10, c11, c12 = (
        r10 * b00 + r11 * b10 + r12 * b20,
        r10 * b01 + r11 * b11 + r12 * b21,
        r10 * b02 + r11 * b12 + r12 * b22,
    )
    c20, c21, c22 = (
        r20 * b00 + r21 * b10 + r22 * b20,
        r20 * b01 + r21 * b11 + r22 * b21,
        r20 * b02 + r21 * b12 + r22 * b22,
    )
    px, py, pz = f.p_BC
    wx, wy, wz = (float(v) for v in p_WB)
    ox, oy, oz = (float(v) for v in p_WO)
    # LED 1 from the camera, in W.
    ox -= wx + r00 * px + r01 * py + r02 * pz
    oy -= wy + r10 * px + r11 * py + r12 * pz
    oz -= wz + r20 * px + r21 * py + r22 * pz
    uv, visible, p_CL = [], [], []
    for lx, ly, lz in f.leds_W:
        dx, dy, dz = ox + lx, oy + ly, oz + lz
        X = c00 * dx + c10 * dy + c20 * dz  # R_WCᵀ d
        Y = c01 * dx + c11 * dy + c21 * dz
        Z = c02 * dx + c12 * dy + c22 * dz
        p_CL.append((X, Y, Z))
        if Z <= 1e-6:
            uv.append((math.nan, math.nan))
            visible.append(False)
            continue
        x, y = X / Z, Y / Z
        r2 = x * x + y * y
        d = 1.0 + f.k1 * r2 + f.k2 * r2 * r2
        u, v = f.fx * x * d + f.cx, f.fy * y * d + f.cy
        uv.append((u, v))
        visible.append(Z > 0.05 and 0.0 <= u <= f.u_max and 0.0 <= v <= f.v_max)
    return np.array(uv), np.array(visible), np.array(p_CL)


# Frame info: [capture time (s), frame index, new frame (1) or dropped (0)].
FRAME_INFO = VectorLayout("frame_info", time=1, index=1, new=1)
# Feature-mode output: [u1, v1, ..., u4, v4 (px), visible1..4 (0/1)].
FEATURES = VectorLayout("features", uv=8, visible=4)
# What the shutter saw: the plant and target states at the capture, and the LEDs in C.
SNAPSHOT = VectorLayout(
    "camera_snapshot", plant_state=PLANT_STATE_SIZE, target_state=TARGET_STATE_SIZE, p_CL=12
)


class Camera(SeededSystem):
    """Captures the target at `rate_hz` from the plant and target states.

    .. pydrake_system::

        name: Camera
        input_ports:
        - plant_state
        - target_state
        output_ports:
        - image
        - features
        - frame_info
        - snapshot

    ``image`` is an ImageGrey8U (mode "image"); ``features`` the noisy LED pixels with
    visibility flags (mode "features"; in "image" mode the noise-free projection, useful
    as ground truth); ``frame_info`` [capture time (s), frame index, new (1) / dropped (0)];
    ``snapshot`` (`SNAPSHOT`) what the shutter saw: the plant and target states and the
    LEDs in C at the capture (the truth of the frame).
    Randomness comes from a generator seeded by (seed, frame index), the seed being a
    numeric parameter in the Context (`set_seed`): nothing random is kept on the system,
    and one built diagram gives, for a given seed, the frames a rebuilt one would.
    """

    def __init__(self, config: CameraConfig, R_WO: np.ndarray, seed: int, world: TrueCamera | None = None):
        """`world` is the camera and plate as they really are (intrinsics, mounting, LED
        positions, clock offset); default: exactly as configured."""
        super().__init__()
        self._config = config
        world = world or TrueCamera.nominal(config)
        self.model = world.model
        self._R_WO = np.asarray(R_WO, dtype=float)
        self._p_BC = np.asarray(world.p_BC, dtype=float)
        self._R_BC = np.asarray(world.R_BC, dtype=float)
        self._leds_O = np.asarray(world.leds_O, dtype=float)
        self._clock_offset = float(world.clock_offset_s)
        self._period = 1.0 / config.rate_hz
        self._image_mode = config.mode == "image"
        self._fast, self._fast_model = None, None  # see _fast_projection
        self._seed = self.DeclareSeedParameter(seed)
        self._plant_state = self.DeclareVectorInputPort("plant_state", PLANT_STATE_SIZE)
        self._target_state = self.DeclareVectorInputPort("target_state", TARGET_STATE_SIZE)
        # The image is rendered from the snapshot only when asked (and cached), so the
        # state stays small.
        self._snapshot = self.DeclareDiscreteState(SNAPSHOT.size)
        self._features = self.DeclareDiscreteState(FEATURES.size)
        self._info = self.DeclareDiscreteState(np.array([-1.0, -1.0, 0.0]))
        self.DeclareAbstractOutputPort(
            "image",
            lambda: Value(ImageGrey8U(config.width_px, config.height_px)),
            self._calc_image,
            {
                self.discrete_state_ticket(self._snapshot),
                self.discrete_state_ticket(self._info),
                self.numeric_parameter_ticket(NumericParameterIndex(self._seed)),
            },
        )
        self.DeclareStateOutputPort("features", self._features)
        self.DeclareStateOutputPort("frame_info", self._info)
        self.DeclareStateOutputPort("snapshot", self._snapshot)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._capture)

    def _capture(self, context, discrete_state) -> None:
        t = context.get_time()
        index = int(round(t / self._period))
        seed = self.get_seed(context)
        rng = np.random.default_rng([seed, index])
        c = self._config
        info = discrete_state.get_mutable_value(self._info)
        if c.frame_drop_probability > 0 and rng.random() < c.frame_drop_probability:
            info[FRAME_INFO.new] = 0.0  # keep the last frame's time and index: nothing new arrived
            return
        x = self._plant_state.Eval(context)
        tgt = self._target_state.Eval(context)
        uv, visible, p_CL = self._project(t, x, tgt)
        features = discrete_state.get_mutable_value(self._features)
        if self._image_mode:
            features[FEATURES.uv] = uv.ravel()
        else:
            noisy = uv + c.feature_noise_px * rng.standard_normal(uv.shape)
            features[FEATURES.uv] = np.where(visible[:, None], noisy, np.nan).ravel()
        features[FEATURES.visible] = visible
        snapshot = discrete_state.get_mutable_value(self._snapshot)
        snapshot[SNAPSHOT.plant_state] = x
        snapshot[SNAPSHOT.target_state] = tgt
        snapshot[SNAPSHOT.p_CL] = p_CL.ravel()
        info[:] = (t + self._clock_offset, index, 1.0)  # stamped by the camera's own clock

    def _project(self, t: float, x: np.ndarray, tgt: np.ndarray):
        fast = self._fast_projection()
        if fast is not None:
            uv, visible, p_CL = project_leds_fast(fast, x[STATE_Q_WB], x[STATE_P_WB], tgt[TARGET_STATE.p_WO])
        else:
            uv, visible, p_CL = self._project_reference(x, tgt)
        for o in self._config.occlusions:
            if o.start_s <= t < o.end_s:
                visible[o.led - 1] = False
        return uv, visible, p_CL

    def _fast_projection(self) -> FastProjection | None:
        """The radial model in floats for `project_leds_fast` (None with OpenCV's whole
        distortion vector, which keeps the numpy path); rebuilt if `model` was replaced."""
        if self._fast_model is not self.model:
            self._fast_model = self.model
            self._fast = (
                None
                if self.model.distortion
                else FastProjection.of(self.model, self._R_WO, self._p_BC, self._R_BC, self._leds_O)
            )
        return self._fast

    def _project_reference(self, x: np.ndarray, tgt: np.ndarray):
        """(uv, visible, p_CL) in numpy: `led_positions_C`, `CameraModel.project` and
        `in_view`, the path `project_leds_fast` is tested against."""
        R_WB = quat_to_matrix(x[STATE_Q_WB])
        p_CL = led_positions_C(
            (R_WB, x[STATE_P_WB]), tgt[TARGET_STATE.p_WO], self._R_WO, self._p_BC, self._R_BC, self._leds_O
        )
        uv = self.model.project(p_CL)
        visible = self.model.in_view(uv) & (p_CL[:, 2] > 0.05)
        return uv, visible, p_CL

    def _exposure_start_reference(self, x: np.ndarray, tgt: np.ndarray) -> np.ndarray:
        """The LEDs' pixels at the start of the exposure (a constant-velocity rewind of
        the vehicle and the plate by `exposure_s`), in numpy."""
        dt = self._config.exposure_s
        w = x[STATE_W_WB]
        R_back = cv2.Rodrigues(-w * dt)[0] if np.any(w) else np.eye(3)
        X_WB0 = (R_back @ quat_to_matrix(x[STATE_Q_WB]), x[STATE_P_WB] - x[STATE_V_WB] * dt)
        p_WO0 = tgt[TARGET_STATE.p_WO] - tgt[TARGET_STATE.v_WO] * dt
        return self.model.project(
            led_positions_C(X_WB0, p_WO0, self._R_WO, self._p_BC, self._R_BC, self._leds_O)
        )

    def _exposure_start_uv(self, x: np.ndarray, tgt: np.ndarray) -> np.ndarray:
        """`_exposure_start_reference` through `project_leds_fast`: the world-frame
        rotation by -ω dt as a quaternion on the left of q_WB."""
        dt = self._config.exposure_s
        tx, ty, tz = (-dt * float(v) for v in x[STATE_W_WB])
        a = math.sqrt(tx * tx + ty * ty + tz * tz)
        k = math.sin(0.5 * a) / a if a > 1e-12 else 0.5
        q0 = quat_multiply_floats((math.cos(0.5 * a), k * tx, k * ty, k * tz), x[STATE_Q_WB].tolist())
        p_WB0 = x[STATE_P_WB] - x[STATE_V_WB] * dt
        p_WO0 = tgt[TARGET_STATE.p_WO] - tgt[TARGET_STATE.v_WO] * dt
        return project_leds_fast(self._fast_projection(), q0, p_WB0, p_WO0)[0]

    def _calc_image(self, context, output) -> None:
        info = context.get_discrete_state(self._info).value()
        image = output.get_mutable_value().mutable_data
        if not self._image_mode or info[FRAME_INFO.index] < 0:
            image[:] = 0
            return
        snapshot = context.get_discrete_state(self._snapshot).value()
        x, tgt = snapshot[SNAPSHOT.plant_state], snapshot[SNAPSHOT.target_state]
        p_CL = snapshot[SNAPSHOT.p_CL].reshape(4, 3)
        features = context.get_discrete_state(self._features).value()
        uv, visible = features[FEATURES.uv].reshape(4, 2), features[FEATURES.visible] > 0.5
        seed = self.get_seed(context)
        rng = np.random.default_rng([seed, int(info[FRAME_INFO.index]), 2])
        self._render(x, tgt, p_CL, uv, visible, rng, seed, out=image[:, :, 0])

    def _render(
        self, x, tgt, p_CL, uv, visible, rng: np.random.Generator, seed: int, out: np.ndarray | None = None
    ) -> np.ndarray:
        """The frame from what the shutter saw (the capture's projection is reused),
        drawn into `out` (H, W) if given (the output image: no copy), else a new array."""
        c, m = self._config, self.model
        if c.motion_blur and c.exposure_s > 0:
            fast = self._fast_projection() is not None
            uv0 = self._exposure_start_uv(x, tgt) if fast else self._exposure_start_reference(x, tgt)
        else:
            uv0 = uv
        blobs = led_blobs(p_CL, uv0, uv, visible, c, m.fx)
        if c.spurious_spots_per_frame > 0:
            for _ in range(rng.poisson(c.spurious_spots_per_frame)):
                u, v = rng.uniform(0, m.width - 1), rng.uniform(0, m.height - 1)
                blobs.append(Blob((u, v), (u, v), rng.uniform(1.0, 2.5), c.spurious_peak_dn))
        bank = _noise_bank(c.width_px, c.height_px, c.black_level_dn, c.read_noise_dn, seed)
        return render_blobs(bank.background(rng, out), blobs, rng, c.conversion_gain_e_per_dn, c.motion_blur)
