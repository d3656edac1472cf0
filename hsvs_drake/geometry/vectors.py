"""Named layouts of the packed vectors that systems exchange (so no module indexes
another's vector with a literal number), and the list-of-floats view the per-tick
fast paths work on.

A `VectorLayout` maps each block name to an index (a block of 1) or a slice, and knows
its size::

    MEASUREMENT = VectorLayout("measurement", valid=1, p_BT=3, yaw=1)
    MEASUREMENT.p_BT     # slice(1, 4)
    MEASUREMENT.valid    # 0
    MEASUREMENT.size     # 5
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

_RESERVED = frozenset({"name", "size", "names", "length", "_blocks"})


class VectorLayout:
    """Blocks of a flat vector, in order: ``name=length`` (a length 1 gives an int index)."""

    def __init__(self, name: str, **blocks: int):
        self.name = name
        self._blocks: dict[str, int | slice] = {}
        start = 0
        for block, length in blocks.items():
            if length < 1:
                raise ValueError(f"{name}.{block}: a block needs a length >= 1")
            if block in _RESERVED:
                raise ValueError(f"{name}.{block}: the name is taken by VectorLayout itself")
            self._blocks[block] = start if length == 1 else slice(start, start + length)
            start += length
        self.size = start
        # Plain attributes: the systems read these every tick, and an instance attribute
        # costs a dict look-up where __getattr__ costs a Python call.
        self.__dict__.update(self._blocks)

    def __getattr__(self, block: str) -> int | slice:
        try:
            return self.__dict__["_blocks"][block]
        except KeyError:
            raise AttributeError(f"{self.__dict__.get('name', '?')} has no block {block!r}") from None

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._blocks)

    def length(self, block: str) -> int:
        where = self._blocks[block]
        return 1 if isinstance(where, int) else where.stop - where.start

    def __repr__(self) -> str:
        inner = ", ".join(f"{k}={self.length(k)}" for k in self._blocks)
        return f"VectorLayout({self.name!r}, {inner})"


def as_floats(v: np.ndarray | Iterable[float]) -> list[float]:
    """A new list of Python floats (the fast paths' arithmetic on floats beats numpy's on
    3-vectors); an array goes through `tolist`, anything else element by element.

    Parameters
    ----------
    v : ndarray or iterable of float
        The vector (any shape for an array: `tolist` nests a multi-dimensional one).

    Returns
    -------
    list of float
        The entries as Python floats, in order; units unchanged.
    """
    return v.tolist() if isinstance(v, np.ndarray) else [float(x) for x in v]
