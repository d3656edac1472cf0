"""What the `hsvs` subcommands share: exit codes, output folders proven writable before a
run, the options (and their checks) of the commands that run many simulations, and the
--blocks FILE.py option (a user's own blocks, checked before anything runs)."""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from hsvs_drake.config import ConfigError, Scenario
from hsvs_drake.config.rules import short

if TYPE_CHECKING:
    from hsvs_drake.loop.blocks_file import BlocksFile

EXIT_BAD_INPUT = 2
EXIT_RUN_FAILED = 3  # the run diverged or the simulator stopped; outputs are written

# The arguments that name a file or folder (argparse's dest -> how `hsvs --help` names it,
# and what to give instead of nothing).
PATH_ARGUMENTS = {
    "scenario": ("SCENARIO", "a scenario YAML such as diagrams/position_hold.yaml"),
    "frames": ("FRAMES", "a video or a folder of frames"),
    "out": ("--out", "a folder or file name such as out/run"),
    "video": ("--video", "a file name such as out/camera.avi"),
    "blocks": ("--blocks", "a Python file such as examples/notch_rate_controller.py"),
    "calibration": ("--calibration", "an OpenCV calibration YAML"),
    "timestamps": ("--timestamps", "a CSV with a time_s column"),
    "target": ("--target", "a target YAML with led_positions_m"),
}
NAME_MAX = 255  # bytes in one file or folder name (ext4, XFS, Btrfs, tmpfs)
PATH_MAX = 4096  # bytes in a whole path (Linux)


# Local worker processes at most: each holds a built diagram (~200 MB measured), so 64
# is ~13 GB; a larger study belongs on a Dask cluster (--scheduler).
MAX_WORKERS = 64


def check_path_arguments(args: argparse.Namespace) -> None:
    """Refuse, before anything runs, a file or folder argument that is empty or that no
    file system can hold (a name over `NAME_MAX` bytes, a path over `PATH_MAX`).

    Parameters
    ----------
    args : argparse.Namespace
        A subcommand's parsed arguments; those named in `PATH_ARGUMENTS` are checked.

    Raises
    ------
    ConfigError
        One line naming the argument and what is allowed.
    """
    for dest, (option, example) in PATH_ARGUMENTS.items():
        value = getattr(args, dest, None)
        if not isinstance(value, str):
            continue
        if not value.strip():
            raise ConfigError(f"{option}: empty; give {example}")
        try:
            raw = os.fsencode(value)
        except UnicodeEncodeError:  # text no command line gives (a lone surrogate, say)
            raise ConfigError(f"{option} {ascii(value)[:80]}: not a name a file system can hold") from None
        if b"\0" in raw:
            raise ConfigError(f"{option} {ascii(value)[:80]}: holds a NUL byte, which no file name can")
        longest = max(len(part) for part in raw.split(b"/"))
        if longest > NAME_MAX:
            problem = f"a name {longest} bytes long; file and folder names are at most {NAME_MAX} bytes"
        elif len(raw) >= PATH_MAX:
            problem = f"a path {len(raw)} bytes long; a path is under {PATH_MAX} bytes"
        else:
            continue
        raise ConfigError(f"{option} {short(value, 80)}: {problem}")


def check_text_arguments(args: argparse.Namespace) -> None:
    """Refuse, before anything runs, an argument that is not a path (a --param, a
    --require) and is not UTF-8 text: a shell's $'\\xff' reaches Python as a lone
    surrogate, which no table, scenario name or message could hold.

    Parameters
    ----------
    args : argparse.Namespace
        A subcommand's parsed arguments; those not named in `PATH_ARGUMENTS` are checked
        (a text, or each text of a list).

    Raises
    ------
    ConfigError
        One line naming the argument, its bytes escaped (\\xff), and what is allowed.
    """
    for dest, value in vars(args).items():
        texts = value if isinstance(value, list) else [value]
        for text in texts:
            if dest in PATH_ARGUMENTS or not isinstance(text, str):
                continue
            try:
                text.encode("utf-8")
            except UnicodeEncodeError:
                option = f"--{dest.replace('_', '-')}"
                raise ConfigError(
                    f"{option} {_escaped(text)[:80]}: not UTF-8 text; give UTF-8 text"
                ) from None


