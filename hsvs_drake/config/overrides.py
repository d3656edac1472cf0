"""Setting one scenario field from text: the override language of `--param`
(`hsvs sweep`, `hsvs margins`), "section.field=V1,V2,..." with "section.field[i]" for one
entry of a list field. Every value is type- and range-checked as a file's would be."""

import copy
import dataclasses as dc
import typing

from hsvs_drake.config.activity import check_active, check_user_set
from hsvs_drake.config.rules import ConfigError
from hsvs_drake.config.scenario import Scenario
from hsvs_drake.config.validation import validate


def parse_param(text: str) -> tuple[str, list[str]]:
    """'camera.rate_hz=30,60,120' → ('camera.rate_hz', ['30', '60', '120']).

    Parameters
    ----------
    text : str
        The --param argument, FIELD=V1,V2,... (spaces around the values and empty values
        are dropped).

    Returns
    -------
    field : str
        The field's dotted path.
    values : list of str
        Its values, as text, in the given order.

    Raises
    ------
    ConfigError
        If there is no "=", no field, or no value.
    """
    if "=" not in text:
        raise ConfigError(f"--param {text!r}: expected FIELD=V1,V2,... (e.g. camera.rate_hz=30,120,350)")
    field, values = text.split("=", 1)
    items = [v.strip() for v in values.split(",") if v.strip()]
    if not field.strip() or not items:
        raise ConfigError(f"--param {text!r}: expected FIELD=V1,V2,... with at least one value")
    return field.strip(), items


def _field_type(scenario: Scenario, path: str) -> tuple[object, str | int, type]:
    """(container, key, type) of a scalar field; `a.b[i]` picks one entry of a list field
    (a gain of one axis, say)."""
    index = None
    if path.endswith("]") and "[" in path:
        path, _, idx = path[:-1].partition("[")
        try:
            index = int(idx)
        except ValueError:
            raise ConfigError(f"--param {path}[{idx}]: the index must be an integer") from None
    node: object = scenario
    parts = path.split(".")
    for part in parts[:-1]:
        if not dc.is_dataclass(node) or part not in {f.name for f in dc.fields(node)}:
            raise ConfigError(f"--param {path}: no such scenario section {part!r}")
        node = getattr(node, part)
    name = parts[-1]
    if not dc.is_dataclass(node):
        raise ConfigError(f"--param {path}: not a scenario field")
    hints = typing.get_type_hints(type(node))
    if name not in hints:
        allowed = ", ".join(f.name for f in dc.fields(node))
        raise ConfigError(f"--param {path}: unknown field {name!r}; fields here: {allowed}")
    tp = hints[name]
    if index is not None:
        if typing.get_origin(tp) is not list:
            raise ConfigError(f"--param {path}[{index}]: {path} is not a list")
        values = getattr(node, name)
        if not 0 <= index < len(values):
            raise ConfigError(f"--param {path}[{index}]: index out of range 0..{len(values) - 1}")
        return values, index, typing.get_args(tp)[0]
    if path == "simulation.seed":
        raise ConfigError("--param simulation.seed: seeds are swept with --seeds, not --param")
    if tp not in (int, float, bool, str):
        raise ConfigError(
            f"--param {path}: is {tp}, not a scalar; sweeps take int, float, bool or str fields"
        )
    return node, name, tp


def apply_value(scenario: Scenario, path: str, value: str) -> Scenario:
    """A copy of the scenario with one field set from text, type- and range-checked.

    Parameters
    ----------
    scenario : Scenario
        The base scenario (not modified).
    path : str
        The field's dotted path, e.g. "camera.rate_hz"; "section.field[i]" sets entry i
        of a list field. The field must be an int, float, bool or str.
    value : str
        The value as text (a bool is "true", "false", "1" or "0").

    Returns
    -------
    Scenario
        The modified copy, validated; ConfigError if the path or the value is bad.
    """
    s = copy.deepcopy(scenario)
    node, name, tp = _field_type(s, path)
    try:
        if tp is bool:
            if value.lower() not in ("true", "false", "1", "0"):
                raise ValueError(value)
            v: object = value.lower() in ("true", "1")
        elif tp is int:
            v = int(value)
        elif tp is float:
            v = float(value)
        else:
            v = value
    except ValueError:
        raise ConfigError(f"--param {path}={value}: not a valid {tp.__name__}") from None
    if isinstance(name, int):
        node[name] = v
    else:
        setattr(node, name, v)
    try:
        validate(s)
        check_active(s, [path])
        check_user_set(s)  # a field the file set that this value switches off
    except ConfigError as e:
        raise ConfigError(f"--param {path}={value}: {e}") from None
    s.user_set = (*((p, w) for p, w in s.user_set if p != path), (path, f"--param {path}={value}"))
    return s


def normalize_value(scenario: Scenario, path: str, value: str) -> str:
    """The canonical text of a value for a field: "0120" → "120", "1e2" → "100.0" for a
    float, "True" → "true", strings as given; ConfigError if it is not valid there."""
    _, _, tp = _field_type(copy.deepcopy(scenario), path)
    apply_value(scenario, path, value)  # the same checks as a run
    if tp is bool:
        return "true" if value.lower() in ("true", "1") else "false"
    if tp is int:
        return str(int(value))
    if tp is float:
        return repr(float(value))
    return value


def normalized_values(scenario: Scenario, path: str, values: list[str]) -> list[str]:
    """Each value in canonical text, duplicates dropped, the given order kept."""
    return list(dict.fromkeys(normalize_value(scenario, path, v) for v in values))
