"""Integration: accuracy against a reference solver, events, and the 1 ms stepper.

- Convergence: the fast integrator (``simulate_trial``: DOPRI5 / Rosenbrock with located
  events) against ``simulate_trial_scipy(method="Radau", rtol=1e-9)`` on the same
  right-hand side, in every variant x mode, on short plans around the interesting part
  (activation rise and relaxation; lift-off and the 19 Hz oscillation; release, flight,
  and the catch of a 100 g load). The quick release with 100 g is the stiff case of
  NOTES.md: the undamped model is driven to F_CE ~ 1.79 F0, next to the eccentric pole.
  Errors are maxima over the record, each quantity scaled by its natural size (l_CE,opt
  for lengths, F_max for force, v_max,0 for velocity, 1 for q).
- Events: lift-off located against an independent integration of the resting phase
  written here from Eqs. 1, 4, 5, 6, 14 (scipy DOP853 at rtol 1e-12); landing and release.
- The stepper ``Rig`` against the batch simulator (same integrator, same ticks).
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from hill_rig_ros.model import (Mode, Phase, Rig, TrialPlan, Variant, load_config, simulate_trial,
                                simulate_trial_scipy)

PLANS = {
    Mode.ISOMETRIC: (TrialPlan(0.0, 0.15, None, 0.3), None),
    Mode.CONCENTRIC: (TrialPlan(0.0, 0.25, None, 0.35), 0.1),
    Mode.QUICK_RELEASE: (TrialPlan(0.0, 0.5, 0.2, 0.45), 0.1),
}
FLOOR = 5e-8   # accuracy of the Radau reference itself (vs DOP853 at rtol 1e-11: ~1e-9..1e-8)


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def scaled_error(a, b):
    return max(np.max(np.abs(a.l_ce_m - b.l_ce_m)) / 0.015, np.max(np.abs(a.l_m_m - b.l_m_m)) / 0.015,
               np.max(np.abs(a.f_mtc_N - b.f_mtc_N)) / 30.0, np.max(np.abs(a.v_m_m_per_s - b.v_m_m_per_s)) / 0.15,
               np.max(np.abs(a.q - b.q)))


# ------------------------------------------------------------------ convergence

@pytest.mark.parametrize("mode", list(Mode))
@pytest.mark.parametrize("variant", list(Variant))
def test_fast_integrator_converges_to_radau_reference(cfg, variant, mode):
    """Default rtol (1e-7) within tolerance of the reference; tightening rtol reduces the error.

    Tolerance at the default rtol: 1e-5, except the light-load quick release of the undamped
    and the parallel-damped model, 2e-4: there the released 100 g load flies on a slack SEE
    and is caught again, and the onset of Eq. 4 at l_SEE,0 ((l - l_SEE,0)^2.5, third
    derivative unbounded) is stepped over rather than located; measured 8e-5 at rtol 1e-7,
    not better than at 1e-6 (see the report of the test session).
    """
    plan, load = PLANS[mode]
    ref = simulate_trial_scipy(cfg, mode, plan, load_kg=load, variant=variant, method="Radau", rtol=1e-9)
    err = {rt: scaled_error(simulate_trial(cfg, mode, plan, load_kg=load, variant=variant, rtol=rt), ref)
           for rt in (1e-5, 1e-7, 1e-9)}
    bouncing = mode is Mode.QUICK_RELEASE and variant in (Variant.NONE, Variant.PARALLEL_DAMPING)
    assert err[1e-7] < (2e-4 if bouncing else 1e-5)
    assert err[1e-9] <= max(0.1 * err[1e-5], FLOOR)
    assert err[1e-9] < 5e-6
    # same phase sequence and event times
    assert [p.value for p in ref.phase] == [p.value for p in
                                            simulate_trial(cfg, mode, plan, load_kg=load, variant=variant).phase]


def test_stiff_case_reaches_eccentric_pole_region(cfg):
    """The quick release with 100 g in the undamped model really is the stiff case: after the
    catch the CE force climbs to ~1.79 F0, next to the pole at F_ecc F0 = 1.8 F0, where
    dVdF_ecc = 4.5e4 m/(s N) (NOTES.md); the convergence test above covers this plan."""
    plan, load = PLANS[Mode.QUICK_RELEASE]
    r = simulate_trial(cfg, Mode.QUICK_RELEASE, plan, load_kg=load, variant=Variant.NONE)
    m = cfg.muscle
    l_se = r.l_m_m - r.l_ce_m
    d = l_se - m.l_SEE0_m
    F_see = np.where(d < 0, 0.0, m.K_SEE_nl * np.clip(d, 0, None) ** m.nu_SEE)   # stays below 60 N
    F_pee = np.where(r.l_ce_m < m.l_PEE0_m, 0.0, m.K_PEE * np.clip(r.l_ce_m - m.l_PEE0_m, 0, None) ** m.nu_PEE)
    x = r.l_ce_m / m.l_CE_opt_m - 1
    fi = np.where(x < 0, np.exp(-np.abs(x / m.dW_asc) ** m.nu_CE_asc), np.exp(-np.abs(x / m.dW_des) ** m.nu_CE_des))
    ratio = (F_see - F_pee) / (m.F_max_N * r.q * fi)
    assert ratio.max() > 1.7
    assert np.all(np.isfinite(r.f_mtc_N)) and r.f_mtc_N.max() < 60.0


# ------------------------------------------------------------------ lift-off

def _independent_lift_off(cfg, load):
    """Lift-off time of the undamped model from Eqs. 1, 4, 5, 6, 14, integrated here.

    The load rests on its support, so l_m = 0.97 l_m,0 is fixed and l_CE obeys Eq. 6 with
    F_CE = F_SEE - F_PEE (Eq. 3) and q(t) = q0 + 1 - exp(-t / tau_q) (Eq. 1, STIM = 1 from t = 0);
    lift-off is where F_SEE reaches m g.
    """
    m = cfg.muscle
    x0 = 0.97 * cfg.rig.l_m0_m
    nu = m.dU_SEE_nll / m.dU_SEE_l
    K_see = m.dF_SEE0_N / (m.dU_SEE_nll * m.l_SEE0_m) ** nu
    l_pee0 = m.L_PEE0 * m.l_CE_opt_m
    K_pee = m.F_max_N / (m.l_CE_opt_m * (m.dW_des + 1 - m.L_PEE0)) ** m.nu_PEE

    def F_see(l_ce):
        return K_see * max(x0 - l_ce - m.l_SEE0_m, 0.0) ** nu

    def F_pee(l_ce):
        return K_pee * max(l_ce - l_pee0, 0.0) ** m.nu_PEE

    def fisom(l_ce):
        x = l_ce / m.l_CE_opt_m - 1
        return math.exp(-abs(x / (m.dW_asc if x < 0 else m.dW_des)) ** (m.nu_CE_asc if x < 0 else m.nu_CE_des))

    q0 = m.q0
    l_init = brentq(lambda l: F_see(l) - F_pee(l) - q0 * m.F_max_N * fisom(l), 0.5 * m.l_CE_opt_m,
                    1.2 * m.l_CE_opt_m, xtol=1e-16, rtol=1e-15)

    def rhs(t, y):
        l = y[0]
        q = q0 + 1.0 - math.exp(-t / m.tau_q_s)
        a0 = q * fisom(l)
        A = m.A_rel0 * (1.0 if l < m.l_CE_opt_m else fisom(l)) * (1 + 3 * q) / 4
        B = m.B_rel0_per_s * (3 + 4 * q) / 7
        f = (F_see(l) - F_pee(l)) / m.F_max_N
        assert f <= a0 * (1 + 1e-9)   # concentric branch while resting
        return [B * m.l_CE_opt_m * (1 - (a0 + A) / (f + A))]

    def lift(t, y):
        return F_see(y[0]) - load * cfg.rig.g_m_per_s2
    lift.terminal, lift.direction = True, 1
    sol = solve_ivp(rhs, (0.0, 0.5), [l_init], method="DOP853", rtol=1e-12, atol=1e-16, events=lift,
                    dense_output=True)
    return float(sol.t_events[0][0]), lambda t: F_see(float(sol.sol(t)[0]))


@pytest.mark.parametrize("dense", [True, False])
def test_passively_lifted_load_agrees_with_the_reference(cfg, dense):
    """A 100 g load on a long MTC with a short PEE (L_PEE0 0.91 of Table 2) rises on the
    passive force before the (late) stimulation: the MTC shortens faster than v_max of the
    barely active CE, so Eq. 3 asks for F_CE < 0. With the continuation of Sect. 2.2.3 read
    literally (dl_CE/dt = dVdF_con F_CE, a jump of v_max at F_CE = 0) the integrators
    disagreed by 350 um here; continued from Eq. 6's -v_max they agree to < 0.1 count."""
    c = cfg.replace_muscle(L_PEE0=0.91 * cfg.muscle.L_PEE0)
    plan = TrialPlan(0.01, 0.3, None, 0.2)
    ref = simulate_trial_scipy(c, Mode.CONCENTRIC, plan, load_kg=0.1, length_m=0.0605, rtol=1e-9)
    assert ref.height_m[9] > 1e-6                                  # it does rise before the stimulation
    r = simulate_trial(c, Mode.CONCENTRIC, plan, load_kg=0.1, length_m=0.0605, dense=dense)
    assert np.max(np.abs(r.height_m - ref.height_m)) < 0.5e-6      # m; an encoder count is 5 um


