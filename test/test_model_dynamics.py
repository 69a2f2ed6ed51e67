"""Dynamics of the simulated rig: activation, limit relations, force balances, Newton's law.

Independent references used here:
- Eq. 1 is linear in q for constant STIM: q(t) = q0 + S/k + (q(t_on) - q0 - S/k) exp(-k (t - t_on) / tau_q)
  with k = S (1 - beta_q) + beta_q (derived here); with beta_q = 1 and STIM = 1 it settles
  at 1 + q0 (NOTES.md), not at 1.
- Limit relations of Sect. 2.2.6 / 2.2.4-2.2.5: R_SE = 1 is constant serial damping with
  d_SE = d_SE,max; vanishing damping is the undamped model.
- Force balances Eqs. 16, 21, 23 recomputed from the recorded states with the paper's
  element functions written out in this file (Eqs. 4, 5, 8, 9, 12-14, 17), with velocities
  from 5-point central differences of the 1 ms records. Their truncation error is
  h^4 / 30 |d^5 l / dt^5|; for the 19 Hz load oscillation (v ~ 0.1 m/s) that is ~1e-6 m/s,
  i.e. ~1e-3 N through the Hill slope dF/dv ~ 2e3 Ns/m, so the tolerance is 3e-3 N
  (1e-4 F_max). Samples whose stencil straddles an event (stimulation switch, lift-off,
  release, landing), where the derivatives jump, are left out.
"""

import dataclasses
import math

import numpy as np
import pytest

from hill_rig_ros.model import Mode, Phase, TrialPlan, Variant, load_config, simulate_trial
from hill_rig_ros.model import mechanics as mech

H = 1e-3   # s, sample interval


@pytest.fixture(scope="module")
def cfg():
    return load_config()


# ------------------------------------------------------------------ the paper's elements, written out

class Paper:
    """Eqs. 4, 5, 8, 9, 12-14, 17 of Günther et al. (2007), vectorised, from the Table 2 inputs."""

    def __init__(self, m):
        self.m = m
        self.nu_see = m.dU_SEE_nll / m.dU_SEE_l
        self.K_see = m.dF_SEE0_N / (m.dU_SEE_nll * m.l_SEE0_m) ** self.nu_see
        self.K_see_l = m.dF_SEE0_N / (m.dU_SEE_l * m.l_SEE0_m)
        self.l_pee0 = m.L_PEE0 * m.l_CE_opt_m
        self.K_pee = m.F_PEE * m.F_max_N / (m.l_CE_opt_m * (m.dW_des + 1 - m.L_PEE0)) ** m.nu_PEE
        self.d_se_max = m.D_SE * m.F_max_N * m.A_rel0 / (m.l_CE_opt_m * m.B_rel0_per_s)

    def F_see(self, l_se):
        m = self.m
        d = np.asarray(l_se) - m.l_SEE0_m
        nll = m.dU_SEE_nll * m.l_SEE0_m
        return np.where(d < 0, 0.0, np.where(d < nll, self.K_see * np.clip(d, 0, None) ** self.nu_see,
                                             m.dF_SEE0_N + self.K_see_l * (d - nll)))

    def F_pee(self, l_ce):
        d = np.asarray(l_ce) - self.l_pee0
        return np.where(d < 0, 0.0, self.K_pee * np.clip(d, 0, None) ** self.m.nu_PEE)

    def F_isom(self, l_ce):
        m = self.m
        x = np.asarray(l_ce) / m.l_CE_opt_m - 1
        return np.where(x < 0, np.exp(-np.abs(x / m.dW_asc) ** m.nu_CE_asc), np.exp(-np.abs(x / m.dW_des) ** m.nu_CE_des))

    def F_ce(self, v_ce, l_ce, q):
        """Eq. 17 with Eqs. 8, 9, 12, 13."""
        m = self.m
        fi = self.F_isom(l_ce)
        A = m.A_rel0 * np.where(np.asarray(l_ce) < m.l_CE_opt_m, 1.0, fi) * (1 + 3 * np.asarray(q)) / 4
        B = m.B_rel0_per_s * (3 + 4 * np.asarray(q)) / 7
        return m.F_max_N * ((q * fi + A) / (1 - v_ce / (B * m.l_CE_opt_m)) - A)


