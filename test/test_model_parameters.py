"""Table 2 parameter set and its derived constants (hill_rig_ros.model.parameters).

Expected values are typed from the paper (Günther, Schmitt & Wank 2007, Table 2 and its
footnotes a-c, Sect. 2.1, Sect. 3.1, Fig. 11) or follow analytically from Eqs. 4, 14, 23
and Sect. 2.2.3; none is copied from the code. Footnote values are printed with three
significant digits, so they are compared after rounding ours to three digits.
``../shared/NOTES.md``: the footnote's K_SEE,l(30 N) = 1.20e4 N/m is the *tangent*
stiffness of the non-linear SEE part at 30 N, while the K_SEE,l of Eq. 4 is
dF_SEE,0 / (dU_SEE,l l_SEE,0) = 1.83e4 N/m; both are checked here.
"""

import math

import pytest
from scipy.optimize import brentq

from hill_rig_ros.model import Mode, TrialPlan, load_config
from hill_rig_ros.model import elements as el


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def sig3(x):
    """x rounded to three significant digits (the precision of Table 2's footnotes)."""
    return float(f"{x:.3g}")


# ------------------------------------------------------------------ Table 2 as typed

TABLE2 = {  # paper, Table 2 (SI units)
    "tau_q_s": 1.0 / 40.0, "beta_q": 1.0, "q0": 1e-4,
    "F_max_N": 30.0, "l_CE_opt_m": 0.015, "dW_des": 0.14, "nu_CE_des": 3.0, "dW_asc": 0.57, "nu_CE_asc": 4.0,
    "A_rel0": 0.1, "B_rel0_per_s": 1.0, "S_ecc": 2.0, "F_ecc": 1.8,
    "L_PEE0": 0.9, "nu_PEE": 2.5, "F_PEE": 1.0,
    "l_SEE0_m": 0.045, "dU_SEE_nll": 0.1825, "dU_SEE_l": 0.073, "dF_SEE0_N": 60.0,
    "d_PE_N_s_per_m": 6.0, "d_SE_N_s_per_m": 6.0, "D_SE": 0.3, "R_SE": 0.01,
}


@pytest.mark.parametrize("name,value", sorted(TABLE2.items()))
def test_default_config_holds_table2(cfg, name, value):
    assert getattr(cfg.muscle, name) == pytest.approx(value, rel=1e-12)


def test_default_rig_instruments_and_hill_activation(cfg):
    # Sect. 3.1: l_m,0 = 0.0615 m; Fig. 11: d_ext = 6 Ns/m; Sect. 2.1.1: 20000 counts per
    # revolution of a 100 mm reel, +/-100 N, 0.5 um/N, 1000 Hz; Sect. 2.2.2: Eqs. 12-13 by default
    assert cfg.rig.l_m0_m == pytest.approx(0.0615, rel=1e-12)
    assert cfg.rig.d_ext_N_s_per_m == pytest.approx(6.0, rel=1e-12)
    assert cfg.rig.g_m_per_s2 == pytest.approx(9.81, rel=1e-3)
    ins = cfg.instruments
    assert ins.encoder_counts_per_rev == 20000 and ins.reel_circumference_m == pytest.approx(0.1)
    assert ins.encoder_resolution_m == pytest.approx(5e-6, rel=1e-12)
    assert ins.transducer_range_N == pytest.approx(100.0)
    assert ins.transducer_compliance_m_per_N == pytest.approx(0.5e-6, rel=1e-12)
    assert ins.sample_rate_hz == pytest.approx(1000.0)
    assert cfg.muscle.hill_activation.value == "paper"


def test_protocol_defaults_follow_sect_2_1_2(cfg):
    p = cfg.protocol
    assert p.loads_kg == pytest.approx((0.1, 0.2, 0.3, 0.4, 0.6, 0.8, 1.0, 1.4, 1.8))
    assert p.isometric_lengths_rel == pytest.approx((0.85, 0.88, 0.91, 0.94, 0.97, 1.00, 1.03, 1.06, 1.08, 1.10))
    assert p.concentric_start_rel == pytest.approx(0.97)        # Sect. 3.1.2
    assert p.quick_release_start_rel == pytest.approx(1.0)      # Fig. 5: release at l_m,0
    iso, con, qr = (TrialPlan.default(m, p) for m in (Mode.ISOMETRIC, Mode.CONCENTRIC, Mode.QUICK_RELEASE))
    assert (iso.stim_on_s, iso.stim_duration_s, iso.release_s) == (pytest.approx(0.1), pytest.approx(2.0), None)
    assert (con.stim_duration_s, con.release_s) == (pytest.approx(1.0), None)
    # quick release: 1 s isometric pre-contraction, 0.5 s after release (Sect. 2.1.2)
    assert qr.release_s == pytest.approx(1.0) and qr.stim_duration_s == pytest.approx(1.5)
    assert qr.stim_on_s == pytest.approx(0.0)


# ------------------------------------------------------------------ derived constants

def test_nu_SEE_is_ratio_of_stretches_2_5(cfg):
    # Eq. 4 and footnote c: nu_SEE = dU_SEE,nll / dU_SEE,l = 0.1825 / 0.073 = 2.5
    assert cfg.muscle.nu_SEE == pytest.approx(2.5, rel=1e-12)


def test_K_SEE_nl_matches_footnote_c(cfg):
    # K_SEE,nl = dF_SEE,0 / (dU_SEE,nll l_SEE,0)^nu_SEE = 9.82e6 N/m^2.5
    m = cfg.muscle
    assert sig3(m.K_SEE_nl) == 9.82e6
    assert m.K_SEE_nl == pytest.approx(60.0 / (0.1825 * 0.045) ** 2.5, rel=1e-12)


