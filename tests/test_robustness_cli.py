"""The command line and the process around it under hostile use (the fresh-clone review of
issue 19): arguments that are not UTF-8, a second `--param` to a sweep, SIGHUP to a
study's parent, an output folder replaced mid-study (sweep, budget, envelope), a sweep
whose every run fails, scenario paths that are not regular files, a scheduler address
that answers garbage (and leaves no new --out behind) and scenario values of the wrong
type. Each: a result, or one line and exit 2 (bad input, before anything runs) or 3 (a
run or its outputs failed, what was computed kept)."""

import os
import shutil
import signal
import socket
import tempfile
import threading
import time
from pathlib import Path

import pytest

from hsvs_drake.cli import main
from hsvs_drake.config import ConfigError, load_scenario
from hsvs_drake.studies.sweep import COLUMNS

from conftest import DIAGRAMS

SHORT = "feedback: truth\nsimulation: {duration_s: 0.6}\nevaluation: {start_s: 0.2}\n"


def one_line(argv: list, capsys, code: int = 2) -> str:
    """Run the CLI; assert its exit code and a single stderr line without a traceback."""
    assert main([str(a) for a in argv]) == code
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


# --- text that is not UTF-8 ------------------------------------------------------------


@pytest.mark.parametrize("command", ["sweep", "envelope"])
def test_a_param_value_that_is_not_utf8_is_refused_before_anything_runs(tmp_path, capsys, command):
    """`--param name=$'\\xff\\xfe'` ran the sweep, then UnicodeEncodeError writing its row."""
    f = tmp_path / "s.yaml"
    f.write_text(SHORT)
    out = tmp_path / "out"
    name = os.fsdecode(b"name=\xff\xfe")  # as Python holds a shell's bytes
    argv = [command, f, "--param", name, "--seeds", "1", "--out", out]
    if command == "envelope":
        argv += ["--require", "pos_error_mean_mm[2]<=30"]
    err = one_line(argv, capsys)
    assert err == "hsvs: --param name=\\xff\\xfe: not UTF-8 text; give UTF-8 text\n"
    assert not out.exists()


def test_a_scenario_file_whose_name_is_not_utf8_is_named_with_the_bytes_escaped(tmp_path, capsys):
    """`hsvs simulate s/$'\\xfe'.yaml`: TypeError in Diagram.set_name (the stem as a lone
    surrogate); the name is now the stem with the byte escaped, the run as any other."""
    from hsvs_drake.loop.diagram import build_diagram

    f = Path(os.fsdecode(bytes(tmp_path) + b"/\xfe.yaml"))
    f.write_text(SHORT)
    scenario = load_scenario(f)
    assert scenario.name == "\\xfe"
    assert build_diagram(scenario).diagram.get_name() == "\\xfe"
    assert main(["metrics", str(f)]) == 0
    assert '"status": "ok"' in capsys.readouterr().out


# --- one --param per sweep -------------------------------------------------------------


def test_a_second_param_to_a_sweep_is_refused_naming_the_rule(tmp_path, capsys):
    """`--param setpoint.yaw_deg=5 --param controller.kp_position[0]=2` ran the second
    alone (argparse keeps the last), exit 0."""
    f = tmp_path / "s.yaml"
    f.write_text(SHORT)
    out = tmp_path / "out"
    argv = ["sweep", f, "--param", "setpoint.yaw_deg=5", "--param", "controller.kp_position[0]=2"]
    err = one_line([*argv, "--seeds", "1", "--out", out], capsys)
    assert "--param given 2 times" in err and "a sweep varies one field" in err
    assert "'setpoint.yaw_deg=5'" in err and not out.exists()


# --- SIGHUP (the subprocess test is tests/test_robustness_tables.py's signal test) -------


