"""The paper's results that Table 2 reproduces (Günther et al. 2007, Sect. 3), and Fig. 11.

Numbers are asserted against the paper's text with the tolerance its printed precision
allows (~3 %, NOTES.md), with the force-dependent serial damping of Sect. 2.2.6 (the
model of Figs. 5-12) unless stated. Static quantities are computed twice: from the
simulated records and from equilibria solved here with Eqs. 4, 5, 14 written out.

Measures:
- activation at lift-off: q at the event-located lift-off time (Eq. 1 is linear, so q is
  exact there: q0 + 1 - exp(-t / tau_q));
- peak MTC velocity: max |dl_m/dt| of the record;
- oscillation frequency: the undamped model's oscillation is measured on the trace (mean
  spacing of successive velocity troughs); with force-dependent serial damping the 100 g
  oscillation dies within one cycle, so its frequency is the damped eigenfrequency of the
  linearised rig (imaginary part of the complex pair of the rhs Jacobian, central
  differences), median over the 160 ms after lift-off that Fig. 6 shows;
- SEE stiffness at m g: slope of Eq. 4 by central differences where F_SEE = m g;
  spring-mass frequency sqrt(k / m) / (2 pi);
- damping (Fig. 11): cycle amplitude A_n of v_m after lift-off, cycle n running from one
  velocity trough (fastest shortening) to the next, A_n = peak in between minus the mean of
  the two troughs (removes the trend); troughs with prominence < 0.1 mm/s are ignored.

NOT reproduced by Table 2 (NOTES.md, and this session), therefore not asserted:
- the force at quick release: Table 2 held at l_m,0 gives 27.7 N, the paper "~25 N"
  (Fig. 5 caption); asserted below is our 27.7 N against the static equilibrium;
- passive force at 0.97 l_m,0: 0.14 N vs the paper's 0.3 N (Sect. 3.1.3);
- F_isom plateau width above 0.99 F_max: 0.21 vs 0.15 l_CE,opt (Sect. 3.1.4; see
  test_model_elements.py);
- Delta l_CE within 160 ms for 1800 g: 0.77 mm vs 4.1 mm stated (no reading of the window
  gives it); for 100 g we get 8.2 mm vs 8.7 mm stated (6 % off);
- SEE lengthening from passive to active at l_m,0: 4.1 mm vs "about 5 mm" (Sect. 3.1.4);
- l_CE 160 ms after lift-off for 1800 g: 0.59 vs "~2/3 l_CE,opt" (100 g: 0.33 vs "~1/3",
  which holds).
"""

import math

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.signal import find_peaks

from hill_rig_ros.model import Mode, Rig, TrialPlan, Variant, load_config, simulate_trial
from hill_rig_ros.model import mechanics as mech

FD = Variant.SERIAL_DAMPING_FORCE_DEPENDENT


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def concentric(cfg):
    """Protocol concentric trials (0.97 l_m,0, STIM = 1 for 1 s, 1.2 s) per (variant, load)."""
    cache = {}

    def get(variant, load):
        if (variant, load) not in cache:
            cache[(variant, load)] = simulate_trial(cfg, Mode.CONCENTRIC, load_kg=load, variant=variant)
        return cache[(variant, load)]
    return get


class Statics:
    """Eqs. 4, 5, 14 from the Table 2 inputs, and the equilibria of the clamped MTC."""

    def __init__(self, m):
        self.m = m
        self.nu = m.dU_SEE_nll / m.dU_SEE_l
        self.K_see = m.dF_SEE0_N / (m.dU_SEE_nll * m.l_SEE0_m) ** self.nu
        self.l_pee0 = m.L_PEE0 * m.l_CE_opt_m
        self.K_pee = m.F_PEE * m.F_max_N / (m.l_CE_opt_m * (m.dW_des + 1 - m.L_PEE0)) ** m.nu_PEE

    def F_see(self, l_se):   # non-linear part only: all forces here stay below dF_SEE,0 = 60 N
        return self.K_see * max(l_se - self.m.l_SEE0_m, 0.0) ** self.nu

    def l_se_at(self, F):
        return self.m.l_SEE0_m + (F / self.K_see) ** (1 / self.nu)

    def F_pee(self, l_ce):
        return self.K_pee * max(l_ce - self.l_pee0, 0.0) ** self.m.nu_PEE

    def F_isom(self, l_ce):
        m = self.m
        x = l_ce / m.l_CE_opt_m - 1
        return math.exp(-abs(x / (m.dW_asc if x < 0 else m.dW_des)) ** (m.nu_CE_asc if x < 0 else m.nu_CE_des))

    def equilibrium(self, l_m, q):
        """l_CE and force with the CE at rest: F_SEE(l_m - l_CE) = F_PEE + q F_max F_isom (Eq. 3)."""
        m = self.m
        l_ce = brentq(lambda l: self.F_see(l_m - l) - self.F_pee(l) - q * m.F_max_N * self.F_isom(l),
                      0.05 * m.l_CE_opt_m, l_m - m.l_SEE0_m, xtol=1e-16, rtol=1e-15)
        return l_ce, self.F_see(l_m - l_ce)


