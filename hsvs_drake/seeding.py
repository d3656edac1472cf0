"""One seeding mechanism: every random system keeps its seed in the Context, and one call
seeds them all.

A random LeafSystem derives from `SeededSystem` and declares its seed with
`DeclareSeedParameter`; a random sub-diagram defines `set_seed(context, seed)` too.
`seed_all(diagram, context, seed)` walks the diagram (sub-diagrams included) and seeds
every system that has `set_seed`, so no list of random systems is kept by hand and one
built diagram serves every seed.

Every random draw comes from `stream(seed, label, *keys)`: one labelled stream per use
(``"camera/capture"``, ``"imu/white"``, …; a system's streams carry its name, so two
cameras in one diagram draw different noise), keyed by whole numbers (a frame or sample
index). The label is hashed into two words and the number of keys is part of the seed,
so no two streams can coincide (numpy's SeedSequence pads with zeros: [s, 416] and
[s, 416, 0] would be the same stream).
"""

from __future__ import annotations

import hashlib
from functools import lru_cache

import numpy as np
from pydrake.systems.framework import BasicVector, Context, Diagram, LeafSystem, System

MAX_SEED = 2**32 - 1  # seeds fit 32 bits (Drake's RandomGenerator, numpy's SeedSequence words)


@lru_cache(maxsize=256)
def _label_words(label: str) -> tuple[int, int]:
    digest = hashlib.blake2b(label.encode(), digest_size=8).digest()
    return int.from_bytes(digest[:4], "little"), int.from_bytes(digest[4:], "little")


def stream(seed: int, label: str, *keys: int) -> np.random.Generator:
    """The random stream `label` of run `seed`, at `keys` (non-negative whole numbers).

    Parameters
    ----------
    seed : int
        The run's seed (0 .. 2³² − 1).
    label : str
        What the stream is for, e.g. ``"camera/capture"`` (a system's name, then its use).
    *keys : int
        Where in the stream, e.g. the frame index.

    Returns
    -------
    numpy.random.Generator
        A generator seeded by [seed, the label's two words, len(keys), *keys].
    """
    words = [int(seed), *_label_words(label), len(keys), *(int(k) for k in keys)]
    if max(words) < 2**32 and min(words) >= 0:
        # The words as one uint32 array: the generator default_rng(words) is, a third
        # faster to seed (streams are seeded per frame).
        words = np.array(words, dtype=np.uint32)
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(words)))


class SeededSystem(LeafSystem):
    """A LeafSystem whose randomness comes from a seed held as a numeric parameter."""

    def DeclareSeedParameter(self, seed: int) -> int:
        """Declare the seed parameter (default `seed`); returns its parameter index."""
        self._seed_parameter = self.DeclareNumericParameter(BasicVector([float(seed)]))
        return self._seed_parameter

    def set_seed(self, context: Context, seed: int) -> None:
        """Seed this system in `context` (its own context or the root's)."""
        mine = self.GetMyMutableContextFromRoot(context)
        mine.get_mutable_numeric_parameter(self._seed_parameter).SetAtIndex(0, float(seed))

    def get_seed(self, context: Context) -> int:
        """The seed in this system's own `context`."""
        return int(context.get_numeric_parameter(self._seed_parameter).GetAtIndex(0))

    def rng(self, context: Context, use: str, *keys: int) -> np.random.Generator:
        """This system's stream `use` at `keys`, for the seed in its own `context`."""
        return stream(self.get_seed(context), f"{self.get_name()}/{use}", *keys)


def seed_all(system: System, root_context: Context, seed: int) -> None:
    """Seed every system of `system` (a Diagram, walked recursively, or one system) that
    has a `set_seed(context, seed)` method, in `root_context`, modified in place. A
    sub-diagram with its own `set_seed` seeds its systems itself (it is not walked)."""
    if hasattr(system, "set_seed"):
        system.set_seed(root_context, seed)
    elif isinstance(system, Diagram):
        for child in system.GetSystems():
            seed_all(child, root_context, seed)
