"""`feedback: truth`: the true state of B relative to the servo frame T, sampled.

T translates with the target but keeps a constant orientation R_WT, so every part of
the relative state is linear in [plant state, target state, body rates]:
p_BT = R_TW (p_WT - p_WB), v_TB = R_TW (v_WB - v_WT), q_TB = q_TW ⊗ q_WB, and w_B
comes from the (ideal) gyro. It is therefore built from Drake's C++ blocks — a
Multiplexer, a MatrixGain and a ZeroOrderHold at the feedback rate — which cost no
Python per tick and can be linearized.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import DiagramBuilder, OutputPort
from pydrake.systems.primitives import MatrixGain, Multiplexer, ZeroOrderHold

from hsvs_drake.geometry.frames import (
    REL_P_BT,
    REL_Q_TB,
    REL_V_TB,
    REL_W_B,
    RELATIVE_STATE_SIZE,
    quat_from_matrix,
)
from hsvs_drake.world.plant import PLANT_STATE_SIZE, STATE_P_WB, STATE_Q_WB, STATE_V_WB
from hsvs_drake.world.target import TARGET_STATE_SIZE

# Column blocks of the multiplexed input [plant state, target state, gyro].
_PLANT = 0
_TARGET = PLANT_STATE_SIZE
_GYRO = PLANT_STATE_SIZE + TARGET_STATE_SIZE
TRUTH_INPUT_SIZE = _GYRO + 3


def quat_left_matrix(q: np.ndarray) -> np.ndarray:
    """L(q) with q ⊗ p = L(q) @ p.

    Parameters
    ----------
    q : (4,) array_like
        Quaternion [w, x, y, z].

    Returns
    -------
    (4, 4) ndarray
        L(q), the matrix of left multiplication by q on [w, x, y, z] vectors.
    """
    w, x, y, z = q
    return np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


def truth_feedback_matrix(R_WT: np.ndarray) -> np.ndarray:
    """The (13, 25) gain from [plant state, target state, body rates] to the relative state.

    Parameters
    ----------
    R_WT : (3, 3) array_like
        Orientation of the servo frame T in W (constant).

    Returns
    -------
    (13, 25) ndarray
        M with [p_BT (m, in T), v_TB (m/s, in T), q_TB ([w, x, y, z]), w_B (rad/s, in B)] =
        M @ [plant state (13: q_WB, p_WB (m), w_WB (rad/s, W), v_WB (m/s, W)),
        target state (9: p_WO (m), v_WO (m/s), a_WO (m/s²), in W), body rates (3, rad/s, B)].
    """
    R_TW = np.asarray(R_WT).T
    M = np.zeros((RELATIVE_STATE_SIZE, TRUTH_INPUT_SIZE))
    M[REL_P_BT, _TARGET : _TARGET + 3] = R_TW
    M[REL_P_BT, _PLANT + STATE_P_WB.start : _PLANT + STATE_P_WB.stop] = -R_TW
    M[REL_V_TB, _PLANT + STATE_V_WB.start : _PLANT + STATE_V_WB.stop] = R_TW
    M[REL_V_TB, _TARGET + 3 : _TARGET + 6] = -R_TW
    M[REL_Q_TB, _PLANT + STATE_Q_WB.start : _PLANT + STATE_Q_WB.stop] = quat_left_matrix(
        quat_from_matrix(R_TW)
    )
    M[REL_W_B, _GYRO : _GYRO + 3] = np.eye(3)
    return M


@dataclass
class TruthFeedback:
    """Handles of the truth-feedback blocks; `output` is the held relative state."""

    mux: Multiplexer
    gain: MatrixGain
    hold: ZeroOrderHold

    @property
    def output(self) -> OutputPort:
        return self.hold.get_output_port()


def add_truth_feedback(
    builder: DiagramBuilder,
    plant_state: OutputPort,
    target_state: OutputPort,
    body_rates: OutputPort,
    R_WT: np.ndarray,
    rate_hz: int,
) -> TruthFeedback:
    """Relative state [p_BT, v_TB, q_TB, w_B] sampled and held at `rate_hz`.

    Parameters
    ----------
    builder : DiagramBuilder
        Builder the three blocks (``truth_mux``, ``truth_relative_state``,
        ``truth_feedback``) are added to and connected in.
    plant_state : OutputPort
        The plant's 13-vector state [q_WB, p_WB (m), w_WB (rad/s), v_WB (m/s)].
    target_state : OutputPort
        The target's [p_WO (m), v_WO (m/s), a_WO (m/s²)], in W.
    body_rates : OutputPort
        The (ideal) gyro's body rates w_B, in B, rad/s.
    R_WT : (3, 3) ndarray
        Orientation of the servo frame T in W.
    rate_hz : int
        Sample rate of the hold, Hz.

    Returns
    -------
    TruthFeedback
        Handles of the blocks; its `output` is the held 13-vector relative state.
    """
    mux = builder.AddNamedSystem("truth_mux", Multiplexer([PLANT_STATE_SIZE, TARGET_STATE_SIZE, 3]))
    gain = builder.AddNamedSystem("truth_relative_state", MatrixGain(truth_feedback_matrix(R_WT)))
    hold = builder.AddNamedSystem("truth_feedback", ZeroOrderHold(1.0 / rate_hz, RELATIVE_STATE_SIZE))
    builder.Connect(plant_state, mux.get_input_port(0))
    builder.Connect(target_state, mux.get_input_port(1))
    builder.Connect(body_rates, mux.get_input_port(2))
    builder.Connect(mux.get_output_port(), gain.get_input_port())
    builder.Connect(gain.get_output_port(), hold.get_input_port())
    return TruthFeedback(mux, gain, hold)
