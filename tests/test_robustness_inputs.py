"""Hostile input, issue 19 §4-§6: scenario text and command-line arguments, each case
through the CLI entry (`hsvs_drake.cli.main`), one line on stderr and exit 2 (3 when a
finished run's outputs could not all be written where asked), never a traceback; and a
fuzz over scenario text that reaches the YAML reader's limits (nesting depth, huge
integers, lone surrogates, non-scalar keys, recursive aliases): a scenario or one line,
in bounded time and memory. The tracker's cases are in `tests/test_robustness_track.py`,
fields that do nothing and absurd numbers in `tests/test_robustness_bounds.py`."""

import errno
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import pytest
from cli_checks import SHORT_TRUTH, one_line, write
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hsvs_drake.cli import main
from hsvs_drake.config import ConfigError, load_scenario

from conftest import DIAGRAMS

# --- §4: tracebacks where one line and exit 2 were promised ---------------------------

DEEP_FLOW = "a: " + "[" * 5000 + "]" * 5000 + "\n"
DEEP_BLOCK = "a:\n" + "".join(" " * i + "-\n" for i in range(1, 1200))  # past the bracket look
BAD_SCENARIOS = {
    "recursive_alias": ("camera: &c {occlusions: [*c]}\n", "recursive alias"),
    "recursive_alias_at_the_root": ("&a [*a]\n", "recursive alias"),
    "recursive_alias_in_a_list": ("a: &x [1, [2, *x]]\n", "recursive alias"),
    "deep_flow": (DEEP_FLOW, "nested deeper than 64 levels"),
    "deep_block": (DEEP_BLOCK, "nested too deeply"),
    "deep_below_the_reader": ("a: " + "[" * 40 + "]" * 40 + "\n", "nested deeper than 16 levels"),
    "surrogate_name": ('name: "\\ud800"\n', "lone surrogate"),
    "surrogate_in_a_key": ('camera: {"\\udfff": 1}\n', "a key holds '\\udfff'"),
    "surrogate_in_a_list": ('simulation: {initial_offset_m: [0, "\\udc80", 0]}\n', "lone surrogate"),
    "list_key": ("? [1, 2]\n: 3\n", "a key must be a name, got a list"),
    "mapping_key": ("camera: {? {a: 1} : 3}\n", "a key must be a name, got a mapping"),
    "set_of_lists": ("name: !!set {? [1] }\n", "a key must be a name"),
    "401_digit_duration": ("simulation: {duration_s: " + "9" * 401 + "}\n", "is too large for a number"),
    "5001_digit_seed": ("simulation: {seed: " + "9" * 5001 + "}\n", "more than 4300 digits"),
    "hex_integer_of_5000_digits": (
        "simulation: {seed: 0x" + "f" * 5000 + "}\n",
        "seed: a number of more than 4300",
    ),
    # YAML 1.1's base 60 is text (YAML 1.2, Drake): a 3001-digit one too, refused as text.
    "base_60_integer": ("simulation: {seed: " + "1:" * 3000 + "1}\n", "simulation.seed: got '1:1:1:"),
    "5001_digit_float": ("simulation: {duration_s: " + "9" * 5001 + ".0}\n", "duration_s: inf"),
    "impossible_date": ("name: 2001-02-30\n", "day is out of range"),
    "inertia_far_off": (  # past the moments' own bounds now, before the triangle inequality
        "vehicle: {inertia_kgm2: [1.0e-12, 1.0e3, 1.0e-12]}\n" + SHORT_TRUTH,
        "vehicle.inertia_kgm2[0]: 1e-12 is not allowed; must be in [1e-06, 100.0]",
    ),
    "inertia_far_off_within_bounds": (
        "vehicle: {inertia_kgm2: [1.0e-6, 10.0, 1.0e-6]}\n" + SHORT_TRUTH,
        "vehicle.inertia_kgm2: [1e-06, 10.0, 1e-06] is no rigid body's",
    ),
    "inertia_flat_z": (
        "vehicle: {inertia_kgm2: [0.001, 0.001, 0.01]}\n" + SHORT_TRUTH,
        "(0.01 > 0.001 + 0.001)",
    ),
    "inertia_x": ("vehicle: {inertia_kgm2: [0.02, 0.005, 0.005]}\n" + SHORT_TRUTH, "(0.02 > 0.005 + 0.005)"),
    # §5: a step that never advances time, and a run of too many steps
    "max_step_1e-300": (
        "simulation: {max_step_s: 1.0e-300}\n" + SHORT_TRUTH.split("\n", 1)[0],
        "[1e-06, 1.0]",
    ),
    "max_step_0": ("feedback: truth\nsimulation: {max_step_s: 0}\n", "must be in [1e-06, 1.0]"),
    "too_many_steps": (
        "feedback: truth\nsimulation: {duration_s: 3600, max_step_s: 1.0e-5}\n",
        "makes 3.6e+08 integration steps; at most 10,000,000",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_SCENARIOS))