@pytest.fixture(scope="module")
def st(cfg):
    return Statics(cfg.muscle)


# ------------------------------------------------------------------ Sect. 3.1.2 concentric contractions

def test_activation_at_lift_off(cfg, concentric):
    # Sect. 3.1.2: q ~ 0.5 (100 g), ~ 0.99 (1800 g); Fig. 6 caption: q ~ 0.54 and q > 0.999
    def q_at(t):   # Eq. 1 with STIM = 1 from t = 0 (exact), checked against the record
        return 1e-4 + 1.0 - math.exp(-t / cfg.muscle.tau_q_s)
    r100, r1800 = concentric(FD, 0.1), concentric(FD, 1.8)
    q100, q1800 = q_at(r100.lift_off_time_s), q_at(r1800.lift_off_time_s)
    assert np.interp(r100.lift_off_time_s, r100.time_s, r100.q) == pytest.approx(q100, abs=2e-3)
    assert q100 == pytest.approx(0.53, rel=0.03)
    assert q100 == pytest.approx(0.54, rel=0.03)
    assert q1800 > 0.999
    assert q1800 == pytest.approx(0.9995, abs=3e-4)


def test_peak_velocity_100g_is_a_quarter_below_vmax0(concentric):
    # Sect. 3.1.2: 0.11 m/s, "about 25 % lower than v_max,0" (0.15 m/s); NOTES: 0.114 m/s
    peak = -concentric(FD, 0.1).v_m_m_per_s.min()
    assert peak == pytest.approx(0.114, rel=0.03)
    assert 0.20 < 1 - peak / 0.15 < 0.30


def _after_lift_off(r, window_s):
    t0 = r.lift_off_time_s
    k0 = int(math.ceil(t0 / 1e-3))
    return k0, k0 + int(round(window_s / 1e-3))


def test_MTC_shortening_within_160ms_of_lift_off(concentric):
    # Sect. 3.1.2: dl_m = 8.2 mm (100 g) and 0.8 mm (1800 g), "ten times more"
    d = {}
    for load in (0.1, 1.8):
        r = concentric(FD, load)
        t0 = r.lift_off_time_s
        d[load] = np.interp(t0, r.time_s, r.l_m_m) - np.interp(t0 + 0.160, r.time_s, r.l_m_m)
    assert d[0.1] == pytest.approx(8.2e-3, rel=0.03)
    assert round(d[1.8], 4) == pytest.approx(0.8e-3, abs=1e-12)     # printed with one digit
    assert d[0.1] / d[1.8] == pytest.approx(10, rel=0.15)


def test_CE_length_160ms_after_lift_off_100g_one_third_l_opt(concentric):
    r = concentric(FD, 0.1)
    l = np.interp(r.lift_off_time_s + 0.160, r.time_s, r.l_ce_m)
    assert l / 0.015 == pytest.approx(1 / 3, abs=0.02)


