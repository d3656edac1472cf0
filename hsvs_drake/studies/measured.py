"""The measured loop response of the whole nonlinear diagram, per axis, and its margins.

The loop is broken at the position measurement (`loop.loop_break.LoopBreak` between the
feedback's ``relative_state`` and the cascade's): a multisine e(t) is added to one axis
of p_BT, every other system runs as it does in a simulation (the camera in feature mode
with its noise), and the two sides of the break are logged at the position controller's
rate: y, what the feedback returns, and u = y + e, what the cascade reads. Then

    L(jω_k) = −Y(jω_k) / U(jω_k)

at the excited bins (negative feedback: y ≈ −L u), with U and Y the spectra averaged over
whole periods of the multisine after a settling transient is discarded. Margins come from
the measured frequency response data (python-control's `frd` and `stability_margins`).

The excitation is periodic, so its spectrum is the same in every period: −Ȳ/Ū is the
estimate that uses e as the reference, −S_ey/S_eu, which noise (uncorrelated with e) does
not bias. The coherence of each side with e, γ²_ex = |S_ex|² / (S_ee S_xx) (spectra
averaged over the periods), says how much of that side e explains; the reported
coherence is the smaller of γ²_eu and γ²_ey. (The u–y coherence would not do: noise
entering at the measurement circulates through both sides, so it is near 1 even when
noise alone drives them.)

The default amplitude, 10 mm RMS (about 3 mm per tone, 21 mm peak), is a quarter of the
bound on x and y of the paper's gains (41 mm RMS: `amplitude_bound_mm`), so the tilt it
commands stays within a few degrees. Less does not do on `vision_ekf`: the vehicle's own
wander (IMU noise through the EKF's velocity) puts 0.1-0.3 mm per bin into y below
5 rad/s, and at 3 mm RMS the in-band error reached 2 dB and 20° at a coherence of 0.9.
"""

from __future__ import annotations

import copy
import dataclasses as dc
import math
import pickle
from dataclasses import dataclass

import control
import numpy as np

from hsvs_drake.config import ConfigError, Scenario
from hsvs_drake.geometry.frames import GRAVITY
from hsvs_drake.loop.diagram import build_diagram
from hsvs_drake.loop.loop_break import OMEGA_RANGE_RAD_S, TONES, LoopBreak, Multisine, design_multisine
from hsvs_drake.sim.simulate import simulate
from hsvs_drake.studies.executor import executor
from hsvs_drake.studies.margins import AXES, AxisMargins, loop_margins

DEFAULT_AMPLITUDE_MM = 10.0  # mm RMS of the multisine (see the module docstring)
PERIODS = 4  # periods of the multisine recorded (the segments averaged)
SETTLE_S = 8.0  # s, discarded before the record
# The bound on the excitation. Peak acceleration setpoint from the break: the position
# and velocity P gains in series, K_p,pos K_p,vel e, times the sensitivity's peak
# |1/(1 + L)| ≤ 2 (a modulus margin of 0.5). It must keep the tilt within the small-angle
# range of the linear model (10°: sin θ within 0.5 % and tan θ within 1 % of θ) and the
# collective thrust within half its headroom to the controller's limits (the other half
# left for the attitude torques); the velocity setpoint K_p,pos e times 2 within the
# speed limits.
SENSITIVITY_PEAK = 2.0
TILT_LINEAR_DEG = 10.0
THRUST_HEADROOM_SHARE = 0.5
BAND = (0.3, 3.0)  # the band around the crossover the smallest coherence is taken over, × ω_c


def amplitude_bound_mm(scenario: Scenario, axis: str, crest_factor: float) -> tuple[float, str]:
    """The largest RMS excitation on `axis` the measurement accepts (see `SENSITIVITY_PEAK`).

    Parameters
    ----------
    scenario : Scenario
        Its controller gains and limits and the vehicle's mass and rotor thrusts.
    axis : str
        "x", "y" or "z" (of T).
    crest_factor : float
        The excitation's peak over its RMS.

    Returns
    -------
    bound_mm : float
        RMS, mm (inf if the axis has no position gain).
    limit : str
        What sets it, in words.
    """
    k, v = scenario.controller, scenario.vehicle
    i = AXES.index(axis)
    per_m = k.kp_position[i] * SENSITIVITY_PEAK  # m/s of velocity setpoint per m of e
    if axis == "z":
        full = 4.0 * v.thrust_max_per_rotor_n
        hover = v.hover_thrust_n()
        headroom = min(k.thrust_max_fraction * full - hover, hover - k.thrust_min_fraction * full)
        a_max = THRUST_HEADROOM_SHARE * headroom / v.mass_kg
        v_max, what = min(k.max_velocity_up_mps, k.max_velocity_down_mps), "half the thrust headroom"
    else:
        a_max = GRAVITY * math.tan(math.radians(min(TILT_LINEAR_DEG, k.max_tilt_deg)))
        v_max, what = k.max_velocity_xy_mps, f"{min(TILT_LINEAR_DEG, k.max_tilt_deg):g}° of tilt"
    by_acc = a_max / (per_m * k.kp_velocity[i]) if per_m * k.kp_velocity[i] > 0 else math.inf
    by_vel = v_max / per_m if per_m > 0 else math.inf
    if by_vel < by_acc:
        by_acc, what = by_vel, "the speed limit"
    return 1e3 * by_acc / crest_factor, what


