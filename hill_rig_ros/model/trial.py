"""Whole trials: the timed plan of a trial and the batch simulator.

Row k of a trial holds the state at t_k = k * 1 ms and the stimulation applied from t_k
to t_{k+1}, as the recording format does. Stimulation onset / offset and the release are
executed on sample ticks (times are rounded to the nearest 1 ms).

``simulate_trial`` runs the compiled loop ``_run`` over ``integrate.advance`` (the model
lab calls it many times); ``simulate_trial_scipy`` runs the same right-hand side through
``scipy.integrate.solve_ivp`` (Radau, LSODA, ...) as a reference for tests and benchmarks.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from ..checks import check_number
from ._jit import jit
from .integrate import SKIP, STIM_STEP_H, advance, advance_sampled, write_sample
from .mechanics import (
    P_FREE, P_HELD, P_RESTING, PHASE_FROM_CODE, X_SUPPORT, kinetics, lift_off_margin, release_phase, rhs,
)
from .parameters import Config, Extensions, Mode, ProtocolDefaults, Variant, check_timing
from .rig import DT_S, DEFAULT_RTOL, SAMPLE_RATE_HZ, Rig

__all__ = ["TrialPlan", "TrialResult", "simulate_trial", "simulate_trial_scipy"]

DT = DT_S  # module constant for the compiled loops


def _tick(t_s: float | None) -> int | None:
    return None if t_s is None else int(round(t_s / DT_S))


def _grid(ticks: float) -> float:
    """A time in ticks, snapped to the whole tick it is within 1e-6 ticks of (0.1 s / 1 ms
    is 100.00000000000001 in floating point, and must switch STIM at exactly tick 100)."""
    r = round(ticks)
    return float(r) if abs(ticks - r) < 1e-6 else ticks


@dataclass(frozen=True)
class TrialPlan:
    """Timing of one trial (s, from the trial start t = 0)."""
    stim_on_s: float
    stim_duration_s: float
    release_s: float | None
    duration_s: float
    stim_level: float = 1.0

    def __post_init__(self) -> None:
        # values are kept as given (they are written to the trial's metadata as they are)
        check_timing(self.stim_on_s, self.stim_duration_s, self.duration_s, self.release_s)
        check_number("stim_level", self.stim_level, lo=0.0, hi=1.0)

    @classmethod
    def default(cls, mode, protocol: ProtocolDefaults | None = None) -> "TrialPlan":
        """The paper's protocol timing for a mode (Sect. 2.1.2; defaults in config/table2.yaml)."""
        d = (protocol or ProtocolDefaults()).plan_defaults(Mode(mode))
        return cls(d.stim_on_s, d.stim_duration_s, d.release_s, d.duration_s)

    @property
    def n_samples(self) -> int:
        return int(round(self.duration_s / DT_S))

    def stim_array(self) -> np.ndarray:
        """STIM applied over each sample interval [t_k, t_k+1), k = 0..n-1: the level times
        the fraction of the interval during which the stimulation is on. Times on the 1 ms
        grid give 0 or the level; an onset or end between ticks (a fractional
        electromechanical delay, lab/simulate.py) gives its interval the duty fraction, so
        the STIM integral is exact and the response is continuous in the onset time."""
        n = self.n_samples
        on = _grid(self.stim_on_s / DT_S)
        off = _grid((self.stim_on_s + self.stim_duration_s) / DT_S)
        k = np.arange(n, dtype=float)
        duty = np.clip(np.minimum(k + 1.0, off) - np.maximum(k, on), 0.0, 1.0)
        return duty * self.stim_level

    @property
    def release_tick(self) -> int | None:
        return _tick(self.release_s)


def muscle_stim(recorded: np.ndarray, delay_ticks: int) -> np.ndarray:
    """The STIM that reaches the muscle at each sample: the recorded one ``delay_ticks``
    samples late (0 before the trial: every trial starts unstimulated), as ``Rig.step``
    applies it."""
    if delay_ticks <= 0:
        return recorded
    out = np.zeros_like(recorded)
    out[delay_ticks:] = recorded[:recorded.size - delay_ticks]
    return out


@dataclass
class TrialResult:
    """One simulated trial, arrays per 1 ms sample (SI units; see module docstring)."""
    time_s: np.ndarray
    stim: np.ndarray           # STIM as commanded and recorded (the muscle gets it rig.stim_delay_s later)
    q: np.ndarray
    l_ce_m: np.ndarray
    l_m_m: np.ndarray
    v_m_m_per_s: np.ndarray
    f_mtc_N: np.ndarray
    height_m: np.ndarray
    phase: np.ndarray          # object array of Phase
    mode: Mode
    load_kg: float | None
    length_m: float
    plan: TrialPlan
    variant: Variant
    extensions: Extensions
    lift_off_time_s: float | None
    release_time_s: float | None
    stats: dict = field(default_factory=dict)