def test_bad_scenarios_are_one_line_and_exit_2(tmp_path, capsys, case):
    text, expected = BAD_SCENARIOS[case]
    err, _ = one_line(["simulate", write(tmp_path, text), "--out", tmp_path / "out"], capsys)
    assert expected in err and len(err) < 400
    assert not (tmp_path / "out").exists()  # refused before --out is created


def test_the_triangle_inequality_is_the_same_in_every_command(tmp_path, capsys):
    """simulate, margins, metrics and a --param all refuse the same inertia, in one line."""
    f = write(tmp_path, "vehicle: {inertia_kgm2: [0.001, 0.001, 0.01]}\n" + SHORT_TRUTH)
    rule = "each principal moment must be at most the sum of the other two"
    for argv in (
        ["simulate", f, "--out", tmp_path / "o"],
        ["margins", f, "--out", tmp_path / "m"],
        ["metrics", f],
    ):
        assert rule in one_line(argv, capsys)[0]
    ok = write(tmp_path, SHORT_TRUTH, "ok.yaml")
    sweep = ["sweep", ok, "--param", "vehicle.inertia_kgm2[2]=0.01", "--seeds", "1", "--out", tmp_path / "w"]
    assert rule in one_line(sweep, capsys)[0]


@pytest.mark.parametrize("where", ["name", "folder"])
def test_out_with_a_300_character_name_is_one_line(tmp_path, capsys, where):
    long = "x" * 300
    out = tmp_path / long if where == "name" else tmp_path / long / "run"
    err, _ = one_line(["simulate", write(tmp_path, SHORT_TRUTH), "--out", out], capsys)
    assert "--out " in err and "a name 300 bytes long; file and folder names are at most 255 bytes" in err


@pytest.mark.parametrize("name", ["z" * 251 + ".dot", "é" * 125 + ".svg", "p" * 251 + ".png"])
def test_a_name_of_the_longest_length_is_written(tmp_path, capsys, name):
    """A 255-byte name is allowed, and its temporary twin (written first, renamed over
    it) must fit too."""
    from hsvs_drake.io.plots import new_figure, save_figure

    assert len(os.fsencode(name)) in (254, 255)
    if name.endswith(".png"):
        fig = new_figure()
        fig.add_subplot().plot([0, 1], [0, 1])
        assert save_figure(fig, tmp_path / name).stat().st_size > 1000
        return
    assert main(["diagram", str(write(tmp_path, SHORT_TRUTH)), "--out", str(tmp_path / name)]) == 0
    assert (tmp_path / name).stat().st_size > 100 and not list(tmp_path.glob(".*"))
    capsys.readouterr()


def test_a_scenario_with_a_300_character_name_is_one_line(tmp_path, capsys):
    err, _ = one_line(["metrics", tmp_path / ("y" * 300 + ".yaml")], capsys)
    assert err.startswith("hsvs: SCENARIO ") and "305 bytes long" in err


def _read_only_after_the_run(monkeypatch, out: Path, refuse=None) -> None:
    """Make `out` refuse new files once the simulation has run, as `chmod a-w` does for an
    unprivileged user (root ignores modes, so its temporary files are refused too); with
    `refuse(prefix)`, only the files it picks (a disk full half-way) and no chmod."""
    import hsvs_drake.sim.simulate as sim

    run, mkstemp = sim.run, tempfile.mkstemp

    def refusing_mkstemp(*args, dir=None, prefix=None, **kwargs):
        if (
            dir is not None
            and Path(dir).resolve() == out.resolve()
            and (refuse is None or refuse(prefix or ""))
        ):
            raise PermissionError(errno.EACCES, "Permission denied", str(dir))
        return mkstemp(*args, dir=dir, prefix=prefix, **kwargs)

    def run_then_lock(*args, **kwargs):
        result = run(*args, **kwargs)
        if refuse is None:
            out.chmod(0o555)
        monkeypatch.setattr(tempfile, "mkstemp", refusing_mkstemp)
        return result

    monkeypatch.setattr(sim, "run", run_then_lock)