def check_amplitude(scenario: Scenario, axis: str, excitation: Multisine, amplitude_mm: float) -> None:
    """ConfigError (one line) if `amplitude_mm` is not positive or above the axis's bound."""
    if not (amplitude_mm > 0 and math.isfinite(amplitude_mm)):
        raise ConfigError(f"amplitude_mm: {amplitude_mm:g} mm; must be a positive number of mm RMS")
    crest = excitation.crest_factor()
    bound, limit = amplitude_bound_mm(scenario, axis, crest)
    if amplitude_mm > bound:
        raise ConfigError(
            f"amplitude_mm: {amplitude_mm:g} mm RMS is above the {bound:.1f} mm RMS allowed on {axis} "
            f"(peak {crest * amplitude_mm:.0f} mm would command more than {limit})"
        )


def measurement_scenario(scenario: Scenario, record_s: float, at_setpoint: bool = True) -> Scenario:
    """A copy of `scenario` for the measurement: camera in feature mode (with its noise; no
    rendered reflections), lasting `record_s`, starting at the setpoint if `at_setpoint`.

    Parameters
    ----------
    scenario : Scenario
        The scenario measured (not modified).
    record_s : float
        The simulated duration, s.
    at_setpoint : bool
        Zero initial position and yaw offsets (the response around the hold, not the
        scenario's capture transient).

    Returns
    -------
    Scenario
        The copy.
    """
    out = copy.deepcopy(scenario)
    out.camera.mode = "features"
    out.camera.spurious_spots_per_frame = 0.0
    out.simulation.duration_s = record_s
    if at_setpoint:
        out.simulation.initial_offset_m = [0.0, 0.0, 0.0]
        out.simulation.initial_yaw_offset_deg = 0.0
    return out


