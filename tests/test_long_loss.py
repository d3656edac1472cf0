"""A long loss ends safely (issue 19 §7): with every LED hidden from mid-leg of
tracking_fast the vehicle brakes in the world and either reacquires and servos again or,
after `target_lost.escalate_after_s`, escalates: level, holding its world position on
the IMU and barometer, descending at a bounded rate to the safe height, with status
`target_lost` at the time it escalated. Never diverged."""

import math
import re

import numpy as np
import pytest
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator

from hsvs_drake.config import ConfigError, OcclusionConfig, TargetLostConfig, VehicleConfig, load_scenario
from hsvs_drake.config.overrides import apply_value
from hsvs_drake.feedback.failsafe import (
    Drag,
    escalated_velocity_setpoint,
    escalation_due,
    world_velocity_step,
)
from hsvs_drake.feedback.target_lost import TARGET_LOST
from hsvs_drake.geometry.frames import GRAVITY
from hsvs_drake.sim.monitor import CAUSE_STRAY, MONITOR, DivergenceMonitor, initial_monitor
from hsvs_drake.sim.results import escalation_reason
from hsvs_drake.sim.simulate import run

from conftest import DIAGRAMS

# Mid-leg of tracking_fast's first leg (3.0 s + half its 1.7 s) and of the second
# (coming back, after the 1 s dwell), as tests/test_robustness.py's lost_mid_leg.
LEGS = {"first_leg": 3.0 + 0.85, "second_leg": 6.55}
HIDDEN_S = 2.0
TILT_MAX_DEG, DESCENT_MAX_MPS, STRAY_MAX_M = 20.0, 0.5, 1.0


def hidden(mode: str, t0: float, seed: int, hidden_s: float = HIDDEN_S, after_s: float = 8.0):
    """tracking_fast with every LED hidden for `hidden_s` from t0, run `after_s` past t0
    (long enough for a loss that is not reacquired to escalate and descend)."""
    s = load_scenario(DIAGRAMS / "tracking_fast.yaml")
    s.camera.mode, s.simulation.seed = mode, seed
    s.simulation.duration_s = t0 + after_s
    s.camera.occlusions = [OcclusionConfig(led=i, start_s=t0, end_s=t0 + hidden_s) for i in (1, 2, 3, 4)]
    return run(s)


def loss_window(log, t0: float) -> tuple[int, int, bool]:
    """(index where the LEDs go dark, index where vision is back or the log's end,
    whether it came back)."""
    t, lost = log["time"], log["target_lost"] > 0.5
    k0 = int(np.searchsorted(t, t0))
    k_lost = k0 + int(np.argmax(lost[k0:]))
    assert lost[k_lost], "the hidden LEDs never raised target_lost"
    back = ~lost[k_lost:]
    return (k0, k_lost + int(np.argmax(back)), True) if back.any() else (k0, len(t), False)


def assert_ends_safely(r, t0: float) -> str:
    """The Done-when of §7 for one run; returns "reacquired" or "escalated"."""
    m, log = r.metrics, r.log
    assert m["status"] not in ("diverged", "failed"), m["status_reason"]
    k0, k1, back = loss_window(log, t0)
    t = log["time"]
    p_W = np.column_stack([log[f"p_WB_{a}"] for a in "xyz"])
    # Measured from the moment the LEDs go dark (the brake's way counts) to vision's
    # return or the end: in the world, horizontally (an escalation descends on purpose).
    stray = np.linalg.norm(p_W[k0:k1, :2] - p_W[k0, :2], axis=1).max()
    assert stray < STRAY_MAX_M, stray
    assert log["tilt_deg"][k0:k1].max() < TILT_MAX_DEG
    descent = -np.diff(p_W[k0:k1, 2]) / np.diff(t[k0:k1])
    assert descent.max() <= DESCENT_MAX_MPS
    if m["status"] == "target_lost":
        # Escalated after escalate_after_s of loss (the flag rises timeout_s after the
        # last measurement), within a controller tick; until then it braked in 3-D.
        k_lost = k0 + int(np.argmax(log["target_lost"][k0:] > 0.5))
        assert m["status_time_s"] >= t[k_lost] + r.scenario.target_lost.escalate_after_s - 0.005
        braking = slice(k0, int(np.searchsorted(t, m["status_time_s"])))
        assert np.linalg.norm(p_W[braking] - p_W[k0], axis=1).max() < STRAY_MAX_M
        return "escalated"
    assert back, "neither reacquired nor escalated"
    # Reacquired before escalating: the brake held its height, and back on vision it
    # servos again (as tests/test_robustness.py's lost_mid_leg asks).
    assert np.abs(p_W[k0:k1, 2] - p_W[k0, 2]).max() < 0.3
    err = np.column_stack([log[f"p_BT_{a}"] - log[f"p_BT_sp_{a}"] for a in "xyz"])
    servoing = t > t[k1] + 3.0
    assert servoing.any() and np.abs(err[servoing]).max() < 0.1
    return "reacquired"