def _escaped(text: str) -> str:
    """`text` with the bytes a command line gave that are not UTF-8 shown as \\xff (any
    other lone surrogate as \\udXXX)."""
    try:
        return os.fsencode(text).decode("utf-8", "backslashreplace")
    except UnicodeEncodeError:  # a surrogate no command line gives (from Python, say)
        return text.encode("utf-8", "backslashreplace").decode("utf-8")


def writable_dir(path: str | Path, option: str = "--out") -> Path:
    """Create `path` as an output directory and prove it writable, before anything runs
    (so no result is computed only to be lost).

    Parameters
    ----------
    path : str or Path
        The directory to create (with its parents) if missing.
    option : str, optional
        The command-line option that named it, for the error message.

    Returns
    -------
    Path
        `path` as a Path, now an existing, writable directory.

    Raises
    ------
    ConfigError
        If `path` exists and is not a directory, or cannot be created or written to.
    """
    if not str(path).strip():
        raise ConfigError(f"{option}: empty; give a folder such as out/run")
    out = Path(path)
    try:
        if out.exists() and not out.is_dir():
            raise ConfigError(f"{option} {out}: exists and is not a directory; give a directory")
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as e:
        reason = e.strerror or type(e).__name__
        raise ConfigError(f"{option} {short(str(out), 100)}: cannot write there ({reason})") from None
    return out


@contextmanager
def study_dir(path: str | Path, option: str = "--out") -> Iterator[Path]:
    """`writable_dir` for a study command's body: should the body refuse its input
    (`ConfigError`, exit 2: a --scheduler that does not answer, say, found once the folder
    exists), the folders made here are removed again while still empty, so a refusal
    leaves nothing behind; a folder that existed before is left as it was.

    Parameters
    ----------
    path : str or Path
        The output folder, created (with its parents) if missing.
    option : str, optional
        The command-line option that named it, for the error message.

    Yields
    ------
    Path
        `path`, an existing, writable folder.
    """
    try:  # the folder and its parents that are missing now, deepest first
        made = [p for p in (Path(path), *Path(path).parents) if not p.exists()]
    except OSError:  # not even to be looked at: writable_dir says why
        made = []
    try:
        yield writable_dir(path, option)
    except ConfigError:
        for folder in made:
            try:
                folder.rmdir()  # only while empty
            except OSError:
                break
        raise


def write_or_rescue(
    write: Callable[[Path], list[Path]], out: Path, command: str
) -> tuple[list[Path], str | None]:
    """Write a finished run's outputs into `out`; if `out` cannot take them (made
    read-only during the run, the disk full), write them all into a fresh folder beside
    the system's temporary files instead, so that no finished run is lost.

    Parameters
    ----------
    write : callable
        write(folder) -> the paths written there; raises OSError if it cannot.
    out : Path
        The --out folder.
    command : str
        The subcommand, for the fresh folder's name.

    Returns
    -------
    paths : list of Path
        The files written (in `out`, or all in the fresh folder).
    problem : str or None
        None if `out` took them all; otherwise one line naming the files `out` lacks, why,
        and where they are (or that nothing could be written).
    """
    start = time.time()
    try:
        return write(out), None
    except OSError as e:
        reason = e.strerror or type(e).__name__
    try:
        rescue = Path(tempfile.mkdtemp(prefix=f"hsvs-{command}-"))
        paths = write(rescue)
    except OSError as e:
        return [], (
            f"--out {out}: cannot write the outputs there ({reason}) nor in {tempfile.gettempdir()}"
            f" ({e.strerror or type(e).__name__}); nothing written"
        )
    missing = [p.name for p in paths if not _written_since(out / p.name, start)]
    return paths, (
        f"--out {out}: {', '.join(missing) or 'no file'} could not be written there ({reason});"
        f" every output is in {rescue} instead"
    )


