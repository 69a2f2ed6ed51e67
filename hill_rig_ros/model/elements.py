"""Model elements of Günther, Schmitt & Wank (2007), one function per equation.

Scalar functions of floats in SI units (m, s, N), free of Python objects so that numba
can compile them (see ``_jit``). Each docstring names its equation in the paper so a
reader can check the code line by line. Eq. 5 is written with the minus sign that the
PDF extraction lost (docs/model.md).
"""
from __future__ import annotations

import math

from ._jit import jit


# --- Activation --------------------------------------------------------------------------
@jit
def activation_rate_eq1(q, stim, tau_q, beta_q, q0):
    """Eq. 1, activation dynamics (Zajac 1989 with minimum activation q0): dq/dt (1/s)."""
    return (stim - stim * (1.0 - beta_q) * (q - q0) - beta_q * (q - q0)) / tau_q


#: bounds of the length factor of tau_q: the time constant stays within a factor of about
#: three of tau_q however far the CE is from l_CE,opt (the power law has no physiological
#: basis beyond the working range 0.6-1.4 l_CE,opt)
ACTIVATION_LENGTH_FACTOR_BOUNDS = (0.3, 3.0)


@jit
def activation_length_factor(l_ce, l_opt, k):
    """Length-dependent activation (Hatze 1977's dq/dt(l_CE, q), in its simplest form): the
    factor (l_CE/l_CE,opt)^-k on both time constants of Eq. 1, bounded to
    ACTIVATION_LENGTH_FACTOR_BOUNDS; k > 0 makes activation and deactivation faster at
    longer CE lengths, k = 0 is Eq. 1."""
    lo, hi = ACTIVATION_LENGTH_FACTOR_BOUNDS
    f = (l_ce / l_opt) ** (-k)
    if f < lo:
        return lo
    if f > hi:
        return hi
    return f


@jit
def hatze_rho(l_ce, l_opt, c_eta, k):
    """Hatze (1977): length dependence rho(l_CE) = c eta (k - 1)/(k - l_CE/l_opt) l_CE/l_opt."""
    lr = l_ce / l_opt
    den = k - lr
    if den < 1e-6:  # rho has a pole at l_CE = k l_opt, far outside the physiological range
        den = 1e-6
    return c_eta * (k - 1.0) / den * lr


@jit
def hatze_activation(gamma, l_ce, l_opt, c_eta, k, nu, q0):
    """Hatze (1977): q(gamma, l_CE) = (q0 + (rho gamma)^nu) / (1 + (rho gamma)^nu)."""
    x = hatze_rho(l_ce, l_opt, c_eta, k) * max(gamma, 0.0)
    xn = x ** nu
    return (q0 + xn) / (1.0 + xn)


@jit
def hatze_gamma_rate(gamma, stim, m):
    """Hatze (1977): d(gamma)/dt = m (STIM - gamma) (1/s), gamma the relative Ca2+ concentration."""
    return m * (stim - gamma)


# --- Force-length relations ----------------------------------------------------------------
@jit
def F_isom_eq5(l_ce, l_opt, dW_asc, nu_asc, dW_des, nu_des):
    """Eq. 5, isometric force-length relation: exp(-|(l_CE/l_CE,opt - 1)/dW_limb|^nu_limb)."""
    x = l_ce / l_opt - 1.0
    if x < 0.0:
        return math.exp(-(abs(x / dW_asc) ** nu_asc))
    return math.exp(-(abs(x / dW_des) ** nu_des))


@jit
def F_SEE_eq4(l_se, l_see0, l_see_nll, nu_see, K_nl, K_l, dF0):
    """Eq. 4, SEE force-length (N): 0 / K_nl (l - l0)^nu / dF0 + K_l (l - l_nll)."""
    if l_se < l_see0:
        return 0.0
    if l_se < l_see_nll:
        return K_nl * (l_se - l_see0) ** nu_see
    return dF0 + K_l * (l_se - l_see_nll)


