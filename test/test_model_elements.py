"""Model elements, one per equation of Sect. 2.2 (hill_rig_ros.model.elements).

Each test checks a property the paper states or that follows analytically from it:
continuity and slope of Eq. 4 at its transition, the anchor points of Eq. 5, Eq. 7 as the
velocity at zero force, Eq. 17 as the inverse of Eq. 6, the three stated properties of the
van Soest & Bobbert eccentric branch (zero velocity at F0, slope step S_ecc, pole at
F_ecc F0; Sect. 2.2.3) and its C1 linear continuation, and the damped force balances
Eqs. 16, 21, 23 solved by the quadratic roots of Eqs. 18-24. Slopes are measured by
finite differences; the eccentric hyperbola and Eq. 17 are re-derived here from the
stated properties (not taken from the code), so the comparison is a second method.
"""

import decimal
import math

import numpy as np
import pytest

from hill_rig_ros.model import Extensions, Mode, Variant, load_config
from hill_rig_ros.model import elements as el
from hill_rig_ros.model import mechanics as mech


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def m(cfg):
    return cfg.muscle


def see(m, l):
    return el.F_SEE_eq4(l, m.l_SEE0_m, m.l_SEE_nll_m, m.nu_SEE, m.K_SEE_nl, m.K_SEE_l_N_per_m, m.dF_SEE0_N)


def fisom(m, l):
    return el.F_isom_eq5(l, m.l_CE_opt_m, m.dW_asc, m.nu_CE_asc, m.dW_des, m.nu_CE_des)


def hill_state(m, l, q):
    """(a0 = q F_isom, A_rel, B_rel) of Eqs. 8, 9, 12, 13 at CE length l and activation q."""
    fi = fisom(m, l)
    return q * fi, el.A_rel_eq8(l, q, m.l_CE_opt_m, m.A_rel0, fi, False), el.B_rel_eq9(q, m.B_rel0_per_s, False)


def v_undamped(m, F, a0, A, B):
    return el.v_CE_undamped(F, m.F_max_N, a0, A, B, m.l_CE_opt_m, m.S_ecc, m.F_ecc, m.dVdF_con, m.dVdF_ecc)


def F_ce_paper(m, v, a0, A, B):
    """Eq. 17, written here from the paper: the CE force at CE velocity v."""
    return m.F_max_N * ((a0 + A) / (1.0 - v / (B * m.l_CE_opt_m)) - A)


STATES = [(1.0, 1.0), (0.5, 0.8), (1.0, 1.1), (0.05, 0.6), (0.9, 0.35)]   # (q, l_CE / l_CE,opt)


# ------------------------------------------------------------------ Eq. 4 SEE

def test_see_slack_below_rest_length(m):
    for l in (0.0, 0.5 * m.l_SEE0_m, m.l_SEE0_m - 1e-9, m.l_SEE0_m):
        assert see(m, l) == 0.0


def test_see_is_C1_at_the_nonlinear_linear_transition(m):
    """Fig. 4: continuously differentiable transition at l_SEE,nll with force dF_SEE,0."""
    l = m.l_SEE_nll_m
    eps = 1e-12
    assert see(m, l - eps) == pytest.approx(60.0, rel=1e-8)
    assert see(m, l + eps) == pytest.approx(60.0, rel=1e-8)
    h = 1e-7   # one-sided differences, each entirely on its own side
    left = (see(m, l - eps) - see(m, l - eps - h)) / h
    right = (see(m, l + eps + h) - see(m, l + eps)) / h
    # both sides equal K_SEE,l = dF_SEE,0 / (dU_SEE,l l_SEE,0) because nu_SEE = dU_nll / dU_l
    assert right == pytest.approx(60.0 / (0.073 * 0.045), rel=1e-6)
    assert left == pytest.approx(right, rel=1e-4)   # O(h) of the curvature on the left side