@pytest.mark.slow
@pytest.mark.parametrize("leg", sorted(LEGS))
@pytest.mark.parametrize("seed", [3, 5])
def test_a_2_s_loss_mid_leg_ends_safely(leg, seed):
    """Seed 3 braked into the plate on the IMU-integrated velocity (2.3 m stray, never
    reacquired); seed 5 is the issue's."""
    assert_ends_safely(hidden("features", LEGS[leg], seed), LEGS[leg])


@pytest.mark.study
@pytest.mark.parametrize("mode", ["features", "image"])
@pytest.mark.parametrize("leg", sorted(LEGS))
@pytest.mark.parametrize("seed", range(1, 11))
def test_a_2_s_loss_mid_leg_ends_safely_on_every_seed(mode, leg, seed):
    assert_ends_safely(hidden(mode, LEGS[leg], seed), LEGS[leg])


@pytest.fixture(scope="module")
def never_back():
    """The LEDs hidden mid-leg for 6 s: the loss escalates at 5.1 s, and vision returning
    at 6 s does not undo it (the escalation is latched, as PX4's land failsafe)."""
    t0 = LEGS["first_leg"]
    return hidden("features", t0, 3, hidden_s=6.0, after_s=12.0), t0


@pytest.mark.slow
def test_a_long_loss_escalates_levels_holds_and_descends_to_the_safe_height(never_back):
    r, t0 = never_back
    assert assert_ends_safely(r, t0) == "escalated"
    m, log, cfg = r.metrics, r.log, r.scenario.target_lost
    assert "escalated at t =" in m["status_reason"] and "vision lost from t =" in m["status_reason"]
    t = log["time"]
    p_W = np.column_stack([log[f"p_WB_{a}"] for a in "xyz"])
    after = t >= m["status_time_s"]
    # Level and held in the world (on dead reckoning: what it drifts stays in the 1 m of
    # assert_ends_safely), down to the safe height at the descent rate.
    settled = t >= m["status_time_s"] + 1.0
    speed_xy = np.linalg.norm(np.diff(p_W[settled, :2], axis=0), axis=1) / np.diff(t[settled])
    assert speed_xy.max() < 0.1
    assert log["tilt_deg"][after].max() < 5.0
    assert abs(p_W[-1, 2] - cfg.safe_height_m) < 0.1
    descent = -np.diff(p_W[after, 2]) / np.diff(t[after])
    assert descent.max() <= cfg.descent_rate_mps * 1.2
    assert descent.max() > cfg.descent_rate_mps * 0.8  # it does descend at the rate
    # Vision came back after t0 + 6 s (a loss episode ended), and the vehicle went on
    # descending: latched.
    ends = [end for _, end in m["target_lost_episodes_s"] if end is not None]
    assert ends and ends[0] >= t0 + 6.0
    assert p_W[-1, 2] < p_W[int(np.searchsorted(t, ends[0])), 2] - 0.5


# --- the failsafe's functions against closed forms -----------------------------------------


def test_the_world_velocity_is_the_thrust_axis_acceleration_without_drag():
    roll = 0.2
    q = RotationMatrix(RollPitchYaw(roll, 0.0, 0.0)).ToQuaternion().wxyz()
    f_z = GRAVITY / math.cos(roll)  # the thrust that holds the height at this tilt
    vx, vy, vz = world_velocity_step([0.1, -0.2, 0.0], q, f_z + 0.05, 0.05, 0.3, None, 0.01)
    # Rolled right (about x), thrust along body z pushes along -y: a_y = -g tan(roll).
    assert vx == pytest.approx(0.1)
    assert vy == pytest.approx(-0.2 - GRAVITY * math.tan(roll) * 0.01)
    assert vz == 0.3  # the EKF's vertical velocity, as given


def test_the_world_velocity_decelerates_by_the_airframes_drag():
    v = VehicleConfig(rotor_drag_per_s=[0.5, 0.4], body_drag_area_m2=0.01)
    drag = Drag(v.mass_kg, v, 1.2)
    level = [1.0, 0.0, 0.0, 0.0]
    vx, vy, _ = world_velocity_step([1.0, 2.0, 0.0], level, GRAVITY, 0.0, 0.0, drag, 0.01)
    speed = math.hypot(1.0, 2.0)
    body = 0.5 * 1.2 * 0.01 * speed / v.mass_kg  # ½ ρ C_d A |v| / m
    assert vx == pytest.approx(1.0 - (0.5 + body) * 1.0 * 0.01)
    assert vy == pytest.approx(2.0 - (0.4 + body) * 2.0 * 0.01)


