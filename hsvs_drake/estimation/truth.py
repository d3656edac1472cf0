"""`feedback: truth`: the true state of B relative to the servo frame T, sampled."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from hsvs_drake.frames import RELATIVE_STATE_SIZE, relative_state
from hsvs_drake.plant import PLANT_STATE_SIZE, STATE_P_WB, STATE_Q_WB, STATE_V_WB, STATE_W_WB
from hsvs_drake.target import TARGET_STATE_SIZE


class TruthFeedback(LeafSystem):
    """Samples the true relative state at `rate_hz` and holds it.

    .. pydrake_system::

        name: TruthFeedback
        input_ports:
        - plant_state
        - target_state
        output_ports:
        - relative_state

    ``plant_state`` is the free body's 13-vector (q_WB, p_WB, w_WB, v_WB); ``target_state``
    is [p_WO, v_WO, a_WO]. ``relative_state`` is [p_BT (m, T), v_TB (m/s, T), q_TB,
    w_B (rad/s, B)]. T is fixed to LED 1 with the constant orientation R_WT.
    """

    def __init__(self, rate_hz: int, R_WT: np.ndarray):
        super().__init__()
        self._R_WT = np.array(R_WT, dtype=float)
        self._plant_state = self.DeclareVectorInputPort("plant_state", PLANT_STATE_SIZE)
        self._target_state = self.DeclareVectorInputPort("target_state", TARGET_STATE_SIZE)
        initial = np.zeros(RELATIVE_STATE_SIZE)
        initial[6] = 1.0
        self._state = self.DeclareDiscreteState(initial)
        self.DeclareStateOutputPort("relative_state", self._state)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        # So the controllers' first tick at t = 0 sees the initial state, not zeros.
        self.DeclareInitializationDiscreteUpdateEvent(self._update)

    def _update(self, context, discrete_state) -> None:
        x = self._plant_state.Eval(context)
        tgt = self._target_state.Eval(context)
        rel = relative_state(
            x[STATE_Q_WB], x[STATE_P_WB], x[STATE_W_WB], x[STATE_V_WB], tgt[0:3], tgt[3:6], self._R_WT
        )
        discrete_state.set_value(self._state, rel)