def test_see_power_law_and_derivative(m):
    l0 = m.l_SEE0_m
    for dl in (1e-4, 1e-3, 5e-3, 8e-3):
        assert see(m, l0 + dl) == pytest.approx(m.K_SEE_nl * dl ** 2.5, rel=1e-12)
    for l in np.linspace(l0 + 1e-4, 1.4 * l0, 17):
        h = 1e-8
        fd = (see(m, l + h) - see(m, l - h)) / (2 * h)
        assert el.dF_SEE_dl_eq4(l, l0, m.l_SEE_nll_m, m.nu_SEE, m.K_SEE_nl, m.K_SEE_l_N_per_m) == \
            pytest.approx(fd, rel=1e-5)


# ------------------------------------------------------------------ Eq. 5 F_isom

def test_fisom_is_one_at_l_opt_and_exp_minus_one_one_width_away(m):
    lo = m.l_CE_opt_m
    assert fisom(m, lo) == 1.0
    assert fisom(m, lo * (1 - 0.57)) == pytest.approx(math.exp(-1), rel=1e-12)   # ascending limb
    assert fisom(m, lo * (1 + 0.14)) == pytest.approx(math.exp(-1), rel=1e-12)   # descending limb
    # the exponents: half a width away gives exp(-0.5^nu_limb)
    assert fisom(m, lo * (1 - 0.285)) == pytest.approx(math.exp(-0.5 ** 4), rel=1e-12)
    assert fisom(m, lo * (1 + 0.07)) == pytest.approx(math.exp(-0.5 ** 3), rel=1e-12)


def test_fisom_rises_on_ascending_falls_on_descending_limb(m):
    lo = m.l_CE_opt_m
    asc = [fisom(m, x * lo) for x in np.linspace(0.05, 1.0, 50)]
    des = [fisom(m, x * lo) for x in np.linspace(1.0, 1.9, 50)]
    assert np.all(np.diff(asc) > 0) and np.all(np.diff(des) < 0)
    assert all(0 < f <= 1 for f in asc + des)


def test_fisom_plateau_width_above_0_99_is_0_21_l_opt(m):
    """Width of F_isom >= 0.99 from Eq. 5: 0.57 (-ln 0.99)^(1/4) + 0.14 (-ln 0.99)^(1/3) = 0.2107.

    The paper (Sect. 3.1.4) states 0.15 l_CE,opt; Table 2 does not give that (NOTES.md).
    """
    lo = m.l_CE_opt_m
    x = np.linspace(0.5, 1.5, 2_000_001)
    f = np.array([fisom(m, xi * lo) for xi in x[::10]])  # 5e-6 resolution is plenty
    above = x[::10][f >= 0.99]
    width = above[-1] - above[0]
    c = -math.log(0.99)
    assert width == pytest.approx(0.57 * c ** 0.25 + 0.14 * c ** (1 / 3), abs=2e-5)
    assert width == pytest.approx(0.2107, abs=1e-3)


# ------------------------------------------------------------------ Eq. 14 PEE

def test_pee_zero_below_rest_length_power_law_above(m):
    l0 = m.l_PEE0_m
    for l in (0.0, 0.5 * l0, l0 - 1e-9, l0):
        assert el.F_PEE_eq14(l, l0, m.nu_PEE, m.K_PEE) == 0.0
    for dl in (1e-4, 1e-3, 3e-3):
        assert el.F_PEE_eq14(l0 + dl, l0, m.nu_PEE, m.K_PEE) == pytest.approx(m.K_PEE * dl ** 2.5, rel=1e-12)
        h = 1e-8
        fd = (el.F_PEE_eq14(l0 + dl + h, l0, m.nu_PEE, m.K_PEE) - el.F_PEE_eq14(l0 + dl - h, l0, m.nu_PEE, m.K_PEE)) / (2 * h)
        assert el.dF_PEE_dl_eq14(l0 + dl, l0, m.nu_PEE, m.K_PEE) == pytest.approx(fd, rel=1e-5)


# ------------------------------------------------------------------ Eqs. 8-13 Hill parameters