def test_K_SEE_l_of_eq4_is_1_83e4(cfg):
    # Eq. 4: K_SEE,l = dF_SEE,0 / (dU_SEE,l l_SEE,0) = 60 / (0.073 * 0.045) (NOTES.md)
    assert sig3(cfg.muscle.K_SEE_l_N_per_m) == 1.83e4


def _eq4(m, l_se):
    return el.F_SEE_eq4(l_se, m.l_SEE0_m, m.l_SEE_nll_m, m.nu_SEE, m.K_SEE_nl, m.K_SEE_l_N_per_m, m.dF_SEE0_N)


def test_footnote_K_SEE_l_30N_is_tangent_stiffness_of_eq4_at_30N(cfg):
    """Footnote c: K_SEE,l(30 N) = 1.20e4 N/m and dU_SEE(30 N) = 0.138.

    Located by root finding on Eq. 4 and differentiated by central differences. The exact
    tangent is nu F / dl = 12050 N/m, 0.4 % above the printed 1.20e4 (the footnote seems
    truncated rather than rounded), hence the 1 % tolerance.
    """
    m = cfg.muscle
    l30 = brentq(lambda l: _eq4(m, l) - 30.0, m.l_SEE0_m, m.l_SEE_nll_m, xtol=1e-16)
    assert sig3((l30 - m.l_SEE0_m) / m.l_SEE0_m) == 0.138
    h = 1e-8
    k = (_eq4(m, l30 + h) - _eq4(m, l30 - h)) / (2 * h)
    assert k == pytest.approx(1.20e4, rel=1e-2)
    # and it is not the linear-part constant of Eq. 4
    assert abs(k - m.K_SEE_l_N_per_m) > 5e3


def test_K_PEE_matches_footnote_b_and_reaches_F_PEE_Fmax(cfg):
    # Eq. 14: K_PEE = F_PEE F_max / (l_CE,opt (dW_des + 1 - L_PEE,0))^nu_PEE = 3.86e7 N/m^2.5,
    # so by construction F_PEE((1 + dW_des) l_CE,opt) = F_PEE F_max = 30 N
    m = cfg.muscle
    assert sig3(m.K_PEE) == 3.86e7
    f = el.F_PEE_eq14((1 + m.dW_des) * m.l_CE_opt_m, m.l_PEE0_m, m.nu_PEE, m.K_PEE)
    assert f == pytest.approx(m.F_PEE * m.F_max_N, rel=1e-12)
    assert m.l_PEE0_m == pytest.approx(0.9 * 0.015, rel=1e-12)


def test_v_max0_matches_footnote_a(cfg):
    # v_max,0 = B_rel,0 / A_rel,0 l_CE,opt = 1.0 / 0.1 * 0.015 = 0.15 m/s
    assert cfg.muscle.v_max0_m_per_s == pytest.approx(0.15, rel=1e-12)


def test_d_SE_max_is_60_Ns_per_m(cfg):
    # Eq. 23: d_SE,max = D_SE F_max A_rel,0 / (l_CE,opt B_rel,0) = 0.3 * 30 * 0.1 / 0.015 = 60 (Fig. 11)
    assert cfg.muscle.d_SE_max_N_s_per_m == pytest.approx(60.0, rel=1e-12)


def test_dVdF_slopes_of_sect_2_2_3(cfg):
    # dVdF_con = 1e3 F_max l_CE,opt B_rel,0 / A_rel,0 = 4.5e3, dVdF_ecc = 1e4 ... = 4.5e4, read
    # as m/(s N) (NOTES.md: the printed factors carry N m/s)
    m = cfg.muscle
    assert m.dVdF_con == pytest.approx(4.5e3, rel=1e-12)
    assert m.dVdF_ecc == pytest.approx(4.5e4, rel=1e-12)


def test_transition_length_and_force_of_eq4(cfg):
    # Fig. 4: transition at l_SEE,nll = (1 + dU_SEE,nll) l_SEE,0 with force dF_SEE,0
    m = cfg.muscle
    assert m.l_SEE_nll_m == pytest.approx(1.1825 * 0.045, rel=1e-12)
    assert _eq4(m, m.l_SEE_nll_m) == pytest.approx(60.0, rel=1e-12)


def test_derived_constants_follow_changed_inputs(cfg):
    # derived constants are computed from the inputs, never stored: doubling dF_SEE,0 doubles
    # both SEE constants; nu_SEE follows the stretch ratio
    m2 = cfg.replace_muscle(dF_SEE0_N=120.0, dU_SEE_l=0.0365).muscle
    assert m2.nu_SEE == pytest.approx(5.0, rel=1e-12)
    assert m2.K_SEE_l_N_per_m == pytest.approx(120.0 / (0.0365 * 0.045), rel=1e-12)
    assert m2.K_SEE_nl == pytest.approx(120.0 / (0.1825 * 0.045) ** 5.0, rel=1e-12)
    m3 = cfg.replace_muscle(A_rel0=0.4, B_rel0_per_s=4.0).muscle   # Fig. 10: same v_max
    assert m3.v_max0_m_per_s == pytest.approx(0.15, rel=1e-12)
    assert m3.d_SE_max_N_s_per_m == pytest.approx(60.0, rel=1e-12)
    assert math.isclose(m3.dVdF_con, 4.5e3, rel_tol=1e-12)
