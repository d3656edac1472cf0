"""A study's run table: a CSV file with one row per finished run, appended to as each run
finishes (so an interrupted study loses at most the row being written and resumes from
the rest), each row closed by a checksum of its own cells, and read back through
`load_table`, which streams it and trusts only rows that parse and whose checksum holds.

A row that does not (a torn last line, bytes that are not UTF-8 or not CSV, a wrong
number of fields, a cell edited by hand, a duplicate) is set aside: its line is appended,
byte for byte, to ``<table>.rejected.csv`` beside the table and the table is rewritten
whole without it (the other lines byte for byte, the header restored if it was lost), so
the run is redone once and the table is clean again for every later study. A table path
that is not a regular file (a folder, a symbolic link, a FIFO) is refused with one line
(`ConfigError`), never followed or read. A study's rows that its table cannot take
mid-study (its folder gone, say) go to a fresh table instead (`RowWriter`)."""

import contextlib
import csv
import hashlib
import io
import json
import os
import shutil
import stat
import tempfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from hsvs_drake.config import ConfigError
from hsvs_drake.io.files import default_file_mode, replace_file, temporary_prefix

CHECKSUM = "checksum"  # the last column of a checksummed table
CHECKSUM_DIGITS = 16  # hex digits of the SHA-256 kept


def cell_text(value: object) -> str:
    """A value as its table cell holds it: "" for None, else its text on one line."""
    return "" if value is None else str(value).replace("\r", " ").replace("\n", " ")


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
    """Whether `path` (a table, or its rejected file) exists as a regular file (False if
    nothing is there); ConfigError (one line) if it exists as anything else (a folder, a
    symbolic link, even to a regular file, a FIFO, a device)."""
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


def _open_regular(path: Path) -> BinaryIO | None:
    """A regular file opened for reading in binary (None if missing), without following a
    link and without blocking on a FIFO put there since `require_regular` looked."""
    if not require_regular(path):
        return None
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError as e:
        raise ConfigError(f"{path}: cannot be read ({e.strerror}); give another --out") from None
    f = os.fdopen(fd, "rb")
    if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
        f.close()
        raise ConfigError(f"{path}: is not a regular file; move it away or give another --out")
    return f


# A row of a run table is a few hundred bytes: a longer line is no row, and is read (and
# set aside) piece by piece, never held whole.
LINE_LIMIT = 1 << 16
TOO_LONG = f"longer than {LINE_LIMIT} bytes"


def _pieces(f: BinaryIO) -> Iterator[tuple[int, bytes, str | None]]:
    """The file's lines as (line number, piece, end), the newline cut off: a line up to
    LINE_LIMIT bytes is one piece, a longer one several; end is None while the line goes
    on, "\\n" when its newline follows the piece, "" when the file ends without one."""
    n, going_on = 0, False
    while piece := f.readline(LINE_LIMIT + 1):
        if piece.endswith(b"\n"):
            yield n, piece[:-1], "\n"
            n, going_on = n + 1, False
        else:  # shorter than asked without a newline: the end of the file
            going_on = len(piece) > LINE_LIMIT
            yield n, piece, None if going_on else ""
    if going_on:
        yield n, b"", ""


def _lines(f: BinaryIO) -> Iterator[tuple[int, bytes | None, bool]]:
    """(line number, the line without its newline or None if longer than LINE_LIMIT,
    whether a newline ends it); the first line without a UTF-8 byte order mark (no cell)."""
    line: bytes | None = b""
    for n, piece, end in _pieces(f):
        if line is not None:
            line = line + piece if len(line) + len(piece) <= LINE_LIMIT else None
        if end is not None:
            yield n, line.removeprefix(BOM) if n == 0 and line is not None else line, end == "\n"
            line = b""


BOM = b"\xef\xbb\xbf"


@dataclass
class TableRead:
    """What `load_table` found: `rows`, the trusted rows in file order (column name to
    text, the checksum left out); `rejected`, the lines set aside to the rejected file,
    counted by reason; `header_restored`, whether the header line was missing (or
    another) and was written back."""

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


@dataclass
class _Scan:
    """What one pass over a table found, holding no line it did not trust: the trusted
    lines' numbers, each key's (line, variant) pairs, the rows `keep` wanted, and counts."""

    header: bytes
    has_header: bool = False
    trusted: set[int] = field(default_factory=set)
    groups: dict[tuple, list[tuple[int, str]]] = field(default_factory=dict)
    kept: list[tuple[int, dict]] = field(default_factory=list)
    rejected: dict[str, int] = field(default_factory=dict)
    untidy: bool = False  # blank lines, or a trusted last line without its newline

    def reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1


