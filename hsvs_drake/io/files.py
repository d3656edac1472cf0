"""Output files written whole: a reader never sees half a file, and a link is never followed."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def default_file_mode() -> int:
    """0666 less the process's umask: what `open` would give a new file."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


# A temporary file's name: "." + the name's first characters + "." + mkstemp's 8 random
# ones + a suffix, within the 255 bytes a file name may have when the name itself has 255.
_PREFIX_BYTES = 200


def temporary_prefix(name: str) -> str:
    """The prefix of the temporary file written beside `name`: hidden, recognisable, and
    short enough that a name of the longest allowed length still has a temporary twin."""
    return "." + os.fsdecode(os.fsencode(name)[:_PREFIX_BYTES]) + "."  # bytes kept as bytes


def replace_file(path: Path, data: str | bytes) -> None:
    """Write `data` to a temporary file beside `path`, then rename it over `path`: a
    reader never sees half a file, and a symbolic link at `path` is replaced, never
    followed out of the output directory. The file gets the usual permissions (0666 less
    the umask), not the temporary file's private 0600.

    Parameters
    ----------
    path : Path
        The file to write (its folder must exist).
    data : str or bytes
        The whole contents (text is written as UTF-8 with the newlines given).
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=temporary_prefix(path.name), suffix=".tmp")
    try:
        if isinstance(data, bytes):
            with os.fdopen(fd, "wb") as f:
                f.write(data)
        else:
            with os.fdopen(fd, "w", newline="", encoding="utf-8") as f:
                f.write(data)
        os.chmod(tmp, default_file_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