def test_SEE_stiffness_and_spring_mass_frequency_at_the_load(cfg, st):
    """Sect. 3.1.2: SEE stiffness 1.5 (100 g) .. 9 kN/m (1800 g); linearised spring-mass
    eigenfrequencies 19.5 / 11.2 Hz. NOTES: 1.55 / 8.8 kN/m and 19.8 / 11.1 Hz."""
    from hill_rig_ros.model import elements as el
    m = cfg.muscle
    want = {0.1: (1.55e3, 19.8, 1.5e3, 19.5), 1.8: (8.8e3, 11.1, 9e3, 11.2)}
    for load, (k_n, f_n, k_p, f_p) in want.items():
        mg = load * cfg.rig.g_m_per_s2
        l = st.l_se_at(mg)
        h = 1e-8
        see = lambda x: el.F_SEE_eq4(x, m.l_SEE0_m, m.l_SEE_nll_m, m.nu_SEE, m.K_SEE_nl, m.K_SEE_l_N_per_m, m.dF_SEE0_N)
        assert see(l) == pytest.approx(mg, rel=1e-10)
        k = (see(l + h) - see(l - h)) / (2 * h)
        f = math.sqrt(k / load) / (2 * math.pi)
        assert k == pytest.approx(k_n, rel=0.03) and f == pytest.approx(f_n, rel=0.03)
        assert k == pytest.approx(k_p, rel=0.05) and f == pytest.approx(f_p, rel=0.03)


def test_undamped_oscillation_is_the_spring_mass_eigenfrequency(cfg, concentric, st):
    """Sect. 3.1.2: the oscillation 'complies very well with the eigenfrequencies of a linear
    spring-mass system' of the load and the SEE linearised at m g."""
    for load in (0.1, 1.8):
        r = concentric(Variant.NONE, load)
        k0, k1 = _after_lift_off(r, 0.3)
        tr, _ = find_peaks(-r.v_m_m_per_s[k0:k1], prominence=1e-4)
        assert len(tr) >= 2
        f_trace = 1e3 / np.mean(np.diff(tr))
        mg = load * cfg.rig.g_m_per_s2
        dl = (mg / st.K_see) ** (1 / st.nu)
        f_lin = math.sqrt(st.nu * mg / dl / load) / (2 * math.pi)
        assert f_trace == pytest.approx(f_lin, rel=0.03)


def _damped_eigenfrequency(rig, window_s):
    """Median over the window after lift-off of |Im(lambda)| / 2 pi of the rhs Jacobian."""
    freqs = []
    dy_p, dy_m = np.empty(4), np.empty(4)
    while True:
        rig.step(1.0)
        if not rig.lifted_off:
            continue
        if rig.t_s - rig.lift_off_time_s > window_s:
            break
        y = rig.y.copy()
        J = np.empty((4, 4))
        for j in range(4):
            d = 1e-7 * max(abs(y[j]), 1e-4)
            yp, ym = y.copy(), y.copy()
            yp[j] += d
            ym[j] -= d
            mech.rhs(yp, 1.0, mech.P_FREE, rig.P, rig.flags, dy_p)
            mech.rhs(ym, 1.0, mech.P_FREE, rig.P, rig.flags, dy_m)
            J[:, j] = (dy_p - dy_m) / (2 * d)
        im = [abs(e.imag) for e in np.linalg.eigvals(J) if abs(e.imag) > 0]
        freqs.append(max(im) / (2 * math.pi) if im else np.nan)
    assert not np.any(np.isnan(freqs))
    return float(np.median(freqs))


def test_oscillation_frequencies_with_force_dependent_damping(cfg):
    # Sect. 3.1.2: 19.0 Hz (100 g) to 10.9 Hz (1800 g), "well predicted by the simulation";
    # NOTES: 18.9 / 10.7 Hz from an independent implementation
    f100 = _damped_eigenfrequency(Rig(cfg, Mode.CONCENTRIC, load_kg=0.1, variant=FD), 0.160)
    f1800 = _damped_eigenfrequency(Rig(cfg, Mode.CONCENTRIC, load_kg=1.8, variant=FD), 0.160)
    assert f100 == pytest.approx(19.0, rel=0.03) and f100 == pytest.approx(18.9, rel=0.03)
    assert f1800 == pytest.approx(10.9, rel=0.03) and f1800 == pytest.approx(10.7, rel=0.03)


# ------------------------------------------------------------------ Sect. 3.1.3-3.1.4 isometric, statics

