"""What a run is: one hash of a resolved scenario and a seed (and the package version,
and the user's blocks when there are any).

The sweep's and the budget's run tables keep a row only while its identity matches the
run asked for; the build cache of `hsvs_drake.sim.simulate` keys its diagrams by the same
hash of the scenario without its seed (`run_reusing`).
"""

import dataclasses as dc
import hashlib
import json
from collections.abc import Mapping

from hsvs_drake import __version__
from hsvs_drake.config import Scenario


def blocks_identity(blocks: Mapping | None) -> str | dict | None:
    """What identifies the user's blocks: a blocks file's SHA-256
    (`hsvs_drake.loop.blocks_file.BlocksFile`), else each factory's module and qualified
    name by block name; None without blocks.

    Parameters
    ----------
    blocks : mapping of str to callable, optional
        The user's blocks by name.

    Returns
    -------
    str, dict or None
        The file's hex digest, {block name: "module.qualname"}, or None.
    """
    if not blocks:
        return None
    sha256 = getattr(blocks, "sha256", None)
    if sha256 is not None:
        return str(sha256)
    return {
        name: f"{getattr(f, '__module__', '?')}.{getattr(f, '__qualname__', type(f).__name__)}"
        for name, f in sorted(blocks.items())
    }


def scenario_identity(scenario: Scenario, seed: int | None, blocks: Mapping | None = None) -> str:
    """A short hash of the resolved scenario, the seed and the package version (and the
    blocks, if any: `blocks_identity`).

    Parameters
    ----------
    scenario : Scenario
        The case's resolved scenario (every field, its own `simulation.seed` included).
    seed : int or None
        The run's seed; None for an identity that holds for every seed.
    blocks : mapping of str to callable, optional
        The user's blocks; without them the identity is what it was before blocks existed
        (so earlier tables are reused).

    Returns
    -------
    str
        The first 16 hex digits of the SHA-256 of the JSON of all of them.
    """
    fields = {"scenario": dc.asdict(scenario), "seed": seed, "version": __version__}
    if blocks:
        fields["blocks"] = blocks_identity(blocks)
    payload = json.dumps(fields, sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]
