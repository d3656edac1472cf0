"""--blocks FILE.py on the command line (a user's own blocks) and margins.json: every bad
blocks file is one line and exit 2 before anything runs; the shipped examples simulate
and change the margins as they should; a sweep's rows carry the file's hash."""

import json
import math
import pickle

import pytest

from hsvs_drake.cli import main
from hsvs_drake.commands.margins import MARGIN_KEYS, axis_record
from hsvs_drake.config import ConfigError, load_scenario
from hsvs_drake.loop.blocks_file import load_blocks
from hsvs_drake.studies.identity import scenario_identity
from hsvs_drake.studies.sweep import run_identity

from conftest import DIAGRAMS, ROOT

EXAMPLES = ROOT / "examples"
DELAYED = EXAMPLES / "delayed_position_controller.py"
NOTCH = EXAMPLES / "notch_rate_controller.py"


def short_truth(tmp_path, duration="3.0"):
    """position_hold_truth, 3 s long."""
    text = (DIAGRAMS / "position_hold_truth.yaml").read_text()
    text = text.replace("duration_s: 15.0", f"duration_s: {duration}").replace("start_s: 3.0", "start_s: 1.0")
    path = tmp_path / "short.yaml"
    path.write_text(text)
    return path


def strict_json(text):
    """json.loads refusing NaN and ±Infinity."""

    def refuse(name):
        raise ValueError(f"non-finite number {name} in the JSON")

    return json.loads(text, parse_constant=refuse)


BAD_FILES = {
    "missing": (None, "no such file"),
    "raises": (
        "import math\nraise RuntimeError('boom')\n",
        "importing it raised RuntimeError: boom (line 2)",
    ),
    "syntax": ("BLOCKS = {\n", "importing it raised SyntaxError"),
    "no_blocks": ("FACTORIES = {}\n", "defines no BLOCKS"),
    "not_a_dict": ("BLOCKS = [('rate_controller', print)]\n", "BLOCKS is a list, not a dict"),
    "unknown_name": ("BLOCKS = {'notch': lambda scenario, stock: stock}\n", "BLOCKS names no block 'notch'"),
    "not_callable": ("BLOCKS = {'rate_controller': 3}\n", "BLOCKS['rate_controller'] is a int"),
    "absent_in_mode": (
        "BLOCKS = {'camera': lambda scenario, stock: stock}\n",
        "feedback: truth has no camera",
    ),
    "factory_raises": (
        "def f(scenario, stock):\n    raise ValueError('no gains')\nBLOCKS = {'rate_controller': f}\n",
        "blocks.rate_controller: the factory raised ValueError: no gains",
    ),
    "missing_port": (
        "from pydrake.systems.primitives import PassThrough\n"
        "BLOCKS = {'rate_controller': lambda scenario, stock: PassThrough(4)}\n",
        "blocks.rate_controller: no input port",
    ),
    "port_size": (
        "from pydrake.systems.framework import DiagramBuilder\n"
        "from pydrake.systems.primitives import PassThrough\n"
        "def f(scenario, stock):\n"
        "    b = DiagramBuilder()\n"
        "    c = b.AddSystem(stock)\n"
        "    g = b.AddSystem(PassThrough(2))\n"
        "    b.ExportInput(g.get_input_port(), 'body_rates')\n"
        "    b.ExportInput(c.GetInputPort('rate_setpoint'), 'rate_setpoint')\n"
        "    b.ExportInput(c.GetInputPort('body_rates'), 'gyro')\n"
        "    b.ExportOutput(c.GetOutputPort('rotor_thrust_cmd'), 'rotor_thrust_cmd')\n"
        "    return b.Build()\n"
        "BLOCKS = {'rate_controller': f}\n",
        "input port 'body_rates' has size 2, the stock block's has 3",
    ),
}