def test_hill_parameter_dependencies_eqs_8_to_13(m):
    lo = m.l_CE_opt_m
    for q in (0.0, 0.1, 0.3, 0.7, 1.0):
        # paper's Eqs. 12, 13 on the ascending side (Eq. 8: L_Arel = 1 below l_CE,opt)
        assert el.A_rel_eq8(0.8 * lo, q, lo, 0.1, fisom(m, 0.8 * lo), False) == pytest.approx(0.1 * (1 + 3 * q) / 4)
        assert el.B_rel_eq9(q, 1.0, False) == pytest.approx((3 + 4 * q) / 7)
        # Eq. 8 beyond l_CE,opt: L_Arel = F_isom
        fi = fisom(m, 1.1 * lo)
        assert el.A_rel_eq8(1.1 * lo, q, lo, 0.1, fi, False) == pytest.approx(0.1 * fi * (1 + 3 * q) / 4)
        # van Soest & Bobbert's Eqs. 10, 11
        assert el.A_rel_eq8(0.8 * lo, q, lo, 0.1, 1.0, True) == pytest.approx(0.1 * q)
        assert el.B_rel_eq9(q, 1.0, True) == pytest.approx(q / 0.3 if q < 0.3 else 1.0)


# ------------------------------------------------------------------ Eqs. 6, 7, 17

@pytest.mark.parametrize("q,lr", STATES)
def test_eq7_vmax_is_the_velocity_at_zero_CE_force(m, q, lr):
    l = lr * m.l_CE_opt_m
    a0, A, B = hill_state(m, l, q)
    vmax = el.v_max_eq7(A, B, m.l_CE_opt_m, q, fisom(m, l))
    assert vmax == pytest.approx(B / A * m.l_CE_opt_m * q * fisom(m, l), rel=1e-14)
    assert v_undamped(m, 0.0, a0, A, B) == pytest.approx(-vmax, rel=1e-12)
    assert el.v_CE_concentric_eq6(0.0, m.F_max_N, a0, A, B, m.l_CE_opt_m) == pytest.approx(-vmax, rel=1e-12)


def test_vmax_at_full_activation_and_optimum_is_vmax0(m):
    a0, A, B = hill_state(m, m.l_CE_opt_m, 1.0)
    assert -v_undamped(m, 0.0, a0, A, B) == pytest.approx(0.15, rel=1e-12)   # footnote a


@pytest.mark.parametrize("q,lr", STATES)
def test_eq17_inverts_eq6(m, q, lr):
    l = lr * m.l_CE_opt_m
    a0, A, B = hill_state(m, l, q)
    F0 = m.F_max_N * a0
    for F in np.linspace(0.0, F0, 13):
        v = el.v_CE_concentric_eq6(F, m.F_max_N, a0, A, B, m.l_CE_opt_m)
        assert el.F_CE_eq17(v, m.F_max_N, a0, A, B, m.l_CE_opt_m) == pytest.approx(F, abs=1e-12 * m.F_max_N)
        assert F_ce_paper(m, v, a0, A, B) == pytest.approx(F, abs=1e-12 * m.F_max_N)
    vmax = B / A * m.l_CE_opt_m * a0
    for v in np.linspace(-vmax, 0.5 * vmax, 13):
        F = el.F_CE_eq17(v, m.F_max_N, a0, A, B, m.l_CE_opt_m)
        assert el.v_CE_concentric_eq6(F, m.F_max_N, a0, A, B, m.l_CE_opt_m) == pytest.approx(v, abs=1e-12)


# ------------------------------------------------------------------ eccentric branch (Sect. 2.2.3)