def test_sighup_inside_a_study_raises_terminated_with_code_129_and_nohup_is_kept():
    """SIGHUP to a sweep's parent ended it at once with exit 129 and nothing said, its
    worker running on and the finished run lost; now it stops as SIGTERM does. Under
    `nohup` (SIGHUP ignored on entry) it stays ignored."""
    from hsvs_drake.commands.studies import Terminated, stop_on_signals

    saved = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP)}
    try:
        # From SIGHUP's default, whatever this process inherited (nohup ignores it).
        signal.signal(signal.SIGHUP, signal.SIG_DFL)
        with pytest.raises(Terminated) as e, stop_on_signals():
            os.kill(os.getpid(), signal.SIGHUP)
            time.sleep(5)  # the handler raises at once; a sleep past it would mean it did not
        assert e.value.code == 129 and e.value.signum == signal.SIGHUP
        assert signal.getsignal(signal.SIGHUP) == signal.SIG_DFL  # restored
        signal.signal(signal.SIGHUP, signal.SIG_IGN)
        with stop_on_signals():
            assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
            assert signal.getsignal(signal.SIGTERM) not in (saved[signal.SIGTERM], signal.SIG_IGN)
    finally:
        for s, handler in saved.items():
            signal.signal(s, handler)


# --- the output folder replaced mid-sweep; every run failing -----------------------------


def _hsvs_lines(err: str) -> list[str]:
    """stderr's own lines (the progress bar's redraws left out)."""
    return [line for line in err.replace("\r", "\n").splitlines() if line.startswith("hsvs:")]


def test_an_output_folder_replaced_by_a_file_mid_sweep_is_exit_3_with_the_rows_kept(
    tmp_path, capsys, monkeypatch
):
    """The folder replaced by a file once the first row is written: the sweep ended
    "cannot be read (Not a directory)", exit 2 (bad input), the second run lost. Now the
    rows after go to a fresh table, one line says where, exit 3, and a rerun there resumes."""
    import hsvs_drake.studies.table as table

    f, out = tmp_path / "s.yaml", tmp_path / "out"
    f.write_text(SHORT)
    append_row = table.append_row

    def then_replace(path, row, columns):
        append_row(path, row, columns)
        if Path(path).parent == out:  # the user's `rm -r out; touch out`, after the first row
            (out / "results.csv").unlink()
            out.rmdir()
            out.write_text("not a folder")

    monkeypatch.setattr(table, "append_row", then_replace)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the fresh folder goes here
    argv = ["sweep", f, "--param", "vehicle.mass_kg=0.9,1.0", "--seeds", "1", "--workers", "1"]
    assert main([str(a) for a in [*argv, "--out", out]]) == 3
    err = capsys.readouterr().err
    (line,) = _hsvs_lines(err)
    assert "Traceback" not in err
    assert line.startswith(f"hsvs: sweep: {out}/results.csv: cannot be read (Not a directory) after 1 row")
    rescue = Path(line.split("rerun with --out ")[1].removesuffix(" to resume"))
    assert "1 later row (that table is gone)" in line and rescue.parent == tmp_path
    assert rescue.name.startswith("hsvs-sweep-")
    rows = table.load_table(rescue / "results.csv", COLUMNS, repair=False).rows
    assert [(r["value"], r["status"]) for r in rows] == [("1.0", "ok")]
    monkeypatch.setattr(table, "append_row", append_row)
    assert main([str(a) for a in [*argv, "--out", rescue]]) == 0  # resumes there: 1 reused, 1 run
    assert "1 run now, 1 reused" in capsys.readouterr().out


def _replaced_after_the_first_row(monkeypatch, tmp_path: Path, out: Path):
    """The user's `rm -r out; touch out` once a study's first row is in its table (the
    fresh folder for the rows after goes in `tmp_path`); returns the real `append_row`."""
    import hsvs_drake.studies.table as table

    append_row = table.append_row

    def then_replace(path, row, columns):
        append_row(path, row, columns)
        if Path(path).parent == out:
            shutil.rmtree(out)
            out.write_text("not a folder")

    monkeypatch.setattr(table, "append_row", then_replace)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    return append_row