@pytest.mark.parametrize("load", [0.1, 1.8])
def test_lift_off_located_at_force_equal_weight(cfg, load):
    t_ref, force_at = _independent_lift_off(cfg, load)
    r = simulate_trial(cfg, Mode.CONCENTRIC, TrialPlan(0.0, 0.3, None, 0.3), load_kg=load)
    assert r.lift_off_time_s == pytest.approx(t_ref, abs=2e-9)   # measured 1.5e-10 s
    # the independent solution's SEE force at the located time is the weight (dF/dt ~ 1e2 N/s)
    assert force_at(r.lift_off_time_s) == pytest.approx(load * cfg.rig.g_m_per_s2, abs=1e-6)
    # the paper: lift-off at q ~ 0.5 (100 g) and ~ 0.99 (1800 g), i.e. not on a sample tick
    k = int(math.floor(r.lift_off_time_s / 1e-3))
    assert r.phase[k] is Phase.RESTING and r.phase[k + 1] is Phase.FREE
    mg = load * cfg.rig.g_m_per_s2
    assert r.f_mtc_N[k] < mg < r.f_mtc_N[k + 1]
    assert r.height_m[k] == 0.0 and r.height_m[k + 1] > 0.0


@pytest.mark.parametrize("variant", list(Variant))
def test_lift_off_time_agrees_with_reference_event(cfg, variant):
    plan = TrialPlan(0.0, 0.05, None, 0.05)
    ref = simulate_trial_scipy(cfg, Mode.CONCENTRIC, plan, load_kg=0.1, variant=variant, rtol=1e-10)
    r = simulate_trial(cfg, Mode.CONCENTRIC, plan, load_kg=0.1, variant=variant)
    assert r.lift_off_time_s == pytest.approx(ref.lift_off_time_s, abs=1e-8)


