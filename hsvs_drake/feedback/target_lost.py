"""When vision counts as lost: the rule both feedback systems share, as a numpy function,
and the target-lost vector the controller reads (with the failsafe's escalation)."""

from __future__ import annotations

import numpy as np

from hsvs_drake.geometry.vectors import VectorLayout

# [lost (0/1), arrival time of the newest accepted measurement (s), its sequence number,
# escalated (0/1: the failsafe has escalated, latched), the time it escalated (s), the
# failsafe's velocity setpoint while lost or escalated (m/s, T's axes; zero: the brake)]
TARGET_LOST = VectorLayout("target_lost", lost=1, arrival_s=1, seq=1, escalated=1, escalated_s=1, v_sp=3)


def flies_failsafe(state) -> bool:
    """Whether the controller flies the failsafe's velocity setpoint (`TARGET_LOST.v_sp`)
    instead of servoing: vision is lost, or the failsafe has escalated (latched)."""
    return state[TARGET_LOST.lost] > 0.5 or state[TARGET_LOST.escalated] > 0.5


def update_target_lost(state: np.ndarray, seq: float, t: float, timeout_s: float) -> bool:
    """Update a `TARGET_LOST` vector in place at time t; return whether vision is lost.

    A new sequence number means a newly accepted frame has arrived (the estimator counts
    only accepted frames), whatever the latest frame's own validity. Lost means nothing
    new has *arrived* for longer than `timeout_s`: a long but steady latency is not a loss.

    Parameters
    ----------
    state : ndarray
        The `TARGET_LOST` vector; its lost flag, arrival time and sequence number are
        updated in place (the failsafe's entries are `failsafe`'s).
    seq : float
        Sequence number of the newest accepted measurement now at the input.
    t : float
        Current time, s.
    timeout_s : float
        Longest time without a new measurement before vision counts as lost, s.

    Returns
    -------
    bool
        Whether vision is lost (also written to ``state[TARGET_LOST.lost]`` as 1.0 / 0.0).
    """
    if seq != state[TARGET_LOST.seq]:
        state[TARGET_LOST.seq] = seq
        state[TARGET_LOST.arrival_s] = t
    lost = t - state[TARGET_LOST.arrival_s] > timeout_s
    state[TARGET_LOST.lost] = 1.0 if lost else 0.0
    return lost