def d5(y):
    """5-point central difference (1 ms spacing); nan at the two samples of each end."""
    d = np.full(y.shape, np.nan)
    d[2:-2] = (y[:-4] - 8 * y[1:-3] + 8 * y[3:-1] - y[4:]) / (12 * H)
    return d


def smooth_mask(r, extra_events_s=()):
    """True where a 5-point stencil around sample k sees no event and one phase only."""
    n = r.time_s.size
    ok = np.zeros(n, bool)
    ok[2:-2] = True
    ev = [r.plan.stim_on_s, r.plan.stim_on_s + r.plan.stim_duration_s, *extra_events_s]
    if r.lift_off_time_s is not None:
        ev.append(r.lift_off_time_s)
    if r.release_time_s is not None:
        ev.append(r.release_time_s)
    for t in ev:
        ok &= np.abs(r.time_s - t) > 2.5 * H
    codes = np.array([p.value for p in r.phase])
    for s in (-2, -1, 1, 2):
        same = np.ones(n, bool)
        same[max(0, -s):n - max(0, s)] = codes[max(0, -s):n - max(0, s)] == codes[max(0, s):n - max(0, -s)]
        ok &= same
    return ok


# ------------------------------------------------------------------ Eq. 1 activation

def q_analytic(t, t_on, t_off, S, tau, beta, q0):
    """Eq. 1 for a stimulation pulse of level S from t_on to t_off, starting at rest (q0)."""
    k = S * (1 - beta) + beta
    q = np.full(t.shape, q0)
    on = (t > t_on) & (t <= t_off)
    q[on] = q0 + S / k * (1 - np.exp(-k * (t[on] - t_on) / tau))
    q_off = q0 + S / k * (1 - math.exp(-k * (t_off - t_on) / tau))
    after = t > t_off
    q[after] = q0 + (q_off - q0) * np.exp(-beta * (t[after] - t_off) / tau)
    return q


def test_activation_matches_analytic_solution_default_parameters(cfg):
    plan = TrialPlan(stim_on_s=0.1, stim_duration_s=0.2, release_s=None, duration_s=0.5)
    r = simulate_trial(cfg, Mode.ISOMETRIC, plan)
    qa = q_analytic(r.time_s, 0.1, 0.3, 1.0, 1 / 40, 1.0, 1e-4)
    assert np.max(np.abs(r.q - qa)) < 1e-6
    assert np.all(r.q[:101] == pytest.approx(1e-4, abs=1e-15))     # rests at q0 before onset


def test_activation_matches_analytic_solution_beta_and_partial_stimulation(cfg):
    # beta_q != 1 makes Eq. 1 depend on STIM in its rate: k = S (1 - beta) + beta
    c = cfg.replace_muscle(beta_q=0.5, tau_q_s=0.03)
    plan = TrialPlan(stim_on_s=0.05, stim_duration_s=0.15, release_s=None, duration_s=0.4, stim_level=0.6)
    r = simulate_trial(c, Mode.CONCENTRIC, plan, load_kg=0.1, variant=Variant.SERIAL_DAMPING_FORCE_DEPENDENT)
    qa = q_analytic(r.time_s, 0.05, 0.2, 0.6, 0.03, 0.5, 1e-4)
    assert np.max(np.abs(r.q - qa)) < 1e-6


def test_stimulation_between_ticks_has_the_duty_fraction_and_the_exact_integral():
    # onset 50.4 ms, end 150.7 ms: interval 50 is on for 0.6 of it, interval 150 for 0.7
    s = TrialPlan(0.0504, 0.1003, None, 0.3, stim_level=0.8).stim_array()
    assert s[50] == pytest.approx(0.6 * 0.8) and s[150] == pytest.approx(0.7 * 0.8)
    assert np.all(s[51:150] == 0.8) and np.all(s[:50] == 0.0) and np.all(s[151:] == 0.0)
    assert s.sum() * H == pytest.approx(0.1003 * 0.8, rel=1e-12)
    # times on the grid switch at exactly one tick, also where t / 1 ms is not an integer in floating point
    g = TrialPlan(0.1, 0.2, None, 0.5).stim_array()
    assert set(np.unique(g)) == {0.0, 1.0} and np.flatnonzero(g)[[0, -1]].tolist() == [100, 299]