def test_an_output_folder_made_read_only_mid_run_loses_nothing(tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    _read_only_after_the_run(monkeypatch, out)
    try:
        err, stdout = one_line(
            ["simulate", write(tmp_path, SHORT_TRUTH), "--out", out, "--no-replay"], capsys, 3
        )
    finally:
        out.chmod(0o755)
    assert "metrics.json, log.csv, trajectory.png, relative_error.png could not be written there" in err
    rescue = Path(err.rsplit("every output is in ", 1)[1].split(" instead")[0])
    assert json.loads((rescue / "metrics.json").read_text())["status"] == "ok"
    assert (rescue / "log.csv").read_text().startswith("time,") and (rescue / "trajectory.png").is_file()
    assert f"wrote {rescue / 'log.csv'}" in stdout
    assert not list(out.iterdir())
    shutil.rmtree(rescue)


def test_what_could_be_written_stays_and_only_the_rest_is_named(tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    _read_only_after_the_run(monkeypatch, out, refuse=lambda prefix: prefix.startswith(".relative_error"))
    err, _ = one_line(["simulate", write(tmp_path, SHORT_TRUTH), "--out", out, "--no-replay"], capsys, 3)
    assert "--out " in err and ": relative_error.png could not be written there (Permission denied)" in err
    assert (out / "metrics.json").is_file() and (out / "trajectory.png").is_file()
    rescue = Path(err.rsplit("every output is in ", 1)[1].split(" instead")[0])
    assert (rescue / "relative_error.png").is_file()
    shutil.rmtree(rescue)


def test_margins_made_read_only_after_computing_writes_elsewhere(tmp_path, capsys, monkeypatch):
    import hsvs_drake.studies.margins as study

    out, compute, mkstemp = tmp_path / "m", study.margins, tempfile.mkstemp

    def refusing_mkstemp(*args, dir=None, **kwargs):
        if dir is not None and Path(dir).resolve() == out.resolve():
            raise PermissionError(errno.EACCES, "Permission denied", str(dir))
        return mkstemp(*args, dir=dir, **kwargs)

    def compute_then_lock(*args, **kwargs):
        result = compute(*args, **kwargs)
        monkeypatch.setattr(tempfile, "mkstemp", refusing_mkstemp)
        return result

    monkeypatch.setattr(study, "margins", compute_then_lock)
    err, stdout = one_line(["margins", DIAGRAMS / "position_hold_truth.yaml", "--out", out], capsys, 3)
    assert "margins.json, bode.png, nyquist.png could not be written there (Permission denied)" in err
    rescue = Path(err.rsplit("every output is in ", 1)[1].split(" instead")[0])
    assert json.loads((rescue / "margins.json").read_text())["model"]["x"]["phase_margin_deg"] > 0
    assert "phase margin" in stdout and not list(out.iterdir())
    shutil.rmtree(rescue)


# --- §6: the rest ---------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".dot", ".svg"])
def test_diagram_replaces_a_link_and_leaves_its_target(tmp_path, capsys, suffix):
    target = tmp_path / "precious.txt"
    target.write_text("keep me\n")
    link = tmp_path / f"d{suffix}"
    link.symlink_to(target)
    assert main(["diagram", str(write(tmp_path, SHORT_TRUTH)), "--out", str(link)]) == 0
    assert target.read_text() == "keep me\n"
    assert not link.is_symlink()
    assert ("digraph" if suffix == ".dot" else "<svg") in link.read_text()
    capsys.readouterr()


@pytest.mark.parametrize(
    "option, value", [("--rates", "abc"), ("--rates", "120,abc"), ("--delays", "0.004,-1")]
)
def test_margins_checks_every_argument_before_computing(tmp_path, capsys, option, value):
    out = tmp_path / "m"
    err, stdout = one_line(["margins", DIAGRAMS / "position_hold.yaml", option, value, "--out", out], capsys)
    assert err.startswith(f"hsvs: {option} ") and stdout == ""  # no margin printed before
    assert not out.exists()


LOST_FOR_GOOD = (
    "feedback: vision_ekf\ncamera:\n  mode: features\n  occlusions:\n"
    + "".join(f"    - {{led: {i}, start_s: 0.5, end_s: 9.0}}\n" for i in (1, 2, 3, 4))
    + "target_lost: {timeout_s: 0.1}\nsimulation: {duration_s: 1.0}\nevaluation: {start_s: 0.2}\n"
)


@pytest.mark.parametrize("command", ["simulate", "metrics"])
def test_a_run_that_ends_with_the_target_lost_says_so_in_one_line(tmp_path, capsys, command):
    argv = [command, str(write(tmp_path, LOST_FOR_GOOD))] + (
        ["--out", str(tmp_path / "o"), "--no-replay"] if command == "simulate" else []
    )
    code = main(argv)
    captured = capsys.readouterr()
    assert code in (0, 3)  # the exit code of a lost target is the run status' to decide
    assert captured.err.count("\n") == 1 and "Traceback" not in captured.err, captured.err
    assert captured.err.startswith("hsvs: s: target_lost at t = ")


# --- fuzz: the YAML reader's limits ---------------------------------------------------

SURROGATES = st.characters(min_codepoint=0xD800, max_codepoint=0xDFFF)
SCALARS = st.one_of(
    st.integers(1, 6000).map(lambda n: "-" * (n % 2) + "9" * n),  # huge integers, past 4300 digits
    st.text(SURROGATES, min_size=1, max_size=3).map(lambda s: json.dumps(s)),  # "\udXXX" escapes
    st.floats(allow_nan=True).map(repr),
    st.sampled_from(["1", "0.5", "true", "null", "x", "2001-02-30", "1e400", "*a"]),
)


@st.composite
def hostile_documents(draw) -> str:
    """Scenario text: a section and a field at a nesting depth, a key that is a value or a
    list or mapping, a value that is huge, a surrogate or an alias (possibly recursive)."""
    section = draw(st.sampled_from(["camera", "simulation", "vehicle", "name", "bogus"]))
    field = draw(st.sampled_from(["rate_hz", "duration_s", "seed", "inertia_kgm2", "occlusions"]))
    key = draw(st.sampled_from([field, "[1, 2]", "{a: 1}", json.dumps("\udc80"), "? [x]"]))
    depth = draw(st.one_of(st.integers(0, 20), st.integers(20, 6000)))
    flow = draw(st.booleans())
    value = draw(SCALARS)
    inner = ("[" * depth + value + "]" * depth) if flow else ("{k: " * depth + value + "}" * depth)
    anchor = draw(st.sampled_from(["", "&a "]))
    return f"{section}: {anchor}{{{key}: {inner}}}\n"


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(hostile_documents())
def test_fuzz_hostile_yaml_loads_or_fails_in_one_line_in_bounded_time_and_memory(tmp_path, text):
    f = write(tmp_path, text)
    tracemalloc.start()
    start = time.perf_counter()
    try:
        load_scenario(f)
    except ConfigError as e:
        assert "\n" not in str(e) and len(str(e)) < 1000
        str(e).encode("utf-8")  # printable: no lone surrogate in the message itself
    finally:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert time.perf_counter() - start < 5.0
    assert peak < 200e6, f"{peak / 1e6:.0f} MB"


# --- arguments: names that are not UTF-8, worker counts, argparse, empty values -------


def test_a_name_that_is_not_utf8_is_written_and_printed_as_given(tmp_path):
    """`--out $'o\\xff'` from a shell: Python holds the byte as a lone surrogate; the
    folder gets the byte and stdout prints it, under a strict UTF-8 stdout too."""
    f = write(tmp_path, SHORT_TRUTH)
    out = os.fsdecode(bytes(tmp_path) + b"/o\xff")
    env = dict(os.environ, PYTHONIOENCODING="utf-8")
    cmd = [sys.executable, "-m", "hsvs_drake.cli", "simulate", str(f), "--out", out, "--no-replay"]
    proc = subprocess.run(cmd, capture_output=True, env=env, timeout=300)
    assert proc.returncode == 0 and b"Traceback" not in proc.stderr, proc.stderr
    assert (bytes(tmp_path) + b"/o\xff/metrics.json") in proc.stdout
    assert os.path.isfile(os.fsencode(out) + b"/metrics.json")


@pytest.mark.parametrize("command", ["sweep", "budget"])
def test_workers_beyond_the_bound_are_refused_before_anything_runs(tmp_path, capsys, command):
    """--workers 100000 was accepted: a 1000-seed study would start 1000 processes."""
    out = tmp_path / "out"
    argv = [command, str(DIAGRAMS / "position_hold_truth.yaml"), "--workers", "100000", "--out", str(out)]
    if command == "sweep":
        argv[2:2] = ["--param", "simulation.duration_s=10"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "[1, 64]" in err
    assert not out.exists()


def test_argparse_refusals_are_one_line_and_escape_names_that_are_not_unicode(capsys):
    """`hsvs track -:` and an unknown argument that is not UTF-8: argparse's own
    refusal, exit 2 in one line (found by the path fuzz in CI)."""
    for argv in (["track", "-:"], ["simulate", "diagrams/position_hold.yaml", "\udcf3"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        err = capsys.readouterr().err
        assert e.value.code == 2 and err.count("\n") == 1 and "Traceback" not in err, err


@pytest.mark.parametrize("option", ["--delays", "--rates"])
@pytest.mark.parametrize("text", ["", ",", "0.01,,0.02"])
def test_margins_refuses_an_empty_value_in_one_line(tmp_path, capsys, option, text):
    """`--delays ""` ran a plain margins run, `0.01,,0.02` dropped the empty item
    (found by the fresh-clone review of issue 18)."""
    code = main(["margins", "diagrams/position_hold.yaml", option, text, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "empty value" in err, err
    assert not (tmp_path / "o").exists()
