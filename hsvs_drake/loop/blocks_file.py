"""A user's blocks file: a Python file that defines ``BLOCKS = {name: factory}``, loaded
from its path (`hsvs ... --blocks FILE.py`), and checked by building the diagram once.

The file is imported with importlib from its own path (not searched for on sys.path),
under a module name made from its content hash, so two files (or two versions of one)
never share a module. `BlocksFile` is the mapping `build_diagram(..., blocks=)` takes; it
carries the file's path and SHA-256, pickles as the two (a spawn worker of a sweep,
budget or measurement loads the file itself, and refuses it if it changed since), and
the studies put the hash in a run's identity (`hsvs_drake.studies.identity`).
"""

from __future__ import annotations

import hashlib
import importlib.util
import sys
import traceback
from collections.abc import Iterator, Mapping
from pathlib import Path

from hsvs_drake.config import ConfigError, Scenario
from hsvs_drake.loop.blocks import BLOCK_NAMES, BlockFactory


class BlocksFile(Mapping):
    """The factories a blocks file defines, by block name, with the file's path and hash.

    Parameters
    ----------
    path : Path
        The file (absolute).
    sha256 : str
        The SHA-256 of its content, hex.
    factories : dict of str to callable
        Its ``BLOCKS``.
    """

    def __init__(self, path: Path, sha256: str, factories: dict[str, BlockFactory]) -> None:
        self.path = path
        self.sha256 = sha256
        self._factories = dict(factories)

    def __getitem__(self, name: str) -> BlockFactory:
        return self._factories[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._factories)

    def __len__(self) -> int:
        return len(self._factories)

    def __repr__(self) -> str:
        return f"BlocksFile({str(self.path)!r}, {', '.join(self._factories)})"

    def __reduce__(self) -> tuple:
        # A worker process loads the file from its path; the hash says it is the same file.
        return (_reload, (str(self.path), self.sha256))


def _reload(path: str, sha256: str) -> BlocksFile:
    """`load_blocks(path)` in a worker; ConfigError if the file changed since it was checked."""
    blocks = load_blocks(path)
    if blocks.sha256 != sha256:
        raise ConfigError(f"--blocks {path}: the file changed while the study ran; rerun it")
    return blocks


def _import_error_line(path: Path, error: BaseException) -> str:
    """`error` in one line, with the line of `path` it was raised from (if it was)."""
    lines = [f.lineno for f in traceback.extract_tb(error.__traceback__) if Path(f.filename) == path]
    if isinstance(error, SyntaxError) and error.lineno is not None:
        lines.append(error.lineno)
    where = f" (line {lines[-1]})" if lines else ""
    message = str(error).strip().splitlines()[0][:200] if str(error).strip() else ""
    return f"{type(error).__name__}{': ' + message if message else ''}{where}"


def load_blocks(path: str | Path, option: str = "--blocks") -> BlocksFile:
    """Import a blocks file from its path and check what its ``BLOCKS`` holds.

    Parameters
    ----------
    path : str or Path
        The Python file.
    option : str, optional
        The command-line option that named it, for the error messages.

    Returns
    -------
    BlocksFile
        Its factories by block name (each a callable `factory(scenario, stock)`).

    Raises
    ------
    ConfigError
        One line naming the file: it is missing or not a file, raises on import, defines
        no ``BLOCKS``, ``BLOCKS`` is not a dict, or names a block the loop does not have or
        a factory that is not callable.
    """
    file = Path(path).expanduser().absolute()
    where = f"{option} {path}"
    if not file.is_file():
        raise ConfigError(f"{where}: {'is not a file' if file.exists() else 'no such file'}")
    try:
        data = file.read_bytes()
    except OSError as e:
        raise ConfigError(f"{where}: cannot read it ({e.strerror or type(e).__name__})") from None
    sha256 = hashlib.sha256(data).hexdigest()
    module_name = f"hsvs_user_blocks_{sha256[:16]}"
    module = sys.modules.get(module_name)
    if module is None or Path(getattr(module, "__file__", "")) != file:
        spec = importlib.util.spec_from_file_location(module_name, file)
        if spec is None or spec.loader is None:
            raise ConfigError(f"{where}: not a Python file importlib can load (name it FILE.py)")
        module = importlib.util.module_from_spec(spec)
        sys.modules[module_name] = module  # dataclasses and pickling look the module up by name
        try:
            spec.loader.exec_module(module)
        except BaseException as e:  # the user's file: whatever it raises is one line
            del sys.modules[module_name]
            if isinstance(e, KeyboardInterrupt):
                raise
            raise ConfigError(f"{where}: importing it raised {_import_error_line(file, e)}") from None
    return BlocksFile(file, sha256, _checked_blocks(module, where))


def _checked_blocks(module: object, where: str) -> dict[str, BlockFactory]:
    """The module's BLOCKS, checked: a dict of known block names to callables."""
    if not hasattr(module, "BLOCKS"):
        raise ConfigError(f"{where}: defines no BLOCKS; it must define BLOCKS = {{name: factory}}")
    blocks = module.BLOCKS
    if not isinstance(blocks, dict):
        raise ConfigError(f"{where}: BLOCKS is a {type(blocks).__name__}, not a dict {{name: factory}}")
    if not blocks:
        raise ConfigError(f"{where}: BLOCKS is empty; name at least one of {', '.join(BLOCK_NAMES)}")
    for name, factory in blocks.items():
        if name not in BLOCK_NAMES:
            raise ConfigError(
                f"{where}: BLOCKS names no block {name!r}; the blocks are {', '.join(BLOCK_NAMES)}"
            )
        if not callable(factory):
            raise ConfigError(
                f"{where}: BLOCKS[{name!r}] is a {type(factory).__name__}, not a factory(scenario, stock)"
            )
    return blocks


def check_blocks(scenario: Scenario, blocks: BlocksFile, option: str = "--blocks") -> None:
    """Build the scenario's diagram once with the file's blocks, so a block whose ports do
    not match (or whose factory raises) is reported before any run starts.

    Parameters
    ----------
    scenario : Scenario
        The scenario (valid: see `hsvs_drake.config.validate`).
    blocks : BlocksFile
        The user's blocks.
    option : str, optional
        The command-line option that named the file, for the error message.

    Raises
    ------
    ConfigError
        One line naming the file and what is wrong (the block and the port for a port that
        does not match).
    """
    from hsvs_drake.loop.diagram import build_diagram

    where = f"{option} {blocks.path.name}"
    try:
        build_diagram(scenario, blocks=blocks)
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None
    except Exception as e:  # the user's system in the loop: a Drake or wiring error is one line
        message = str(e).strip().splitlines()[0][:300] if str(e).strip() else ""
        raise ConfigError(
            f"{where}: the diagram with its blocks does not build: {type(e).__name__}: {message}"
        ) from None