@pytest.mark.parametrize("frac", [0.25, 0.5, 0.8])
def test_activation_after_an_onset_between_ticks_matches_the_analytic_solution(cfg, frac):
    # Eq. 1 is linear in STIM (beta_q = 1), so the duty-fraction input's error is the
    # response to an input difference of zero integral and first moment f (1 - f) / 2 ms^2:
    # at most 1/8 ms^2 * (1 / tau_q)^2 = 2e-4 for tau_q = 25 ms; rounding the onset to a
    # tick would miss by up to 0.5 ms / tau_q = 2e-2
    t_on = 0.1 + frac * H
    r = simulate_trial(cfg, Mode.ISOMETRIC, TrialPlan(t_on, 0.2, None, 0.5))
    qa = q_analytic(r.time_s, t_on, t_on + 0.2, 1.0, 1 / 40, 1.0, 1e-4)
    assert np.max(np.abs(r.q - qa)) < 2.5e-4
    rounded = q_analytic(r.time_s, round(t_on / H) * H, round(t_on / H) * H + 0.2, 1.0, 1 / 40, 1.0, 1e-4)
    assert np.max(np.abs(rounded - qa)) > 4 * np.max(np.abs(r.q - qa))


def test_activation_steady_state_is_one_plus_q0(cfg):
    # NOTES.md: with beta_q = 1, Eq. 1 has its fixed point at q = 1 + q0 > 1
    r = simulate_trial(cfg, Mode.ISOMETRIC, TrialPlan(0.0, 0.8, None, 0.8))
    assert r.q[-1] == pytest.approx(1.0 + 1e-4, abs=1e-9)
    assert r.q[-1] > 1.0
    assert np.all(np.diff(r.q) >= 0)


@pytest.mark.parametrize("k", [1.5, -2.0])
def test_length_dependent_activation_scales_both_time_constants_by_the_length_power(cfg, k):
    # Eq. 1 with tau_q (l_CE/l_CE,opt)^-k: along the isometric trajectory (l_CE moves from
    # ~0.9 to ~1.05 l_CE,opt, a factor inside the [0.3, 3] bounds) dq/dt is Eq. 1's rate at
    # that time constant, rise and fall (beta_q = 0.5) alike
    from hill_rig_ros.model import Extensions
    c = cfg.replace_muscle(beta_q=0.5)
    plan = TrialPlan(stim_on_s=0.1, stim_duration_s=0.2, release_s=None, duration_s=0.5)
    r = simulate_trial(c, Mode.ISOMETRIC, plan, extensions=Extensions(activation_length_exponent=k))
    m = c.muscle
    stim = plan.stim_array()[: r.time_s.size]
    # the rate at sample j acts over (t_j, t_j+1]: compare the mean rate to Eq. 1 at the midpoint
    tau = m.tau_q_s * (0.5 * (r.l_ce_m[:-1] + r.l_ce_m[1:]) / m.l_CE_opt_m) ** (-k)
    qm = 0.5 * (r.q[:-1] + r.q[1:])
    s = stim[:-1]
    eq1 = (s - s * (1 - m.beta_q) * (qm - m.q0) - m.beta_q * (qm - m.q0)) / tau
    rate = np.diff(r.q) / H
    moving = np.abs(eq1) > 1.0
    assert moving.sum() > 100
    assert np.max(np.abs(rate[moving] - eq1[moving]) / np.abs(eq1[moving])) < 0.02
    # and it is not Eq. 1 at the constant tau_q: the length factor is several per cent here
    eq1_const = eq1 * tau / m.tau_q_s
    assert np.max(np.abs(rate[moving] - eq1_const[moving]) / np.abs(eq1[moving])) > 0.05
    # k = 0 is Eq. 1 itself, bit for bit
    r0 = simulate_trial(c, Mode.ISOMETRIC, plan, extensions=Extensions(activation_length_exponent=0.0))
    assert np.array_equal(r0.q, simulate_trial(c, Mode.ISOMETRIC, plan).q)


# ------------------------------------------------------------------ limit relations

