"""A study's run table: a CSV file with one row per finished run, appended to as each run
finishes (so an interrupted study loses at most the row being written and resumes from
the rest), read back without a torn last line, and rewritten whole when rows are dropped.
"""

import csv
import io
import os
from pathlib import Path

from hsvs_drake.io.files import replace_file


def read_table(path: Path) -> list[dict]:
    """Rows of a results table; a torn last line (interrupted mid-write) is dropped.

    Parameters
    ----------
    path : Path
        The results.csv file (missing: no rows).

    Returns
    -------
    list of dict
        One dict per row with a non-empty "status", column name to text (as
        csv.DictReader reads it).
    """
    if not path.exists():
        return []
    text = path.read_text()
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines = lines[:-1]
    rows = list(csv.DictReader(io.StringIO("".join(lines))))
    return [r for r in rows if r.get("status")]


def drop_torn_tail(path: Path) -> None:
    """Cut an unterminated last line (a run interrupted mid-write) off the table, so the
    next row does not get glued to it.

    Parameters
    ----------
    path : Path
        The table (missing: nothing to do).
    """
    if not path.exists():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        with path.open("r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)


def _csv_text(rows: list[dict], columns: tuple[str, ...], header: bool) -> str:
    """The CSV text of `rows` in `columns` (a missing or None value is empty)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore")
    if header:
        writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in columns})
    return buf.getvalue()


def rewrite_table(path: Path, rows: list[dict], columns: tuple[str, ...]) -> None:
    """Replace a table by these rows at once (`hsvs_drake.io.files.replace_file`).

    Parameters
    ----------
    path : Path
        The table.
    rows : list of dict
        Its new rows, column name to value; keys outside `columns` are left out.
    columns : tuple of str
        The table's columns, in order.
    """
    replace_file(path, _csv_text(rows, columns, header=True))


def append_row(path: Path, row: dict, columns: tuple[str, ...]) -> None:
    """Append one row to a table at once (a header first if it is new), flushed and
    synced, so an interrupted run loses at most the row being written.

    Parameters
    ----------
    path : Path
        The table (created if missing).
    row : dict
        Column name to value; keys outside `columns` are left out.
    columns : tuple of str
        The table's columns, in order.
    """
    new = not path.exists() or path.stat().st_size == 0
    with path.open("a", newline="") as f:
        f.write(_csv_text([row], columns, header=new))
        f.flush()
        os.fsync(f.fileno())
