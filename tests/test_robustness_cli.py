"""The command line and the process around it under hostile use (the fresh-clone review of
issue 19): arguments that are not UTF-8, a second `--param` to a sweep, SIGHUP to a
study's parent, an output folder replaced mid-sweep, a sweep whose every run fails,
scenario paths that are not regular files, a scheduler address that answers garbage and
scenario values of the wrong type. Each: a result, or one line and exit 2 (bad input,
before anything runs) or 3 (a run or its outputs failed, what was computed kept)."""

import os
import signal
import time
from pathlib import Path

import pytest

from hsvs_drake.cli import main
from hsvs_drake.config import load_scenario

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
        with pytest.raises(Terminated) as e, stop_on_signals():
            os.kill(os.getpid(), signal.SIGHUP)
            time.sleep(5)  # the handler raises at once; a sleep past it would mean it did not
        assert e.value.code == 129 and e.value.signum == signal.SIGHUP
        assert signal.getsignal(signal.SIGHUP) == saved[signal.SIGHUP]  # restored
        signal.signal(signal.SIGHUP, signal.SIG_IGN)
        with stop_on_signals():
            assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
            assert signal.getsignal(signal.SIGTERM) not in (saved[signal.SIGTERM], signal.SIG_IGN)
    finally:
        for s, handler in saved.items():
            signal.signal(s, handler)
