"""A study's run table: a CSV file with one row per finished run, appended to as each run
finishes (so an interrupted study loses at most the row being written and resumes from
the rest), each row closed by a checksum of its own cells, and read back through
`load_table`, which trusts only rows that parse and whose checksum holds.

A row that does not (a torn last line, bytes that are not UTF-8 or not CSV, a wrong
number of fields, a cell edited by hand, a duplicate) is set aside: its line is appended,
byte for byte, to ``<table>.rejected.csv`` beside the table and the table is rewritten
whole without it (the other lines byte for byte, the header restored if it was lost), so
the run is redone once and the table is clean again for every later study. A table path
that is not a regular file (a folder, a symbolic link, a FIFO) is refused with one line
(`ConfigError`), never followed or read.
"""

import csv
import hashlib
import io
import json
import os
import stat
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from hsvs_drake.config import ConfigError
from hsvs_drake.io.files import replace_file

CHECKSUM = "checksum"  # the last column of a checksummed table
CHECKSUM_DIGITS = 16  # hex digits of the SHA-256 kept


def cell_text(value: object) -> str:
    """A value as its table cell holds it: "" for None, else its text on one line."""
    if value is None:
        return ""
    return str(value).replace("\r", " ").replace("\n", " ")


def row_checksum(cells: Sequence[str]) -> str:
    """The checksum of a row: the first CHECKSUM_DIGITS hex digits of the SHA-256 of the
    JSON list of its cells (the texts, in column order, the checksum itself left out)."""
    payload = json.dumps(list(cells), ensure_ascii=True)
    return hashlib.sha256(payload.encode()).hexdigest()[:CHECKSUM_DIGITS]


def rejected_path(path: Path) -> Path:
    """Where the rows set aside from table `path` go: ``<stem>.rejected.csv`` beside it."""
    path = Path(path)
    return path.with_name(f"{path.stem}.rejected{path.suffix or '.csv'}")


def require_regular(path: Path) -> bool:
    """Whether `path` exists as a regular file; ConfigError (one line) if it exists as
    anything else (a folder, a symbolic link, even to a regular file, a FIFO, a device).

    Parameters
    ----------
    path : Path
        A table, or its rejected file.

    Returns
    -------
    bool
        True for a regular file, False if nothing is there.
    """
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return False
    except OSError as e:
        raise ConfigError(f"{path}: cannot be read ({e.strerror}); give another --out") from None
    if stat.S_ISREG(mode):
        return True
    kinds = [(stat.S_ISDIR, "a folder"), (stat.S_ISLNK, "a symbolic link"), (stat.S_ISFIFO, "a FIFO")]
    kind = next((name for test, name in kinds if test(mode)), "a socket or a device")
    raise ConfigError(f"{path}: is {kind}, not a regular file; move it away or give another --out")


def _read_bytes(path: Path) -> bytes | None:
    """The bytes of a regular file (None if missing), opened without following a link
    and without blocking on a FIFO put there since `require_regular` looked."""
    if not require_regular(path):
        return None
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError as e:
        raise ConfigError(f"{path}: cannot be read ({e.strerror}); give another --out") from None
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
            raise ConfigError(f"{path}: is not a regular file; move it away or give another --out")
        return f.read()


@dataclass
class TableRead:
    """What `load_table` found: the rows it trusts and what it set aside, by reason.

    Attributes
    ----------
    rows : list of dict
        The trusted rows in file order, column name to text (the checksum left out).
    rejected : dict of str to int
        Lines set aside to the rejected file, counted by reason.
    header_restored : bool
        Whether the header line was missing (or another) and was written back.
    """

    rows: list[dict] = field(default_factory=list)
    rejected: dict[str, int] = field(default_factory=dict)
    header_restored: bool = False

    def note(self, path: Path) -> str | None:
        """One line saying what was set aside from table `path` and why (None if nothing)."""
        parts = []
        if self.rejected:
            n = sum(self.rejected.values())
            why = ", ".join(f"{k} {reason}" for reason, k in self.rejected.items())
            parts.append(
                f"{n} row{'s' * (n != 1)} set aside to {rejected_path(path)} ({why}): "
                "not used, and a run left with no trusted row is redone"
            )
        if self.header_restored:
            parts.append("its header line was missing and is restored")
        return f"{path}: " + "; ".join(parts) if parts else None


