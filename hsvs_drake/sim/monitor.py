"""Whether a run diverged, judged on the simulation itself: a monitor of the plant's
state at the position controller's rate (not of the log, whose samples can miss an
excursion), relative to where the run is going.

`divergence_step` is the rule as a function of one tick; `DivergenceMonitor` the thin
system that applies it every position-controller tick and holds the verdict, which
`sim.results.run_status` reads from the final context.

The rule: the state is not finite; or the tilt is past `DIVERGED_TILT_DEG`; or the
distance from where the run is going has grown `DIVERGED_DISTANCE_M` beyond the closest
it has come. While servoing that is the setpoint: a run that starts far away
(`simulation.initial_offset_m`) and closes in is converging, however far it started, so
the start transient is no divergence, and once near the setpoint the bound is the
distance itself. While the target is lost the vehicle brakes and holds its world
position: the distance is its stray from where it lost the target (after an
escalation, descending to `target_lost.safe_height_m` is no stray). Each change of
reference starts the closest afresh.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from hsvs_drake.feedback.target_lost import TARGET_LOST
from hsvs_drake.geometry.vectors import VectorLayout
from hsvs_drake.world.plant import PLANT_STATE_SIZE, STATE_P_WB, STATE_Q_WB
from hsvs_drake.world.target import TARGET_STATE

# A run counts as diverged once the vehicle has moved this much farther from where it is
# going than the closest it came to it, or is tilted this much.
DIVERGED_DISTANCE_M = 1.0
DIVERGED_TILT_DEG = 80.0

# Why the monitor tripped (`MONITOR.cause`).
CAUSE_NONE, CAUSE_DISTANCE, CAUSE_TILT, CAUSE_NOT_FINITE, CAUSE_STRAY = 0.0, 1.0, 2.0, 3.0, 4.0
# The rotor command went non-finite (a gain overflowed): Drake stops on the NaN force
# before the plant's state, which this monitor ticks on, is anything but finite.
CAUSE_COMMAND_NOT_FINITE = 5.0
# What the run is doing (`MONITOR.mode`): servoing to the setpoint, braking with the
# target lost, or escalated (the failsafe holds and descends, latched).
SERVO, LOST, ESCALATED = 0.0, 1.0, 2.0

# [tripped (0/1), time it tripped (s), cause (CAUSE_*), distance from where the run is
# going then (m), the closest it had come (m), tilt then (deg), mode (SERVO, LOST,
# ESCALATED), the world position where the target was lost (m) and the tick it was seen
# lost (s), the time the failsafe escalated (s; -1: never)]; while not tripped, distance
# and tilt are the latest tick's.
MONITOR = VectorLayout(
    "divergence",
    tripped=1,
    time_s=1,
    cause=1,
    distance_m=1,
    closest_m=1,
    tilt_deg=1,
    mode=1,
    lost_at_W=3,
    lost_s=1,
    escalated_s=1,
)


def initial_monitor() -> np.ndarray:
    """A `MONITOR` vector before the first tick: servoing, nothing seen yet."""
    m = np.zeros(MONITOR.size)
    m[MONITOR.closest_m], m[MONITOR.escalated_s] = math.inf, -1.0
    return m


def divergence_step(memory: np.ndarray, t: float, distance_m: float, tilt_deg: float, finite: bool) -> bool:
    """Apply the divergence rule at one tick; update `memory` in place.

    Parameters
    ----------
    memory : ndarray
        The `MONITOR` vector (its mode says what `distance_m` is from); nothing changes
        once it has tripped.
    t : float
        The tick's time, s.
    distance_m : float
        The vehicle's distance from where the run is going (the setpoint; where it lost
        the target), m.
    tilt_deg : float
        The angle between body z and the vertical, deg.
    finite : bool
        Whether the plant's and the target's states are all finite.

    Returns
    -------
    bool
        Whether the run has diverged (at this tick or before).
    """
    M = MONITOR
    if memory[M.tripped]:
        return True
    closest = min(memory[M.closest_m], distance_m) if finite else memory[M.closest_m]
    if not finite:
        cause = CAUSE_NOT_FINITE
    elif tilt_deg > DIVERGED_TILT_DEG:
        cause = CAUSE_TILT
    elif distance_m - closest > DIVERGED_DISTANCE_M:
        cause = CAUSE_DISTANCE if memory[M.mode] == SERVO else CAUSE_STRAY
    else:
        cause = CAUSE_NONE
    memory[M.distance_m], memory[M.closest_m], memory[M.tilt_deg] = distance_m, closest, tilt_deg
    if cause != CAUSE_NONE:
        memory[M.tripped], memory[M.time_s], memory[M.cause] = 1.0, t, cause
    return cause != CAUSE_NONE


def divergence_reason(memory: np.ndarray) -> str:
    """The tripped monitor's verdict as one clause ("" if it has not tripped)."""
    M = MONITOR
    if not memory[M.tripped]:
        return ""
    d, closest, tilt = memory[M.distance_m], memory[M.closest_m], memory[M.tilt_deg]
    cause = memory[M.cause]
    if cause == CAUSE_NOT_FINITE:
        return "the plant's state is not finite (NaN or infinite position, attitude or velocity)"
    if cause == CAUSE_COMMAND_NOT_FINITE:
        return "the controller's rotor command is not finite (NaN or infinite: a gain or state overflowed)"
    if cause == CAUSE_TILT:
        where = "the setpoint" if memory[M.mode] == SERVO else "where it lost the target"
        return f"tilt {tilt:.0f} deg, past {DIVERGED_TILT_DEG:.0f} deg ({d:.2f} m from {where})"
    if cause == CAUSE_STRAY:
        return (
            f"strayed {d:.2f} m in the world from where it lost the target (bound "
            f"{DIVERGED_DISTANCE_M:g} m); tilt {tilt:.0f} deg"
        )
    return (
        f"{d:.2f} m from the setpoint, {d - closest:.2f} m farther than the closest it came ({closest:.2f} m; "
        f"bound {DIVERGED_DISTANCE_M:g} m); tilt {tilt:.0f} deg"
    )