def _scan(f: BinaryIO, columns: tuple[str, ...], key: tuple[str, ...], check, volatile, keep) -> _Scan:
    """One pass over the table's lines (`load_table`'s rules), line by line."""
    scan = _Scan(",".join((*columns, CHECKSUM)).encode())
    headers = (scan.header, scan.header.removesuffix(f",{CHECKSUM}".encode()))
    skip = set(volatile)
    for n, line, terminated in _lines(f):
        if n == 0 and line in (scan.header, scan.header + b"\r"):
            scan.has_header = True
            continue
        if line is None:
            scan.reject(TOO_LONG)
            continue
        if not line.strip():
            scan.untidy = True
            continue
        if terminated and line.rstrip(b"\r") in headers:
            scan.reject("header lines (repeated, or of a table without checksums)")
            continue
        row, reason = _parse_line(line, columns, check)
        if not terminated and (row is None or line.rstrip(b"\r") == scan.header):
            # A last line without its newline is whole if its checksum holds (a write
            # cut short loses the checksum or part of it), else torn.
            row, reason = None, "torn (the study was stopped while writing it)"
        if row is None:
            scan.reject(reason)
            continue
        scan.untidy |= not terminated
        scan.trusted.add(n)
        if key:
            variant = row_checksum([f"{k}={v}" for k, v in row.items() if k not in skip])
            scan.groups.setdefault(tuple(row[k] for k in key), []).append((n, variant))
        if keep is None or keep(row):
            scan.kept.append((n, row))
    return scan


def _duplicates(scan: _Scan) -> dict[int, str]:
    """The trusted lines set aside as duplicates, by line number: of one key, the later
    lines that agree with the first but for volatile columns, or all if they disagree."""
    drop: dict[int, str] = {}
    for lines in scan.groups.values():
        if len(lines) < 2:
            continue
        if len({variant for _, variant in lines}) > 1:
            drop.update({n: "conflicting duplicates of one run" for n, _ in lines})
        else:
            drop.update({n: "duplicate" for n, _ in lines[1:]})
    for n in sorted(drop):
        scan.reject(drop[n])
    return drop


