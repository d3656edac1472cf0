"""Run tables under edits, tampering and interruption (issue 19, §1): a sweep's summary,
sweep.png and returned rows are exactly the requested value × seed grid of the current
scenario; a row that does not parse or whose checksum fails is set aside to
results.rejected.csv (one line on stderr) and its run redone; a table that is not a
regular file is refused in one line; SIGINT/SIGTERM/SIGHUP stop the workers at once and keep
every finished row. The same for the budget's budget_runs.csv."""

import os
import random
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from hsvs_drake.cli import main
from hsvs_drake.config import ConfigError, load_scenario
from hsvs_drake.studies.budget import RUNS_FILE, budget
from hsvs_drake.studies.sweep import (
    COLUMNS,
    RESULTS_FILE,
    requested_identities,
    requested_rows,
    run_identity,
    summarize,
    sweep,
)
from hsvs_drake.studies.table import CHECKSUM, load_table, rejected_path, row_checksum

SHORT = "feedback: truth\nsimulation: {duration_s: 0.6}\nevaluation: {start_s: 0.2}\n"
PARAM, VALUES, SEEDS = "vehicle.mass_kg", ["0.9", "1.0"], [0, 1]


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A short truth scenario and a real sweep of it: 2 masses × 2 seeds, one worker."""
    root = tmp_path_factory.mktemp("made")
    scenario = root / "s.yaml"
    scenario.write_text(SHORT)
    rows = sweep(scenario, PARAM, VALUES, SEEDS, root / "out", workers=1)
    assert len(rows) == 4 and all(r["status"] == "ok" for r in rows)
    return scenario, root / "out"


@pytest.fixture
def copy(made, tmp_path):
    """(scenario file, a fresh copy of the made sweep's folder, its results.csv)."""
    scenario, out = made
    shutil.copy(scenario, tmp_path / "s.yaml")
    shutil.copytree(out, tmp_path / "out")
    return tmp_path / "s.yaml", tmp_path / "out", tmp_path / "out" / RESULTS_FILE


def lines_of(path) -> list[bytes]:
    return path.read_bytes().splitlines(keepends=True)


def cells(line: bytes) -> list[str]:
    return line.decode().rstrip("\r\n").split(",")  # the test rows have no quoted cells


def joined(fields: list[str], resign: bool = False) -> bytes:
    if resign:  # a forger who knows the checksum: the row's own checks must still hold
        fields = [*fields[:-1], row_checksum(fields[:-1])]
    return (",".join(fields) + "\n").encode()


def set_aside_notes(err: str) -> list[str]:
    return [line for line in err.splitlines() if "set aside to" in line or "header line" in line]


def expected_keys(scenario, values=VALUES, seeds=SEEDS) -> set:
    s = load_scenario(scenario)
    return {(v, str(k), run_identity(s, PARAM, v, k)) for v in values for k in seeds}


def keys(rows) -> set:
    return {(r["value"], r["seed"], r["identity"]) for r in rows}


def sweep_cli(scenario, out, values=VALUES, seeds=2) -> list[str]:
    argv = ["sweep", str(scenario), "--param", f"{PARAM}={','.join(values)}", "--seeds", str(seeds)]
    return [*argv, "--workers", "1", "--out", str(out)]


def summary_lines(stdout: str) -> dict[str, float]:
    """{value: printed mean z error} from the summary lines."""
    out = {}
    for line in stdout.splitlines():
        if line.startswith(f"  {PARAM}="):
            value, rest = line.strip().removeprefix(f"{PARAM}=").split(": z error ")
            out[value] = float(rest.split(" ± ")[0])
    return out


# --- rows of the request only ---------------------------------------------------------------


def test_after_a_scenario_edit_the_summary_holds_only_the_new_scenarios_rows(copy, capsys):
    scenario, out, table = copy
    old_rows = load_table(table, COLUMNS).rows
    scenario.write_text(SHORT + "controller: {kp_position: [2.0, 2.0, 0.5]}\n")
    assert main(sweep_cli(scenario, out, values=["0.9"], seeds=2)) == 0
    printed = summary_lines(capsys.readouterr().out)
    rows = load_table(table, COLUMNS).rows
    new = [r for r in rows if (r["value"], r["seed"], r["identity"]) in expected_keys(scenario, ["0.9"])]
    assert len(new) == 2 and len(rows) == 6  # the 4 old rows stay on disk, untouched
    assert lines_of(table)[1:5] == [joined([*r.values(), row_checksum(list(r.values()))]) for r in old_rows]
    old_z = [float(r["pos_error_mean_z_mm"]) for r in old_rows if r["value"] == "0.9"]
    new_z = [float(r["pos_error_mean_z_mm"]) for r in new]
    assert abs(np.mean(new_z) - np.mean(old_z)) > 1.0  # the edit changed the result ...
    assert list(printed) == ["0.9"]  # ... 1.0 was not asked for ...
    assert printed["0.9"] == pytest.approx(np.mean(new_z), abs=0.005)  # ... nor the old rows


def test_the_figure_and_the_summary_are_drawn_from_the_same_requested_rows(copy, capsys, monkeypatch):
    """Foreign rows (another parameter, a seed and a value not asked for, even with valid
    checksums) are in the file; plot_sweep gets exactly requested_rows, the summary
    prints exactly summarize of them."""
    import hsvs_drake.studies.sweep as sweep_module

    scenario, out, table = copy
    first = cells(lines_of(table)[1])
    foreign = [
        [*first[:2], "7", *first[3:]],  # seed 7: not asked for (--seeds 2)
        ["camera.rate_hz", *first[1:]],  # another parameter
        [first[0], "0350", *first[2:]],  # a value text not asked for
    ]
    with table.open("ab") as f:
        f.write(b"".join(joined(c, resign=True) for c in foreign))
    drawn = []
    real_plot = sweep_module.plot_sweep
    monkeypatch.setattr(
        sweep_module, "plot_sweep", lambda rows, *a: drawn.append(rows) or real_plot(rows, *a)
    )
    assert main(sweep_cli(scenario, out)) == 0
    printed = summary_lines(capsys.readouterr().out)
    s = load_scenario(scenario)
    selected = requested_rows(
        load_table(table, COLUMNS).rows, PARAM, requested_identities(s, PARAM, VALUES, SEEDS)
    )
    assert keys(selected) == expected_keys(scenario) and len(selected) == 4
    assert drawn == [selected]
    assert printed == {
        v: pytest.approx(m[0], abs=0.005) for v, m in summarize(selected, "pos_error_mean_z_mm").items()
    }
    assert len(load_table(table, COLUMNS).rows) == 7  # the foreign rows stay in the file


# --- tampered rows are set aside and redone --------------------------------------------------


def test_a_hand_edited_metric_fails_its_checksum_is_set_aside_and_rerun(copy, capsys):
    scenario, out, table = copy
    lines = lines_of(table)
    originals = [cells(line) for line in lines[1:4]]
    z = COLUMNS.index("pos_error_mean_z_mm")
    for i, bad in enumerate(["999", "nan", "-1e9"]):
        edited = list(originals[i])
        edited[z] = bad
        lines[1 + i] = joined(edited)
    table.write_bytes(b"".join(lines))
    counts: dict = {}
    rows = sweep(scenario, PARAM, VALUES, SEEDS, out, workers=1, counts=counts)
    notes = set_aside_notes(capsys.readouterr().err)
    assert len(notes) == 1 and "3 rows set aside" in notes[0] and "checksum fails" in notes[0]
    assert counts["reused"] == 1 and counts["ran"] == 3
    assert [cells(line)[z] for line in lines_of(rejected_path(table))] == ["999", "nan", "-1e9"]
    assert keys(rows) == expected_keys(scenario) and len(rows) == 4
    redone = {(r["value"], r["seed"]): r["pos_error_mean_z_mm"] for r in rows}
    assert all(redone[(c[1], c[2])] == c[z] for c in originals)  # the true values, run again


def test_a_duplicated_row_with_another_value_is_set_aside_the_original_kept(copy, capsys):
    scenario, out, table = copy
    row = cells(lines_of(table)[1])
    row[COLUMNS.index("pos_error_mean_z_mm")] = "0.001"
    with table.open("ab") as f:
        f.write(joined(row))  # the copy's checksum is the original's: it fails
    counts: dict = {}
    rows = sweep(scenario, PARAM, VALUES, SEEDS, out, workers=1, counts=counts, stop_after=0)
    assert len(set_aside_notes(capsys.readouterr().err)) == 1
    assert counts["reused"] == 4 and len(rows) == 4
    assert "0.001" not in {r["pos_error_mean_z_mm"] for r in rows}


def test_conflicting_duplicates_with_valid_checksums_are_both_set_aside_and_rerun(copy, capsys):
    """load_table's policy: two rows of one run (its identity included) that disagree on
    more than the wall time cannot both be right, and nothing tells which is: both go,
    the run is redone. A mere second copy (only the wall time differs) is dropped."""
    scenario, out, table = copy
    lines = lines_of(table)
    first, second = cells(lines[1]), cells(lines[2])
    conflicting = list(first)
    conflicting[COLUMNS.index("pos_error_mean_z_mm")] = "0.001"
    copy_of_second = list(second)
    copy_of_second[COLUMNS.index("wall_time_s")] = "123.0"
    with table.open("ab") as f:
        f.write(joined(conflicting, resign=True) + joined(copy_of_second, resign=True))
    counts: dict = {}
    rows = sweep(scenario, PARAM, VALUES, SEEDS, out, workers=1, counts=counts)
    notes = set_aside_notes(capsys.readouterr().err)
    assert len(notes) == 1 and "2 conflicting duplicates" in notes[0] and "1 duplicate" in notes[0]
    assert counts["reused"] == 3 and counts["ran"] == 1
    assert len(rows) == 4 and keys(rows) == expected_keys(scenario)
    again = next(r for r in rows if r["seed"] == first[2] and r["value"] == first[1])
    assert again["pos_error_mean_z_mm"] == first[COLUMNS.index("pos_error_mean_z_mm")]
    assert len(lines_of(rejected_path(table))) == 3


def test_a_foreign_row_seed_minus_5_value_0350_never_enters_the_summary(copy, capsys):
    scenario, out, table = copy
    row = cells(lines_of(table)[1])
    minus5 = [*row[:2], "-5", *row[3:]]
    v0350 = [row[0], "0350", *row[2:]]
    with table.open("ab") as f:
        f.write(joined(minus5) + joined(v0350) + joined(minus5, resign=True))
    assert main(sweep_cli(scenario, out)) == 0
    captured = capsys.readouterr()
    notes = set_aside_notes(captured.err)
    assert len(notes) == 1 and "3 rows set aside" in notes[0] and "not a 32-bit integer" in notes[0]
    assert set(summary_lines(captured.out)) == {"0.9", "1.0"}
    assert "0350" not in captured.out and "4 runs of" in captured.out


def test_a_seed_one_row_is_set_aside_and_its_run_redone(copy, capsys):
    scenario, out, table = copy
    lines = lines_of(table)
    row = cells(lines[1])
    lines[1] = joined([*row[:2], "one", *row[3:]])
    table.write_bytes(b"".join(lines) + joined([*row[:2], "one", *row[3:]], resign=True))
    counts: dict = {}
    rows = sweep(scenario, PARAM, VALUES, SEEDS, out, workers=1, counts=counts, stop_after=0)
    notes = set_aside_notes(capsys.readouterr().err)
    assert len(notes) == 1 and "2 rows set aside" in notes[0]
    assert counts["reused"] == 3 and counts["ran"] == 0 and len(rows) == 3  # stop_after=0: not run yet
    assert (row[1], row[2]) not in {(r["value"], r["seed"]) for r in rows}  # ... and it is to be redone


def test_random_bytes_as_results_csv_are_set_aside_once_then_never_again(copy, capsys):
    scenario, out, table = copy
    junk = random.Random(19).randbytes(3000)
    table.write_bytes(junk)
    counts: dict = {}
    rows = sweep(scenario, PARAM, VALUES, SEEDS, out, workers=1, counts=counts)
    notes = set_aside_notes(capsys.readouterr().err)
    assert len(notes) == 1 and "Traceback" not in notes[0]
    assert counts["ran"] == 4 and keys(rows) == expected_keys(scenario)
    expected = [line.rstrip(b"\r") for line in junk.split(b"\n") if line.strip()]
    assert rejected_path(table).read_bytes().split(b"\n")[:-1] == expected  # every line, byte for byte
    sweep(scenario, PARAM, VALUES, SEEDS, out, workers=1, counts=counts)
    assert counts["reused"] == 4 and counts["ran"] == 0  # clean now: no rerun forever
    assert set_aside_notes(capsys.readouterr().err) == []


def test_a_deleted_header_is_restored_and_nothing_is_rerun(copy, capsys):
    scenario, out, table = copy
    lines = lines_of(table)
    table.write_bytes(b"".join(lines[1:]))
    counts: dict = {}
    rows = sweep(scenario, PARAM, VALUES, SEEDS, out, workers=1, counts=counts)
    assert counts["reused"] == 4 and counts["ran"] == 0 and len(rows) == 4
    notes = set_aside_notes(capsys.readouterr().err)
    assert len(notes) == 1 and "header line was missing and is restored" in notes[0]
    assert lines_of(table) == lines and not rejected_path(table).exists()
    sweep(scenario, PARAM, VALUES, SEEDS, out, workers=1, counts=counts)
    assert counts["reused"] == 4 and set_aside_notes(capsys.readouterr().err) == []


# --- a table that is not a regular file ----------------------------------------------------


def one_line_exit_2(argv, capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


def test_a_folder_in_place_of_results_csv_is_refused_in_one_line(copy, capsys):
    scenario, out, table = copy
    table.unlink()
    table.mkdir()
    (table / "inside").write_text("keep")
    err = one_line_exit_2(sweep_cli(scenario, out), capsys)
    assert "results.csv: is a folder, not a regular file" in err
    assert (table / "inside").read_text() == "keep"


def test_a_symlinked_results_csv_is_refused_and_its_target_untouched(copy, capsys):
    scenario, out, table = copy
    target = out.parent / "elsewhere.csv"
    table.rename(target)
    table.symlink_to(target)
    before = target.read_bytes()
    err = one_line_exit_2(sweep_cli(scenario, out, values=["0.8"]), capsys)
    assert "results.csv: is a symbolic link, not a regular file" in err
    assert target.read_bytes() == before and table.is_symlink()


def test_a_fifo_in_place_of_results_csv_is_refused_without_blocking(copy, capsys):
    scenario, out, table = copy
    table.unlink()
    os.mkfifo(table)
    err = one_line_exit_2(sweep_cli(scenario, out), capsys)
    assert "results.csv: is a FIFO, not a regular file" in err


def test_a_folder_in_place_of_the_rejected_file_is_refused(copy, capsys):
    scenario, out, table = copy
    rejected_path(table).mkdir()
    err = one_line_exit_2(sweep_cli(scenario, out), capsys)
    assert "results.rejected.csv: is a folder" in err


@pytest.mark.parametrize("seeds", ["5000000000", "4294967297"])
def test_seeds_past_32_bits_are_refused_in_one_line(tmp_path, capsys, seeds):
    f = tmp_path / "s.yaml"
    f.write_text(SHORT)
    err = one_line_exit_2(sweep_cli(f, tmp_path / "out", seeds=int(seeds)), capsys)
    assert f"--seeds {seeds}: seeds 0..N-1 must fit 32 bits" in err
    assert not (tmp_path / "out").exists()
    with pytest.raises(ConfigError, match="fit 32 bits"):
        sweep(f, PARAM, VALUES, [2**32], tmp_path / "lib")


# --- the budget's run table ----------------------------------------------------------------


@pytest.fixture(scope="module")
def budget_made(tmp_path_factory):
    """A budget of the short truth scenario (no source: ideal and all), one seed."""
    root = tmp_path_factory.mktemp("budget")
    (root / "s.yaml").write_text(SHORT)
    rows, counts = budget(root / "s.yaml", [0], root / "out", workers=1)
    assert counts["ran"] == 2
    return root / "s.yaml", root / "out", rows


def test_budget_runs_with_seed_x_or_random_bytes_are_set_aside_and_the_budget_kept(
    budget_made, tmp_path, capsys
):
    scenario, made_out, made_rows = budget_made
    out = tmp_path / "out"
    shutil.copytree(made_out, out)
    runs = out / RUNS_FILE
    lines = lines_of(runs)
    bad = cells(lines[1])
    bad[1] = "x"
    runs.write_bytes(lines[0] + joined(bad) + lines[2] + random.Random(5).randbytes(500) + b"\n")
    rows, counts = budget(scenario, [0], out, workers=1)
    notes = set_aside_notes(capsys.readouterr().err)
    assert len(notes) == 1 and "budget_runs.rejected.csv" in notes[0]
    assert counts == {"reused": 1, "ran": 1, "stale": 0}
    assert rows == made_rows  # the same numbers, the rejected run redone
    assert main(["budget", str(scenario), "--seeds", "1", "--workers", "1", "--out", str(out)]) == 0
    assert "0 runs, 2 reused" in capsys.readouterr().out  # clean now


def test_a_symlinked_budget_runs_csv_is_refused(budget_made, tmp_path, capsys):
    scenario, made_out, _ = budget_made
    out = tmp_path / "out"
    shutil.copytree(made_out, out)
    (out / RUNS_FILE).rename(tmp_path / "target.csv")
    (out / RUNS_FILE).symlink_to(tmp_path / "target.csv")
    err = one_line_exit_2(["budget", str(scenario), "--seeds", "1", "--out", str(out)], capsys)
    assert "budget_runs.csv: is a symbolic link" in err


# --- SIGINT / SIGTERM / SIGHUP to the parent --------------------------------------------------------


def _children(pid: int) -> list[int]:
    got = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in got.split()]


def _alive(pid: int) -> bool:
    state = subprocess.run(["ps", "-o", "stat=", "-p", str(pid)], capture_output=True, text=True).stdout
    return bool(state.strip()) and not state.strip().startswith("Z")


@pytest.mark.slow
@pytest.mark.parametrize(
    ("signum", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGHUP, 129)]
)
def test_a_signal_to_the_parent_stops_the_workers_and_keeps_the_finished_rows(tmp_path, signum, code):
    """A 1 s run, then a 200 s one (about a minute of wall time) on one worker: once the
    first row is written, the signal goes to the parent alone. The sweep ends long before
    the long run could (it is killed, not waited for), no worker survives, the finished
    row is kept and trusted, and the last line on stderr says so."""
    f = tmp_path / "s.yaml"
    f.write_text("feedback: truth\nsimulation: {duration_s: 1.0}\nevaluation: {start_s: 0.5}\n")
    out = tmp_path / "out"
    argv = ["sweep", str(f), "--param", "simulation.duration_s=1,200", "--seeds", "1", "--workers", "1"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "hsvs_drake.cli", *argv, "--out", str(out)],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        # The signal's default disposition, whatever this process inherited: under nohup
        # SIGHUP is ignored, and the sweep rightly keeps it so.
        preexec_fn=lambda: signal.signal(signum, signal.SIG_DFL),
    )
    table = out / RESULTS_FILE
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if table.exists() and table.read_bytes().count(b"\n") >= 2:
            break
        time.sleep(0.05)
    children = _children(proc.pid)
    if proc.poll() is not None or not children:
        proc.kill()
        pytest.fail(f"the sweep did not start or ended early: {proc.communicate()[1][-800:]}")
    os.kill(proc.pid, signum)
    try:
        _, err = proc.communicate(timeout=20)  # the 200 s run alone takes longer than this
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("the sweep waited for its worker's run instead of stopping it")
    assert proc.returncode == code and "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert f"stopped by {signal.Signals(signum).name}" in last and "1 run finished now kept" in last
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and any(_alive(c) for c in children):
        time.sleep(0.2)
    assert not any(_alive(c) for c in children)
    read = load_table(table, COLUMNS, repair=False)
    assert [(r["value"], r["status"]) for r in read.rows] == [("1.0", "ok")] and read.rejected == {}
    assert lines_of(table)[0].decode().rstrip().split(",")[-1] == CHECKSUM


