"""The range-rule language of the scenario schema, and the error it raises.

Each schema field carries its own rule beside its unit (`checked(default, rule)`);
`hsvs_drake.config.validate` walks them. A broken rule is a `ConfigError` whose message
is one line: the field's dotted path, the value, and what is allowed.
"""

import dataclasses as dc
import math
from collections.abc import Callable


class ConfigError(ValueError):
    """A scenario that cannot be used; the message is one line naming the field."""


def short(value: object, limit: int = 60) -> str:
    """A value as a message shows it: its repr, cut to `limit` characters.

    Parameters
    ----------
    value : object
        The value to show.
    limit : int, optional
        Longest text returned; above 60 a string is shown as is, not as its repr.

    Returns
    -------
    str
        The text, ending in "…" where it was cut.
    """
    text = value if isinstance(value, str) and limit > 60 else repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


@dc.dataclass(frozen=True)
class Rule:
    """A range rule: `test(value)` is true for allowed values; `allowed` says which are,
    as the end of "must be ..."."""

    test: Callable[[object], bool]
    allowed: str

    def check(self, where: str, value: object) -> None:
        """ConfigError naming `where` unless `value` passes the test."""
        if not self.test(value):
            raise ConfigError(f"{where}: {short(value)} is not allowed; must be {self.allowed}")


@dc.dataclass(frozen=True)
class VectorRule:
    """A list of `length` entries, each obeying `item`."""

    length: int
    item: Rule

    def check(self, where: str, value: list) -> None:
        """ConfigError naming `where` (or `where[i]`) unless the list has `length`
        entries that all obey `item`."""
        if len(value) != self.length:
            raise ConfigError(f"{where}: has {len(value)} entries; must have {self.length}")
        for i, v in enumerate(value):
            self.item.check(f"{where}[{i}]", v)


def _is_number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


FINITE = Rule(lambda v: _is_number(v) and math.isfinite(v), "finite")
POSITIVE = Rule(lambda v: _is_number(v) and math.isfinite(v) and v > 0, "a positive finite number")
NONNEGATIVE = Rule(lambda v: _is_number(v) and math.isfinite(v) and v >= 0, "finite and >= 0")


def between(lo: float, hi: float, closed: str = "[]") -> Rule:
    """A number in [lo, hi] (or half-open with closed="[)", "(]", "()").

    Parameters
    ----------
    lo : float
        Lower bound.
    hi : float
        Upper bound.
    closed : str, optional
        Which ends are included: "[]" (default), "[)", "(]" or "()".

    Returns
    -------
    Rule
        Allows finite numbers (not booleans) within the bounds; its `allowed` text reads
        e.g. "in [0.0, 1.0)".
    """
    left = (lambda v: v >= lo) if closed[0] == "[" else (lambda v: v > lo)
    right = (lambda v: v <= hi) if closed[1] == "]" else (lambda v: v < hi)
    return Rule(
        lambda v: _is_number(v) and math.isfinite(v) and left(v) and right(v),
        f"in {closed[0]}{lo}, {hi}{closed[1]}",
    )


def integer(lo: int, hi: int, kind: str) -> Rule:
    """An integer `kind` (e.g. "rate in Hz", "pixel count") in lo..hi.

    Parameters
    ----------
    lo : int
        Smallest allowed value.
    hi : int
        Largest allowed value.
    kind : str
        What the integer is, for the error message.

    Returns
    -------
    Rule
        Allows ints (not booleans) with lo <= value <= hi.
    """
    return Rule(
        lambda v: isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi,
        f"an integer {kind}, {lo}..{hi}",
    )


def one_of(*options: object) -> Rule:
    """A value equal to one of `options` (a choice of strings or numbers)."""
    return Rule(lambda v: v in options, "one of " + ", ".join(str(o) for o in options))


def vector(length: int, item: Rule = FINITE) -> VectorRule:
    """A list of `length` numbers, each obeying `item`.

    Parameters
    ----------
    length : int
        Required number of entries.
    item : Rule, optional
        Rule every entry must obey (default: FINITE).

    Returns
    -------
    VectorRule
        The rule for the whole list.
    """
    return VectorRule(length, item)


def checked(default: object, rule: Rule | VectorRule) -> dc.Field:
    """A dataclass field with its range rule; a callable default is a default factory.

    Parameters
    ----------
    default : object or callable
        The field's default value, or a zero-argument callable making it (e.g. a list).
    rule : Rule or VectorRule
        The range rule, stored in the field's metadata under "rule" (see
        `hsvs_drake.config.validation.check_fields`).

    Returns
    -------
    dataclasses.Field
        The field, to assign in a dataclass body.
    """
    if callable(default):
        return dc.field(default_factory=default, metadata={"rule": rule})
    return dc.field(default=default, metadata={"rule": rule})


RATE_HZ = integer(1, 100_000, "rate in Hz")

# s, the integrator's largest step. A microsecond is a tenth of the shortest period any
# periodic block may have (RATE_HZ: 100 kHz, 10 µs), so a smaller step resolves nothing
# more; and far below it the step vanishes against the time it is added to (1e-300 s:
# t + h == t, the run never ends).
STEP_S = between(1e-6, 1.0)