def bad_file(tmp_path, case):
    text, _ = BAD_FILES[case]
    path = tmp_path / f"{case}.py"
    if text is not None:
        path.write_text(text)
    return path


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_a_bad_blocks_file_is_one_line_and_exit_2_before_anything_runs(tmp_path, capsys, case):
    blocks = bad_file(tmp_path, case)
    out = tmp_path / "out"
    assert main(["simulate", str(short_truth(tmp_path)), "--out", str(out), "--blocks", str(blocks)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert f"--blocks {blocks}" in err or blocks.name in err, err
    assert BAD_FILES[case][1] in err, err
    assert not (out / "metrics.json").exists()


@pytest.mark.parametrize(
    "command",
    [
        ["margins"],
        ["margins", "--measured"],
        ["sweep", "--param", "vehicle.mass_kg=0.8", "--seeds", "1"],
        ["budget", "--seeds", "1"],
    ],
)
def test_every_command_checks_the_blocks_before_it_runs(tmp_path, capsys, command):
    blocks = bad_file(tmp_path, "missing_port")
    out = tmp_path / "out"
    argv = [command[0], str(short_truth(tmp_path)), *command[1:], "--out", str(out), "--blocks", str(blocks)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing_port.py" in err and "rate_controller" in err and "port" in err, (
        err
    )
    assert not out.exists() or [p.name for p in out.iterdir()] == []  # nothing computed, nothing written


def test_the_blocks_file_pickles_as_its_path_and_refuses_a_changed_file(tmp_path):
    """A spawn worker loads the file itself; if it changed since it was checked, it says so."""
    path = tmp_path / "blocks.py"
    path.write_text(DELAYED.read_text())
    blocks = load_blocks(path)
    again = pickle.loads(pickle.dumps(blocks))
    assert again.sha256 == blocks.sha256 and list(again) == ["position_controller"]
    assert again["position_controller"] is blocks["position_controller"]  # one module per content
    data = pickle.dumps(blocks)
    path.write_text(DELAYED.read_text() + "\n# edited\n")
    with pytest.raises(ConfigError, match="changed while the study ran"):
        pickle.loads(data)


def test_simulate_runs_the_delayed_example(tmp_path, capsys):
    out = tmp_path / "out"
    argv = [
        "simulate",
        str(short_truth(tmp_path)),
        "--out",
        str(out),
        "--no-replay",
        "--blocks",
        str(DELAYED),
    ]
    assert main(argv) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "ok"
    assert max(metrics["pos_error_max_mm"]) < 400  # the 0.3 m initial offset is pulled in, not grown
    assert "position_controller" in capsys.readouterr().out


def _margins_json(tmp_path, name, *extra):
    out = tmp_path / name
    assert main(["margins", str(DIAGRAMS / "position_hold_truth.yaml"), "--out", str(out), *extra]) == 0
    return strict_json((out / "margins.json").read_text())


def test_the_delayed_example_lowers_every_model_delay_margin_by_20_ms(tmp_path, capsys):
    stock = _margins_json(tmp_path, "stock")
    delayed = _margins_json(tmp_path, "delayed", "--blocks", str(DELAYED))
    for axis in "xyz":
        drop = stock["model"][axis]["delay_margin_s"] - delayed["model"][axis]["delay_margin_s"]
        assert drop == pytest.approx(0.020, abs=0.003), axis
    scenario = load_scenario(DIAGRAMS / "position_hold_truth.yaml")
    assert stock["identity"] == scenario_identity(scenario, None)
    assert delayed["identity"] == scenario_identity(scenario, None, load_blocks(DELAYED)) != stock["identity"]
    assert delayed["blocks"]["sha256"] == load_blocks(DELAYED).sha256
    out = capsys.readouterr().out
    assert out.count("delay margin") == 6 and "wrote" in out


def test_margins_json_has_every_key_and_only_finite_numbers(tmp_path):
    doc = _margins_json(tmp_path, "notch", "--blocks", str(NOTCH))
    assert doc["scenario"] == "position_hold_truth" and isinstance(doc["identity"], str)
    assert set(doc["model"]) == {"x", "y", "z"} and "measured" not in doc
    for record in doc["model"].values():
        assert set(MARGIN_KEYS) <= set(record)
        assert all(isinstance(record[k], float) and math.isfinite(record[k]) for k in MARGIN_KEYS)
    assert (tmp_path / "notch" / "bode.png").exists() and (tmp_path / "notch" / "nyquist.png").exists()


def test_a_margin_that_does_not_exist_is_null_with_the_reason():
    record = axis_record(
        {
            "gain_margin_db": math.inf,
            "phase_margin_deg": math.inf,
            "crossover_rad_s": math.nan,
            "phase_crossover_rad_s": math.nan,
            "delay_margin_s": 0.0,
            "min_coherence": math.nan,
            "coherence": [0.99, math.nan],
        }
    )
    assert record["no_phase_crossover"] and record["no_gain_crossover"] and record["no_bins_in_band"]
    assert all(record[k] is None for k in MARGIN_KEYS)
    assert record["min_coherence"] is None and record["coherence"] == [0.99, None]
    strict_json(json.dumps(record, allow_nan=False))


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--measured", "--amplitude-mm", "500"], "--amplitude-mm 500 mm RMS is above"),
        (["--amplitude-mm", "5"], "--amplitude-mm: only with --measured"),
        (["--measured", "--amplitude-mm", "-1"], "must be a positive number"),
        (["--rates", "0"], "--rates"),
    ],
)
def test_margins_checks_its_arguments_before_computing(tmp_path, capsys, extra, message):
    out = tmp_path / "out"
    assert main(["margins", str(DIAGRAMS / "position_hold_truth.yaml"), "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert not (out / "margins.json").exists()


def test_a_sweep_with_blocks_keeps_their_hash_in_its_rows_identity(tmp_path, capsys):
    """The run (in a spawn worker, which loads the file by its path) carries the file's
    hash: a resumed sweep reuses it with the same file, never a run without the blocks."""
    scenario_file = short_truth(tmp_path, "2.0")
    out = tmp_path / "sweep"
    argv = ["sweep", str(scenario_file), "--param", "vehicle.mass_kg=0.8", "--seeds", "1", "--workers", "1"]
    argv += ["--out", str(out), "--blocks", str(DELAYED)]
    assert main(argv) == 0
    rows = list(csv_rows(out / "results.csv"))
    scenario = load_scenario(scenario_file)
    blocks = load_blocks(DELAYED)
    assert len(rows) == 1 and rows[0]["status"] == "ok", rows
    assert rows[0]["identity"] == run_identity(scenario, "vehicle.mass_kg", "0.8", 0, blocks)
    assert rows[0]["identity"] != run_identity(scenario, "vehicle.mass_kg", "0.8", 0)
    capsys.readouterr()
    assert main(argv) == 0
    assert "0 run now, 1 reused" in capsys.readouterr().out


def csv_rows(path):
    import csv

    with path.open() as f:
        yield from csv.DictReader(f)


@pytest.mark.slow
def test_measured_margins_json_with_blocks(tmp_path, capsys):
    """--measured on feedback: truth with the delayed example: the measured part has the
    model's keys, the coherence per frequency, and a delay margin near the model's."""
    doc = _margins_json(tmp_path, "measured", "--measured", "--blocks", str(DELAYED), "--workers", "2")
    assert set(doc["measured"]) == {"x", "y", "z"}
    for axis, record in doc["measured"].items():
        assert set(MARGIN_KEYS) | {"min_coherence", "coherence", "omega_rad_s"} <= set(record)
        assert len(record["coherence"]) == len(record["omega_rad_s"])
        assert record["min_coherence"] > 0.9, axis
        model = doc["model"][axis]["delay_margin_s"]
        assert record["delay_margin_s"] == pytest.approx(model, rel=0.1), axis
    assert "measured on the whole nonlinear diagram" in capsys.readouterr().out
