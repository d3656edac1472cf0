"""Reading a scenario file: bounded YAML, each key once, walked against the schema and
built into a `Scenario` in that one walk, then range-checked (`validate`).

The file is parsed once, by PyYAML's safe loader. The walk names an unknown key or a
wrong type by its full dotted path, and converts as Drake's `yaml_load_typed` does: an
integer or a YAML 1.2 number that PyYAML reads as a string (5e-4, with no dot) becomes a
float for a float field; a section merges into its defaults; a list replaces its default
whole, each list item starting from its own defaults.

Drake's loader used to parse every file a second time, to build the dataclasses once this
walk had checked the raw YAML. It caught nothing the walk had not refused first (unknown
keys, a list or mapping for a scalar, a value of another type; the walk is the stricter,
refusing e.g. 2.0 for an integer field), so the walk now builds the scenario itself.
"""

import dataclasses as dc
import re
import stat
import sys
import typing
from collections.abc import Hashable, Iterator
from contextlib import contextmanager
from pathlib import Path

import yaml

from hsvs_drake.config.activity import check_active, set_paths
from hsvs_drake.config.rules import ConfigError, short
from hsvs_drake.config.scenario import Scenario
from hsvs_drake.config.validation import validate

MAX_SCENARIO_BYTES = 1_000_000  # a scenario is a page of YAML, not a data file
MAX_YAML_NODES = 20_000  # mappings, lists and scalars, counting each alias use
# A scenario nests 4 levels (camera.occlusions[i].led); the deepest allowed is far more
# than any file needs and far less than PyYAML's recursion (about 300 levels) can read.
MAX_YAML_DEPTH = 16
MAX_FLOW_DEPTH = 64  # [ ] { } counted in the text before parsing, a looser first look
# Python turns integers of at most sys.get_int_max_str_digits() (4300) decimal digits into
# text; PyYAML reads longer ones in hexadecimal all the same.
_MAX_INT_BITS = int(sys.get_int_max_str_digits() * 3.32)

# YAML 1.2 numbers that PyYAML (YAML 1.1) reads as strings, e.g. 5e-4 (no dot); Drake's
# own loader reads them as numbers.
_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")
_QUOTED_OR_COMMENT = re.compile(r'"(?:[^"\\]|\\.)*"|\'(?:[^\']|\'\')*\'|(?:^|(?<=\s))#[^\n]*', re.M)
_BRACKET = re.compile(r"[\[\]{}]")
_BASE_60 = re.compile(r"[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+(?:\.[0-9_]*)?")  # YAML 1.1's 1:30, 1:30.5
# YAML 1.1's other readings a YAML 1.2 reader does not share: 017 is octal (15), 3_0 is 30.
_OCTAL_OR_UNDERSCORED = re.compile(r"[-+]?(?:0[0-9_]+|[0-9]+_[0-9_]*(?:\.[0-9_]*)?)")


def load_scenario(filename: str | Path) -> Scenario:
    """Read, type-check and range-check a scenario file; raise ConfigError if it is bad.

    Parameters
    ----------
    filename : str or Path
        The scenario's YAML file.

    Returns
    -------
    Scenario
        The scenario, every unset field at its default; its name is the file's stem
        unless the file sets one.
    """
    path = Path(filename)
    _check_regular(path)
    raw = read_yaml(path)
    with _in_file(path):
        # An empty file (or only comments) is the default scenario.
        scenario = _build(raw, Scenario, "", Scenario())
        if not scenario.name:
            scenario.name = _stem_text(path)
        validate(scenario)
        written = set_paths(raw)
        check_active(scenario, written)
        scenario.user_set = tuple((p, "the scenario file") for p in written)
    return scenario


def _check_regular(path: Path) -> None:
    """ConfigError naming what `path` is unless it is a regular file (a link to one is):
    missing, a folder, or a FIFO, device or socket (/dev/stdin, /dev/zero), which a
    scenario cannot be read from."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such scenario file") from None
    except OSError as e:  # a file on the way (Not a directory), a link loop, no permission
        raise ConfigError(f"{path}: cannot be read ({e.strerror or type(e).__name__})") from None
    except ValueError:  # a NUL byte, a lone surrogate no file system holds (from Python)
        raise ConfigError(f"{ascii(str(path))[:80]}: not a name a file system can hold") from None
    if stat.S_ISDIR(mode):
        raise ConfigError(f"{path}: is a folder, not a scenario file; give a YAML file in it")
    if not stat.S_ISREG(mode):
        kind = "a FIFO" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode) else "a device"
        raise ConfigError(f"{path}: is {kind}, not a regular file; a scenario is a YAML file")


def _stem_text(path: Path) -> str:
    """The file's stem as a scenario name: bytes of the name that are not UTF-8 (Python
    holds them as lone surrogates) shown as \\xfe, so that the name can be printed, built
    into a diagram and written to a table like any other."""
    try:
        return path.stem.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    except UnicodeEncodeError:  # a surrogate no file system gives (from Python, say)
        return path.stem.encode("utf-8", "backslashreplace").decode("utf-8")


@contextmanager
def _in_file(path: Path) -> Iterator[None]:
    """A ConfigError raised inside, with the file's name in front of its message."""
    try:
        yield
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