def test_stepper_margin_changes_sign_at_lift_off(cfg):
    rig = Rig(cfg, Mode.CONCENTRIC, load_kg=0.4)
    mg = 0.4 * cfg.rig.g_m_per_s2
    before = rig.sample
    while not rig.lifted_off:
        before = rig.sample
        after = rig.step(1.0)
    assert before.t_s < rig.lift_off_time_s < after.t_s
    assert before.f_mtc_N < mg < after.f_mtc_N
    assert before.phase is Phase.RESTING and after.phase is Phase.FREE


# ------------------------------------------------------------------ landing

@pytest.mark.parametrize("variant", list(Variant))
@pytest.mark.parametrize("load", [0.1, 1.8])
def test_load_never_goes_below_support(cfg, variant, load):
    """Stimulation stops early; the load sinks back and must land on its support, not pass it."""
    plan = TrialPlan(0.0, 0.15 if load < 1 else 0.3, None, 0.8)
    r = simulate_trial(cfg, Mode.CONCENTRIC, plan, load_kg=load, variant=variant)
    assert r.lift_off_time_s is not None
    assert r.height_m.min() >= -1e-12
    resting = np.array([p is Phase.RESTING for p in r.phase])
    assert np.all(r.height_m[resting] == 0.0)
    # a resting load carries at most its weight (otherwise it would have lifted off)
    assert np.all(r.f_mtc_N[resting] <= load * cfg.rig.g_m_per_s2 + 1e-9)