def _parse_line(
    raw: bytes, columns: tuple[str, ...], check: Callable[[dict], str | None] | None
) -> tuple[dict | None, str | None]:
    """(row, None) for a line that is a trusted row of the table, else (None, reason)."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        return None, "not UTF-8 text"
    try:
        cells = next(csv.reader([text.rstrip("\r")]), [])
    except csv.Error:
        return None, "not CSV"
    if len(cells) != len(columns) + 1:
        return None, f"with {len(cells)} fields, not {len(columns) + 1}"
    if cells[-1] != row_checksum(cells[:-1]):
        return None, "whose checksum fails (edited after it was written)"
    row = dict(zip(columns, cells[:-1]))
    problem = check(row) if check else None
    return (None, problem) if problem else (row, None)


def _without_duplicates(
    found: list[tuple[bytes, dict]], key: tuple[str, ...], volatile: Iterable[str], rejected: list
) -> list[tuple[bytes, dict]]:
    """The lines whose key is unique, and the first of those that agree but for `volatile`
    columns; the others go to `rejected` as (line, reason)."""
    if not key:
        return found
    skip = set(volatile)
    groups: dict[tuple, list[int]] = {}
    for i, (_, row) in enumerate(found):
        groups.setdefault(tuple(row[k] for k in key), []).append(i)
    drop: dict[int, str] = {}
    for idx in groups.values():
        if len(idx) < 2:
            continue
        variants = {tuple((k, v) for k, v in found[i][1].items() if k not in skip) for i in idx}
        if len(variants) > 1:
            drop.update({i: "conflicting duplicates of one run" for i in idx})
        else:
            drop.update({i: "duplicate" for i in idx[1:]})
    rejected += [(found[i][0], reason) for i, reason in sorted(drop.items())]
    return [f for i, f in enumerate(found) if i not in drop]


def load_table(
    path: Path,
    columns: tuple[str, ...],
    key: tuple[str, ...] = (),
    check: Callable[[dict], str | None] | None = None,
    volatile: Iterable[str] = (),
    repair: bool = True,
) -> TableRead:
    """The trusted rows of a checksummed run table; every other line set aside.

    A line is trusted when it is UTF-8 CSV with one field per column and the checksum
    last, the checksum holds (`row_checksum`) and `check` finds nothing wrong. Rows of
    one `key` that agree on every column but the `volatile` ones (a wall time) are one
    run written twice: the first in file order is kept, the others set aside. Rows of
    one key that disagree elsewhere are all set aside and their run is redone: a key
    holds the run's identity, and a run of one identity is deterministic, so one of them
    at least is wrong and nothing tells which; keeping the first or the last would
    choose by position in the file, not by truth.

    Parameters
    ----------
    path : Path
        The table (missing: no rows). Not a regular file: ConfigError, one line.
    columns : tuple of str
        Its columns in order, without the checksum (which `append_row` adds last).
    key : tuple of str, optional
        The columns that name one run (for duplicates); none: duplicates are kept.
    check : callable, optional
        Given a row (column to text), returns why it cannot be used, or None.
    volatile : iterable of str, optional
        Columns two writes of one run may disagree on (e.g. "wall_time_s").
    repair : bool, optional
        If True (default) and anything was set aside or the header is missing, the
        rejected lines are appended, byte for byte, to `rejected_path(path)` and the
        table is rewritten at once with its header and its trusted lines, byte for byte.

    Returns
    -------
    TableRead
        The rows, what was set aside by reason; its `note(path)` is one line to print.
    """
    require_regular(rejected_path(path))  # refused before anything is read or run
    data = _read_bytes(path)
    if not data:
        return TableRead()
    lines = data.removeprefix(b"\xef\xbb\xbf").split(b"\n")  # a UTF-8 byte order mark is no cell
    torn = lines.pop()  # b"" when the file ends with a newline
    header = ",".join((*columns, CHECKSUM)).encode()
    has_header = lines[:1] == [header] or lines[:1] == [header + b"\r"]
    rejected: list[tuple[bytes, str]] = []
    found: list[tuple[bytes, dict]] = []
    for raw in lines[1:] if has_header else lines:
        if not raw.strip():
            continue
        if raw.rstrip(b"\r") in (header, header.removesuffix(f",{CHECKSUM}".encode())):
            rejected.append((raw, "header lines (repeated, or of a table without checksums)"))
            continue
        row, reason = _parse_line(raw, columns, check)
        if row is None:
            rejected.append((raw, reason))
        else:
            found.append((raw, row))
    if torn:
        # A last line without its newline: whole if its checksum holds (a write cut
        # short loses the checksum or part of it), else torn.
        row, _ = _parse_line(torn, columns, check)
        if row is not None and torn.rstrip(b"\r") not in (header,):
            found.append((torn, row))
        else:
            rejected.append((torn, "torn (the study was stopped while writing it)"))
    found = _without_duplicates(found, key, volatile, rejected)
    read = TableRead([row for _, row in found], {}, header_restored=not has_header and bool(found))
    for _, reason in rejected:
        read.rejected[reason] = read.rejected.get(reason, 0) + 1
    clean = has_header and not rejected and len(found) == len(lines) - 1
    if repair and not clean:
        _set_aside(path, [raw for raw, _ in rejected])
        replace_file(path, b"".join(line + b"\n" for line in [header, *(raw for raw, _ in found)]))
    return read


def _set_aside(path: Path, lines: list[bytes]) -> None:
    """Append `lines` to the rejected file of table `path` (created if missing), synced."""
    if not lines:
        return
    target = rejected_path(path)
    require_regular(target)
    fd = os.open(target, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW, 0o666)
    with os.fdopen(fd, "ab") as f:
        f.write(b"".join(line.rstrip(b"\r") + b"\n" for line in lines))
        f.flush()
        os.fsync(f.fileno())


def read_table(path: Path, columns: tuple[str, ...] | None = None) -> list[dict]:
    """The trusted rows of a table, read without changing anything on disk.

    Parameters
    ----------
    path : Path
        The table (missing: no rows).
    columns : tuple of str, optional
        Its columns without the checksum (default: its header's, the checksum left out).
        A table whose header has no checksum column (a summary such as budget.csv) is
        read as plain CSV.

    Returns
    -------
    list of dict
        Column name to text, one dict per trusted row (see `load_table`), in file order.
    """
    data = _read_bytes(Path(path))
    if not data:
        return []
    if columns is None:
        first = next(csv.reader([data.split(b"\n", 1)[0].decode("utf-8", "replace").rstrip("\r")]), [])
        if not first or first[-1] != CHECKSUM:
            text = data.decode("utf-8", "replace")
            return list(csv.DictReader(io.StringIO(text[: text.rfind("\n") + 1])))
        columns = tuple(first[:-1])
    return load_table(Path(path), columns, repair=False).rows


def drop_torn_tail(path: Path) -> None:
    """Cut an unterminated last line (a run interrupted mid-write) off the table, so the
    next row does not get glued to it. (`load_table` sets such a line aside itself.)

    Parameters
    ----------
    path : Path
        The table (missing: nothing to do).
    """
    data = _read_bytes(Path(path))
    if data and not data.endswith(b"\n"):
        with Path(path).open("r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)


def _csv_text(rows: list[dict], columns: tuple[str, ...], header: bool, checksum: bool) -> str:
    """The CSV text of `rows` in `columns` (a missing or None value is empty), each row
    closed by its checksum if `checksum`."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    if header:
        writer.writerow((*columns, CHECKSUM) if checksum else columns)
    for row in rows:
        cells = [cell_text(row.get(k)) for k in columns]
        writer.writerow([*cells, row_checksum(cells)] if checksum else cells)
    return buf.getvalue()


def rewrite_table(path: Path, rows: list[dict], columns: tuple[str, ...], checksum: bool = True) -> None:
    """Replace a table by these rows at once (`hsvs_drake.io.files.replace_file`: a link
    at `path` is replaced, not followed).

    Parameters
    ----------
    path : Path
        The table.
    rows : list of dict
        Its new rows, column name to value; keys outside `columns` are left out.
    columns : tuple of str
        The table's columns, in order (without the checksum).
    checksum : bool, optional
        Close each row with its checksum, a last column (default; a run table must, for
        `load_table` to trust it). False for a summary table no study reads back.
    """
    replace_file(path, _csv_text(rows, columns, header=True, checksum=checksum))


def append_row(path: Path, row: dict, columns: tuple[str, ...]) -> None:
    """Append one row and its checksum to a table at once (a header first if it is new),
    flushed and synced, so an interrupted run loses at most the row being written.

    Parameters
    ----------
    path : Path
        The table (created if missing). A link or anything but a regular file there:
        ConfigError (it is never followed).
    row : dict
        Column name to value; keys outside `columns` are left out.
    columns : tuple of str
        The table's columns, in order (without the checksum).
    """
    new = not require_regular(path) or os.lstat(path).st_size == 0
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW, 0o666)
    except OSError as e:
        raise ConfigError(f"{path}: cannot be written ({e.strerror}); give another --out") from None
    with os.fdopen(fd, "a", newline="", encoding="utf-8") as f:
        f.write(_csv_text([row], columns, header=new, checksum=True))
        f.flush()
        os.fsync(f.fileno())