def _build(node: object, schema: type, path: str, into: object) -> object:
    """Walk raw YAML against a dataclass schema, setting each value given into `into` (a
    `schema` instance at its defaults); ConfigError naming the first bad key or type."""
    if not isinstance(node, dict):
        raise ConfigError(f"{path or 'scenario'}: expected a mapping of fields, got {short(node)}")
    hints = typing.get_type_hints(schema)
    for key, value in node.items():
        where = f"{path}.{key}" if path else str(key)
        if key not in hints:
            allowed = ", ".join(f.name for f in dc.fields(schema))
            raise ConfigError(f"{where}: unknown key; allowed keys here: {allowed}")
        setattr(into, key, _typed(value, hints[key], where, getattr(into, key)))
    return into


def _typed(value: object, tp: object, where: str, default: object) -> object:
    """A raw YAML value as a field of type `tp` whose default is `default`."""
    if dc.is_dataclass(tp):
        return _build(value, tp, where, default)
    if typing.get_origin(tp) is list:
        if not isinstance(value, list):
            raise ConfigError(f"{where}: got {short(value)}, expected {_type_name(tp)}")
        (item,) = typing.get_args(tp)
        fresh = dc.is_dataclass(item)  # each list item starts from its own defaults
        return [_typed(v, item, f"{where}[{i}]", item() if fresh else None) for i, v in enumerate(value)]
    if not _is_scalar(value, tp):
        expected = "true or false" if tp is bool else _type_name(tp)
        raise ConfigError(f"{where}: got {short(value)}, expected {expected}")
    if tp is not float:
        return value
    try:
        return float(value)
    except OverflowError:
        raise ConfigError(f"{where}: {short(value)} is too large for a number") from None


def _is_scalar(value: object, tp: object) -> bool:
    """Whether raw YAML `value` can be a field of scalar type `tp`."""
    if tp is bool:
        return isinstance(value, bool)
    if tp is float:
        return (isinstance(value, (int, float)) and not isinstance(value, bool)) or (
            isinstance(value, str) and _NUMBER.fullmatch(value) is not None
        )
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return tp is str and isinstance(value, str)