def load_table(
    path: Path,
    columns: tuple[str, ...],
    key: tuple[str, ...] = (),
    check: Callable[[dict], str | None] | None = None,
    volatile: Iterable[str] = (),
    repair: bool = True,
    keep: Callable[[dict], bool] | None = None,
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

    The table is read line by line and no line is held that is not returned: memory
    grows with the rows `keep` wants (and a key and a digest per trusted row), not with
    the file (two million junk lines held whole cost ~850 MB).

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
        If True (default) and anything was set aside or the header is missing, the rejected
        lines are appended to `rejected_path(path)` and the table rewritten at once with
        its header and its trusted lines (each byte for byte).
    keep : callable, optional
        Given a trusted row, whether to return it (default: all); the others stay in
        the table, untouched, and are not held.

    Returns
    -------
    TableRead
        The rows, what was set aside by reason; its `note(path)` is one line to print.
    """
    require_regular(rejected_path(path))  # refused before anything is read or run
    f = _open_regular(path)
    if f is None:
        return TableRead()
    with f:
        scan = _scan(f, columns, key, check, volatile, keep)
    drop = _duplicates(scan)
    survivors = scan.trusted - drop.keys()
    rows = [row for n, row in scan.kept if n not in drop]
    read = TableRead(rows, scan.rejected, header_restored=not scan.has_header and bool(survivors))
    nothing = not scan.has_header and not scan.trusted and not scan.rejected and not scan.untidy
    clean = nothing or (scan.has_header and not scan.rejected and not scan.untidy)
    if repair and not clean:
        _rewrite(path, scan, survivors)
    return read


def _rewrite(path: Path, scan: _Scan, survivors: set[int]) -> None:
    """Read the table again piece by piece: each line the scan rejected is appended, byte
    for byte, to the rejected file (synced first), and the header and the `survivors`
    lines make the new table, renamed over the old at once (a link is replaced)."""
    target = rejected_path(path)
    require_regular(target)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=temporary_prefix(path.name), suffix=".tmp")
    aside = None
    try:
        with os.fdopen(fd, "wb") as out, _open_regular(path) or io.BytesIO() as f:
            out.write(scan.header + b"\n")
            whole = True  # the piece starts a line
            for n, piece, end in _pieces(f):
                piece = piece.removeprefix(BOM) if n == 0 and whole else piece
                if n in survivors:
                    out.write(piece + b"\n")
                elif not (whole and end is not None and _dropped(n, piece, scan)):
                    if aside is None:
                        aside = os.fdopen(os.open(target, _APPEND, 0o666), "ab")
                    aside.write(piece if end is None else piece.rstrip(b"\r") + b"\n")
                whole = end is not None
            if aside is not None:
                aside.flush()
                os.fsync(aside.fileno())
        os.chmod(tmp, default_file_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    finally:
        if aside is not None:
            aside.close()


_APPEND = os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW


def _dropped(n: int, line: bytes, scan: _Scan) -> bool:
    """Whether a whole line is neither kept nor set aside: the header, or a blank line."""
    return (n == 0 and scan.has_header and line in (scan.header, scan.header + b"\r")) or not line.strip()


def read_table(path: Path, columns: tuple[str, ...] | None = None) -> list[dict]:
    """The trusted rows of table `path` (`load_table`'s, none if it is missing; in its
    `columns` without the checksum, default its header's), read without changing anything
    on disk; a table whose header has no checksum column (a summary such as budget.csv)
    is read as plain CSV."""
    if columns is None:
        f = _open_regular(Path(path))
        if f is None:
            return []
        with f:
            first_line = f.readline(LINE_LIMIT).removeprefix(BOM).rstrip(b"\r\n")
            first = next(csv.reader([first_line.decode("utf-8", "replace")]), [])
            if not first or first[-1] != CHECKSUM:  # a summary table, small: read whole
                text = (first_line + b"\n" + f.read()).decode("utf-8", "replace")
                return list(csv.DictReader(io.StringIO(text[: text.rfind("\n") + 1])))
        columns = tuple(first[:-1])
    return load_table(Path(path), columns, repair=False).rows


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
    """Replace table `path` by `rows` (column name to value; keys outside `columns`, in
    order without the checksum, left out) at once (`replace_file`: a link is replaced,
    not followed), each row ending with its checksum if `checksum` (default; a run table
    must, for `load_table` to trust it; False for a summary no study reads back)."""
    replace_file(path, _csv_text(rows, columns, header=True, checksum=checksum))


def append_row(path: Path, row: dict, columns: tuple[str, ...]) -> None:
    """Append `row` (column name to value; keys outside `columns`, the table's columns in
    order without the checksum, left out) and its checksum to table `path` at once (a
    header first if it is new), flushed and synced, so an interrupted run loses at most
    the row being written. A link or anything but a regular file at `path`: ConfigError
    (it is never followed)."""
    new = not require_regular(path) or os.lstat(path).st_size == 0
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW, 0o666)
    except OSError as e:
        raise ConfigError(f"{path}: cannot be written ({e.strerror}); give another --out") from None
    with os.fdopen(fd, "a", newline="", encoding="utf-8") as f:
        f.write(_csv_text([row], columns, header=new, checksum=True))
        f.flush()
        os.fsync(f.fileno())


class TableRescued(RuntimeError):
    """The rows a study's table could not take mid-study went to another (`RowWriter`)."""


class RowWriter:
    """A study's rows appended to its table `path` (`append_row`, in `columns`); from the
    first the table cannot take mid-study (its folder removed, replaced by a file or made
    read-only, the disk full) on, to a table of that name in one fresh folder (hsvs-`study`-,
    beside the temporary files) for it and the writer it `shares`, a copy of the table first
    if it can still be read: no finished run is lost; `check` raises `TableRescued` saying where."""

    def __init__(self, path: Path, columns: tuple[str, ...], study: str, shares: "RowWriter | None" = None):
        self.path, self.columns, self.study = Path(path), columns, study
        self.rescue, self.written, self.rescued, self.copied, self.reason = None, 0, 0, False, ""
        self.group = shares.group if shares else []  # the writers of one study's tables
        self.group.append(self)

    def append(self, row: dict) -> None:
        """Append `row` to the table, or to the rescue table; OSError if neither takes it."""
        if self.rescue is None:
            try:
                append_row(self.path, row, self.columns)
                self.written += 1
                return
            except (OSError, ConfigError) as e:  # ConfigError: "<path>: <reason>; give another --out"
                plain = isinstance(e, ConfigError) or not e.strerror
                self.reason = str(e).removeprefix(f"{self.path}: ").split("; ")[0] if plain else e.strerror
            folder = next((w.rescue.parent for w in self.group if w.rescue), None)
            self.rescue = (folder or Path(tempfile.mkdtemp(prefix=f"hsvs-{self.study}-"))) / self.path.name
            with contextlib.suppress(ConfigError):  # the table as it was, if it can still be read
                with _open_regular(self.path) or io.BytesIO() as f, open(self.rescue, "xb") as out:
                    shutil.copyfileobj(f, out)
                    self.copied = out.tell() > 0
        append_row(self.rescue, row, self.columns)
        self.rescued += 1

    def check(self) -> None:
        """`TableRescued` (one line: what went wrong, where the rows are) if any went elsewhere."""
        if lost := [w for w in self.group if w.rescue]:
            why = "; ".join(w._lost() for w in lost)
            raise TableRescued(f"{self.study}: {why}; rerun with --out {lost[0].rescue.parent} to resume")

    def _lost(self) -> str:
        n, later = self.written, f"{self.rescued} later row{'s' * (self.rescued != 1)}"
        kept = f"that table as it was and {later}" if self.copied else f"{later} (that table is gone)"
        return f"{self.path}: {self.reason} after {n} row{'s' * (n != 1)} of this {self.study}; kept instead in {self.rescue}: {kept}"