class DivergenceMonitor(LeafSystem):
    """Applies `divergence_step` to the plant's state at `rate_hz`.

    .. pydrake_system::

        name: DivergenceMonitor
        input_ports:
        - plant_state
        - target_state
        - target_lost (optional)
        output_ports:
        - divergence

    - ``plant_state``: [q_WB (w, x, y, z), p_WB (m), w_WB (rad/s), v_WB (m/s)], in W.
    - ``target_state``: `TARGET_STATE`, [p_WO (m), v_WO (m/s), a_WO (m/s²)], in W.
    - ``target_lost``: the feedback's `TARGET_LOST` (unconnected: always servoing).
    - ``divergence``: `MONITOR`, the verdict (held state).

    Ticks at the position controller's rate, from t = 0 (an initialization update
    takes the start's distance as the closest so far). Reads nothing the loop uses and
    feeds nothing: the run is the same with or without it.
    """

    def __init__(self, rate_hz: int, R_WT: np.ndarray, p_BT_sp: list[float], safe_height_m: float = 0.0):
        super().__init__()
        self._R_TW = np.asarray(R_WT, dtype=float).T.tolist()
        self._sp = [float(v) for v in p_BT_sp]
        self._safe_height = float(safe_height_m)
        self._plant = self.DeclareVectorInputPort("plant_state", PLANT_STATE_SIZE)
        self._target = self.DeclareVectorInputPort("target_state", TARGET_STATE.size)
        self._lost = self.DeclareVectorInputPort("target_lost", TARGET_LOST.size)
        self._memory = self.DeclareDiscreteState(initial_monitor())
        self.DeclareStateOutputPort("divergence", self._memory)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)

    def _update(self, context, discrete_state) -> None:
        M = MONITOR
        memory = discrete_state.get_mutable_value(self._memory)
        if memory[M.tripped]:
            return
        xs = self._plant.Eval(context).tolist()
        p_WO = self._target.Eval(context)[TARGET_STATE.p_WO].tolist()
        # A sum is NaN or infinite if any term is (or if finite terms pass 1e308: diverged too).
        if not math.isfinite(sum(xs) + p_WO[0] + p_WO[1] + p_WO[2]):
            divergence_step(memory, context.get_time(), math.nan, math.nan, False)
            return
        mode = self._mode(context, memory, xs)
        distance, tilt = relative_distance_and_tilt(xs, p_WO, self._R_TW, self._sp)
        if mode != SERVO:
            lower = memory[M.lost_at_W][2] if mode == LOST else min(memory[M.lost_at_W][2], self._safe_height)
            distance = world_stray(xs[STATE_P_WB], memory[M.lost_at_W].tolist(), lower)
        divergence_step(memory, context.get_time(), distance, tilt, True)

    def trip_command_not_finite(self, root_context) -> None:
        """Record, in the root context's monitor state, that the rotor command went
        non-finite at the context's time (`sim.simulate` calls it when Drake stopped on
        a NaN force); a verdict already reached stands."""
        memory = self.GetMyMutableContextFromRoot(root_context).get_mutable_discrete_state(self._memory)
        m = memory.get_mutable_value()
        if not m[MONITOR.tripped]:
            m[MONITOR.tripped], m[MONITOR.time_s] = 1.0, root_context.get_time()
            m[MONITOR.cause] = CAUSE_COMMAND_NOT_FINITE

    def _mode(self, context, memory: np.ndarray, x: list[float]) -> float:
        """This tick's mode from the feedback's target-lost vector; a change of mode
        starts the closest afresh (and a loss notes where it began)."""
        M, L = MONITOR, TARGET_LOST
        mode = SERVO
        if self._lost.HasValue(context):
            lost = self._lost.Eval(context)
            mode = ESCALATED if lost[L.escalated] > 0.5 else LOST if lost[L.lost] > 0.5 else SERVO
            if mode == ESCALATED and memory[M.escalated_s] < 0:
                memory[M.escalated_s] = lost[L.escalated_s]
        if mode != memory[M.mode]:
            if memory[M.mode] == SERVO:
                memory[M.lost_at_W], memory[M.lost_s] = x[STATE_P_WB], context.get_time()
            memory[M.mode], memory[M.closest_m] = mode, math.inf
        return mode


