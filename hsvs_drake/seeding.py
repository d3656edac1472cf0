"""One seeding mechanism: every random system keeps its seed in the Context, and one call
seeds them all.

A random LeafSystem derives from `SeededSystem` and declares its seed with
`DeclareSeedParameter`; a random sub-diagram defines `set_seed(context, seed)` too.
`seed_all(diagram, context, seed)` walks the diagram (sub-diagrams included) and seeds
every system that has `set_seed`, so no list of random systems is kept by hand and one
built diagram serves every seed.
"""

from __future__ import annotations

from pydrake.systems.framework import BasicVector, Context, Diagram, LeafSystem, System

MAX_SEED = 2**32 - 1  # seeds fit 32 bits (Drake's RandomGenerator, numpy's SeedSequence words)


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


def seed_all(system: System, root_context: Context, seed: int) -> None:
    """Seed every system of `system` (a Diagram, walked recursively, or one system) that
    has a `set_seed(context, seed)` method, in `root_context`, modified in place."""
    if hasattr(system, "set_seed"):
        system.set_seed(root_context, seed)
    if isinstance(system, Diagram):
        for child in system.GetSystems():
            seed_all(child, root_context, seed)