def ecc_reference(m, a0, A, B):
    """Van Soest & Bobbert hyperbola from its three stated properties, derived here.

    A hyperbola with its pole at F_p = F_ecc F0 and zero at F0 is v = c (F - F0) / (F_p - F);
    its slope at F0 is c / (F_p - F0). Eq. 6 has dv/dF = B l_opt / (F_max (a0 + A)) at F0, and
    dF/dv at 0+ must be S_ecc times dF/dv at 0-, so c = B l_opt (F_p - F0) / (S_ecc F_max (a0 + A)).
    The linear continuation starts where the hyperbola's slope c (F_p - F0) / (F_p - F)^2
    equals dVdF_ecc.
    """
    F0 = m.F_max_N * a0
    Fp = m.F_ecc * F0
    c = B * m.l_CE_opt_m * (Fp - F0) / (m.S_ecc * m.F_max_N * (a0 + A))
    Ft = Fp - math.sqrt(c * (Fp - F0) / m.dVdF_ecc)
    vt = c * (Ft - F0) / (Fp - Ft)

    def v(F):
        return c * (F - F0) / (Fp - F) if F < Ft else vt + m.dVdF_ecc * (F - Ft)
    return F0, Fp, Ft, vt, v


@pytest.mark.parametrize("q,lr", STATES)
def test_eccentric_zero_velocity_at_isometric_force(m, q, lr):
    a0, A, B = hill_state(m, lr * m.l_CE_opt_m, q)
    F0 = m.F_max_N * q * fisom(m, lr * m.l_CE_opt_m)
    assert v_undamped(m, F0, a0, A, B) == pytest.approx(0.0, abs=1e-15)
    assert v_undamped(m, F0 * (1 + 1e-6), a0, A, B) > 0 > v_undamped(m, F0 * (1 - 1e-6), a0, A, B)


@pytest.mark.parametrize("q,lr", STATES)
def test_eccentric_slope_step_is_S_ecc(m, q, lr):
    """(dF/dv)|0+ = S_ecc (dF/dv)|0- (Katz 1939; Sect. 2.2.3), by one-sided differences."""
    a0, A, B = hill_state(m, lr * m.l_CE_opt_m, q)
    F0 = m.F_max_N * a0
    h = 1e-7 * F0
    dv_minus = (v_undamped(m, F0, a0, A, B) - v_undamped(m, F0 - h, a0, A, B)) / h
    dv_plus = (v_undamped(m, F0 + h, a0, A, B) - v_undamped(m, F0, a0, A, B)) / h
    assert (1 / dv_plus) / (1 / dv_minus) == pytest.approx(2.0, rel=1e-5)


@pytest.mark.parametrize("q,lr", STATES)
def test_eccentric_branch_equals_hyperbola_from_stated_properties(m, q, lr):
    a0, A, B = hill_state(m, lr * m.l_CE_opt_m, q)
    F0, Fp, Ft, vt, vref = ecc_reference(m, a0, A, B)
    Fs = np.concatenate([np.linspace(F0, Ft, 200, endpoint=False)[1:],
                         Ft - (Fp - Ft) * np.logspace(-1, -6, 11)])
    for F in Fs:
        assert v_undamped(m, F, a0, A, B) == pytest.approx(vref(F), rel=1e-9)


@pytest.mark.parametrize("q,lr", STATES)
def test_eccentric_linear_continuation_is_C1_and_velocity_large_near_pole(m, q, lr):
    a0, A, B = hill_state(m, lr * m.l_CE_opt_m, q)
    F0, Fp, Ft, vt, vref = ecc_reference(m, a0, A, B)
    assert F0 < Ft < Fp
    # value continuous at F_trans
    eps = 1e-12 * Ft
    assert v_undamped(m, Ft - eps, a0, A, B) == pytest.approx(v_undamped(m, Ft + eps, a0, A, B), rel=1e-6)
    assert v_undamped(m, Ft + eps, a0, A, B) == pytest.approx(vt, rel=1e-6)
    # slope continuous: the hyperbola's slope just left of F_trans and the line's both equal dVdF_ecc
    h = 1e-6 * (Fp - Ft)
    Fl0, Fl1, Fr0, Fr1 = Ft - eps - h, Ft - eps, Ft + eps, Ft + eps + h   # divide by the stored spacing
    left = (v_undamped(m, Fl1, a0, A, B) - v_undamped(m, Fl0, a0, A, B)) / (Fl1 - Fl0)
    right = (v_undamped(m, Fr1, a0, A, B) - v_undamped(m, Fr0, a0, A, B)) / (Fr1 - Fr0)
    assert left == pytest.approx(m.dVdF_ecc, rel=1e-4)
    assert right == pytest.approx(m.dVdF_ecc, rel=1e-6)
    # linear beyond F_trans, also past the pole
    for F in (Ft * (1 + 1e-6), Fp, 1.5 * Fp, 2.0 * Fp):
        assert v_undamped(m, F, a0, A, B) == pytest.approx(vref(F), rel=1e-9)
    # near the pole the lengthening velocity is huge compared with the concentric v_max
    vmax = B / A * m.l_CE_opt_m * a0
    assert vt > 100 * vmax