@jit
def _run(y, phase, P, flags, stim, release_k, rtol, out, phase_out, stats):
    """Compiled trial loop: out[k] = (q, l_CE, l_m, v_m, F_m, height) at t_k; returns lift-off time."""
    n = stim.shape[0]
    h = 1e-4
    lift_off = np.nan
    for k in range(n):
        if k == release_k and phase == P_HELD:
            phase, lifts = release_phase(y, P, flags)
            if lifts and math.isnan(lift_off):
                lift_off = k / 1000.0
        write_sample(y, phase, P, flags, out, phase_out, k)
        if k == n - 1:
            break
        if k > 0 and stim[k] != stim[k - 1]:
            h = math.copysign(min(abs(h), STIM_STEP_H), h)  # see integrate.STIM_STEP_H
        t0 = k * DT  # the interval [t0, t0 + DT] exactly as Rig.step forms it (same event times)
        phase, h = advance(y, t0, t0 + DT, stim[k], phase, P, flags, h, rtol, stats)
        if not math.isnan(stats[4]) and math.isnan(lift_off):
            lift_off = stats[4]
    return lift_off


@jit
def _run_dense(y, phase, P, flags, stim, release_k, rtol, out, phase_out, stats):
    """Compiled trial loop that steps across sample ticks (dense output between them).

    Integration segments end only where STIM changes and at the release tick; the results
    agree with ``_run`` (one ``advance`` per sample) to the integration tolerance.
    """
    n = stim.shape[0]
    h = 1e-4
    lift_off = np.nan
    write_sample(y, phase, P, flags, out, phase_out, 0)
    k = 0
    if release_k == 0:
        k = -1  # handle a release at tick 0 below
    while True:
        if k == release_k or (k == -1 and release_k == 0):
            if k == -1:
                k = 0
            if phase == P_HELD:
                phase, lifts = release_phase(y, P, flags)
                if lifts and math.isnan(lift_off):
                    lift_off = k / 1000.0
                write_sample(y, phase, P, flags, out, phase_out, k)
        if k >= n - 1:
            break
        kb = k + 1
        while kb < n - 1 and stim[kb] == stim[k] and kb != release_k:
            kb += 1
        if k > 0 and stim[k] != stim[k - 1]:
            h = math.copysign(min(abs(h), STIM_STEP_H), h)
        phase, h, kn = advance_sampled(y, k * DT, kb * DT, stim[k], phase, P, flags, h, rtol, stats,
                                       DT, out, phase_out, k + 1)
        if not math.isnan(stats[4]) and math.isnan(lift_off):
            lift_off = stats[4]
        if kn <= kb:  # the last sample of the segment sits on its end: write it from y itself
            write_sample(y, phase, P, flags, out, phase_out, kb)
        k = kb
    return lift_off


# Phase by code as an object array: one fancy index per trial instead of a Python loop over
# its samples (that loop was a fifth of the lab's simulation time)
_PHASES = np.array([PHASE_FROM_CODE[c] for c in range(len(PHASE_FROM_CODE))], dtype=object)


def _result(rig: Rig, plan: TrialPlan, stim: np.ndarray, out: np.ndarray, phases: np.ndarray,
            lift_off: float | None, stats: dict) -> TrialResult:
    n = plan.n_samples
    skipped = phases == SKIP
    if n and ((phases == -1).any() or phases.max() > 3 or (phases < SKIP).any()):
        raise RuntimeError("simulate_trial: some samples were not written (integration did not reach them)")
    phase = _PHASES[np.maximum(phases, 0)]
    if skipped.any():
        phase[skipped] = None
    return TrialResult(
        time_s=np.arange(n) / SAMPLE_RATE_HZ, stim=stim, q=out[:, 0].copy(), l_ce_m=out[:, 1].copy(),
        l_m_m=out[:, 2].copy(), v_m_m_per_s=out[:, 3].copy(), f_mtc_N=out[:, 4].copy(),
        height_m=out[:, 5].copy(), phase=phase,
        mode=rig.mode, load_kg=rig.load_kg, length_m=rig.length_m, plan=plan, variant=rig.variant,
        extensions=rig.extensions, lift_off_time_s=lift_off,
        release_time_s=(plan.release_tick / SAMPLE_RATE_HZ if plan.release_tick is not None
                        and rig.mode is Mode.QUICK_RELEASE else None),
        stats=stats)