def test_the_escalated_setpoint_returns_to_the_hold_point_within_its_limits():
    vx, vy, vz = escalated_velocity_setpoint([0.1, -0.05, 0.0], 1.5, 0.5, [2.0, 2.0, 2.0], 5.0, 0.3)
    assert (vx, vy, vz) == (pytest.approx(-0.2), pytest.approx(0.1), -0.3)
    vx, vy, _ = escalated_velocity_setpoint([3.0, 4.0, 0.0], 0.5, 0.5, [2.0, 2.0, 2.0], 1.0, 0.3)
    assert math.hypot(vx, vy) == pytest.approx(1.0) and vx / vy == pytest.approx(0.75)
    assert escalated_velocity_setpoint([0, 0, 0], 0.55, 0.5, [2.0, 2.0, 2.0], 1.0, 0.3)[2] == pytest.approx(
        -0.1
    )


def test_escalation_is_due_after_the_timeout_and_the_delay():
    assert not escalation_due(5.0999, 0.0, 0.1, 5.0)
    assert escalation_due(5.1001, 0.0, 0.1, 5.0)


def test_the_monitor_judges_a_lost_vehicle_by_its_stray_in_the_world():
    monitor = DivergenceMonitor(250, np.eye(3), [0.6, 0.1, 0.1], safe_height_m=0.5)
    ctx = monitor.CreateDefaultContext()
    x = np.zeros(13)
    x[0], x[6] = 1.0, 1.5  # level, 1.5 m up
    lost = np.zeros(TARGET_LOST.size)
    lost[TARGET_LOST.lost] = 1.0
    monitor.GetInputPort("target_state").FixValue(ctx, np.array([3.0, 0, 1.5, 0, 0, 0, 0, 0, 0]))
    monitor.GetInputPort("target_lost").FixValue(ctx, lost)
    monitor.GetInputPort("plant_state").FixValue(ctx, x)
    sim = Simulator(monitor, ctx)
    sim.AdvanceTo(0.01)  # 2.4 m from the setpoint, but that is where it lost the target
    lost[TARGET_LOST.escalated], lost[TARGET_LOST.escalated_s] = 1.0, 0.01
    monitor.GetInputPort("target_lost").FixValue(ctx, lost)
    x[6] = 0.5  # descended 1 m to the safe height: no stray
    monitor.GetInputPort("plant_state").FixValue(ctx, x)
    sim.AdvanceTo(0.02)
    verdict = monitor.GetOutputPort("divergence").Eval(ctx)
    assert verdict[MONITOR.tripped] == 0.0 and verdict[MONITOR.escalated_s] == 0.01
    x[4] = 1.01  # 1.01 m sideways in the world
    monitor.GetInputPort("plant_state").FixValue(ctx, x)
    sim.AdvanceTo(0.03)
    verdict = monitor.GetOutputPort("divergence").Eval(ctx)
    assert verdict[MONITOR.cause] == CAUSE_STRAY


def _short_escalation(safe_height_m: float):
    """position_hold (features, 2 s) with every LED hidden from 0.5 s, escalating 0.3 s
    after the loss, at the vehicle's ~1.4 m."""
    s = load_scenario(DIAGRAMS / "position_hold.yaml")
    s.camera.mode, s.simulation.duration_s, s.evaluation.start_s = "features", 2.0, 0.2
    s.camera.occlusions = [OcclusionConfig(led=i, start_s=0.5, end_s=2.0) for i in (1, 2, 3, 4)]
    s.target_lost.escalate_after_s, s.target_lost.safe_height_m = 0.3, safe_height_m
    return run(s)


def _escalation_heights(m: dict, log: dict) -> tuple[float, float]:
    """The vehicle's world z (m) when vision was lost and when the failsafe escalated,
    read off the log at the times the status gives."""
    t, z = log["time"], log["p_WB_z"]
    times = re.search(
        r"vision lost from t = ([0-9.]+) s; the failsafe escalated at t = ([0-9.]+) s", m["status_reason"]
    )
    return float(np.interp(float(times.group(1)), t, z)), float(np.interp(float(times.group(2)), t, z))