def test_velocity_increases_with_force_over_all_branches(m):
    for q, lr in STATES:
        a0, A, B = hill_state(m, lr * m.l_CE_opt_m, q)
        F0 = m.F_max_N * a0
        Fs = np.linspace(-0.01 * F0, 2.0 * m.F_ecc * F0, 4001)
        v = np.array([v_undamped(m, F, a0, A, B) for F in Fs])
        assert np.all(np.diff(v) > 0)


@pytest.mark.parametrize("q", [1e-4, 0.3, 1.0])
def test_negative_CE_force_continues_eq6_linearly_with_slope_dVdF_con(m, q):
    # Sect. 2.2.3 gives dl_CE/dt = dVdF_con F_CE for F_CE < 0; read literally it jumps by
    # v_max at F_CE = 0 (Eq. 6 gives -v_max there). Table 1 calls it the "linear concentric
    # continuation of l_CE(F_CE)": continued from -v_max (Eq. 7), slope dVdF_con = 4.5e3 m/(s N)
    a0, A, B = hill_state(m, m.l_CE_opt_m, q)
    vmax = B / A * m.l_CE_opt_m * a0
    for F in (-1e-6, -0.01, -1.0):
        assert v_undamped(m, F, a0, A, B) == pytest.approx(-vmax + 4.5e3 * F, rel=1e-12)
    assert v_undamped(m, -1e-18, a0, A, B) == pytest.approx(v_undamped(m, 0.0, a0, A, B), rel=1e-9)
    assert v_undamped(m, 0.0, a0, A, B) == pytest.approx(-vmax, rel=1e-12)


# ------------------------------------------------------------------ Eq. 18 roots and damped balances

def test_quadratic_minus_root_solves_eq18_and_tends_to_eq6(m):
    rng = np.random.default_rng(1)
    for _ in range(200):
        C2 = 10 ** rng.uniform(-9, 2) * rng.choice([-1, 1])
        C1 = -10 ** rng.uniform(-2, 2)
        C0 = -10 ** rng.uniform(-4, 1) * rng.choice([-1, 1])
        if C1 * C1 - 4 * C2 * C0 < 0:
            continue
        v = el.quadratic_minus_root(C2, C1, C0)
        scale = abs(C2) * v * v + abs(C1 * v) + abs(C0)
        assert abs(C2 * v * v + C1 * v + C0) <= 1e-12 * scale
        # the textbook formula evaluated with 60 significant digits
        D = decimal.Decimal
        with decimal.localcontext() as ctx:
            ctx.prec = 60
            exact = (-D(C1) - (D(C1) * D(C1) - 4 * D(C2) * D(C0)).sqrt()) / (2 * D(C2))
        assert v == pytest.approx(float(exact), rel=1e-12)
    # C2 -> 0: the linear equation C1 v + C0 = 0 (Eq. 6 when the damping vanishes)
    assert el.quadratic_minus_root(1e-300, -2.0, -3.0) == pytest.approx(-1.5, rel=1e-15)


