"""Hypothesis fuzz of a sweep's run table (issue 19): whatever is done to results.csv's
bytes, reading it never raises, trusts only rows whose checksum holds, keeps every
untouched row, and a second read finds nothing more to set aside."""

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hsvs_drake.studies.sweep import COLUMNS, KEY_COLUMNS
from hsvs_drake.studies.table import append_row, load_table, rejected_path


def _rows(n: int) -> list[dict]:
    return [
        {c: (str(i) if c == "seed" else "x" if c == "identity" else f"{i}.5") for c in COLUMNS}
        | {"param": "camera.rate_hz", "value": str(30 * (i + 1))}
        for i in range(n)
    ]


# One corruption: (kind, position as a fraction of the file, payload bytes).
EDITS = st.tuples(
    st.sampled_from(["insert", "overwrite", "delete", "truncate", "duplicate_line", "swap_lines"]),
    st.floats(0.0, 1.0),
    st.binary(min_size=0, max_size=40),
)


def _corrupt(data: bytes, edits) -> bytes:
    for kind, where, payload in edits:
        at = int(where * len(data))
        lines = data.split(b"\n")
        if kind == "insert":
            data = data[:at] + payload + data[at:]
        elif kind == "overwrite":
            data = data[:at] + payload + data[at + len(payload) :]
        elif kind == "delete":
            data = data[:at] + data[at + len(payload) :]
        elif kind == "truncate":
            data = data[:at]
        elif kind == "duplicate_line" and lines:
            k = int(where * (len(lines) - 1))
            data = b"\n".join(lines[: k + 1] + [lines[k] + payload] + lines[k + 1 :])
        elif kind == "swap_lines" and len(lines) > 2:
            k = int(where * (len(lines) - 2))
            lines[k], lines[k + 1] = lines[k + 1], lines[k]
            data = b"\n".join(lines)
    return data


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(1, 6), edits=st.lists(EDITS, min_size=1, max_size=4))
def test_a_corrupted_table_is_read_without_error_and_only_sound_rows_are_trusted(tmp_path, n, edits):
    path = tmp_path / "results.csv"
    for f in (path, rejected_path(path)):
        f.unlink(missing_ok=True)
    rows = _rows(n)
    for r in rows:
        append_row(path, r, COLUMNS)
    original = path.read_bytes()
    path.write_bytes(_corrupt(original, edits))
    read = load_table(path, COLUMNS, KEY_COLUMNS, volatile=("wall_time_s",))
    # Every trusted row is one that was written (a checksum is 64 bits: a corruption
    # that keeps it valid and changes the row is not found by chance).
    written = [{c: r[c] for c in COLUMNS} for r in rows]
    for got in read.rows:
        assert {c: got[c] for c in COLUMNS} in written
    # Every line of the original that is still in the file, whole, once, and with no
    # other line naming its run (which may disagree with it), is trusted.
    lines = _corrupt(original, edits).split(b"\n")
    trusted = [{c: got[c] for c in COLUMNS} for got in read.rows]
    for ln, row in zip(original.split(b"\n")[1:], written, strict=False):
        prefix = ln.split(b",")[:3]
        if lines.count(ln) == 1 and sum(x.split(b",")[:3] == prefix for x in lines) == 1:
            assert row in trusted, ln
    # The table was repaired: a second read trusts the same rows and sets nothing aside.
    again = load_table(path, COLUMNS, KEY_COLUMNS, volatile=("wall_time_s",))
    assert again.rows == read.rows and not again.rejected and not again.header_restored


def test_a_huge_seed_or_a_non_finite_metric_with_a_valid_checksum_is_set_aside(tmp_path):
    """Rows whose checksum was recomputed by hand: a 5001-digit seed raised in int(), an
    inf metric was reused ("inf ± nan mm"). Both are set aside, not trusted."""
    from hsvs_drake.studies.sweep import load_results

    path = tmp_path / "results.csv"
    good, huge, inf = _rows(3)
    huge["seed"] = "9" * 5001
    inf["pos_error_mean_z_mm"] = "1e5000"
    for r in (good, huge, inf):
        r["identity"] = "0123456789abcdef"
        r["status"] = "ok"
        append_row(path, r, COLUMNS)
    notes = []
    rows = load_results(path, warn=notes.append)
    assert [r["seed"] for r in rows] == [good["seed"]]
    assert len(notes) == 1 and "2 rows set aside" in notes[0]


def test_a_value_whose_runs_diverged_is_in_the_summary(tmp_path, capsys):
    """A value whose only run diverged vanished from the printed summary."""
    from hsvs_drake.commands.studies import _print_sweep
    from hsvs_drake.studies.sweep import plot_sweep, summarize

    rows = _rows(3)
    for r, status in zip(rows, ("ok", "diverged", "ok"), strict=True):
        r["status"] = status
    rows[2]["value"] = rows[0]["value"]  # two seeds of the first value
    rows[2]["seed"] = "7"
    rows.append(dict(rows[0], seed="8", status="failed"))
    counts = {"ran": 0, "reused": 4, "stale": 0}
    values = [rows[0]["value"], rows[1]["value"]]
    _print_sweep(rows, "camera.rate_hz", values, tmp_path, counts, 1.0, plot_sweep, summarize)
    out = capsys.readouterr().out.splitlines()
    assert out[-2].startswith(f"  camera.rate_hz={values[0]}: z error ") and out[-2].endswith(
        "; 1 failed of 3 runs left out"
    )
    assert out[-1] == f"  camera.rate_hz={values[1]}: no run ended ok (1 diverged of 1)"