def simulate_trial(config: Config, mode, plan: TrialPlan | None = None, *, load_kg: float | None = None,
                   length_m: float | None = None, variant=Variant.NONE, extensions: Extensions = Extensions(),
                   rtol: float = DEFAULT_RTOL, dense: bool = True, samples: np.ndarray | None = None
                   ) -> TrialResult:
    """Simulate one trial on the rig; plan defaults to the paper's protocol for the mode.

    The release of ``plan`` applies in quick-release mode only (concentric trials start
    released, isometric ones are clamped). ``dense=True`` (default) steps across sample
    ticks and samples the dense output, several times cheaper; ``dense=False`` advances one
    sample at a time exactly as ``Rig.step`` does (identical numbers to the stepper).
    ``samples`` (dense only): the sample indices the caller reads (clipped to the record);
    the others need not be computed: NaN in every trace, phase None (a few, at segment
    ends, may be written). The integration steps do not depend on it: the samples it
    writes are those of a full run, bit for bit.
    """
    rig = Rig(config, mode, load_kg=load_kg, length_m=length_m, variant=variant, extensions=extensions, rtol=rtol)
    plan = plan if plan is not None else TrialPlan.default(rig.mode, config.protocol)
    recorded = plan.stim_array()
    stim = muscle_stim(recorded, rig.stim_delay_ticks)
    n = plan.n_samples
    out = np.empty((n, 6))
    phases = np.full(n, -1, dtype=np.int64)
    if samples is not None:
        if not dense:
            raise ValueError("simulate_trial: samples needs dense=True (the stepper writes every sample)")
        out.fill(np.nan)
        phases.fill(SKIP)
        phases[np.minimum(np.asarray(samples, dtype=np.int64), n - 1)] = -1
    stats = np.zeros(6)
    rk = plan.release_tick if (rig.mode is Mode.QUICK_RELEASE and plan.release_tick is not None) else -1
    loop = _run_dense if dense else _run
    lift = loop(rig.y, rig._phase, rig.P, rig.flags, stim, rk, rig.rtol, out, phases, stats)
    info = {"rhs_evaluations": int(stats[0]), "steps": int(stats[1]), "rejected": int(stats[2]),
            "rosenbrock_steps": int(stats[3])}
    return _result(rig, plan, recorded, out, phases, None if math.isnan(lift) else float(lift), info)


def simulate_trial_scipy(config: Config, mode, plan: TrialPlan | None = None, *, load_kg: float | None = None,
                         length_m: float | None = None, variant=Variant.NONE,
                         extensions: Extensions = Extensions(), method: str = "Radau", rtol: float = 1e-8,
                         atol: float | None = None) -> TrialResult:
    """The same trial through ``scipy.integrate.solve_ivp`` on the same rhs (reference solver).

    Integrates sample by sample with terminal events for lift-off and landing, like
    ``advance``; atol defaults to rtol times the error scale of ``integrate.SCALE``.
    """
    from .integrate import SCALE
    rig = Rig(config, mode, load_kg=load_kg, length_m=length_m, variant=variant, extensions=extensions)
    plan = plan if plan is not None else TrialPlan.default(rig.mode, config.protocol)
    recorded = plan.stim_array()
    stim = muscle_stim(recorded, rig.stim_delay_ticks)
    n = plan.n_samples
    P, flags = rig.P, rig.flags
    y = rig.y.copy()
    phase = rig._phase
    atol_v = SCALE * rtol if atol is None else np.full(4, atol)
    out = np.empty((n, 6))
    phases = np.empty(n, dtype=np.int64)
    rk = plan.release_tick if rig.mode is Mode.QUICK_RELEASE else None
    lift_off = None
    nfev = 0
    dy = np.empty(4)

    for k in range(n):
        if rk is not None and k == rk and phase == P_HELD:
            phase, lifts = release_phase(y, P, flags)
            if lifts and lift_off is None:
                lift_off = k / SAMPLE_RATE_HZ
        xdot = y[3] if phase == P_FREE else 0.0
        q, l_m, ldot_m, v_ce, F_m, F_ce = kinetics(y[0], y[1], y[2], xdot, P, flags)
        out[k] = (q, y[1], l_m, ldot_m, F_m, P[X_SUPPORT] - y[2])
        phases[k] = phase
        if k == n - 1:
            break
        t, t1 = k * DT_S, (k + 1) * DT_S
        while t < t1 - 1e-15:
            ph = phase

            def f(_t, yy, ph=ph, s=stim[k]):
                rhs(yy, s, ph, P, flags, dy)
                return dy.copy()

            def ev_lift(_t, yy, ph=ph):
                return lift_off_margin(yy, P, flags) if ph == P_RESTING else -1.0
            ev_lift.terminal, ev_lift.direction = True, 1.0

            def ev_land(_t, yy, ph=ph):
                # 1 nm below the support: a load that has just left it starts at g = 0, where
                # solve_ivp would report the crossing at its own start time over and over
                return yy[2] - P[X_SUPPORT] - 1e-9 if ph == P_FREE else -1.0
            ev_land.terminal, ev_land.direction = True, 1.0

            events = [ev_lift, ev_land] if ph in (P_RESTING, P_FREE) else None
            sol = solve_ivp(f, (t, t1), y, method=method, rtol=rtol, atol=atol_v, events=events)
            nfev += sol.nfev
            y = sol.y[:, -1].copy()
            t = sol.t[-1]
            if sol.status == 1:  # an event fired
                if ph == P_RESTING and len(sol.t_events[0]):
                    phase = P_FREE
                    y[3] = 0.0
                    if lift_off is None:
                        lift_off = float(sol.t_events[0][0])
                elif ph == P_FREE and len(sol.t_events[1]):
                    phase = P_RESTING
                    y[2], y[3] = P[X_SUPPORT], 0.0
                    if lift_off_margin(y, P, flags) > 0.0:
                        phase = P_FREE
            elif sol.status < 0:
                raise RuntimeError(f"solve_ivp({method}) failed at t = {t:.6f} s: {sol.message}")
    return _result(rig, plan, recorded, out, phases, lift_off, {"rhs_evaluations": nfev})