@jit
def dF_SEE_dl_eq4(l_se, l_see0, l_see_nll, nu_see, K_nl, K_l):
    """Derivative of Eq. 4 with respect to l_SE (N/m); continuous at l_SEE,nll."""
    if l_se < l_see0:
        return 0.0
    if l_se < l_see_nll:
        return nu_see * K_nl * (l_se - l_see0) ** (nu_see - 1.0)
    return K_l


@jit
def F_PEE_eq14(l_ce, l_pee0, nu_pee, K_pee):
    """Eq. 14, PEE force-length (N): K_PEE (l_CE - l_PEE,0)^nu_PEE beyond the rest length."""
    if l_ce < l_pee0:
        return 0.0
    return K_pee * (l_ce - l_pee0) ** nu_pee


@jit
def dF_PEE_dl_eq14(l_ce, l_pee0, nu_pee, K_pee):
    """Derivative of Eq. 14 with respect to l_CE (N/m)."""
    if l_ce < l_pee0:
        return 0.0
    return nu_pee * K_pee * (l_ce - l_pee0) ** (nu_pee - 1.0)


# --- Hill parameters -----------------------------------------------------------------------
@jit
def A_rel_eq8(l_ce, q, l_opt, A_rel0, F_isom, van_soest):
    """Eqs. 8, 10/12: A_rel = A_rel0 L_Arel(l_CE) Q_Arel(q)."""
    L = 1.0 if l_ce < l_opt else F_isom          # Eq. 8
    if van_soest:
        Q = q                                     # Eq. 10
    else:
        Q = 0.25 * (1.0 + 3.0 * q)                # Eq. 12
    return A_rel0 * L * Q


@jit
def B_rel_eq9(q, B_rel0, van_soest):
    """Eqs. 9, 11/13: B_rel = B_rel0 L_Brel Q_Brel(q), L_Brel = 1 (1/s)."""
    if van_soest:
        Q = q / 0.3 if q < 0.3 else 1.0           # Eq. 11
    else:
        Q = (3.0 + 4.0 * q) / 7.0                 # Eq. 13
    return B_rel0 * Q


@jit
def v_max_eq7(A_rel, B_rel, l_opt, q, F_isom):
    """Eq. 7, maximum shortening velocity at F_CE = 0 (m/s, positive number)."""
    return B_rel / A_rel * l_opt * q * F_isom


# --- Contraction dynamics ------------------------------------------------------------------
@jit
def v_CE_concentric_eq6(F_ce, F_max, a0, A_rel, B_rel, l_opt):
    """Eq. 6, Hill relation solved for dl_CE/dt (m/s); a0 = q F_isom."""
    return B_rel * l_opt * (1.0 - (a0 + A_rel) / (F_ce / F_max + A_rel))


@jit
def F_CE_eq17(v_ce, F_max, a0, A_rel, B_rel, l_opt):
    """Eq. 17, Eq. 6 solved for the CE force (N)."""
    return F_max * ((a0 + A_rel) / (1.0 - v_ce / (B_rel * l_opt)) - A_rel)


@jit
def eccentric_hill_constants(a0, A_rel, B_rel, S_ecc, F_ecc):
    """Van Soest & Bobbert (1993) eccentric hyperbola written like Eq. 6 (Haeufle et al. 2014).

    Returns (A_rel,e, B_rel,e): pole at F_CE = F_ecc F_max q F_isom, zero velocity at the
    isometric force, slope dF/dv at 0+ equal to S_ecc times the slope at 0-.
    """
    A_e = -F_ecc * a0
    B_e = B_rel * (1.0 - F_ecc) * a0 / (S_ecc * (a0 + A_rel))
    return A_e, B_e


