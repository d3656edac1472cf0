"""Where a simulated second goes: the Python time of each system of the loop.

`system_times(scenario)` runs the scenario under cProfile and charges to each Python
system the time of its callbacks as Drake calls them (the system's methods whose caller
is Drake's C++, so nested calls are not counted twice), with the number of calls;
`AdvanceTo`'s own time (Drake's C++ work: the plant, the C++ blocks, the dispatch) is
what is left. cProfile slows Python calls, so the shares are of the profiled run.
"""

from __future__ import annotations

import cProfile
import pstats
from dataclasses import dataclass

from pydrake.systems.framework import Diagram, LeafSystem

from hsvs_drake.config import Scenario
from hsvs_drake.loop.diagram import build_diagram, systems_by_name


@dataclass
class SystemTime:
    """One system's Python time in a profiled run."""

    name: str  # the system's name in the diagram
    calls: int  # callbacks Drake made into it
    seconds: float  # their total time, s (profiled)


def _callback_codes(diagram: Diagram) -> dict[object, str]:
    """Code object of every method of every Python leaf system -> the system's name."""
    codes = {}
    for name, system in systems_by_name(diagram).items():
        if isinstance(system, Diagram) or not isinstance(system, LeafSystem):
            continue
        for cls in type(system).__mro__:
            if not cls.__module__.startswith("hsvs_drake"):
                continue
            for member in vars(cls).values():
                code = getattr(member, "__code__", None)
                if code is not None:
                    codes.setdefault(code, name)
    return codes


def system_times(scenario: Scenario) -> tuple[list[SystemTime], float, float]:
    """Profile one run of `scenario`.

    Parameters
    ----------
    scenario : Scenario
        What to run (its duration is the profiled simulated time).

    Returns
    -------
    (list of SystemTime, float, float)
        Per Python system (most time first), the whole run's profiled time (s) and the
        simulated time (s).
    """
    from hsvs_drake.sim.simulate import simulate

    built = build_diagram(scenario)
    codes = _callback_codes(built.diagram)
    profiler = cProfile.Profile()
    profiler.enable()
    done = simulate(scenario, built)
    profiler.disable()
    stats = pstats.Stats(profiler).stats
    by_code = {(c.co_filename, c.co_firstlineno, c.co_name): name for c, name in codes.items()}
    totals: dict[str, list[float]] = {}
    for func, (_, _, _, _, callers) in stats.items():
        name = by_code.get(func)
        if name is None:
            continue
        for caller, (_, calls, _, cumulative) in callers.items():
            if caller[0] == "~":  # called from C++ (Drake's dispatch), not by Python
                entry = totals.setdefault(name, [0, 0.0])
                entry[0] += calls
                entry[1] += cumulative
    rows = [SystemTime(n, int(c), s) for n, (c, s) in totals.items()]
    return sorted(rows, key=lambda r: -r.seconds), done.wall_s, scenario.simulation.duration_s