def test_a_budget_folder_replaced_by_a_file_mid_study_is_exit_3_with_the_rows_kept(
    tmp_path, capsys, monkeypatch
):
    """As the sweep's: the budget ended "cannot be read (Not a directory)", exit 2, the
    second run lost. Now it goes to a fresh table, one line says where, exit 3, and a rerun
    there resumes."""
    import hsvs_drake.studies.table as table
    from hsvs_drake.studies.budget import RUN_COLUMNS

    f, out = tmp_path / "s.yaml", tmp_path / "out"
    f.write_text(SHORT)  # two cases, ideal and all: two runs
    append_row = _replaced_after_the_first_row(monkeypatch, tmp_path, out)
    argv = ["budget", f, "--seeds", "1", "--workers", "1"]
    assert main([str(a) for a in [*argv, "--out", out]]) == 3
    err = capsys.readouterr().err
    (line,) = _hsvs_lines(err)
    assert "Traceback" not in err
    assert line.startswith(
        f"hsvs: budget: {out}/budget_runs.csv: cannot be read (Not a directory) after 1 row"
    )
    rescue = Path(line.split("rerun with --out ")[1].removesuffix(" to resume"))
    assert f"kept instead in {rescue}/budget_runs.csv: 1 later row (that table is gone)" in line
    assert rescue.parent == tmp_path and rescue.name.startswith("hsvs-budget-")
    rows = table.load_table(rescue / "budget_runs.csv", RUN_COLUMNS, repair=False).rows
    assert len(rows) == 1 and rows[0]["status"] == "ok"
    monkeypatch.setattr(table, "append_row", append_row)
    assert main([str(a) for a in [*argv, "--out", rescue]]) == 0  # resumes there: 1 reused, 1 run
    assert "1 runs, 1 reused" in capsys.readouterr().out


VISION = SHORT.replace("feedback: truth", "feedback: vision\ncamera: {mode: features}")


def test_an_envelope_folder_replaced_by_a_file_mid_study_keeps_both_tables_rows_in_one_folder(
    tmp_path, capsys, monkeypatch
):
    """The envelope appended its rows itself: the later rows were lost, exit 3 with no word
    of them. Now the rows of both tables (runs, margins) go to one fresh folder, one line
    names both, and a rerun there resumes from it."""
    import hsvs_drake.studies.table as table
    from hsvs_drake.studies.envelope import MARGIN_TABLE_COLUMNS, RUN_COLUMNS

    f, out = tmp_path / "s.yaml", tmp_path / "out"
    f.write_text(VISION)
    append_row = _replaced_after_the_first_row(monkeypatch, tmp_path, out)
    argv = ["envelope", f, "--rates", "60,350", "--latencies", "0.002", "--seeds", "1", "--workers", "1"]
    argv += ["--require", "phase_margin_deg>=30"]
    assert main([str(a) for a in [*argv, "--out", out]]) == 3
    err = capsys.readouterr().err
    (line,) = _hsvs_lines(err)
    assert "Traceback" not in err and line.startswith(f"hsvs: envelope: {out}/")
    rescue = Path(line.split("rerun with --out ")[1].removesuffix(" to resume"))
    assert rescue.parent == tmp_path and rescue.name.startswith("hsvs-envelope-")
    for name in ("envelope.csv", "margins.csv"):
        assert f"{out}/{name}: cannot be read (Not a directory) after " in line
        assert f"kept instead in {rescue}/{name}: " in line
    runs = table.load_table(rescue / "envelope.csv", RUN_COLUMNS, repair=False).rows
    margins = table.load_table(rescue / "margins.csv", MARGIN_TABLE_COLUMNS, repair=False).rows
    assert len(runs) + len(margins) == 3  # 2 runs and 2 margins, the first written before the folder went
    monkeypatch.setattr(table, "append_row", append_row)
    assert main([str(a) for a in [*argv, "--out", rescue]]) == 0
    done = capsys.readouterr().out
    assert (
        f"runs: {2 - len(runs)} simulated, {len(runs)} reused; model margins: {2 - len(margins)} computed"
        in done
    )


def test_a_file_failing_once_runs_have_finished_is_exit_3_not_2(tmp_path, capsys):
    """exit 2 is bad input found before anything runs; the same error after runs finished
    (the table gone before it is read back, a cluster left without workers) is exit 3."""
    from hsvs_drake.commands.studies import _interruptible

    def fails() -> int:
        raise ConfigError(f"{tmp_path}/results.csv: cannot be read (Not a directory); give another --out")

    assert _interruptible("sweep", lambda: tmp_path / "results.csv", {"finished": 2})(fails) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.endswith("(after 2 runs of this sweep had finished)\n")
    with pytest.raises(ConfigError):  # before any run finished: the caller's exit 2
        _interruptible("sweep", lambda: tmp_path / "results.csv", {"finished": 0})(fails)


FAILING_BLOCK = """
import multiprocessing

def rate_controller(scenario, stock):
    if multiprocessing.current_process().name != "MainProcess":  # in a worker: every run fails
        raise RuntimeError("this block fails in every run")
    return stock

BLOCKS = {"rate_controller": rate_controller}
"""


