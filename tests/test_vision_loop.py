"""Position hold on vision feedback, in the loop: 350 Hz and 30 Hz, images and features."""

import copy

import numpy as np
import pytest

from hsvs_drake.config import OcclusionConfig, load_scenario
from hsvs_drake.loop.diagram import build_diagram
from hsvs_drake.sim.simulate import run

from conftest import DIAGRAMS

pytestmark = pytest.mark.slow


def shortened(path, duration=8.0, **camera):
    s = load_scenario(path)
    s.simulation.duration_s = duration
    s.evaluation.start_s = min(s.evaluation.start_s, duration / 2)
    for k, v in camera.items():
        setattr(s.camera, k, v)
    return s


@pytest.fixture(scope="module")
def hold_350():
    return run(shortened(DIAGRAMS / "position_hold_vision.yaml"))


@pytest.fixture(scope="module")
def hold_30():
    return run(shortened(DIAGRAMS / "position_hold_vision_30hz.yaml"))


@pytest.mark.parametrize("name", ["hold_350", "hold_30"])
def test_vision_hold_is_stable(name, request):
    m = request.getfixturevalue(name).metrics
    assert m["settling_time_s"] is not None and m["settling_time_s"] < 5.0
    assert max(m["pos_error_mean_mm"]) < 5.0
    assert max(m["pos_error_max_mm"]) < 30.0
    assert m["yaw_error_mean_deg"] < 0.5


@pytest.mark.parametrize("name, rate", [("hold_350", 350), ("hold_30", 30)])
def test_vision_metrics_are_filled(name, rate, request):
    m = request.getfixturevalue(name).metrics
    assert m["recognition_rate_hz"] == rate
    assert m["frames"] == pytest.approx(8.0 * rate, abs=2)
    assert m["frames_rejected"] == 0
    assert all(0.0 < e < 5.0 for e in m["est_error_rms_mm"])


def test_the_controller_really_flies_on_vision(hold_350):
    """The feedback the controller saw is the vision estimate, not the truth."""
    log = hold_350.log
    est = np.column_stack([log[f"p_BT_est_{a}"] for a in "xyz"])
    true = np.column_stack([log[f"p_BT_{a}"] for a in "xyz"])
    diff = np.abs(est - true)
    assert diff.max() > 1e-5  # noise and the moving average's lag
    assert diff[len(diff) // 2 :].max() < 0.01


def test_feature_mode_holds_like_image_mode(hold_350):
    features = run(shortened(DIAGRAMS / "position_hold_vision.yaml", mode="features"))
    m, ref = features.metrics, hold_350.metrics
    assert features.metrics["frames_rejected"] == 0
    assert max(m["pos_error_mean_mm"]) < 5.0
    # Same pixel noise: the estimate error is of the same size (within a factor 2).
    for a, b in zip(m["est_error_rms_mm"], ref["est_error_rms_mm"]):
        assert 0.5 * b < a < 2.0 * b or abs(a - b) < 0.05


def test_occlusion_and_reflections_in_the_loop():
    """An LED hidden for 0.2 s and random reflections: frames are rejected, counted, and
    the hold goes on without a crash or a wild estimate."""
    s = shortened(DIAGRAMS / "position_hold_vision.yaml", duration=6.0)
    s.camera.occlusions = [OcclusionConfig(led=3, start_s=4.0, end_s=4.2)]
    s.camera.spurious_spots_per_frame = 0.3
    r = run(s)
    m = r.metrics
    assert m["frames_detail"]["no_detection"] + m["frames_detail"]["reprojection"] >= 0.2 * 350 * 0.9
    assert m["frames_rejected"] == m["frames_detail"]["rejected"]
    assert max(m["pos_error_max_mm"]) < 30.0
    assert max(m["est_error_rms_mm"]) < 5.0


def test_frame_drops_are_counted():
    s = shortened(DIAGRAMS / "position_hold_vision.yaml", duration=2.0, mode="features")
    s.camera.frame_drop_probability = 0.2
    m = run(s).metrics
    assert 0.1 * 700 < m["frames_detail"]["dropped"] < 0.3 * 700
    assert m["frames"] + m["frames_detail"]["dropped"] == pytest.approx(700, abs=3)


def test_vision_runs_are_deterministic():
    s = shortened(DIAGRAMS / "position_hold_vision.yaml", duration=1.0)
    a, b = run(s), run(copy.deepcopy(s))
    for key in a.log:
        np.testing.assert_array_equal(a.log[key], b.log[key])


def test_transport_delay_delivers_each_sample_late_by_the_delay():
    """Frame k's measurement leaves the smoothing filter at t_k + processing delay and
    comes out of the transport delay 5 ms later (to the 1 ms tick), not before."""
    from pydrake.systems.analysis import Simulator

    from hsvs_drake.loop.diagram import set_initial_conditions, systems_by_name
    from hsvs_drake.seeding import seed_all
    from hsvs_drake.vision.smoothing import MEASUREMENT

    s = shortened(DIAGRAMS / "position_hold_vision.yaml", duration=2.0, mode="features")
    s.vision.transport_delay_s = 0.005
    built = build_diagram(s)
    delay = systems_by_name(built.diagram)["transport_delay"]
    sim = Simulator(built.diagram)
    ctx = sim.get_mutable_context()
    seed_all(built.diagram, ctx, 0)
    set_initial_conditions(built, s, ctx)
    sim.Initialize()

    def seqs():
        fresh = built.smoothing.GetOutputPort("measurement").Eval(built.smoothing.GetMyContextFromRoot(ctx))
        late = delay.get_output_port().Eval(delay.GetMyContextFromRoot(ctx))
        return fresh[MEASUREMENT.seq], late[MEASUREMENT.seq]

    k = 100  # a frame well after start-up
    t_out = k / s.camera.rate_hz + s.vision.processing_delay_s
    sim.AdvanceTo(t_out + 1e-6)
    fresh, late = seqs()
    assert fresh >= 1 and late < fresh  # just produced, not yet delivered
    sim.AdvanceTo(t_out + 0.005 - 1e-4)
    assert seqs()[1] < fresh  # still in transit just short of the delay
    sim.AdvanceTo(t_out + 0.005 + 0.001 + 1e-6)  # the delay plus at most one 1 ms tick
    assert seqs()[1] == fresh


def test_vision_mode_survives_a_hidden_target():
    """Without the EKF: the target hidden for 0.5 s, the vehicle levels and holds, then
    re-acquires (no run-away on the last measurement)."""
    s = shortened(DIAGRAMS / "position_hold_vision.yaml", duration=8.0, mode="features")
    s.camera.occlusions = [OcclusionConfig(led=i, start_s=5.0, end_s=5.5) for i in (1, 2, 3, 4)]
    m = run(s).metrics
    assert len(m["target_lost_episodes_s"]) == 1 and m["target_reacquired"]
    assert m["target_lost_max_distance_m"] < 0.5
    assert max(m["pos_error_max_mm"]) < 100.0
