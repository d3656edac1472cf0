"""What both feedback systems output, declared once: the controllers' relative state and
the target-lost flag, both state updated at the position controller's rate."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from pydrake.systems.framework import LeafSystem

from hsvs_drake.feedback.target_lost import TARGET_LOST
from hsvs_drake.geometry.frames import REL_Q_TB, RELATIVE_STATE_SIZE


def declare_feedback_outputs(system: LeafSystem, rate_hz: float, update: Callable) -> tuple[int, int]:
    """Declare ``relative_state`` and ``target_lost`` on `system`, updated by `update`.

    Both are discrete state (held between ticks) and output ports; `update` (a discrete
    update handler ``(context, discrete_state)``) runs every 1 / `rate_hz` s and once at
    initialization, so the outputs are meaningful from t = 0.

    Parameters
    ----------
    system : LeafSystem
        The feedback system, inside its ``__init__``.
    rate_hz : float
        Update rate, Hz (the position controller's).
    update : callable
        The system's discrete update handler.

    Returns
    -------
    relative_state : int
        Index of the discrete state behind ``relative_state``: the 13-vector of
        `hsvs_drake.geometry.frames`, starting at zero with the identity attitude.
    target_lost : int
        Index of the discrete state behind ``target_lost`` (`TARGET_LOST`), starting at 0.
    """
    initial = np.zeros(RELATIVE_STATE_SIZE)
    initial[REL_Q_TB.start] = 1.0  # q_TB = identity (w = 1)
    relative_state = system.DeclareDiscreteState(initial)
    lost = system.DeclareDiscreteState(TARGET_LOST.size)
    system.DeclareStateOutputPort("relative_state", relative_state)
    system.DeclareStateOutputPort("target_lost", lost)
    system.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, 0.0, update)
    system.DeclareInitializationDiscreteUpdateEvent(update)
    return relative_state, lost