def test_a_sweep_whose_every_run_fails_exits_3_in_one_line(tmp_path, capsys):
    """Every run failed, the summary said "no run ended ok", exit 0."""
    f, blocks = tmp_path / "s.yaml", tmp_path / "failing.py"
    f.write_text(SHORT)
    blocks.write_text(FAILING_BLOCK)
    argv = ["sweep", f, "--param", "vehicle.mass_kg=0.9,1.0", "--seeds", "1", "--workers", "1"]
    assert main([str(a) for a in [*argv, "--blocks", blocks, "--out", tmp_path / "out"]]) == 3
    got = capsys.readouterr()
    assert _hsvs_lines(got.err) == ["hsvs: sweep: no run ended ok (2 of 2 failed or diverged, above)"]
    assert "Warning" not in got.err and "vehicle.mass_kg=0.9: no run ended ok (1 failed: " in got.out


def test_a_sweep_plot_its_folder_cannot_take_is_written_elsewhere_and_said(tmp_path, capsys, monkeypatch):
    """The folder made read-only once the rows are in: sweep.png raised PermissionError
    through `main`'s OSError handler, exit 2; now it is drawn elsewhere, the summary
    printed, and one line says where (exit 3, as `hsvs simulate` does)."""
    import errno

    from hsvs_drake.commands.studies import _print_sweep
    from hsvs_drake.studies.sweep import plot_sweep, summarize

    out = tmp_path / "out"
    out.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the fresh folder goes here

    def plot(rows, field, path):
        if path.parent == out:
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return plot_sweep(rows, field, path)

    row = {"value": "0.9", "seed": "0", "status": "ok", **{f"pos_error_mean_{a}_mm": 1.0 for a in "xyz"}}
    counts = {"ran": 0, "reused": 1, "stale": 0}
    (problem,) = _print_sweep([row], "vehicle.mass_kg", ["0.9"], out, counts, 1.0, plot, summarize)
    assert problem.startswith(f"--out {out}: sweep.png could not be written there (Permission denied);")
    rescue = Path(problem.split("every output is in ")[1].removesuffix(" instead"))
    assert rescue.parent == tmp_path and (rescue / "sweep.png").is_file()
    assert f"plot {rescue / 'sweep.png'}" in capsys.readouterr().out


# --- scenario paths that exist but are no file; the YAML 1.1 base-60 trap ---------------


def test_a_scenario_path_that_is_no_regular_file_says_what_it_is(tmp_path, capsys):
    """A folder, a FIFO, /dev/zero were each "no such scenario file"."""
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    cases = {
        tmp_path: "is a folder, not a scenario file",
        fifo: "is a FIFO, not a regular file",
        Path("/dev/zero"): "is a device, not a regular file",
        tmp_path / "missing.yaml": "no such scenario file",
        tmp_path / "missing.yaml" / "x.yaml": "no such scenario file",
    }
    (tmp_path / "a_file").write_text("x")
    cases[tmp_path / "a_file" / "x.yaml"] = "cannot be read (Not a directory)"
    for path, says in cases.items():
        err = one_line(["metrics", path], capsys)
        assert err.startswith(f"hsvs: {path}: {says}"), (path, err)
    with pytest.raises(ConfigError, match="not a name a file system can hold"):
        load_scenario("a\0b.yaml")


@pytest.mark.parametrize("text", ["1:30", "1:30:00", "-1:30", "1:30.5", "3_0", "1_000.5"])
def test_a_yaml_11_base_60_number_is_text_and_refused_where_a_number_is_expected(tmp_path, text):
    """`seed: 1:30` was 90 (YAML 1.1 base 60), `3_0` 30: YAML 1.1's readings, which
    YAML 1.2 does not share, are text."""
    f = tmp_path / "s.yaml"
    for field in ("seed", "duration_s"):
        f.write_text(f"feedback: truth\nsimulation: {{{field}: {text}}}\n")
        with pytest.raises(
            ConfigError, match=rf"simulation\.{field}: got '{text}', expected an? (integer|number)$"
        ):
            load_scenario(f)
    f.write_text(f"name: {text}\nsimulation: {{seed: 130}}\n")  # text where text is asked
    assert load_scenario(f).name == text and load_scenario(f).simulation.seed == 130


