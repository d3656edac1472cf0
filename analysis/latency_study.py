"""Study: fast-tracking error and phase margin against recognition rate and latency.

Each point is one run of `tracking_fast` with the feature-level camera (the image
pipeline's pixel noise at a fraction of the cost, seed 1) and the margins of the same
scenario. Run from the repository root:

    python -m analysis.latency_study --out results/latency
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np

from analysis.paper import run_script
from hsvs_drake.config import Scenario, load_scenario
from hsvs_drake.config.overrides import apply_value
from hsvs_drake.io.plots import new_figure, save_figure
from hsvs_drake.studies.executor import executor
from hsvs_drake.studies.identity import scenario_identity
from hsvs_drake.studies.margins import margins_against, value_text
from hsvs_drake.studies.sweep import run_one

DIAGRAMS = Path(__file__).resolve().parents[1] / "diagrams"
RATES = ["30", "60", "120", "240", "350", "1000"]
DELAYS = ["0.004", "0.05", "0.1", "0.2", "0.3"]


def _study_base(scenario_file: str, param: str) -> Scenario:
    """The scenario a study run varies: feature-level camera, and a longer target-lost
    timeout where the link's delay is what varies."""
    s = load_scenario(scenario_file)
    s.camera.mode = "features"
    if param == "link.delay_s":
        s.target_lost.timeout_s = max(s.target_lost.timeout_s, 0.2)
    return s


def study_point(args: tuple[str, str, str]) -> dict:
    """One study run: (scenario file, field, value) → a sweep row (feature-level camera, seed 1)."""
    scenario_file, param, value = args
    return run_one(_study_base(scenario_file, param), param, value, 1)


def _run_key(args: tuple[str, str, str]) -> str:
    scenario_file, param, value = args
    return scenario_identity(apply_value(_study_base(scenario_file, param), param, value_text(value)), 1)


def _derivation_key(args: tuple[str, str, float]) -> str:
    scenario_file, field, value = args
    return scenario_identity(apply_value(load_scenario(scenario_file), field, value_text(value)), None)


class SharedJobs:
    """A pool whose `map` runs each distinct study job once, across calls: the studies'
    jobs that resolve to the same scenario (the rate study's 350 Hz point is the base
    scenario, as is the latency study's 4 ms point for the margins and the filter study's
    default filter) share one run or one derivation. Other functions map as the pool does.
    """

    # A job's key: the identity of the scenario it resolves to (equal keys, equal results).
    KEYS: dict[Callable, Callable] = {}

    def __init__(self, pool):
        self.pool, self.done = pool, {}

    def map(self, fn: Callable, jobs: list) -> list:
        key = self.KEYS.get(fn)
        if key is None:
            return list(self.pool.map(fn, jobs))
        keys = [(fn.__name__, key(job)) for job in jobs]
        todo = {}
        for k, job in zip(keys, jobs):
            if k not in self.done:
                todo.setdefault(k, job)
        self.done.update(zip(todo, self.pool.map(fn, list(todo.values()))))
        return [self.done[k] for k in keys]


def labelled(rows: list[dict], jobs: list[tuple[str, str, str]]) -> list[dict]:
    """Each row a copy labelled with its own job's field and value (a shared run's row
    carries the first job's)."""
    return [{**row, "param": param, "value": value} for row, (_, param, value) in zip(rows, jobs)]


def rate_and_latency_rows(scenario_file: Path, pool) -> tuple[list[dict], list[dict]]:
    """The rate and the link-delay rows, run on `pool` (a concurrent.futures executor, or
    `SharedJobs` around one)."""
    rate_jobs = [(str(scenario_file), "camera.rate_hz", r) for r in RATES]
    delay_jobs = [(str(scenario_file), "link.delay_s", d) for d in DELAYS]
    rows = labelled(list(pool.map(study_point, rate_jobs + delay_jobs)), rate_jobs + delay_jobs)
    return rows[: len(rate_jobs)], rows[len(rate_jobs) :]


def smallest_phase_margin(args: tuple[str, str, float]) -> float:
    """(scenario file, field, value) → the smallest phase margin of its model, deg; a
    worker's job (its derived loop is dropped after: a long delay's is large)."""
    from hsvs_drake.studies import margins as loop_margins

    scenario_file, field, value = args
    try:
        return margins_against(load_scenario(scenario_file), field, [value])[0]
    finally:
        loop_margins._CACHE.clear()


SharedJobs.KEYS.update({study_point: _run_key, smallest_phase_margin: _derivation_key})


def longest_first(mapper: Callable, fn: Callable, jobs: list[tuple[str, str, float]]) -> list:
    """`mapper(fn, jobs)` (a pool's map) with the longest link delays submitted first, so
    that two workers do not end on one long derivation alone (a link delay's derivation
    grows with its delay line: 0.3 s takes about a minute); results in the jobs' order."""
    order = sorted(
        range(len(jobs)), key=lambda i: -float(jobs[i][2]) if jobs[i][1] == "link.delay_s" else 0.0
    )
    results = [None] * len(jobs)
    for i, result in zip(order, mapper(fn, [jobs[i] for i in order])):
        results[i] = result
    return results


def latency_figure(
    scenario_file: Path, rate_rows: list[dict], delay_rows: list[dict], path: Path, pool=None
) -> Path:
    """Tracking error and phase margin against recognition rate and against latency; the
    margins' derivations on `pool` (a concurrent.futures executor) when given."""
    rates = [float(r["value"]) for r in rate_rows]
    delays = [float(r["value"]) for r in delay_rows]
    jobs = [(str(scenario_file), "camera.rate_hz", r) for r in rates]
    jobs += [(str(scenario_file), "link.delay_s", d) for d in delays]
    pms = longest_first(pool.map if pool is not None else map, smallest_phase_margin, jobs)
    pm_rate, pm_delay = pms[: len(rates)], pms[len(rates) :]
    fig = new_figure(figsize=(11, 7))
    axes = fig.subplots(2, 2)
    for ax, rows, xs in ((axes[0, 0], rate_rows, rates), (axes[0, 1], delay_rows, delays)):
        for a in "xyz":
            ax.plot(xs, [float(r.get(f"pos_error_mean_{a}_mm") or np.nan) for r in rows], "o-", label=a)
        ax.set_ylabel("fast tracking mean |error| [mm]")
        ax.grid(True, alpha=0.3)
        ax.legend()
    axes[0, 0].set_xscale("log")
    axes[1, 0].set_xscale("log")
    axes[1, 0].plot(rates, pm_rate, "s-k")
    axes[1, 1].plot(delays, pm_delay, "s-k")
    for ax in axes[1]:
        ax.set_ylabel("smallest phase margin [deg]")
        ax.grid(True, alpha=0.3)
    axes[1, 0].set_xlabel("recognition rate [Hz]")
    axes[1, 1].set_xlabel("link delay [s]")
    axes[0, 0].set_title("against recognition rate")
    axes[0, 1].set_title("against latency")
    return save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--diagrams", type=Path, default=DIAGRAMS, help="folder of scenario files")
    ap.add_argument("--out", type=Path, default=Path("results/latency"))
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    scenario_file = args.diagrams / "tracking_fast.yaml"
    with executor(args.workers) as pool:
        rate_rows, delay_rows = rate_and_latency_rows(scenario_file, pool)
    for r in rate_rows + delay_rows:
        print(f"{r['param']}={r['value']}: z error {r.get('pos_error_mean_z_mm')} mm ({r['status']})")
    print(f"wrote {latency_figure(scenario_file, rate_rows, delay_rows, args.out / 'latency.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_script(main))