@pytest.mark.parametrize("safe_height_m, descends", [(10.0, False), (0.5, True)])
def test_the_escalation_says_whether_it_descends_or_holds_its_height(safe_height_m, descends):
    """The failsafe never climbs: with the safe height above the vehicle it holds its
    height, and the status said "descending at 0.3 m/s to 10 m" all the same."""
    r = _short_escalation(safe_height_m)
    m, log = r.metrics, r.log
    assert m["status"] == "target_lost", m["status_reason"]
    _, z_esc = _escalation_heights(m, log)
    assert (z_esc > safe_height_m) == descends  # each case is the one it is named
    descent = z_esc - log["p_WB_z"][-1]  # in the 1.1 s after escalating, at most 0.3 m/s
    if descends:
        assert m["status_reason"].endswith(", descending at 0.3 m/s to 0.5 m")
        assert descent > 0.2
    else:
        held = re.search(r"holding its world position and its height \(([0-9.]+) m when it escalated; "
                         r"target_lost\.safe_height_m 10 m is not below it", m["status_reason"])  # fmt: skip
        assert held, m["status_reason"]
        assert float(held.group(1)) == pytest.approx(z_esc, abs=0.01)  # the log's height then
        assert abs(descent) < 0.1 and "descending" not in m["status_reason"]


def test_a_safe_height_between_the_heights_at_the_loss_and_at_the_escalation_is_held():
    """The vehicle sinks a little between losing vision and escalating: a safe height
    between the two is above it when the failsafe decides, so it holds (the same flight as
    with a safe height of 10 m), and the status says so (it said "descending to" it)."""
    high = _short_escalation(10.0)
    z_lost, z_esc = _escalation_heights(high.metrics, high.log)
    assert z_lost - z_esc > 0.005  # the case exists in this flight
    between = _short_escalation(0.5 * (z_lost + z_esc))
    np.testing.assert_allclose(between.log["p_WB_z"], high.log["p_WB_z"], atol=1e-9)  # held, as at 10 m
    assert "and its height" in between.metrics["status_reason"]
    assert "descending" not in between.metrics["status_reason"]


def test_a_safe_height_at_the_height_where_it_escalated_is_held():
    monitor = initial_monitor()
    monitor[MONITOR.lost_at_W], monitor[MONITOR.lost_s], monitor[MONITOR.escalated_s] = [0, 0, 1.3], 1.0, 6.1
    lost = TargetLostConfig(safe_height_m=1.25)
    assert escalation_reason(monitor, lost, z_escalated=1.25).endswith(
        "holding its world position and its height (1.25 m when it escalated; "
        "target_lost.safe_height_m 1.25 m is not below it and the failsafe never climbs)"
    )
    lost = TargetLostConfig(safe_height_m=1.2)
    assert escalation_reason(monitor, lost, z_escalated=1.25).endswith(
        "holding its world position, descending at 0.3 m/s to 1.2 m"
    )


# --- the escalation's fields act only where it exists ----------------------------------------


@pytest.mark.parametrize(
    "scenario, field, acts",
    [
        ("position_hold_vision.yaml", "target_lost.escalate_after_s", "only vision_ekf escalates"),
        ("position_hold_vision.yaml", "target_lost.safe_height_m", "only vision_ekf escalates"),
        ("position_hold.yaml", None, None),
    ],
)
def test_the_escalation_fields_are_refused_where_nothing_escalates(scenario, field, acts):
    s = load_scenario(DIAGRAMS / scenario)
    if field is None:  # vision_ekf without a barometer
        s = apply_value(s, "baro.rate_hz", "0")
        field, acts = "target_lost.descent_rate_mps", "baro.rate_hz is 0"
    with pytest.raises(ConfigError, match=rf"{field} has no effect here: .*{acts}"):
        apply_value(s, field, "0.2")
    assert apply_value(load_scenario(DIAGRAMS / "position_hold.yaml"), field, "0.2") is not None


@pytest.mark.slow
def test_a_loss_in_the_start_transient_of_the_position_hold_ends_safely():
    """All LEDs hidden from t = 1 s of position_hold (features), in the transient of its
    0.3 m, 10 deg start offset: brake, hold, escalate and descend, the world stray under 1 m.
    It strayed 1.56 m while the EKF took over with a gyro bias of zero, unlearned 1 s in
    (0.7 mrad/s sigma left): it takes over with the pre-flight calibration's now."""
    s = load_scenario(DIAGRAMS / "position_hold.yaml")
    s.camera.mode, s.simulation.duration_s = "features", 13.0
    s.camera.occlusions = [OcclusionConfig(led=i, start_s=1.0, end_s=13.0) for i in (1, 2, 3, 4)]
    assert_ends_safely(run(s), 1.0)
