"""Where a simulated second goes: the Python time of each system of the loop.

`system_times(scenario)` charges to each Python system the time of its callbacks as
Drake calls them, with the number of calls; what is left of the run's wall time is
Drake's own (`AdvanceTo`: the plant, the C++ blocks, the caches and the dispatch into
Python). The callbacks are found by a short run under cProfile (the system's methods
whose caller is Drake's C++); the measured run then times just those with
`time.perf_counter`, each system charged its own time (a callback's input `Eval` that
runs another system's Python output is that system's), about a microsecond per call,
where cProfile's slowing of every Python call would inflate the Python shares.
"""

from __future__ import annotations

import copy
import cProfile
import functools
import pstats
import time
from dataclasses import dataclass

from pydrake.systems.framework import Diagram, LeafSystem

from hsvs_drake.config import Scenario
from hsvs_drake.loop.diagram import build_diagram, systems_by_name

# Simulated seconds of the cProfile run that finds the callbacks.
DISCOVERY_S = 0.3


@dataclass
class SystemTime:
    """One system's Python time in a measured run."""

    name: str  # the system's name in the diagram
    calls: int  # callbacks Drake made into it
    seconds: float  # their total time, s


def _python_leaves(diagram: Diagram) -> dict[str, LeafSystem]:
    return {
        name: system
        for name, system in systems_by_name(diagram).items()
        if isinstance(system, LeafSystem) and not isinstance(system, Diagram)
    }


def _methods(diagram: Diagram) -> dict[tuple, tuple[type, str]]:
    """(file, first line, name) of every method of every Python leaf's hsvs_drake classes
    -> (the class defining it, the attribute)."""
    found = {}
    for system in _python_leaves(diagram).values():
        for cls in type(system).__mro__:
            if not cls.__module__.startswith("hsvs_drake"):
                continue
            for attr, member in vars(cls).items():
                code = getattr(member, "__code__", None)
                if code is not None:
                    found.setdefault((code.co_filename, code.co_firstlineno, code.co_name), (cls, attr))
    return found


def _callbacks(scenario: Scenario) -> list[tuple[type, str]]:
    """The methods Drake's C++ calls in a short run of `scenario` (class, attribute)."""
    from hsvs_drake.sim.simulate import simulate

    short = copy.deepcopy(scenario)
    short.simulation.duration_s = min(DISCOVERY_S, scenario.simulation.duration_s)
    built = build_diagram(short)
    methods = _methods(built.diagram)
    profiler = cProfile.Profile()
    profiler.enable()
    simulate(short, built)
    profiler.disable()
    called = set()
    for func, (_, _, _, _, callers) in pstats.Stats(profiler).stats.items():
        if func in methods and any(caller[0] == "~" for caller in callers):
            called.add(methods[func])
    return sorted(called, key=lambda m: (m[0].__qualname__, m[1]))


def _timed(fn, totals: dict[int, list], stack: list[list]):
    """`fn` charging its own time to its system's entry of `totals`: a callback that, through
    an input's `Eval`, runs another system's output calculation is not charged that
    system's time (its own callback is), and a system's callback calling another of its
    own counts as one call."""

    @functools.wraps(fn)
    def wrapper(self, *args, **kwargs):
        now = time.perf_counter()
        if stack:  # the caller's time so far is its own
            totals[stack[-1][0]][1] += now - stack[-1][1]
        key = id(self)
        entry = totals.setdefault(key, [0, 0.0])
        entry[0] += all(frame[0] != key for frame in stack)
        stack.append([key, now])
        try:
            return fn(self, *args, **kwargs)
        finally:
            end = time.perf_counter()
            totals[key][1] += end - stack.pop()[1]
            if stack:  # the caller resumes
                stack[-1][1] = end

    return wrapper


def system_times(scenario: Scenario) -> tuple[list[SystemTime], float, float]:
    """Time one run of `scenario`, per Python system.

    Parameters
    ----------
    scenario : Scenario
        What to run (its duration is the measured simulated time).

    Returns
    -------
    (list of SystemTime, float, float)
        Per Python system (most time first), the whole run's wall time (s) and the
        simulated time (s).
    """
    from hsvs_drake.sim.simulate import simulate

    callbacks = _callbacks(scenario)
    totals: dict[int, list] = {}
    stack: list[list] = []
    originals = [(cls, attr, vars(cls)[attr]) for cls, attr in callbacks]
    try:
        for cls, attr, fn in originals:
            setattr(cls, attr, _timed(fn, totals, stack))
        built = build_diagram(scenario)  # its systems bind the timed methods
        done = simulate(scenario, built)
    finally:
        for cls, attr, fn in originals:
            setattr(cls, attr, fn)
    names = {id(system): name for name, system in _python_leaves(built.diagram).items()}
    rows = [SystemTime(names[key], int(c), s) for key, (c, s) in totals.items() if key in names]
    return sorted(rows, key=lambda r: -r.seconds), done.wall_s, scenario.simulation.duration_s