def _type_name(tp: object) -> str:
    if tp is bool:
        return "a boolean"
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is str:
        return "a string"
    if dc.is_dataclass(tp):
        return "a mapping of fields"
    if typing.get_origin(tp) is list:
        item = typing.get_args(tp)[0]
        if dc.is_dataclass(item):
            return "a list of mappings of fields"
        return f"a list of {_type_name(item).split(' ', 1)[1]}s"
    return str(tp)


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing a key given twice in one mapping (PyYAML would
    keep the last silently; a key merged in by `<<:` may be given again) and a key that
    is not a single value (a list, a mapping), and reading YAML 1.1's base-60 numbers
    as text, as YAML 1.2 does (`seed: 1:30` was 90; pydrake's yaml_load_typed, on
    PyYAML too, still reads 90), and its leading-zero octals and underscored numbers
    too (`seed: 017` was 15, `3_0` was 30), so a number field refuses them."""

    def resolve(self, kind, value, implicit):
        if (
            kind is yaml.ScalarNode
            and implicit[0]
            and (_BASE_60.fullmatch(value) or _OCTAL_OR_UNDERSCORED.fullmatch(value))
        ):
            return "tag:yaml.org,2002:str"  # text: a number field refuses it in one line
        return super().resolve(kind, value, implicit)

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue  # `<<: *base`: its keys may be given again here (PyYAML merges them)
            line = key_node.start_mark.line + 1
            if not isinstance(key_node, yaml.ScalarNode):
                kind = "a list" if isinstance(key_node, yaml.SequenceNode) else "a mapping"
                raise ConfigError(f"line {line}: a key must be a name, got {kind}")
            key = self.construct_object(key_node, deep=deep)
            if not isinstance(key, Hashable):
                raise ConfigError(f"line {line}: a key must be a name, got {short(key)}")
            if key in seen:
                raise ConfigError(f"{short(key)}: given twice (line {line}); give each key once")
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def _flow_depth(text: str) -> int:
    """How deep the [ ] and { } of `text` nest, outside quoted strings and comments: a
    cheap look before PyYAML, whose composer recurses once per level (and whose scanner
    slows with the square of the depth)."""
    bare = _QUOTED_OR_COMMENT.sub("", text)
    depth = deepest = 0
    for m in _BRACKET.finditer(bare):
        depth = depth + 1 if m.group() in "[{" else max(depth - 1, 0)
        deepest = max(deepest, depth)
    return deepest


def _check_tree(root: object) -> None:
    """ConfigError for a parsed document that is not a small tree of text and numbers: a
    node that contains itself (a recursive alias), nesting deeper than `MAX_YAML_DEPTH`,
    more than `MAX_YAML_NODES` values counting each alias use, or text that is not
    Unicode (a lone surrogate such as "\\ud800"). Iterative: no depth blows the stack."""
    budget, on_path = MAX_YAML_NODES, set()
    # (node, its dotted path, depth, leaving: its subtree is done, is a key)
    stack: list[tuple[object, str, int, bool, bool]] = [(root, "scenario", 1, False, False)]
    while stack:
        node, where, depth, leaving, is_key = stack.pop()
        if leaving:
            on_path.discard(id(node))
            continue
        budget -= 1
        if budget < 0:
            raise ConfigError(
                f"more than {MAX_YAML_NODES} values (nested aliases?); a scenario is far smaller"
            )
        if isinstance(node, str):
            _check_text(node, where, is_key)
        if isinstance(node, int) and node.bit_length() > _MAX_INT_BITS:  # 0x... (base 60 is text)
            raise ConfigError(
                f"{short(where, 80)}: a number of more than {sys.get_int_max_str_digits()} digits"
            )
        if not isinstance(node, (dict, list)):
            continue
        if id(node) in on_path:
            raise ConfigError(f"{where}: an alias refers to a node that contains it (a recursive alias)")
        if depth > MAX_YAML_DEPTH:
            raise ConfigError(f"{where}: nested deeper than {MAX_YAML_DEPTH} levels; a scenario nests 4")
        on_path.add(id(node))
        stack.append((node, where, depth, True, False))
        for key, value in node.items() if isinstance(node, dict) else enumerate(node):
            label = (
                f"[{key}]"
                if isinstance(node, list)
                else f".{key if isinstance(key, str) else short(key, 40)}"
            )
            stack.append((value, (where + label).removeprefix("scenario."), depth + 1, False, False))
            if isinstance(node, dict):  # checked before its value: its text is in the value's path
                stack.append((key, where, depth + 1, False, True))


def _check_text(text: str, where: str, is_key: bool) -> None:
    """ConfigError unless `text` is Unicode (encodes as UTF-8)."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as e:
        what = "a key" if is_key else "the text"
        raise ConfigError(
            f"{short(where, 80)}: {what} holds {text[e.start]!a}, a lone surrogate, which is not Unicode text"
        ) from None


def _parse(text: str) -> object:
    """PyYAML's parse of `text`, each way it can fail as one ConfigError line."""
    if _flow_depth(text) > MAX_FLOW_DEPTH:
        raise ConfigError(f"[ ] or {{ }} nested deeper than {MAX_FLOW_DEPTH} levels; a scenario nests 4")
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)
    except ConfigError:
        raise
    except yaml.YAMLError as e:
        first = str(e).strip().splitlines()[0]
        raise ConfigError(f"not valid YAML ({short(first, 120)})") from None
    except RecursionError:
        raise ConfigError("nested too deeply for the YAML reader; a scenario nests 4 levels") from None
    except ValueError as e:  # a number of more digits than Python converts, a date like 2001-02-30
        digits = "digits" in str(e) and "limit" in str(e)
        problem = (
            f"a number of more than {sys.get_int_max_str_digits()} digits" if digits else short(str(e), 80)
        )
        raise ConfigError(f"not valid YAML ({problem})") from None


def read_yaml(path: Path) -> dict:
    """The raw YAML of a scenario file: UTF-8 text of bounded size, each key once, a
    bounded number of values nested a bounded number of levels, no recursive alias;
    ConfigError naming the file otherwise.

    Parameters
    ----------
    path : Path
        The YAML file.

    Returns
    -------
    dict
        The parsed document ({} for an empty file or one of only comments; any other
        root, e.g. `false` or a list, is returned as it is for the caller to refuse).
    """
    try:
        size = path.stat().st_size
        if size > MAX_SCENARIO_BYTES:
            raise ConfigError(
                f"{path}: {size} bytes; a scenario file must be under {MAX_SCENARIO_BYTES} bytes"
            )
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(
            f"{path}: not UTF-8 text (byte {e.start}); a scenario is a YAML text file"
        ) from None
    except OSError as e:
        raise ConfigError(
            f"{short(str(path), 100)}: cannot be read ({e.strerror or type(e).__name__})"
        ) from None
    with _in_file(path):
        raw = _parse(text)
        raw = {} if raw is None else raw  # an empty file (or only comments); `false` is not
        _check_tree(raw)
    return raw