def _max_rel(a, b):
    """Largest deviation of the trajectories, each quantity scaled by its natural size."""
    return max(np.max(np.abs(a.l_ce_m - b.l_ce_m)) / 0.015, np.max(np.abs(a.l_m_m - b.l_m_m)) / 0.015,
               np.max(np.abs(a.f_mtc_N - b.f_mtc_N)) / 30.0, np.max(np.abs(a.q - b.q)),
               np.max(np.abs(a.v_m_m_per_s - b.v_m_m_per_s)) / 0.15)


@pytest.mark.parametrize("mode,load", [(Mode.ISOMETRIC, None), (Mode.CONCENTRIC, 0.1), (Mode.CONCENTRIC, 1.8),
                                       (Mode.QUICK_RELEASE, 0.4)])
def test_R_SE_one_equals_constant_serial_damping_with_d_SE_max(cfg, mode, load):
    """Sect. 2.2.6: 'In case R_SE = 1 the force-dependency vanishes and we get constant SE-damping'."""
    plan = TrialPlan(0.0, 0.3, 0.15 if mode is Mode.QUICK_RELEASE else None, 0.4)
    fd = simulate_trial(cfg.replace_muscle(R_SE=1.0), mode, plan, load_kg=load,
                        variant=Variant.SERIAL_DAMPING_FORCE_DEPENDENT)
    const = simulate_trial(cfg.replace_muscle(d_SE_N_s_per_m=60.0), mode, plan, load_kg=load,
                           variant=Variant.SERIAL_DAMPING_CONSTANT)
    assert _max_rel(fd, const) < 1e-9
    # and it is a different model from the default R_SE = 0.01 (the comparison can fail)
    if mode is Mode.CONCENTRIC:
        default = simulate_trial(cfg, mode, plan, load_kg=load, variant=Variant.SERIAL_DAMPING_FORCE_DEPENDENT)
        assert _max_rel(default, const) > 1e-3


@pytest.mark.parametrize("load", [0.1, 1.8])
@pytest.mark.parametrize("variant", [Variant.PARALLEL_DAMPING, Variant.SERIAL_DAMPING_CONSTANT,
                                     Variant.SERIAL_DAMPING_FORCE_DEPENDENT, Variant.EXTERNAL_DAMPING])
def test_vanishing_damping_equals_undamped_model(cfg, variant, load):
    """d_PE, d_SE, D_SE, d_ext -> 1e-9: the damped variants reduce to Eq. 6 without damping.

    Stimulation stays on over the record: the concentric trials then stay on the concentric
    branch (F_CE <= F0), where the damped roots continue Eq. 6 exactly (after switching off,
    the undamped model uses the van Soest & Bobbert eccentric branch, the damped roots the
    continuation of Eq. 6, Sect. 2.2.3, so they differ by design). Tolerance 1e-5: the
    integrator works at rtol = 1e-7 and the damping terms are 1e-9 of the forces.
    """
    tiny = 1e-9
    c = dataclasses.replace(cfg, muscle=dataclasses.replace(cfg.muscle, d_PE_N_s_per_m=tiny, d_SE_N_s_per_m=tiny,
                                                            D_SE=tiny),
                            rig=dataclasses.replace(cfg.rig, d_ext_N_s_per_m=tiny))
    plan = TrialPlan(0.0, 0.4, None, 0.4)
    undamped = simulate_trial(cfg, Mode.CONCENTRIC, plan, load_kg=load, variant=Variant.NONE)
    damped = simulate_trial(c, Mode.CONCENTRIC, plan, load_kg=load, variant=variant)
    assert _max_rel(damped, undamped) < 1e-5
    assert damped.lift_off_time_s == pytest.approx(undamped.lift_off_time_s, abs=1e-7)
    # the full damping visibly changes the same trial (so the comparison has power)
    full = simulate_trial(cfg, Mode.CONCENTRIC, plan, load_kg=load, variant=variant)
    assert _max_rel(full, undamped) > 1e-3


# ------------------------------------------------------------------ force balances along trajectories

BALANCE_CASES = [
    (Mode.CONCENTRIC, 0.1, TrialPlan(0.0, 0.25, None, 0.4)),
    (Mode.CONCENTRIC, 1.8, TrialPlan(0.0, 0.3, None, 0.4)),
    (Mode.QUICK_RELEASE, 1.0, TrialPlan(0.0, 0.35, 0.2, 0.4)),
    (Mode.ISOMETRIC, None, TrialPlan(0.05, 0.2, None, 0.4)),
]


