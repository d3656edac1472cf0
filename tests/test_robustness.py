"""Hostile input and failure: one line and exit 2 before anything runs (exit 3 when the
run itself fails, outputs written), run status in metrics.json, atomic outputs, sweep
identity, Dask without workers, and a fuzz over scenario files and CLI arguments."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hsvs_drake.cli import main
from hsvs_drake.config import ConfigError, load_scenario

from conftest import DIAGRAMS

SHORT_TRUTH = "feedback: truth\nsimulation: {duration_s: 0.6}\nevaluation: {start_s: 0.2}\n"


def write(tmp_path, text: str, name="s.yaml"):
    f = tmp_path / name
    f.write_text(text)
    return f


def one_line_exit(argv, capsys, code=2) -> str:
    assert main(argv) == code
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


# --- §2: every bad input is one line and exit 2, before any simulation -----------------

BAD_FILES = {
    "binary": (b"\xff\xfe\x00\x81garbage", "not UTF-8 text"),
    "alias_bomb": (
        b'a: &a ["x","x","x","x","x","x","x","x","x"]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]\n'
        b"c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]\nd: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]\n"
        b"name: [*d,*d,*d,*d,*d,*d,*d,*d,*d]\n",
        "more than 20000 values",
    ),
    "duplicate_key": (b"simulation: {duration_s: 4.0}\nsimulation: {seed: 2}\n", "'simulation': given twice"),
    "huge_camera": (
        b"camera: {width_px: 100000, height_px: 100000}\n",
        "camera.width_px: 100000 is not allowed",
    ),
    "endless": (b"simulation: {duration_s: 1.0e9}\n", "simulation.duration_s: 1000000000.0 is not allowed"),
    "empty_window": (
        b"simulation: {duration_s: 3.0, log_rate_hz: 10}\nevaluation: {start_s: 2.95}\n",
        "holds no log sample",
    ),
    "far_stroke": (b"target: {motion: arm, stroke_m: [1.0e300, 0, 0]}\n", "target.stroke_m[0]"),
    "reflections_in_features": (
        b"camera: {mode: features, spurious_spots_per_frame: 1.0}\n",
        "have no effect with camera.mode: features",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_scenario_files_are_one_line_exit_2(tmp_path, capsys, case):
    data, expected = BAD_FILES[case]
    f = tmp_path / "bad.yaml"
    f.write_bytes(data)
    start = time.perf_counter()
    err = one_line_exit(["simulate", str(f), "--out", str(tmp_path / "out")], capsys)
    assert expected in err and time.perf_counter() - start < 5.0
    assert len(err) < 400  # a message is bounded, whatever the value
    assert not (tmp_path / "out" / "metrics.json").exists()


def test_scientific_notation_is_a_number(tmp_path):
    s = load_scenario(write(tmp_path, "feedback: vision\nvision: {processing_delay_s: 5e-4}\n"))
    assert s.vision.processing_delay_s == 5e-4


def test_a_name_with_dollars_is_text_in_the_figures(tmp_path, capsys):
    f = write(tmp_path, "name: cost $5 $x^2$ run\n" + SHORT_TRUTH)
    assert main(["simulate", str(f), "--out", str(tmp_path / "out")]) == 0
    assert (tmp_path / "out" / "trajectory.png").stat().st_size > 10_000


# --- §3: run status, exit 3, atomic outputs ----------------------------------------------


def test_a_diverging_run_has_status_diverged_and_exit_3_with_outputs(tmp_path, capsys):
    """A position loop with a gain far past its margin: it diverges; the run says so."""
    f = write(
        tmp_path,
        "feedback: truth\ncontroller: {kp_position: [40.0, 40.0, 40.0]}\n"
        "simulation: {duration_s: 6.0}\nevaluation: {start_s: 1.0}\n",
    )
    out = tmp_path / "out"
    assert main(["simulate", str(f), "--out", str(out)]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "diverged at t =" in err and "outputs written" in err
    m = json.loads((out / "metrics.json").read_text())
    assert (
        m["status"] == "diverged" and m["status_time_s"] > 0 and "m from the setpoint" in m["status_reason"]
    )
    assert (out / "log.csv").exists()
    capsys.readouterr()
    assert main(["metrics", str(f)]) == 3  # `hsvs metrics` says it too
    assert json.loads(capsys.readouterr().out)["status"] == "diverged"


def test_a_normal_run_has_status_ok(tmp_path):
    from hsvs_drake.sim.simulate import run

    m = run(load_scenario(write(tmp_path, SHORT_TRUTH))).metrics
    assert m["status"] == "ok" and m["status_reason"] == ""


def test_outputs_replace_a_symlink_instead_of_following_it(tmp_path):
    outside = tmp_path / "outside.csv"
    outside.write_text("keep me\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / "log.csv").symlink_to(outside)
    assert main(["simulate", str(write(tmp_path, SHORT_TRUTH)), "--out", str(out)]) == 0
    assert outside.read_text() == "keep me\n"
    assert not (out / "log.csv").is_symlink() and (out / "log.csv").read_text().startswith("time,")
    assert not list(out.glob(".*.tmp"))  # no temporary file left behind


# --- §3: Dask with no worker, pool workers end with their parent ------------------------


@pytest.mark.slow
def test_a_dask_sweep_with_no_worker_is_one_line(tmp_path, capsys, monkeypatch):
    from distributed import LocalCluster

    import hsvs_drake.studies.executor as sweep_module

    monkeypatch.setattr(sweep_module, "WORKER_WAIT_S", 3.0)
    f = write(tmp_path, SHORT_TRUTH)
    with LocalCluster(n_workers=0, processes=True, host="127.0.0.1", dashboard_address=None) as cluster:
        start = time.perf_counter()
        argv = [
            "sweep",
            str(f),
            "--param",
            "vehicle.mass_kg=0.9",
            "--seeds",
            "1",
            "--out",
            str(tmp_path / "o"),
        ]
        err = one_line_exit(argv + ["--scheduler", cluster.scheduler_address], capsys)
    assert "no worker joined in 3 s" in err and time.perf_counter() - start < 60


@pytest.mark.slow
def test_sweep_workers_end_when_the_sweep_is_killed(tmp_path):
    """SIGKILL the sweep: its worker processes exit too (they watch their parent)."""
    f = write(tmp_path, "feedback: truth\nsimulation: {duration_s: 30.0}\n")
    cmd = [sys.executable, "-m", "hsvs_drake.cli", "sweep", str(f), "--param", "vehicle.mass_kg=0.9,1.0"]
    proc = subprocess.Popen(cmd + ["--seeds", "1", "--out", str(tmp_path / "o")], stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    children: list[int] = []
    while time.monotonic() < deadline and len(children) < 2:
        time.sleep(0.5)
        children = _children(proc.pid)
    assert len(children) >= 2, "the sweep did not start its workers"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and any(_alive(c) for c in children):
        time.sleep(0.5)
    assert not any(_alive(c) for c in children)


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    state = subprocess.run(
        ["ps", "-o", "stat=", "-p", str(pid)], capture_output=True, text=True
    ).stdout.strip()
    return bool(state) and not state.startswith("Z")


# --- fuzz -------------------------------------------------------------------------------

SECTIONS = [
    "camera",
    "vision",
    "simulation",
    "evaluation",
    "vehicle",
    "controller",
    "wind",
    "uncertainty",
    "link",
    "bogus",
]
FIELDS = [
    "rate_hz",
    "duration_s",
    "mode",
    "width_px",
    "start_s",
    "mass_kg",
    "kp_position",
    "mean_mps",
    "seed",
    "x",
]
VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**12), 10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
    st.lists(st.floats(-1e6, 1e6), max_size=5),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=3),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.dictionaries(
        st.sampled_from(SECTIONS), st.dictionaries(st.sampled_from(FIELDS), VALUES, max_size=4), max_size=4
    )
)
def test_fuzz_scenario_files_load_or_fail_in_one_line(tmp_path, doc):
    import yaml

    f = tmp_path / "fuzz.yaml"
    f.write_text(yaml.safe_dump(doc))
    start = time.perf_counter()
    try:
        load_scenario(f)
    except ConfigError as e:
        assert "\n" not in str(e) and len(str(e)) < 1000  # bounded: a list of allowed keys at most
    assert time.perf_counter() - start < 5.0


@pytest.mark.slow
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.sampled_from(["simulate", "metrics", "diagram", "margins", "sweep", "budget", "bogus"]),
    st.lists(
        st.sampled_from(
            [
                "--out",
                "--seeds",
                "--param",
                "--workers",
                "--scheduler",
                "-1",
                "0",
                "x=1",
                "tcp://",
                "a.svg",
                "camera.rate_hz=0",
                "/dev/null/x",
            ]
        ),
        max_size=5,
    ),
)
def test_fuzz_cli_arguments_exit_0_2_or_3_in_one_line(tmp_path, command, extra):
    f = write(tmp_path, SHORT_TRUTH)
    argv = [command, str(f), *extra]
    proc = subprocess.run(
        [sys.executable, "-m", "hsvs_drake.cli", *argv],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert proc.returncode in (0, 2, 3), (argv, proc.stderr[-500:])
    assert "Traceback" not in proc.stderr, (argv, proc.stderr[-500:])
    if proc.returncode:
        assert proc.stderr.strip().count("\n") == 0, (argv, proc.stderr)


def test_values_sweep_run_once_for_120_and_0120(tmp_path):
    from hsvs_drake.config.overrides import normalized_values

    assert normalized_values(
        load_scenario(DIAGRAMS / "tracking_fast.yaml"), "camera.rate_hz", ["120", "0120"]
    ) == ["120"]


# --- §4: the target-lost failsafe stops the vehicle in the world ------------------------


@pytest.fixture(scope="module", params=[3.0 + 0.85, 6.55], ids=["first_leg", "second_leg"])
def lost_mid_leg(request):
    """tracking_fast (feature-level camera) with every LED hidden for 2 s from mid-leg:
    half-way through the first 1.7 s leg, or through the second (coming back)."""
    from hsvs_drake.config import OcclusionConfig
    from hsvs_drake.sim.simulate import run

    s = load_scenario(DIAGRAMS / "tracking_fast.yaml")
    s.camera.mode = "features"
    t0 = request.param
    s.simulation.duration_s = t0 + 6.0  # the loss, reacquisition and 3 s of servoing after
    s.camera.occlusions = [OcclusionConfig(led=i, start_s=t0, end_s=t0 + 2.0) for i in (1, 2, 3, 4)]
    r = run(s)
    log = r.log
    lost = log["target_lost"] > 0.5
    k0 = int(np.argmax(lost))
    k1 = k0 + int(np.argmax(~lost[k0:]))
    p_W = np.column_stack([log[f"p_WB_{a}"] for a in "xyz"])
    # Measured from the moment the LEDs go dark, not from the flag (target_lost.timeout_s
    # later): the vehicle's way in between counts.
    k_dark = int(np.searchsorted(log["time"], t0))
    assert k_dark < k0
    return r, k_dark, k1, p_W


@pytest.mark.slow
def test_lost_target_brakes_in_the_world_and_is_reacquired(lost_mid_leg):
    r, k0, k1, p_W = lost_mid_leg
    assert r.metrics["target_reacquired"] and len(r.metrics["target_lost_episodes_s"]) == 1
    assert np.abs(p_W[k0:k1, 2] - p_W[k0, 2]).max() < 0.3  # altitude held
    t = r.log["time"]
    err = np.column_stack([r.log[f"p_BT_{a}"] - r.log[f"p_BT_sp_{a}"] for a in "xyz"])
    assert np.abs(err[t > t[k1] + 3.0]).max() < 0.1  # servoing again


@pytest.mark.slow
def test_lost_target_strays_less_than_half_a_metre_in_the_world(lost_mid_leg):
    _, k0, k1, p_W = lost_mid_leg
    assert np.linalg.norm(p_W[k0:k1] - p_W[k0], axis=1).max() < 0.5


@pytest.mark.slow
def test_a_dask_sweep_survives_a_worker_killed_mid_sweep(tmp_path):
    from distributed import LocalCluster

    from hsvs_drake.studies.sweep import sweep

    f = write(tmp_path, "feedback: truth\nsimulation: {duration_s: 2.0}\nevaluation: {start_s: 1.0}\n")
    values = ["0.80", "0.85", "0.90", "0.95", "1.00", "1.05"]
    killed = []
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:

        def kill_one(row):
            if not killed:
                pid = next(iter(cluster.workers.values())).pid  # the nanny's worker process
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)

        rows = sweep(
            f,
            "vehicle.mass_kg",
            values,
            range(1),
            tmp_path / "o",
            scheduler=cluster.scheduler_address,
            on_row=kill_one,
        )
    assert killed
    assert sorted(r["value"] for r in rows) == sorted(repr(float(v)) for v in values)
    assert all(r["status"] == "ok" for r in rows)


def test_figures_get_the_usual_file_permissions(tmp_path):
    """Written through a private temporary file, a figure still ends with 0666 less the
    umask, as every other output does (not mkstemp's 0600)."""
    from hsvs_drake.io.files import default_file_mode
    from hsvs_drake.io.plots import new_figure, save_figure

    fig = new_figure()
    fig.add_subplot().plot([0, 1], [0, 1])
    old = os.umask(0o022)
    try:
        path = save_figure(fig, tmp_path / "f.png")
        assert default_file_mode() == 0o644
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644


def test_an_empty_scenario_file_is_the_default_scenario(tmp_path):
    f = write(tmp_path, "# nothing set: every field at its default\n")
    s = load_scenario(f)
    assert s.feedback == "truth" and s.name == "s"


@pytest.mark.parametrize("field", ["link: {delay_s: 1.0e9}", "vision: {transport_delay_s: 11.0}"])
def test_a_delay_longer_than_the_delay_line_is_refused(tmp_path, field):
    with pytest.raises(ConfigError, match=r"must be in \[0.0, 10.0\]"):
        load_scenario(write(tmp_path, field + "\n"))


@pytest.mark.parametrize("root", ["false", "0", "[]", '""'])
def test_a_scenario_that_is_not_a_mapping_is_refused(tmp_path, root):
    with pytest.raises(ConfigError, match="expected a mapping of fields"):
        load_scenario(write(tmp_path, root + "\n"))