def _written_since(path: Path, start: float) -> bool:
    try:
        return path.stat().st_mtime >= start - 1.0
    except OSError:
        return False


def add_scenario_command(
    sub: argparse._SubParsersAction,
    name: str,
    help: str,
    func: Callable[[argparse.Namespace], int],
    scenario_help: str | None = None,
) -> argparse.ArgumentParser:
    """Register a subcommand that reads one scenario YAML (its first argument).

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The `hsvs` subcommands.
    name, help : str
        The subcommand and its one-line help.
    func : callable
        Runs it: func(args) -> exit code.
    scenario_help : str, optional
        The help of the scenario argument.

    Returns
    -------
    argparse.ArgumentParser
        The subcommand's parser, for its own options.
    """
    p = sub.add_parser(name, help=help)
    p.add_argument("scenario", help=scenario_help)
    p.set_defaults(func=func)
    return p


def add_run_options(p: argparse.ArgumentParser, seeds: int, out_help: str) -> None:
    """The options of a command that runs a scenario many times: --seeds, --out,
    --workers and --scheduler.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The subcommand's parser.
    seeds : int
        The default number of seeds.
    out_help : str
        The help of --out (it names the default results directory).
    """
    p.add_argument("--seeds", type=int, default=seeds)
    p.add_argument("--out", help=out_help)
    p.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    p.add_argument("--scheduler", help="tcp://HOST:PORT of a Dask distributed scheduler")


def check_run_options(args: argparse.Namespace) -> None:
    """Check what `add_run_options` parsed, before anything runs.

    Parameters
    ----------
    args : argparse.Namespace
        With ``seeds``, ``workers`` and ``scheduler``.

    Raises
    ------
    ConfigError
        If --seeds is not a positive integer, --workers not in [1, `MAX_WORKERS`], or
        --scheduler not tcp://HOST:PORT.
    """
    if args.seeds < 1:
        raise ConfigError(f"--seeds {args.seeds}: must be a positive integer")
    if args.workers is not None and not 1 <= args.workers <= MAX_WORKERS:
        raise ConfigError(
            f"--workers {args.workers}: must be an integer in [1, {MAX_WORKERS}] (each local worker holds "
            "a built diagram, ~200 MB; for more, use --scheduler)"
        )
    if args.scheduler and not args.scheduler.startswith("tcp://"):
        raise ConfigError(f"--scheduler {args.scheduler}: must look like tcp://HOST:PORT")


def add_blocks_option(p: argparse.ArgumentParser) -> None:
    """The --blocks FILE.py option: the user's own blocks (`hsvs_drake.loop.blocks_file`).

    Parameters
    ----------
    p : argparse.ArgumentParser
        The subcommand's parser.
    """
    p.add_argument(
        "--blocks",
        metavar="FILE.py",
        help="a Python file defining BLOCKS = {name: factory(scenario, stock)}: your own blocks in the loop",
    )


def checked_blocks(args: argparse.Namespace, scenario: Scenario) -> BlocksFile | None:
    """The --blocks file loaded, and checked by building the scenario's diagram with it
    once, before anything runs; None without --blocks.

    Parameters
    ----------
    args : argparse.Namespace
        With ``blocks`` (a path or None).
    scenario : Scenario
        The scenario the blocks go in (loaded, so valid).

    Returns
    -------
    BlocksFile or None
        The blocks by name.

    Raises
    ------
    ConfigError
        One line naming the file (and the block and port) if it cannot be used.
    """
    if args.blocks is None:
        return None
    from hsvs_drake.loop.blocks_file import check_blocks, load_blocks

    blocks = load_blocks(args.blocks)
    check_blocks(scenario, blocks)
    return blocks