@pytest.mark.parametrize("load", [0.1, 1.8])
def test_undamped_load_lands_and_stays(cfg, load):
    plan = TrialPlan(0.0, 0.15 if load < 1 else 0.3, None, 0.8)
    r = simulate_trial(cfg, Mode.CONCENTRIC, plan, load_kg=load, variant=Variant.NONE)
    codes = [p.value for p in r.phase]
    first_free = codes.index("free")
    landed = first_free + codes[first_free:].index("resting")
    assert set(codes[landed:]) == {"resting"}
    assert r.height_m[landed - 1] > 0.0 and r.height_m[landed] == 0.0


def test_quick_release_light_load_stays_above_support(cfg):
    plan, load = PLANS[Mode.QUICK_RELEASE]
    r = simulate_trial(cfg, Mode.QUICK_RELEASE, plan, load_kg=load, variant=Variant.NONE)
    assert r.height_m.min() >= -1e-12


def test_released_load_with_falling_force_lands_on_support(cfg):
    # hold 100 ms of stimulation, release at 150 ms while the force decays through m g + 10 mN
    held = simulate_trial(cfg, Mode.QUICK_RELEASE, TrialPlan(0.0, 0.1, None, 0.16), load_kg=1.0)
    load = (held.f_mtc_N[150] - 0.01) / cfg.rig.g_m_per_s2
    r = simulate_trial(cfg, Mode.QUICK_RELEASE, TrialPlan(0.0, 0.1, 0.15, 0.3), load_kg=load)
    assert r.phase[150] is Phase.FREE            # released with F > m g, as planned
    assert r.height_m.min() >= -1e-12
    assert r.phase[-1] is Phase.RESTING and r.height_m[-1] == 0.0   # back on its support


def test_reference_solver_handles_release_with_falling_force(cfg, monkeypatch):
    import hill_rig_ros.model.trial as trial_mod
    calls = [0]
    real = trial_mod.solve_ivp

    def counted(*args, **kwargs):   # a 0.2 s trial needs ~200 calls plus a few per event
        calls[0] += 1
        if calls[0] > 2000:
            raise RuntimeError("simulate_trial_scipy makes no progress")
        return real(*args, **kwargs)
    monkeypatch.setattr(trial_mod, "solve_ivp", counted)
    held = simulate_trial(cfg, Mode.QUICK_RELEASE, TrialPlan(0.0, 0.1, None, 0.16), load_kg=1.0)
    load = (held.f_mtc_N[150] - 0.01) / cfg.rig.g_m_per_s2
    plan = TrialPlan(0.0, 0.1, 0.15, 0.2)
    ref = simulate_trial_scipy(cfg, Mode.QUICK_RELEASE, plan, load_kg=load, rtol=1e-8)
    fast = simulate_trial(cfg, Mode.QUICK_RELEASE, plan, load_kg=load)
    assert ref.height_m.min() >= -1e-12
    assert scaled_error(fast, ref) < 1e-5


# ------------------------------------------------------------------ quick-release timing

@pytest.mark.parametrize("release_s,tick", [(0.2, 200), (0.2004, 200), (0.2006, 201)])
def test_quick_release_exactly_at_planned_tick(cfg, release_s, tick):
    r = simulate_trial(cfg, Mode.QUICK_RELEASE, TrialPlan(0.0, 0.4, release_s, 0.3), load_kg=0.4)
    assert r.release_time_s == pytest.approx(tick * 1e-3, abs=1e-15)
    assert r.lift_off_time_s == pytest.approx(tick * 1e-3, abs=1e-15)
    assert all(p is Phase.HELD for p in r.phase[:tick])
    assert all(p is Phase.FREE for p in r.phase[tick:])
    assert np.all(r.height_m[:tick + 1] == 0.0) and np.all(r.v_m_m_per_s[:tick + 1] == 0.0)
    assert r.height_m[tick + 1] > 0.0
    # held isometrically until then: the force never dropped while held
    assert np.all(np.diff(r.f_mtc_N[:tick + 1]) >= -1e-12)