def test_passive_state_at_concentric_start(cfg, st):
    # Sect. 3.1.2: l_m ~ 0.97 l_m,0 = 0.0597 m, l_CE ~ 0.93 l_CE,opt = 0.0140 m (passive, q = q0)
    l_m = 0.97 * cfg.rig.l_m0_m
    assert l_m == pytest.approx(0.0597, abs=5e-5)
    l_ce, F = st.equilibrium(l_m, 1e-4)
    r = simulate_trial(cfg, Mode.CONCENTRIC, TrialPlan(0.0, 0.0, None, 0.01), load_kg=0.1)
    assert r.l_ce_m[0] == pytest.approx(l_ce, rel=1e-9)
    assert l_ce == pytest.approx(0.0140, abs=1e-4)
    # passive force there: 0.14 N from Table 2 (the paper's 0.3 N is not reproduced, see docstring)
    assert F == pytest.approx(0.143, rel=0.03)
    assert r.f_mtc_N[-1] == pytest.approx(F, rel=1e-6)   # stays put without stimulation


def test_passive_force_at_l_m0(cfg, st):
    # Sect. 3.1.4: "passive force of 1.5 N" at l_m,0; NOTES: 1.55 N
    r = simulate_trial(cfg, Mode.ISOMETRIC, TrialPlan(0.1, 0.1, None, 0.1))
    _, F = st.equilibrium(cfg.rig.l_m0_m, 1e-4)
    assert r.f_mtc_N[0] == pytest.approx(F, rel=1e-3)      # transducer compliance: ~1 um at 1.5 N
    assert r.f_mtc_N[0] == pytest.approx(1.55, rel=0.03)


def test_active_CE_length_at_l_m0_is_30_percent_short(cfg, st):
    # Sect. 3.1.4: steady-state l_CE(l_m,0) "~30 % shorter" than l_CE,opt; Fig. 5: ~2/3 l_CE,opt
    r = simulate_trial(cfg, Mode.ISOMETRIC, TrialPlan(0.1, 1.5, None, 1.6))
    l_ce, _ = st.equilibrium(cfg.rig.l_m0_m, 1 + 1e-4)
    assert r.l_ce_m[-1] == pytest.approx(l_ce, rel=2e-3)   # the slow rise of Sect. 3.1.5 is nearly done
    assert r.l_ce_m[-1] / 0.015 == pytest.approx(0.70, abs=0.03)


def test_l_CE_reaches_l_opt_at_1_08_l_m0(cfg, st):
    """Sect. 3.1.4: the fully activated CE sits at l_CE,opt for l_m = 1.07..1.08 l_m,0, and
    just above it (~1 mm) at 1.10 l_m,0. NOTES: 1.08 l_m,0."""
    m = cfg.muscle
    F_opt = (1 + 1e-4) * m.F_max_N + st.F_pee(m.l_CE_opt_m)        # Eq. 3 with F_isom(l_opt) = 1
    l_m_opt = m.l_CE_opt_m + st.l_se_at(F_opt)
    assert l_m_opt / cfg.rig.l_m0_m == pytest.approx(1.08, abs=0.005)
    plan = TrialPlan(0.0, 1.5, None, 1.5)
    l_end = {}
    for rel in (1.06, 1.08, 1.10):
        r = simulate_trial(cfg, Mode.ISOMETRIC, plan, length_m=rel * cfg.rig.l_m0_m)
        l_end[rel] = r.l_ce_m[-1]
    assert l_end[1.06] < m.l_CE_opt_m < l_end[1.10]
    assert l_end[1.08] == pytest.approx(m.l_CE_opt_m, rel=0.01)
    assert 0.0 < l_end[1.10] - m.l_CE_opt_m < 1.5e-3


def test_force_at_quick_release(cfg, st):
    """Table 2 held at l_m,0 for 1 s gives ~27.7 N (NOTES.md); the paper's simulations start
    from ~25 N (Fig. 5 caption), which Table 2 does not give (not asserted)."""
    r = simulate_trial(cfg, Mode.QUICK_RELEASE, load_kg=1.0, variant=FD)
    k = int(round(r.release_time_s / 1e-3))
    _, F_static = st.equilibrium(cfg.rig.l_m0_m, 1 + 1e-4)
    assert r.f_mtc_N[k] == pytest.approx(27.7, rel=0.01)
    assert r.f_mtc_N[k] <= F_static and r.f_mtc_N[k] == pytest.approx(F_static, rel=5e-3)