def _balance_residual(cfg, variant, r):
    pap = Paper(cfg.muscle)
    v_ce = d5(r.l_ce_m)
    v_m = d5(r.l_m_m)
    F_see = pap.F_see(r.l_m_m - r.l_ce_m)
    F_pee = pap.F_pee(r.l_ce_m)
    F_ce = pap.F_ce(v_ce, r.l_ce_m, r.q)
    if variant is Variant.PARALLEL_DAMPING:          # Eq. 16
        res = F_see - (F_pee + cfg.muscle.d_PE_N_s_per_m * v_ce + F_ce)
        f_m = F_see
    elif variant is Variant.SERIAL_DAMPING_CONSTANT:  # Eq. 21
        f_m = F_see + cfg.muscle.d_SE_N_s_per_m * (v_m - v_ce)
        res = f_m - (F_pee + F_ce)
    else:                                             # Eq. 23
        d = pap.d_se_max * ((1 - cfg.muscle.R_SE) * F_ce / cfg.muscle.F_max_N + cfg.muscle.R_SE)
        f_m = F_see + d * (v_m - v_ce)
        res = f_m - (F_pee + F_ce)
    return res, f_m


@pytest.mark.parametrize("mode,load,plan", BALANCE_CASES, ids=["con100g", "con1800g", "qr1000g", "iso"])
@pytest.mark.parametrize("variant", [Variant.PARALLEL_DAMPING, Variant.SERIAL_DAMPING_CONSTANT,
                                     Variant.SERIAL_DAMPING_FORCE_DEPENDENT])
def test_damped_force_balance_holds_along_trajectory(cfg, variant, mode, load, plan):
    r = simulate_trial(cfg, mode, plan, load_kg=load, variant=variant)
    res, f_m = _balance_residual(cfg, variant, r)
    ok = smooth_mask(r)
    assert ok.sum() > 0.8 * ok.size
    assert np.max(np.abs(res[ok])) < 3e-3
    # the recorded MTC force is the left side of the balance (SEE plus serial damper)
    assert np.max(np.abs(f_m[ok] - r.f_mtc_N[ok])) < 3e-3


@pytest.mark.parametrize("variant", [Variant.PARALLEL_DAMPING, Variant.SERIAL_DAMPING_CONSTANT,
                                     Variant.SERIAL_DAMPING_FORCE_DEPENDENT, Variant.NONE])
def test_rhs_velocity_satisfies_balance_at_recorded_states(cfg, variant):
    """The same balances with dl_CE/dt from the right-hand side at each recorded state (no
    differencing error, so 1e-9 F_max): checks that the recorded states and the rhs agree
    with Eqs. 3, 16, 21, 23 written from the paper."""
    r = simulate_trial(cfg, Mode.CONCENTRIC, TrialPlan(0.0, 0.3, None, 0.35), load_kg=0.1, variant=variant)
    P, flags = mech.pack(cfg, Mode.CONCENTRIC, 0.1, variant, r.extensions, r.length_m)
    pap = Paper(cfg.muscle)
    m = cfg.muscle
    dy = np.empty(4)
    worst = 0.0
    for k in range(0, r.time_s.size, 3):
        phase = mech.PHASE_CODE[r.phase[k]]
        y = np.array([r.q[k], r.l_ce_m[k], r.l_m_m[k], r.v_m_m_per_s[k]])
        mech.rhs(y, r.stim[k], phase, P, flags, dy)
        v_ce, v_m = dy[1], dy[2]
        F_see = float(pap.F_see(r.l_m_m[k] - r.l_ce_m[k]))
        F_pee = float(pap.F_pee(r.l_ce_m[k]))
        F_ce = float(pap.F_ce(v_ce, r.l_ce_m[k], r.q[k]))
        if variant is Variant.PARALLEL_DAMPING:
            res = F_see - (F_pee + m.d_PE_N_s_per_m * v_ce + F_ce)
        elif variant is Variant.SERIAL_DAMPING_CONSTANT:
            res = F_see + m.d_SE_N_s_per_m * (v_m - v_ce) - (F_pee + F_ce)
        elif variant is Variant.SERIAL_DAMPING_FORCE_DEPENDENT:
            d = pap.d_se_max * ((1 - m.R_SE) * F_ce / m.F_max_N + m.R_SE)
            res = F_see + d * (v_m - v_ce) - (F_pee + F_ce)
        else:   # Eq. 3 on the concentric branch, where Eq. 17 applies
            if F_see - F_pee > m.F_max_N * r.q[k] * float(pap.F_isom(r.l_ce_m[k])):
                continue
            res = F_see - (F_pee + F_ce)
        worst = max(worst, abs(res))
    assert worst < 1e-9 * m.F_max_N