def test_quick_release_load_too_heavy_rests_on_support(cfg):
    # held force at 0.2 s is < 27.7 N; 3 kg weighs 29.4 N: after release the load stays resting
    r = simulate_trial(cfg, Mode.QUICK_RELEASE, TrialPlan(0.0, 0.4, 0.2, 0.3), load_kg=3.0)
    assert r.lift_off_time_s is None
    assert all(p is Phase.RESTING for p in r.phase[200:])
    assert np.all(r.height_m == 0.0)


# ------------------------------------------------------------------ stepper vs batch simulator

def _step_through(cfg, mode, plan, load, variant):
    rig = Rig(cfg, mode, load_kg=load, variant=variant)
    stim = plan.stim_array()
    samples = [rig.sample]
    for k in range(plan.n_samples - 1):
        rig.step(stim[k])
        if mode is Mode.QUICK_RELEASE and rig.k == plan.release_tick:
            rig.release()
        samples.append(rig.sample)
    return rig, samples


@pytest.mark.parametrize("mode", list(Mode))
@pytest.mark.parametrize("variant", list(Variant))
def test_rig_stepper_reproduces_simulate_trial(cfg, variant, mode):
    plan = TrialPlan(0.0, 0.3, 0.15 if mode is Mode.QUICK_RELEASE else None, 0.4)
    load = None if mode is Mode.ISOMETRIC else 0.2
    # dense=False advances one sample per call exactly as Rig.step does: same numbers
    r = simulate_trial(cfg, mode, plan, load_kg=load, variant=variant, dense=False)
    rig, samples = _step_through(cfg, mode, plan, load, variant)
    # the default dense run steps across ticks: another solution of the same ODE at the same
    # rtol, so it may differ by the sum of two global errors (each < 1e-5 scaled, see the
    # convergence test)
    rd = simulate_trial(cfg, mode, plan, load_kg=load, variant=variant)
    for attr, scale in (("q", 1.0), ("l_ce_m", 0.015), ("l_m_m", 0.06), ("v_m_m_per_s", 0.15),
                        ("f_mtc_N", 30.0), ("height_m", 0.01)):
        got = np.array([getattr(s, attr) for s in samples])
        assert np.max(np.abs(got - getattr(r, attr))) <= 1e-9 * scale, attr
        assert np.max(np.abs(got - getattr(rd, attr))) <= 2e-5 * scale, attr
    assert list(rd.phase) == list(r.phase)
    assert [s.phase for s in samples] == list(r.phase)
    assert [s.k for s in samples] == list(range(plan.n_samples))
    assert [s.t_s for s in samples] == pytest.approx(list(r.time_s), abs=1e-15)
    if r.lift_off_time_s is None:
        assert rig.lift_off_time_s is None
    else:
        assert rig.lift_off_time_s == pytest.approx(r.lift_off_time_s, abs=1e-12)


def test_rig_reset_restarts_identically(cfg):
    rig = Rig(cfg, Mode.CONCENTRIC, load_kg=0.1, variant=Variant.SERIAL_DAMPING_FORCE_DEPENDENT)
    s0 = rig.sample
    first = [rig.step(1.0) for _ in range(80)]
    again = rig.reset()
    assert again == s0 and rig.k == 0 and rig.t_s == 0.0 and not rig.lifted_off and rig.lift_off_time_s is None
    second = [rig.step(1.0) for _ in range(80)]
    assert second == first


# ------------------------------------------------------------------ trigger semantics

def test_isometric_release_refused(cfg):
    rig = Rig(cfg, Mode.ISOMETRIC)
    assert rig.phase is Phase.CLAMPED
    with pytest.raises(ValueError, match="isometric"):
        rig.release()
    rig.hold()                                   # no-op when clamped
    assert rig.phase is Phase.CLAMPED