@jit
def v_CE_undamped(F_ce, F_max, a0, A_rel, B_rel, l_opt, S_ecc, F_ecc, dVdF_con, dVdF_ecc):
    """dl_CE/dt from the CE force without extra damping (Eq. 6 and Sect. 2.2.3).

    F_CE < 0: linear continuation dVdF_con F_CE; 0 <= F_CE <= F0: Eq. 6; F_CE > F0: van Soest &
    Bobbert eccentric hyperbola, continued linearly (slope dVdF_ecc) beyond the C1 transition
    point (F_trans, v_trans) just before its pole.
    """
    if F_ce < 0.0:
        # continued from Eq. 6's value at F_CE = 0 (-v_max): the paper's dVdF_con F_CE
        # alone jumps by v_max there, and a discontinuous rhs makes the result depend on
        # the integrator (docs/model.md, "Negative CE force")
        return v_CE_concentric_eq6(0.0, F_max, a0, A_rel, B_rel, l_opt) + dVdF_con * F_ce
    F0 = F_max * a0
    if F_ce <= F0:
        return v_CE_concentric_eq6(F_ce, F_max, a0, A_rel, B_rel, l_opt)
    A_e, B_e = eccentric_hill_constants(a0, A_rel, B_rel, S_ecc, F_ecc)
    # Slope of the hyperbola: dv/dF = B_e l_opt (a0 + A_e) / (F_max (F/F_max + A_e)^2) = dVdF_ecc
    # at f_trans = -A_e - sqrt(B_e l_opt (a0 + A_e) / (F_max dVdF_ecc)) (left of the pole).
    f_trans = -A_e - math.sqrt(B_e * l_opt * (a0 + A_e) / (F_max * dVdF_ecc))
    F_trans = F_max * f_trans
    if F_ce < F_trans:
        return B_e * l_opt * (1.0 - (a0 + A_e) / (F_ce / F_max + A_e))
    v_trans = B_e * l_opt * (1.0 - (a0 + A_e) / (f_trans + A_e))
    return dVdF_ecc * (F_ce - F_trans) + v_trans


@jit
def quadratic_minus_root(C2, C1, C0):
    """Root (-C1 - sqrt(C1^2 - 4 C2 C0)) / (2 C2) of Eq. 18 without cancellation.

    Written as 2 C0 / (-C1 + sqrt(C1^2 - 4 C2 C0)); it tends to -C0/C1 (Eq. 6) as C2 -> 0.
    """
    disc = C1 * C1 - 4.0 * C2 * C0
    if disc < 0.0:
        disc = 0.0
    den = -C1 + math.sqrt(disc)
    if den == 0.0:
        return 0.0
    return 2.0 * C0 / den


@jit
def coefficients_parallel_eq19(F_see, F_pee, F_max, a0, A_rel, B_rel, l_opt, d_pe):
    """Eq. 19, coefficients of Eq. 18 with constant parallel damping d_PE."""
    C2 = d_pe
    C1 = -(d_pe * l_opt * B_rel + F_see - F_pee + F_max * A_rel)
    C0 = l_opt * B_rel * (F_see - F_pee - F_max * a0)
    return C2, C1, C0


@jit
def coefficients_serial_constant_eq22(F_see, F_pee, F_max, a0, A_rel, B_rel, l_opt, d_se, ldot_m):
    """Eq. 22, coefficients of Eq. 18 with constant serial damping d_SE."""
    C2 = d_se
    C1 = -(d_se * (ldot_m + l_opt * B_rel) + F_see - F_pee + F_max * A_rel)
    C0 = l_opt * B_rel * (d_se * ldot_m + F_see - F_pee - F_max * a0)
    return C2, C1, C0


@jit
def coefficients_serial_force_eq24(F_see, F_pee, F_max, a0, A_rel, B_rel, l_opt, d_se_max, R_se, ldot_m):
    """Eq. 24, coefficients of Eq. 18 with force-dependent serial damping (Eq. 23)."""
    C2 = d_se_max * (R_se - A_rel * (1.0 - R_se))
    D0 = l_opt * B_rel * d_se_max * (R_se + (1.0 - R_se) * a0)
    C1 = -(C2 * ldot_m + D0 + F_see - F_pee + F_max * A_rel)
    C0 = D0 * ldot_m + l_opt * B_rel * (F_see - F_pee - F_max * a0)
    return C2, C1, C0


@jit
def v_CE_overstretched_eq15(ldot_m, dF_pee, dF_see):
    """Eq. 15: dl_CE/dt for l_CE > 1.99 l_CE,opt from the derivative of F_SEE = F_PEE."""
    if dF_see <= 0.0:
        return ldot_m
    return ldot_m / (1.0 + dF_pee / dF_see)
