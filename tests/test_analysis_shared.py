"""The reproduction's fast-tracking studies share the runs and derivations of one scenario
(`analysis.latency_study.SharedJobs`), on a pool that records its jobs instead of running
them."""

from pathlib import Path

from analysis.filter_study import filter_rows
from analysis.latency_study import (
    DELAYS,
    RATES,
    SharedJobs,
    longest_first,
    rate_and_latency_rows,
    smallest_phase_margin,
)
from hsvs_drake.config import load_scenario
from hsvs_drake.config.overrides import apply_value

FAST = Path(__file__).resolve().parents[1] / "diagrams" / "tracking_fast.yaml"


class _Recording:
    """A pool that returns a labelled fake result per job and records what it was asked."""

    def __init__(self):
        self.jobs = []

    def map(self, fn, jobs):
        jobs = list(jobs)
        self.jobs += [(fn.__name__, *job) for job in jobs]
        return [{"param": p, "value": v, "fn": fn.__name__} for _, p, v in jobs]


def test_the_base_scenario_is_the_same_in_the_three_studies():
    # The reference: dataclass equality of the resolved scenarios, not the identity hash
    # the sharing keys on.
    base = load_scenario(FAST)
    at_rate = apply_value(base, "camera.rate_hz", str(base.camera.rate_hz))
    at_filter = apply_value(base, "vision.smoothing", base.vision.smoothing)
    at_delay = apply_value(base, "link.delay_s", str(base.link.delay_s))
    assert at_rate == at_filter == at_delay == base
    assert str(base.camera.rate_hz) in RATES and str(base.link.delay_s) in DELAYS


def test_shared_jobs_run_each_distinct_scenario_once_and_label_rows_by_their_own_job():
    pool = _Recording()
    shared = SharedJobs(pool)
    rate_rows, delay_rows = rate_and_latency_rows(FAST, shared)
    filters = filter_rows(FAST, shared)
    runs = [j for j in pool.jobs if j[0] == "study_point"]
    # 6 rates + 5 delays + 3 filters, the default filter's run being the 350 Hz one (the
    # 4 ms delay row is not: its target-lost timeout is lengthened).
    assert len(runs) == len(RATES) + len(DELAYS) + 3 - 1
    assert ("study_point", str(FAST), "vision.smoothing", "moving_average") not in runs
    assert [r["value"] for r in rate_rows] == RATES and [r["value"] for r in delay_rows] == DELAYS
    by_filter = {r["value"]: r for r in filters}
    assert by_filter["moving_average"]["param"] == "vision.smoothing"
    assert rate_rows[RATES.index("350")]["param"] == "camera.rate_hz"
    # Rows are copies: the filter study's margin does not land in the rate study's row.
    assert "phase_margin_deg" in by_filter["moving_average"] and "phase_margin_deg" not in rate_rows[4]
    derivations = [j for j in pool.jobs if j[0] == "smallest_phase_margin"]
    assert len(derivations) == 3  # the filter study's; asked again, none is re-derived
    shared.map(
        smallest_phase_margin, [(str(FAST), "camera.rate_hz", 350.0), (str(FAST), "link.delay_s", 0.004)]
    )
    assert len([j for j in pool.jobs if j[0] == "smallest_phase_margin"]) == 3


def test_longest_delays_are_submitted_first_and_results_come_back_in_job_order():
    jobs = [("f", "camera.rate_hz", 30.0), ("f", "link.delay_s", 0.05), ("f", "link.delay_s", 0.3)]
    jobs += [("f", "link.delay_s", 0.1), ("f", "camera.rate_hz", 350.0)]
    asked = []

    def mapper(fn, submitted):
        asked.extend(submitted)
        return [fn(job) for job in submitted]

    results = longest_first(mapper, lambda job: f"{job[1]}={job[2]}", jobs)
    assert [job[2] for job in asked[:3]] == [0.3, 0.1, 0.05]
    assert results == [f"{p}={v}" for _, p, v in jobs]