def world_stray(p_WB: list[float], p_ref: list[float], lower_z: float) -> float:
    """How far the vehicle is from holding its world position `p_ref` (m): horizontally,
    and vertically above p_ref's height or below `lower_z` (m; where a descent may go)."""
    dx, dy = p_WB[0] - p_ref[0], p_WB[1] - p_ref[1]
    dz = max(p_WB[2] - p_ref[2], lower_z - p_WB[2], 0.0)
    return math.sqrt(dx * dx + dy * dy + dz * dz)


def relative_distance_and_tilt(
    x: list[float], p_WO: list[float], R_TW: list[list[float]], p_BT_sp: list[float]
) -> tuple[float, float]:
    """The vehicle's distance from its setpoint and its tilt, from the plant's state.

    Parameters
    ----------
    x : list of 13 float
        The plant's state [q_WB, p_WB (m), w_WB, v_WB], in W.
    p_WO : list of 3 float
        The target's origin in W, m (T's origin: LED 1).
    R_TW : 3 × 3 nested list
        Orientation of W in T.
    p_BT_sp : list of 3 float
        The setpoint: T's origin from B, in T, m.

    Returns
    -------
    (float, float)
        |p_BT - p_BT_sp| (m), with p_BT = R_TW (p_WO - p_WB); and the tilt, deg: the angle
        between body z and W's z (T is levelled: the same in T).
    """
    w, qx, qy, qz = x[STATE_Q_WB]
    bx, by, bz = x[STATE_P_WB]
    dx, dy, dz = p_WO[0] - bx, p_WO[1] - by, p_WO[2] - bz
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R_TW
    ex = r00 * dx + r01 * dy + r02 * dz - p_BT_sp[0]
    ey = r10 * dx + r11 * dy + r12 * dz - p_BT_sp[1]
    ez = r20 * dx + r21 * dy + r22 * dz - p_BT_sp[2]
    n2 = w * w + qx * qx + qy * qy + qz * qz
    # R_WB[2, 2] = (w² - x² - y² + z²) / |q|²: the cosine of the tilt
    cos_tilt = max(-1.0, min(1.0, (w * w - qx * qx - qy * qy + qz * qz) / n2)) if n2 > 0 else math.nan
    return math.sqrt(ex * ex + ey * ey + ez * ez), math.degrees(math.acos(cos_tilt))