@pytest.mark.parametrize("variant", list(Variant))
@pytest.mark.parametrize("load", [0.1, 1.8])
def test_load_obeys_newtons_law_and_kinematics(cfg, variant, load):
    """m d2h/dt2 = F_m - m g (- d_ext dh/dt) for the free load; v_m = dl_m/dt; h = l_m(0) - l_m."""
    r = simulate_trial(cfg, Mode.CONCENTRIC, TrialPlan(0.0, 0.4, None, 0.4), load_kg=load, variant=variant)
    g = cfg.rig.g_m_per_s2
    ok = smooth_mask(r) & np.array([p is Phase.FREE for p in r.phase])
    assert ok.sum() > 150
    h_ddot = d5(-r.v_m_m_per_s)               # h rises as l_m shortens
    f = r.f_mtc_N - load * g
    if variant is Variant.EXTERNAL_DAMPING:
        f = f - cfg.rig.d_ext_N_s_per_m * (-r.v_m_m_per_s)
    assert np.max(np.abs(load * h_ddot[ok] - f[ok])) < 2e-3 * max(1.0, load * g)
    assert np.max(np.abs(d5(r.l_m_m)[ok] - r.v_m_m_per_s[ok])) < 1e-5
    assert np.max(np.abs(r.height_m - (r.l_m_m[0] - r.l_m_m))) < 1e-12


# ------------------------------------------------------------------ isometric clamp with transducer compliance

@pytest.mark.parametrize("variant", list(Variant))
def test_isometric_transducer_compliance_constraint(cfg, variant):
    """Isometric mode: the transducer (0.5 um/N, Sect. 2.1.1) is in series, so the path length
    is l_m + c F_SEE (mechanics docstring: the serial damper force is left out of it); dl_m/dt is
    the time derivative of the recorded l_m; an ideal clamp (c = 0) keeps l_m fixed."""
    c = cfg.instruments.transducer_compliance_m_per_N
    assert c == pytest.approx(0.5e-6)
    plan = TrialPlan(0.05, 0.25, None, 0.4)
    r = simulate_trial(cfg, Mode.ISOMETRIC, plan, variant=variant)
    pap = Paper(cfg.muscle)
    F_see = pap.F_see(r.l_m_m - r.l_ce_m)
    assert np.max(np.abs(r.l_m_m + c * F_see - r.length_m)) < 1e-12
    assert r.l_m_m.min() < r.length_m - 10e-6       # ~14 um shorter under ~28 N
    ok = smooth_mask(r)
    if variant in (Variant.NONE, Variant.EXTERNAL_DAMPING):
        # after switching off, the undamped CE runs onto the eccentric branch and its linear
        # continuation (Sect. 2.2.3), whose slope steps make l_m'' jump: differences are only
        # checked while stimulated
        ok &= r.time_s < plan.stim_on_s + plan.stim_duration_s
    assert ok.sum() > 0.5 * ok.size
    assert np.max(np.abs(d5(r.l_m_m)[ok] - r.v_m_m_per_s[ok])) < 1e-7
    ideal = simulate_trial(dataclasses.replace(cfg, instruments=dataclasses.replace(
        cfg.instruments, transducer_compliance_m_per_N=0.0)), Mode.ISOMETRIC, plan, variant=variant)
    assert np.all(ideal.l_m_m == ideal.length_m) and np.all(ideal.v_m_m_per_s == 0.0)
    # a compliant clamp lets the MTC shorten a little: less force, by about k_SEE c F / (1 + k_SEE c)
    k = int(np.argmax(ideal.f_mtc_N))
    assert r.f_mtc_N[k] < ideal.f_mtc_N[k]
    assert ideal.f_mtc_N[k] - r.f_mtc_N[k] < 0.02 * ideal.f_mtc_N[k]
