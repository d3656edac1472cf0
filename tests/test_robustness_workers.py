"""A study's worker process that dies abruptly (SIGKILL, the kernel's OOM killer) stops the
study with one line naming the run it was running and the rows kept, exit 3, never
`concurrent.futures.process.BrokenProcessPool`'s traceback; the rows finished before it
stay in the table, trusted, and a rerun resumes from them."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from hsvs_drake.studies.executor import WorkerDied, executor, wait_all
from hsvs_drake.studies.sweep import COLUMNS, RESULTS_FILE
from hsvs_drake.studies.table import load_table

# A user's rate-controller block that kills its own worker when first built for a 0.5 s
# run, as the OOM killer would (the marker file, named in the environment the workers
# inherit, makes it once): the stock controller otherwise.
KILLER = """
import os, signal
from pathlib import Path

def rate_controller(scenario, stock):
    marker = Path(os.environ["KILLED_MARKER"])
    if scenario.simulation.duration_s == 0.5 and not marker.exists():
        marker.touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return stock

BLOCKS = {"rate_controller": rate_controller}
"""


def hsvs(*argv: str, marker: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "KILLED_MARKER": str(marker)}
    return subprocess.run(
        [sys.executable, "-m", "hsvs_drake.cli", *argv], capture_output=True, text=True, timeout=300, env=env
    )


@pytest.mark.slow
def test_a_sweep_whose_worker_is_killed_stops_in_one_line_and_keeps_its_finished_rows(tmp_path):
    scenario, blocks, out = tmp_path / "s.yaml", tmp_path / "killer.py", tmp_path / "out"
    scenario.write_text("feedback: truth\nsimulation: {duration_s: 0.4}\nevaluation: {start_s: 0.2}\n")
    blocks.write_text(KILLER)
    # One worker runs the values in order: the 0.4 s rows finish, then the 0.5 s run kills it.
    argv = [
        "sweep",
        str(scenario),
        "--param",
        "simulation.duration_s=0.4,0.5",
        "--seeds",
        "2",
        "--workers",
        "1",
    ]
    argv += ["--blocks", str(blocks), "--out", str(out)]
    got = hsvs(*argv, marker=tmp_path / "killed")
    assert got.returncode == 3, got.stderr[-2000:]
    assert "Traceback" not in got.stderr and "BrokenProcessPool" not in got.stderr
    lines = [line for line in got.stderr.splitlines() if line.startswith("hsvs:")]
    assert len(lines) == 1, got.stderr[-2000:]
    assert (
        "a worker process died (killed or out of memory) while running simulation.duration_s=0.5 seed 0"
        in lines[0]
    )
    assert f"2 finished runs kept in {out / RESULTS_FILE}" in lines[0] and "rerun" in lines[0]
    read = load_table(out / RESULTS_FILE, COLUMNS, repair=False)
    assert sorted((r["value"], r["seed"], r["status"]) for r in read.rows) == [
        ("0.4", "0", "ok"),
        ("0.4", "1", "ok"),
    ]
    assert read.rejected == {}
    # The worker is not killed again: the rerun reuses the two kept rows, runs the 0.5 s ones.
    again = hsvs(*argv, marker=tmp_path / "killed")
    assert again.returncode == 0, again.stderr[-2000:]
    assert "2 runs, 2 reused" in again.stdout or "2 reused" in again.stdout, again.stdout
    rows = load_table(out / RESULTS_FILE, COLUMNS, repair=False).rows
    assert sorted((r["value"], r["seed"]) for r in rows) == [
        ("0.4", "0"),
        ("0.4", "1"),
        ("0.5", "0"),
        ("0.5", "1"),
    ]


def _dies_on_2(x: int) -> int:
    if x == 2:
        os.kill(os.getpid(), signal.SIGKILL)
    return x


def test_the_executor_names_the_run_a_killed_worker_was_running_after_yielding_the_finished():
    """The path the budget and the envelope take too (`wait_all`), with a run described
    by its function and scalar arguments (`Pool.submit`), as the envelope's are."""
    done = []
    with pytest.raises(WorkerDied, match=r"^study: a worker process died .* while running _dies_on_2\(2\)$"):
        with executor(1) as pool:
            for fut in wait_all(pool, [pool.submit(_dies_on_2, i) for i in range(4)], "study"):
                done.append(fut.result())
    assert done == [0, 1]