def test_a_leading_zero_is_not_octal(tmp_path):
    """`seed: 017` was 15 (YAML 1.1 octal). Now it is text, as a quoted '017' is: an
    integer field refuses it, a number field reads it in decimal, as YAML 1.2 does."""
    f = tmp_path / "s.yaml"
    f.write_text("feedback: truth\nsimulation: {seed: 017}\n")
    with pytest.raises(ConfigError, match=r"simulation\.seed: got '017', expected an integer$"):
        load_scenario(f)
    f.write_text("feedback: truth\nsimulation: {duration_s: 017}\n")
    assert load_scenario(f).simulation.duration_s == 17.0


# --- a scheduler address where something else answers ----------------------------------


@pytest.fixture
def not_a_scheduler():
    """tcp://HOST:PORT of a server that answers each connection in HTTP, not as Dask does."""
    server = socket.create_server(("127.0.0.1", 0))

    def answer() -> None:
        while True:
            try:
                conn, _ = server.accept()
            except OSError:  # closed: the test is over
                return
            conn.sendall(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n")
            conn.close()

    threading.Thread(target=answer, daemon=True).start()
    yield f"tcp://127.0.0.1:{server.getsockname()[1]}"
    server.close()


def test_a_scheduler_address_that_answers_garbage_is_said_not_to_be_a_dask_scheduler(
    tmp_path, capsys, not_a_scheduler
):
    """An HTTP reply read as a Dask frame: "cannot connect (MemoryError: Unable to
    allocate 3.07 EiB ...)"; a port out of range reached the connection."""
    f = tmp_path / "s.yaml"
    f.write_text(SHORT)
    argv = ["sweep", f, "--param", "vehicle.mass_kg=0.9", "--seeds", "1", "--out", tmp_path / "out"]
    err = one_line([*argv, "--scheduler", not_a_scheduler], capsys)
    assert (
        err
        == f"hsvs: --scheduler {not_a_scheduler}: something answered, but not as a Dask scheduler does"
        + (" (is it a Dask scheduler's address?)\n")
    )
    err = one_line([*argv, "--scheduler", "tcp://127.0.0.1:99999"], capsys)
    assert "port 99999 is not in 1..65535" in err


STUDIES = {
    "sweep": (SHORT, ["--param", "vehicle.mass_kg=0.9", "--seeds", "1"]),
    "budget": (SHORT, ["--seeds", "1"]),
    "envelope": (VISION, ["--rates", "350", "--latencies", "0.002", "--require", "phase_margin_deg>=30"]),
}


@pytest.mark.parametrize("command", sorted(STUDIES))
def test_a_refused_scheduler_leaves_no_new_folder_behind(tmp_path, capsys, not_a_scheduler, command):
    """The scheduler is reached once --out exists: its refusal (exit 2, nothing computed)
    left an empty --out folder, and its parents, behind. A folder there before stays."""
    text, options = STUDIES[command]
    f, new, old = tmp_path / "s.yaml", tmp_path / "new", tmp_path / "old"
    f.write_text(text)
    old.mkdir()
    for out in (new / "deep" / "out", old):
        err = one_line([command, f, *options, "--scheduler", not_a_scheduler, "--out", out], capsys)
        assert f"--scheduler {not_a_scheduler}: something answered, but not as a Dask scheduler does" in err
    assert not new.exists()
    assert old.is_dir() and list(old.iterdir()) == []


@pytest.mark.parametrize(
    "argv, option",
    [
        (
            ["envelope", "S", "--require", "pos_error_mean_mm<=3", "--rates", "350", "--rates", "120"],
            "--rates",
        ),
        (["sweep", "S", "--param", "camera.rate_hz=60", "--seeds", "1", "--seeds=2"], "--seeds"),
        (["diagram", "S", "--out", "a.dot", "--out", "b.dot"], "--out"),
    ],
)
def test_an_option_given_twice_is_refused_not_overridden(tmp_path, capsys, argv, option):
    """argparse keeps the last of a repeated option silently (the envelope ran 120 Hz
    alone); only the options that add up (--param of the envelope) may repeat."""
    monkeypatch_cwd = os.getcwd()
    try:
        os.chdir(tmp_path)
        argv = [str(DIAGRAMS / "position_hold.yaml") if a == "S" else a for a in argv]
        with pytest.raises(SystemExit) as e:
            main(argv)
    finally:
        os.chdir(monkeypatch_cwd)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"hsvs: {option} given 2 times: give it once (see 'hsvs --help')"]
    assert list(tmp_path.iterdir()) == []  # refused before anything ran or was written
