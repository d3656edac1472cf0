"""Range-checking a scenario: every field's own rule, then each section's rules that
relate its fields (`check_together`), depth first."""

import dataclasses as dc

from hsvs_drake.config.rules import ConfigError
from hsvs_drake.config.scenario import Scenario

# The most integration steps (duration_s / max_step_s) a run may take: about 5 minutes of
# computing at the ~35 000 steps/s measured for feedback: truth on one core (a vision
# loop adds its own events). The default run takes 15 000; an hour at 1 ms, 3.6 million.
MAX_STEPS = 10_000_000
# The most log samples (duration_s × log_rate_hz) a run may write: a logged sample took
# 2.0 kB of peak memory (the `hsvs simulate` of feedback: truth, 44 columns: Drake's logs,
# their arrays, log.csv and the plots; 732 MB at 250 000 samples, 233 MB at 1 000) and
# 360 B of log.csv, so about 2 GB and 360 MB at the bound. An hour at the default 250 Hz
# logs 900 000; 3600 s at 100 kHz asked for 3.6e8 (700 GB) and grew silently.
MAX_LOG_SAMPLES = 1_000_000


def check_fields(obj: object, where: str = "") -> None:
    """Apply every field's own rule, depth first, then the section's `check_together`.

    Parameters
    ----------
    obj : dataclass instance
        A Scenario or one of its sections.
    where : str, optional
        Dotted path prefix of `obj` in error messages, e.g. "camera." ("" at the root).

    Returns
    -------
    None
        Raises ConfigError at the first field that breaks its rule.
    """
    for f in dc.fields(obj):
        value = getattr(obj, f.name)
        path = f"{where}{f.name}"
        if dc.is_dataclass(value):
            check_fields(value, path + ".")
        elif isinstance(value, list) and value and dc.is_dataclass(value[0]):
            for i, item in enumerate(value):
                check_fields(item, f"{path}[{i}].")
        elif "rule" in f.metadata:
            f.metadata["rule"].check(path, value)
    together = getattr(obj, "check_together", None)
    if together is not None:
        together(where)


def validate(s: Scenario) -> None:
    """Range-check a Scenario; raise ConfigError naming the first bad field.

    Parameters
    ----------
    s : Scenario
        The scenario to check.

    Returns
    -------
    None
    """
    check_fields(s)
    m = s.simulation
    steps = m.duration_s / m.max_step_s
    if steps > MAX_STEPS:
        raise ConfigError(
            f"simulation.max_step_s: {m.max_step_s!r} over duration_s {m.duration_s!r} makes {steps:.3g}"
            f" integration steps; at most {MAX_STEPS:,} (about 5 minutes of computing)"
        )
    samples = m.duration_s * m.log_rate_hz
    if samples > MAX_LOG_SAMPLES:
        raise ConfigError(
            f"simulation.log_rate_hz: {m.log_rate_hz!r} over duration_s {m.duration_s!r} makes {samples:.3g}"
            f" log samples; at most {MAX_LOG_SAMPLES:,} (about 2 GB of memory): log less often or run shorter"
        )