# ------------------------------------------------------------------ Sect. 3.2.3 / Fig. 11 damping

def cycle_amplitudes(r, window_s=0.3):
    """A_n of v_m after lift-off (see module docstring); [] if no second trough."""
    k0, k1 = _after_lift_off(r, window_s)
    v = r.v_m_m_per_s[k0:k1]
    tr, _ = find_peaks(-v, prominence=1e-4)
    first = int(np.argmin(v))
    tr = np.unique(np.concatenate([[first], tr])).astype(int)
    return [v[a:b + 1].max() - 0.5 * (v[a] + v[b]) for a, b in zip(tr[:-1], tr[1:])]


def test_undamped_eigenoscillation_persists_at_100g(concentric):
    A = cycle_amplitudes(concentric(Variant.NONE, 0.1))
    assert len(A) >= 3
    assert A[0] > 0.02                    # a fifth of the 0.125 m/s peak
    assert A[2] / A[0] > 0.3              # still clear in the third cycle


def test_parallel_damping_amplifies_the_oscillation_at_100g(cfg, concentric):
    # Sect. 3.2.3: "Adding a constant PE-damping element amplifies the oscillation";
    # "Decreased PE-damping reduces the oscillatory amplitude"
    none = cycle_amplitudes(concentric(Variant.NONE, 0.1))
    par = cycle_amplitudes(concentric(Variant.PARALLEL_DAMPING, 0.1))
    assert par[0] > 1.15 * none[0] and par[1] > 1.15 * none[1]    # second cycle included
    amp = []
    for d in (2.0, 6.0, 20.0):
        r = simulate_trial(cfg.replace_muscle(d_PE_N_s_per_m=d), Mode.CONCENTRIC, load_kg=0.1,
                           variant=Variant.PARALLEL_DAMPING)
        amp.append(cycle_amplitudes(r)[1])
    assert amp[0] < amp[1] < amp[2]


def test_constant_serial_damping_overdamps_100g_barely_damps_1800g(concentric):
    # Sect. 3.2.3: constant SE damping "leads to clear cut over-damping ... of the lowest load";
    # NOTES: 6 Ns/m barely damps 1800 g
    r = concentric(Variant.SERIAL_DAMPING_CONSTANT, 0.1)
    assert cycle_amplitudes(r) == []
    k0, k1 = _after_lift_off(r, 0.3)
    v = r.v_m_m_per_s[k0:k1]
    assert np.all(np.diff(v[int(np.argmin(v)):]) > 0)   # creeps back to zero, no overshoot
    none = cycle_amplitudes(concentric(Variant.NONE, 1.8))
    const = cycle_amplitudes(concentric(Variant.SERIAL_DAMPING_CONSTANT, 1.8))
    assert len(const) >= 2
    assert const[0] > 0.8 * none[0] and const[1] > 0.6 * none[1]


def test_force_dependent_serial_damping_suppresses_oscillation_at_every_load(cfg, concentric):
    # Sect. 3.2.3: "able to suppress the eigenfrequency of the SEE-mass system properly for the
    # whole range of analysed loads"
    for load in cfg.protocol.loads_kg:
        fd = sum(cycle_amplitudes(concentric(FD, load)))
        none = sum(cycle_amplitudes(concentric(Variant.NONE, load)))
        assert fd < 0.5 * none, load
    # at 1800 g also far better than constant serial damping
    assert sum(cycle_amplitudes(concentric(FD, 1.8))) < \
        0.6 * sum(cycle_amplitudes(concentric(Variant.SERIAL_DAMPING_CONSTANT, 1.8)))
    assert cycle_amplitudes(concentric(FD, 0.1)) == []


def test_external_damping_spoils_the_100g_peak_velocity(concentric):
    # Sect. 3.2.3 / Fig. 11: external damping (6 Ns/m) cannot reproduce the 100 g dynamics
    ext = -concentric(Variant.EXTERNAL_DAMPING, 0.1).v_m_m_per_s.min()
    fd = -concentric(FD, 0.1).v_m_m_per_s.min()
    none = -concentric(Variant.NONE, 0.1).v_m_m_per_s.min()
    assert ext < 0.85 * fd and ext < 0.8 * none
