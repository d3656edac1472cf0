"""The high-speed camera as a Drake system: at `rate_hz` it captures the 4-LED plate.

`Camera` projects the true plate (`TrueCamera`: the camera and the plate as they really
are) from the plant and target states at each capture and, in image mode, renders the
frame on request (`hsvs_drake.sensors.renderer`); in feature mode it gives only the noisy
pixel points. The projection is `hsvs_drake.sensors.camera_model`'s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import NumericParameterIndex
from pydrake.systems.sensors import ImageGrey8U

from hsvs_drake.config import CameraConfig
from hsvs_drake.geometry.frames import quat_exp_floats, quat_multiply_floats, rotation_floats
from hsvs_drake.geometry.vectors import VectorLayout
from hsvs_drake.seeding import SeededSystem, stream
from hsvs_drake.sensors.camera_model import R_BC, CameraModel, PlateGeometry, camera_points, default_plate
from hsvs_drake.sensors.renderer import Blob, fresh_noise_around, led_blobs, noise_bank, render_blobs
from hsvs_drake.world.plant import PLANT_STATE_SIZE, STATE_P_WB, STATE_Q_WB, STATE_V_WB, STATE_W_WB
from hsvs_drake.world.target import TARGET_STATE, TARGET_STATE_SIZE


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
    def nominal(c: CameraConfig, leds_O: np.ndarray) -> TrueCamera:
        """The camera exactly as configured, seeing the plate `leds_O` (4, 3) m in O."""
        return TrueCamera(
            CameraModel.from_config(c), np.asarray(c.p_BC_m, float), R_BC, np.asarray(leds_O, float)
        )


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
        positions, clock offset); default: exactly as configured, seeing the default plate."""
        super().__init__()
        self._config = config
        world = world or TrueCamera.nominal(config, default_plate())
        self.model = world.model  # may be replaced: the projection reads it at each frame
        self._plate = PlateGeometry.of(R_WO, world.leds_O, world.p_BC, world.R_BC)
        self._clock_offset = float(world.clock_offset_s)
        self._period = 1.0 / config.rate_hz
        self._image_mode = config.mode == "image"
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
        rng = stream(seed, f"{self.get_name()}/capture", index)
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
        """(uv, visible, p_CL) of the LEDs at the capture: pixels (4, 2) px, in view and
        more than 5 cm in front and not occluded at t (4,), and the points in C (4, 3) m."""
        uv, visible, p_CL = self._project_leds(x[STATE_Q_WB], x[STATE_P_WB], tgt[TARGET_STATE.p_WO])
        for o in self._config.occlusions:
            if o.start_s <= t < o.end_s:
                visible[o.led - 1] = False
        return uv, visible, p_CL

    def _project_leds(self, q_WB, p_WB, p_WO) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The LEDs' pixels, visibility (in view, more than 5 cm in front) and points in
        C for the body at (q_WB, p_WB) and LED 1 at p_WO."""
        p_CL = np.array(camera_points(self._plate, rotation_floats(q_WB), p_WB, p_WO))
        uv = self.model.project(p_CL)
        return uv, self.model.in_view(uv) & (p_CL[:, 2] > 0.05), p_CL

    def _exposure_start_uv(self, x: np.ndarray, tgt: np.ndarray) -> np.ndarray:
        """The LEDs' pixels at the start of the exposure: a constant-velocity rewind of
        the vehicle and the plate by `exposure_s`."""
        dt = self._config.exposure_s
        # q_WB(t − dt) = Exp(−ω_W dt) ⊗ q_WB: the world-frame rotation on the left.
        tx, ty, tz = (-dt * float(v) for v in x[STATE_W_WB])
        q0 = quat_multiply_floats(quat_exp_floats(tx, ty, tz), x[STATE_Q_WB].tolist())
        p_WB0 = x[STATE_P_WB] - x[STATE_V_WB] * dt
        p_WO0 = tgt[TARGET_STATE.p_WO] - tgt[TARGET_STATE.v_WO] * dt
        return self._project_leds(q0, p_WB0, p_WO0)[0]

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
        index = int(info[FRAME_INFO.index])
        self._render(x, tgt, p_CL, uv, visible, seed, index, out=image[:, :, 0])

    def _render(
        self, x, tgt, p_CL, uv, visible, seed: int, index: int, out: np.ndarray | None = None
    ) -> np.ndarray:
        """The frame from what the shutter saw (the capture's projection is reused),
        drawn into `out` (H, W) if given (the output image: no copy), else a new array."""
        c, m = self._config, self.model
        # Streams of frame `index`: the rendering (the bank's crop (k, dy, dx) first, then
        # the spurious spots and the shot noise) and the fresh read noise around the LEDs.
        name = self.get_name()
        rng = stream(seed, f"{name}/render", index)
        uv0 = self._exposure_start_uv(x, tgt) if c.motion_blur and c.exposure_s > 0 else uv
        blobs = led_blobs(p_CL, uv0, uv, visible, c, m.fx)
        if c.spurious_spots_per_frame > 0:
            for _ in range(rng.poisson(c.spurious_spots_per_frame)):
                u, v = rng.uniform(0, m.width - 1), rng.uniform(0, m.height - 1)
                blobs.append(Blob((u, v), (u, v), rng.uniform(1.0, 2.5), c.spurious_peak_dn))
        bank = noise_bank(
            c.width_px, c.height_px, c.black_level_dn, c.read_noise_dn, seed, f"{name}/noise_bank"
        )
        fresh = stream(seed, f"{name}/read_noise", index)
        background = fresh_noise_around(
            bank.background(rng, out), blobs, c.black_level_dn, c.read_noise_dn, fresh
        )
        return render_blobs(background, blobs, rng, c.conversion_gain_e_per_dn, c.motion_blur)