def break_response(
    u: np.ndarray, y: np.ndarray, excitation: Multisine, periods: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """L at the excited bins and the coherence of u and y with e, from whole periods.

    Parameters
    ----------
    u, y : (periods N,) ndarray
        The record of both sides of the break, m.
    excitation : Multisine
        The excitation (its period N and bins).
    periods : int
        Segments (one period each) in the record.

    Returns
    -------
    L : (K,) ndarray of complex
        −S_ey / S_eu (= −Ȳ/Ū), dimensionless.
    coherence_u, coherence_y : (K,) ndarray
        γ²_eu and γ²_ey, -.
    """
    k = excitation.harmonics
    U = np.fft.rfft(u.reshape(periods, excitation.period_samples), axis=1)[:, k]
    Y = np.fft.rfft(y.reshape(periods, excitation.period_samples), axis=1)[:, k]
    E = U - Y  # e = u − y

    def cross(a, b):
        return np.mean(np.conj(a) * b, axis=0)  # S_ab averaged over the segments

    S_ee = cross(E, E).real
    S_eu, S_ey = cross(E, U), cross(E, Y)
    L = -S_ey / S_eu
    return L, np.abs(S_eu) ** 2 / (S_ee * cross(U, U).real), np.abs(S_ey) ** 2 / (S_ee * cross(Y, Y).real)


@dataclass
class MeasuredLoop:
    """One axis's measured broken-loop response (`measured_loop`)."""

    axis: str
    omega: np.ndarray  # rad/s, the excited bins
    L: np.ndarray  # complex, −Y/U
    coherence: np.ndarray  # -, min(γ²_eu, γ²_ey) per bin
    coherence_u: np.ndarray  # -, γ²_eu
    coherence_y: np.ndarray  # -, γ²_ey
    amplitude_mm: float  # mm RMS of e
    crest_factor: float  # -, peak / RMS of e
    period_s: float  # s, one period of e (the record's frequency resolution 2π/period)
    periods: int  # periods recorded
    settle_s: float  # s, discarded
    wall_s: float  # s, the simulation's wall time
    referenced: bool  # an unexcited run of the same seed was subtracted

    def frd(self) -> control.FrequencyResponseData:
        """The measured L as python-control frequency response data."""
        return control.frd(self.L, self.omega)


@dataclass(frozen=True)
class Plan:
    """What a measurement runs: the excitation, the samples discarded before the record
    (`first`), the periods recorded, and whether the run starts at the setpoint."""

    excitation: Multisine
    first: int
    periods: int
    at_setpoint: bool

    @property
    def samples(self) -> int:
        """Samples up to the record's end."""
        return self.first + self.periods * self.excitation.period_samples


def plan(
    scenario: Scenario,
    amplitude_mm: float = DEFAULT_AMPLITUDE_MM,
    periods: int = PERIODS,
    settle_s: float = SETTLE_S,
    at_setpoint: bool = True,
    omega_range: tuple[float, float] = OMEGA_RANGE_RAD_S,
    tones: int = TONES,
) -> Plan:
    """The measurement's plan.

    Parameters
    ----------
    scenario : Scenario
        Its position controller's rate sets the sample period.
    amplitude_mm : float
        RMS of the multisine, mm (checked by `check_amplitude`).
    periods : int
        Periods of the multisine recorded after `settle_s` (≥ 2, for a coherence;
        ConfigError otherwise).
    settle_s : float
        Discarded before the record, s.
    at_setpoint : bool
        Start at the setpoint, at rest.
    omega_range : (float, float)
        Lowest and highest tone, rad/s.
    tones : int
        Log-spaced tones asked for.

    Returns
    -------
    Plan
        The excitation and the record's extent.
    """
    if periods < 2:
        raise ConfigError(f"periods: {periods}; at least 2 are needed for a coherence")
    excitation = design_multisine(scenario, amplitude_mm, omega_range, tones)
    return Plan(excitation, int(round(settle_s / excitation.dt)), periods, at_setpoint)


def needs_unexcited_run(scenario: Scenario) -> bool:
    """Whether the measurement subtracts an unexcited run: when a moving target or wind
    drives the loop (deterministic for a seed, and far larger than the excitation)."""
    return scenario.target.motion != "static" or scenario.wind.blows()


def record(scenario: Scenario, axis: str | None, blocks: dict | None, p: Plan) -> tuple:
    """One run with the loop broken: (y, u, wall s), y and u the (3, periods N) record of
    p_BT on both sides of the break; `axis` None for the unexcited reference run."""
    ex = p.excitation if axis is not None else dc.replace(p.excitation, amplitude=0.0)
    run_scenario = measurement_scenario(scenario, (p.samples + 1) * ex.dt, p.at_setpoint)
    brk = LoopBreak(ex.trajectory(p.samples + 2), AXES.index(axis or "x"), ex.dt)
    run = simulate(run_scenario, build_diagram(run_scenario, blocks=blocks, loop_break=brk))
    if run.failure:
        raise RuntimeError(f"measured loop, axis {axis or 'reference'}: {run.failure}")
    t, y, u = brk.logged(run.simulator.get_context())
    if len(t) < p.samples or abs(t[p.first] - p.first * ex.dt) > 1e-9:
        raise RuntimeError(f"measured loop, axis {axis}: the break's log does not hold the record")
    return y[:, p.first : p.samples], u[:, p.first : p.samples], run.wall_s


def estimate(axis: str, p: Plan, excited: tuple, reference: tuple | None = None) -> MeasuredLoop:
    """The MeasuredLoop of `axis` from its excited `record` (less the reference's, if given)."""
    i = AXES.index(axis)
    y, u, wall = excited[0][i], excited[1][i], excited[2]
    if reference is not None:
        y, u = y - reference[0][i], u - reference[1][i]
    L, coh_u, coh_y = break_response(u, y, p.excitation, p.periods)
    ex = p.excitation
    amplitude_mm = 1e3 * ex.amplitude * math.sqrt(len(ex.harmonics) / 2.0)
    return MeasuredLoop(
        axis,
        ex.omega,
        L,
        np.minimum(coh_u, coh_y),
        coh_u,
        coh_y,
        amplitude_mm,
        ex.crest_factor(),
        ex.period_s,
        p.periods,
        p.first * ex.dt,
        wall,
        reference is not None,
    )


def measured_loop(
    scenario: Scenario,
    axis: str,
    blocks: dict | None = None,
    reference: bool | None = None,
    **options,
) -> MeasuredLoop:
    """Break the loop of `scenario` at the position measurement, excite `axis`, measure L.

    Parameters
    ----------
    scenario : Scenario
        The scenario (its camera is put in feature mode; see `measurement_scenario`).
    axis : str
        "x", "y" or "z" (of T).
    blocks : mapping of str to callable, optional
        The user's own blocks by name (`hsvs_drake.loop.blocks`).
    reference : bool, optional
        Subtract an unexcited run of the same seed (default: `needs_unexcited_run`).
    **options
        `amplitude_mm` (ConfigError above `amplitude_bound_mm`), `periods`, `settle_s`,
        `at_setpoint`, `omega_range`, `tones`: see `plan`.

    Returns
    -------
    MeasuredLoop
        L and the coherence at the excited bins. RuntimeError if the simulation stops.
    """
    if axis not in AXES:
        raise ConfigError(f"axis: {axis!r}; must be one of {', '.join(AXES)}")
    p = plan(scenario, **options)
    check_amplitude(scenario, axis, p.excitation, options.get("amplitude_mm", DEFAULT_AMPLITUDE_MM))
    subtract = needs_unexcited_run(scenario) if reference is None else reference
    base = record(scenario, None, blocks, p) if subtract else None
    return estimate(axis, p, record(scenario, axis, blocks, p), base)


@dataclass
class MeasuredAxis:
    """One axis of `measured_margins`: the measured loop, its margins, and the smallest
    coherence over `BAND` × ω_c (nan if no bin lies there)."""

    loop: MeasuredLoop
    margins: AxisMargins
    min_coherence: float

    def as_dict(self) -> dict:
        """The margins (the model's keys), the smallest coherence, and per frequency ω
        (rad/s), |L| (dB), ∠L (deg, unwrapped) and the coherence."""
        m, loop = self.margins, self.loop
        return {
            "gain_margin_db": m.gain_margin_db,
            "phase_margin_deg": m.phase_margin_deg,
            "crossover_rad_s": m.crossover_rad_s,
            "phase_crossover_rad_s": m.phase_crossover_rad_s,
            "delay_margin_s": m.delay_margin_s,
            "min_coherence": self.min_coherence,
            "amplitude_mm": loop.amplitude_mm,
            "omega_rad_s": loop.omega.tolist(),
            "magnitude_db": (20.0 * np.log10(np.abs(loop.L))).tolist(),
            "phase_deg": np.degrees(np.unwrap(np.angle(loop.L))).tolist(),
            "coherence": loop.coherence.tolist(),
        }


def band_coherence(loop: MeasuredLoop, crossover_rad_s: float) -> float:
    """The smallest coherence at the bins within `BAND` × `crossover_rad_s` (nan if none)."""
    inside = (loop.omega >= BAND[0] * crossover_rad_s) & (loop.omega <= BAND[1] * crossover_rad_s)
    return float(np.min(loop.coherence[inside])) if np.any(inside) else math.nan


def measured_axis(loop: MeasuredLoop) -> MeasuredAxis:
    """Margins of a measured loop (python-control on its FRD) and its band coherence."""
    m = loop_margins(loop.frd(), loop.axis)
    return MeasuredAxis(loop, m, band_coherence(loop, m.crossover_rad_s))


def _record(args: tuple) -> tuple:
    return record(*args)


def measured_margins(
    scenario: Scenario,
    blocks: dict | None = None,
    workers: int = len(AXES) + 1,
    amplitude_mm: float = DEFAULT_AMPLITUDE_MM,
    reference: bool | None = None,
    **options,
) -> dict[str, MeasuredAxis]:
    """The measured loop and margins of the x, y and z axes, one worker process per run.

    The amplitude is checked on every axis before anything runs (ConfigError). The runs
    (one per axis, and the unexcited reference if subtracted) run in `workers` spawn
    processes (three on two cores finish in about 1.5 runs' time, two in 2); in this
    process if `workers` is 1 or the blocks cannot be pickled (a factory defined in a
    file loaded by path).

    Parameters
    ----------
    scenario : Scenario
        The scenario measured.
    blocks : mapping of str to callable, optional
        The user's own blocks by name.
    workers : int
        Worker processes.
    amplitude_mm : float
        RMS of the excitation, mm.
    reference : bool, optional
        Subtract an unexcited run (default: `needs_unexcited_run`).
    **options
        `periods`, `settle_s`, `at_setpoint`, `omega_range`, `tones`: see `plan`.

    Returns
    -------
    dict of str to MeasuredAxis
        By axis, in the order x, y, z.
    """
    p = plan(scenario, amplitude_mm, **options)
    for axis in AXES:
        check_amplitude(scenario, axis, p.excitation, amplitude_mm)
    subtract = needs_unexcited_run(scenario) if reference is None else reference
    jobs = [(scenario, axis, blocks, p) for axis in AXES] + (
        [(scenario, None, blocks, p)] if subtract else []
    )
    if workers > 1 and _picklable(blocks):
        with executor(min(workers, len(jobs))) as pool:
            records = list(pool.map(_record, jobs))
    else:
        records = [_record(job) for job in jobs]
    base = records[len(AXES)] if subtract else None
    return {axis: measured_axis(estimate(axis, p, r, base)) for axis, r in zip(AXES, records)}


def _picklable(value: object) -> bool:
    try:
        pickle.dumps(value)
    except (pickle.PicklingError, AttributeError, TypeError):
        return False
    return True