def test_release_when_nothing_held_refused(cfg):
    rig = Rig(cfg, Mode.CONCENTRIC, load_kg=0.1)
    assert rig.phase is Phase.RESTING
    with pytest.raises(ValueError, match="nothing is held"):
        rig.release()
    qr = Rig(cfg, Mode.QUICK_RELEASE, load_kg=0.1)
    assert qr.phase is Phase.HELD
    qr.release()
    with pytest.raises(ValueError, match="nothing is held"):
        qr.release()


def test_concentric_hold_and_release(cfg):
    """Electromagnet in concentric mode: a held load does not lift even when the MTC pulls
    harder than its weight; released, it lifts off at once; held in flight it stays put."""
    load = 0.1
    mg = load * cfg.rig.g_m_per_s2
    rig = Rig(cfg, Mode.CONCENTRIC, load_kg=load)
    rig.hold()
    assert rig.phase is Phase.HELD and rig.held
    for _ in range(40):
        s = rig.step(1.0)
    assert s.f_mtc_N > 2 * mg and s.height_m == 0.0 and not rig.lifted_off
    rig.release()
    assert rig.phase is Phase.FREE and rig.lifted_off
    assert rig.lift_off_time_s == pytest.approx(0.040, abs=1e-15)
    for _ in range(10):
        s = rig.step(1.0)
    assert s.height_m > 0.0
    rig.hold()                                    # catch it in flight
    h = rig.sample.height_m
    assert rig.sample.v_m_m_per_s == 0.0
    for _ in range(20):
        s = rig.step(1.0)
        assert s.height_m == h and s.phase is Phase.HELD
    rig.release()                                 # above its support: free again
    assert rig.phase is Phase.FREE


def test_release_of_plan_applies_in_quick_release_only(cfg):
    with_release = TrialPlan(0.0, 0.2, 0.1, 0.2)
    without = TrialPlan(0.0, 0.2, None, 0.2)
    a = simulate_trial(cfg, Mode.CONCENTRIC, with_release, load_kg=0.2)
    b = simulate_trial(cfg, Mode.CONCENTRIC, without, load_kg=0.2)
    assert a.release_time_s is None and np.array_equal(a.height_m, b.height_m)
    held = simulate_trial(cfg, Mode.QUICK_RELEASE, without, load_kg=0.2)   # never released
    assert held.release_time_s is None and held.lift_off_time_s is None
    assert all(p is Phase.HELD for p in held.phase) and np.all(held.height_m == 0.0)


@pytest.mark.parametrize("mode, variant, load", [(Mode.ISOMETRIC, Variant.NONE, None),
                                                 (Mode.QUICK_RELEASE, Variant.SERIAL_DAMPING_FORCE_DEPENDENT, 0.1),
                                                 (Mode.CONCENTRIC, Variant.PARALLEL_DAMPING, 0.05)])
def test_a_trial_simulated_at_some_samples_gives_those_of_the_full_run(cfg, mode, variant, load):
    # the samples asked for are the full run's, bit for bit (the steps do not depend on the
    # output samples); the others are not values
    full = simulate_trial(cfg, mode, load_kg=load, variant=variant)
    n = full.time_s.size
    want = np.arange(n // 3, n + 5, 3)          # some past the end: clipped, as the lab reads them
    part = simulate_trial(cfg, mode, load_kg=load, variant=variant, samples=want)
    k = np.minimum(want, n - 1)
    for name in ("q", "l_ce_m", "l_m_m", "v_m_m_per_s", "f_mtc_N", "height_m"):
        a, b = getattr(full, name), getattr(part, name)
        assert np.array_equal(a[k], b[k]), name
        # the rest: not values, but for the start and the ends of integration segments
        # (onset, end of stimulation, release: a handful)
        rest = np.setdiff1d(np.arange(n), k)
        assert np.isfinite(b[rest]).sum() <= 5, name
    assert list(part.phase[k]) == list(full.phase[k])
    assert sum(p is not None for p in part.phase[np.setdiff1d(np.arange(n), k)]) <= 5
    assert part.lift_off_time_s == full.lift_off_time_s
    assert part.stats == full.stats
