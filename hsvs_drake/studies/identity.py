"""What a run is: one hash of a resolved scenario and a seed (and the package version).

The sweep's and the budget's run tables keep a row only while its identity matches the
run asked for; the build cache of `hsvs_drake.sim.simulate` keys its diagrams by the same
hash of the scenario without its seed (`run_reusing`).
"""

import dataclasses as dc
import hashlib
import json

from hsvs_drake import __version__
from hsvs_drake.config import Scenario


def scenario_identity(scenario: Scenario, seed: int | None) -> str:
    """A short hash of the resolved scenario, the seed and the package version.

    Parameters
    ----------
    scenario : Scenario
        The case's resolved scenario (every field, its own `simulation.seed` included).
    seed : int or None
        The run's seed; None for an identity that holds for every seed.

    Returns
    -------
    str
        The first 16 hex digits of the SHA-256 of the JSON of all three.
    """
    payload = json.dumps(
        {"scenario": dc.asdict(scenario), "seed": seed, "version": __version__}, sort_keys=True
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:16]