# --- the table format itself, and a scheduler that is not one -------------------------------


def test_a_row_with_commas_quotes_and_a_line_break_round_trips_and_its_checksum_holds(tmp_path):
    from hsvs_drake.studies.table import append_row

    path, columns = tmp_path / "t.csv", ("a", "status")
    append_row(path, {"a": 1.5, "status": 'failed: RuntimeError: x, "y"\nz'}, columns)
    append_row(path, {"a": None, "status": "ok"}, columns)
    read = load_table(path, columns)
    assert read.rows == [{"a": "1.5", "status": 'failed: RuntimeError: x, "y" z'}, {"a": "", "status": "ok"}]
    assert read.rejected == {} and not rejected_path(path).exists()


def test_a_byte_order_mark_is_read_past_and_a_repeated_header_set_aside(copy):
    _, _, table = copy
    lines = lines_of(table)
    table.write_bytes(b"\xef\xbb\xbf" + b"".join(lines[:3]) + lines[0] + b"".join(lines[3:]))
    read = load_table(table, COLUMNS)
    assert len(read.rows) == 4 and sum(read.rejected.values()) == 1 and "header" in next(iter(read.rejected))
    assert lines_of(table) == lines  # rewritten clean


def test_a_scheduler_address_where_an_http_server_listens_is_one_line_after_a_bounded_wait(
    tmp_path, capsys, monkeypatch
):
    """distributed.Client bounds the connection, not the handshake after it: an HTTP
    server accepts and then waits for a request line that never comes."""
    import threading
    from http.server import HTTPServer, SimpleHTTPRequestHandler

    import hsvs_drake.studies.executor as ex

    class Quiet(SimpleHTTPRequestHandler):
        def log_message(self, *args):  # the server's own log is not the command's stderr
            pass

    monkeypatch.setattr(ex, "CONNECT_WAIT_S", 1.0)
    server = HTTPServer(("127.0.0.1", 0), Quiet)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        f = tmp_path / "s.yaml"
        f.write_text(SHORT)
        argv = [*sweep_cli(f, tmp_path / "out", values=["0.9"], seeds=1)]
        err = one_line_exit_2([*argv, "--scheduler", f"tcp://127.0.0.1:{server.server_port}"], capsys)
    finally:
        server.shutdown()
    assert "no Dask scheduler answered within 2 s" in err