def _random_states(m, n=300, seed=7):
    """(q, l_CE, F_SEE, F_PEE, dl_m/dt) over concentric and eccentric situations."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rng.uniform(0.01, 1.0)
        l = rng.uniform(0.3, 1.3) * m.l_CE_opt_m
        F0 = m.F_max_N * q * fisom(m, l)
        F_pee = el.F_PEE_eq14(l, m.l_PEE0_m, m.nu_PEE, m.K_PEE)
        F_see = F_pee + rng.uniform(0.0, 1.5) * F0
        ldot_m = rng.uniform(-0.15, 0.15)
        yield q, l, F_see, F_pee, ldot_m


def test_parallel_damping_root_satisfies_eq16(m):
    for q, l, F_see, F_pee, _ in _random_states(m):
        a0, A, B = hill_state(m, l, q)
        v = el.quadratic_minus_root(*el.coefficients_parallel_eq19(F_see, F_pee, m.F_max_N, a0, A, B, m.l_CE_opt_m, 6.0))
        res = F_see - (F_pee + 6.0 * v + F_ce_paper(m, v, a0, A, B))          # Eq. 16
        assert abs(res) <= 1e-9 * m.F_max_N
        assert v < B * m.l_CE_opt_m                                            # left of the pole of Eq. 6


def test_constant_serial_damping_root_satisfies_eq21(m):
    for q, l, F_see, F_pee, ldm in _random_states(m):
        a0, A, B = hill_state(m, l, q)
        v = el.quadratic_minus_root(*el.coefficients_serial_constant_eq22(F_see, F_pee, m.F_max_N, a0, A, B,
                                                                          m.l_CE_opt_m, 6.0, ldm))
        res = F_see + 6.0 * (ldm - v) - (F_pee + F_ce_paper(m, v, a0, A, B))   # Eq. 21
        assert abs(res) <= 1e-9 * m.F_max_N


def test_force_dependent_serial_damping_root_satisfies_eq23(m):
    d_max = 0.3 * 30.0 * 0.1 / (0.015 * 1.0)   # Eq. 23 with Table 2: 60 Ns/m
    for q, l, F_see, F_pee, ldm in _random_states(m):
        a0, A, B = hill_state(m, l, q)
        v = el.quadratic_minus_root(*el.coefficients_serial_force_eq24(F_see, F_pee, m.F_max_N, a0, A, B,
                                                                       m.l_CE_opt_m, d_max, 0.01, ldm))
        F_ce = F_ce_paper(m, v, a0, A, B)
        res = F_see + d_max * ((1 - 0.01) * F_ce / m.F_max_N + 0.01) * (ldm - v) - (F_pee + F_ce)   # Eq. 23
        assert abs(res) <= 1e-9 * m.F_max_N


def test_R_SE_one_turns_eq24_into_eq22(m):
    for q, l, F_see, F_pee, ldm in _random_states(m, n=50):
        a0, A, B = hill_state(m, l, q)
        c24 = el.coefficients_serial_force_eq24(F_see, F_pee, m.F_max_N, a0, A, B, m.l_CE_opt_m, 60.0, 1.0, ldm)
        c22 = el.coefficients_serial_constant_eq22(F_see, F_pee, m.F_max_N, a0, A, B, m.l_CE_opt_m, 60.0, ldm)
        assert c24 == pytest.approx(c22, rel=1e-13, abs=1e-13)


def test_damped_roots_tend_to_eq6_as_damping_vanishes(m):
    """NOTES.md: the '-' root is the physical one in Eqs. 20, 22, 24, tending to Eq. 6."""
    for q, l, F_see, F_pee, ldm in _random_states(m, n=100):
        a0, A, B = hill_state(m, l, q)
        F_ce = F_see - F_pee
        if F_ce > m.F_max_N * a0:
            continue   # Eq. 6 itself is the concentric branch
        v6 = el.v_CE_concentric_eq6(F_ce, m.F_max_N, a0, A, B, m.l_CE_opt_m)
        d = 1e-9
        roots = (el.coefficients_parallel_eq19(F_see, F_pee, m.F_max_N, a0, A, B, m.l_CE_opt_m, d),
                 el.coefficients_serial_constant_eq22(F_see, F_pee, m.F_max_N, a0, A, B, m.l_CE_opt_m, d, ldm),
                 el.coefficients_serial_force_eq24(F_see, F_pee, m.F_max_N, a0, A, B, m.l_CE_opt_m, d, 0.01, ldm))
        for c in roots:
            assert el.quadratic_minus_root(*c) == pytest.approx(v6, abs=1e-8)


# ------------------------------------------------------------------ Eq. 15, limits, activation rate

def test_eq15_keeps_the_force_balance_of_the_overstretched_CE():
    # Eq. 15 is d/dt (F_SEE - F_PEE) = 0: k_SEE (dl_m/dt - dl_CE/dt) = k_PEE dl_CE/dt
    for ldm, kp, ks in ((0.1, 2e3, 1.8e4), (-0.05, 5e4, 1e3), (0.02, 0.0, 1e4)):
        v = el.v_CE_overstretched_eq15(ldm, kp, ks)
        assert ks * (ldm - v) == pytest.approx(kp * v, rel=1e-12, abs=1e-15)


def _packed(cfg, variant):
    return mech.pack(cfg, Mode.CONCENTRIC, 0.1, variant, Extensions(), 0.0597)


@pytest.mark.parametrize("variant", list(Variant))
def test_CE_validity_limits_of_sect_2_2_3(cfg, variant):
    P, flags = _packed(cfg, variant)
    m = cfg.muscle
    code = int(flags[mech.F_VARIANT])
    a0, A, B = hill_state(m, m.l_CE_opt_m, 1.0)
    # l_CE < 0.01 l_CE,opt: the CE stops
    assert mech._v_ce(code, 0.009 * m.l_CE_opt_m, -0.1, 20.0, 0.0, 1e4, 0.0, a0, A, B, P) == 0.0
    # l_CE > 1.99 l_CE,opt: Eq. 15
    v = mech._v_ce(code, 2.0 * m.l_CE_opt_m, 0.05, 40.0, 30.0, 1.5e4, 5e3, a0, A, B, P)
    assert v == pytest.approx(0.05 / (1 + 5e3 / 1.5e4), rel=1e-12)


@pytest.mark.parametrize("variant", list(Variant))
def test_kinetics_finite_where_F_isom_underflows(cfg, variant):
    # F_isom(1.9 l_CE,opt) = exp(-(0.9/0.14)^3) ~ 1e-115 < F_EPS: no 0/0 in Eq. 7 (Sect. 2.2.3)
    P, flags = _packed(cfg, variant)
    m = cfg.muscle
    for l_ce in (1.9 * m.l_CE_opt_m, 0.02 * m.l_CE_opt_m):
        x = l_ce + m.l_SEE0_m + 1e-3
        out = mech.kinetics(0.5, l_ce, x, -0.01, P, flags)
        assert all(math.isfinite(o) for o in out)


def test_eq1_activation_rate(m):
    # rest at q0 without stimulation; with beta_q = 1 the fixed point for STIM = 1 is 1 + q0
    assert el.activation_rate_eq1(1e-4, 0.0, 0.025, 1.0, 1e-4) == 0.0
    assert el.activation_rate_eq1(1.0 + 1e-4, 1.0, 0.025, 1.0, 1e-4) == pytest.approx(0.0, abs=1e-12)
    # general beta: fixed point q0 + S / (S (1 - beta) + beta)
    S, beta = 0.6, 0.5
    qs = 1e-4 + S / (S * (1 - beta) + beta)
    assert el.activation_rate_eq1(qs, S, 0.025, beta, 1e-4) == pytest.approx(0.0, abs=1e-12)
    assert el.activation_rate_eq1(0.3, 1.0, 0.025, 1.0, 1e-4) == pytest.approx((1.0 - (0.3 - 1e-4)) / 0.025)
