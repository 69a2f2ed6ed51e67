"""The state-space contract: MTC + load on the rig (Fig. 1, Fig. 3), one right-hand side.

State y (float64[4], SI units), in this order:

  0  a     activation state: q (Eq. 1, Zajac) or gamma (Hatze), 1
  1  l_CE  CE length, m
  2  x     path length from the MTC origin to the load attachment, m (= l_m when the
           series compliance of the path is 0; the load height is x_support - x)
  3  v     dx/dt, m/s (negative while the load rises); 0 unless the phase is FREE

Inputs: STIM (0..1, constant over a 1 ms sample) and the phase (CLAMPED, HELD, RESTING,
FREE). Parameters: the packed float64 vector built by ``pack`` from a ``Config``; flags
(variant, Hill activation dependence, activation dynamics) as int64[3].

The path may contain a series compliance c (m/N): the transducer in isometric mode
(0.5 um/N) or the wire and reel in concentric / quick-release mode (an extension, 0 by
default). The MTC length then solves l_m + c F_SEE(l_m - l_CE) = x, and
dl_m/dt = (dx/dt + c k_SEE dl_CE/dt) / (1 + c k_SEE). With serial damping the damper
force is left out of that constraint (c F_damp is below 1e-7 m for the transducer).

Every integrator, the 1 kHz stepper, the batch simulator and the model lab call ``rhs``.
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import jit
from .elements import (
    A_rel_eq8, B_rel_eq9, F_CE_eq17, F_isom_eq5, F_PEE_eq14, F_SEE_eq4, activation_length_factor,
    activation_rate_eq1,
    coefficients_parallel_eq19, coefficients_serial_constant_eq22, coefficients_serial_force_eq24,
    dF_PEE_dl_eq14, dF_SEE_dl_eq4, hatze_activation, hatze_gamma_rate, quadratic_minus_root,
    v_CE_overstretched_eq15, v_CE_undamped,
)
from .parameters import Activation, Config, Extensions, HillActivation, Mode, Phase, Variant

# ---- packed parameter vector layout (indices are compile-time constants for numba) --------
TAU_Q, BETA_Q, Q0, FMAX, LOPT, DW_ASC, NU_ASC, DW_DES, NU_DES, AREL0, BREL0 = range(11)
SECC, FECC, LPEE0, NU_PEE, K_PEE, LSEE0, LSEE_NLL, NU_SEE, K_SEE_NL, K_SEE_L = range(11, 21)
DF_SEE0, D_PE, D_SE, D_SE_MAX, R_SE, F_EPS, DVDF_CON, DVDF_ECC = range(21, 29)
MASS, GRAV, D_EXT, F_COUL, COMPL, V_EPS, X_SUPPORT = range(29, 36)
H_M, H_CETA, H_K, H_NU, H_Q0 = range(36, 41)
ACT_K = 41
N_PARAMS = 42

# flags
F_VARIANT, F_VANSOEST, F_HATZE = 0, 1, 2
VARIANT_CODE = {Variant.NONE: 0, Variant.PARALLEL_DAMPING: 1, Variant.SERIAL_DAMPING_CONSTANT: 2,
                Variant.SERIAL_DAMPING_FORCE_DEPENDENT: 3, Variant.EXTERNAL_DAMPING: 4}
V_NONE, V_PARALLEL, V_SERIAL_CONST, V_SERIAL_FORCE, V_EXTERNAL = 0, 1, 2, 3, 4
PHASE_CODE = {Phase.CLAMPED: 0, Phase.HELD: 1, Phase.RESTING: 2, Phase.FREE: 3}
PHASE_FROM_CODE = {v: k for k, v in PHASE_CODE.items()}
P_CLAMPED, P_HELD, P_RESTING, P_FREE = 0, 1, 2, 3

COULOMB_V_EPS = 1e-3  # m/s: dry friction is smoothed as F_c tanh(v / v_eps) to keep the rhs C1


def pack(config: Config, mode: Mode, load_kg: float | None, variant: Variant,
         extensions: Extensions, x_support: float) -> tuple[np.ndarray, np.ndarray]:
    """Parameter vector and flags for the kernels (all derived constants computed here)."""
    m, r, h = config.muscle, config.rig, config.hatze
    P = np.zeros(N_PARAMS)
    P[TAU_Q], P[BETA_Q], P[Q0] = m.tau_q_s, m.beta_q, m.q0
    P[FMAX], P[LOPT] = m.F_max_N, m.l_CE_opt_m
    P[DW_ASC], P[NU_ASC], P[DW_DES], P[NU_DES] = m.dW_asc, m.nu_CE_asc, m.dW_des, m.nu_CE_des
    P[AREL0], P[BREL0], P[SECC], P[FECC] = m.A_rel0, m.B_rel0_per_s, m.S_ecc, m.F_ecc
    P[LPEE0], P[NU_PEE], P[K_PEE] = m.l_PEE0_m, m.nu_PEE, m.K_PEE
    P[LSEE0], P[LSEE_NLL], P[NU_SEE] = m.l_SEE0_m, m.l_SEE_nll_m, m.nu_SEE
    P[K_SEE_NL], P[K_SEE_L], P[DF_SEE0] = m.K_SEE_nl, m.K_SEE_l_N_per_m, m.dF_SEE0_N
    P[D_PE], P[D_SE], P[D_SE_MAX], P[R_SE] = m.d_PE_N_s_per_m, m.d_SE_N_s_per_m, m.d_SE_max_N_s_per_m, m.R_SE
    P[F_EPS], P[DVDF_CON], P[DVDF_ECC] = m.F_EPS, m.dVdF_con, m.dVdF_ecc
    # the rig's hidden moving mass weighs and accelerates with the load
    P[MASS] = load_kg + r.moving_mass_kg if load_kg is not None else 1.0
    P[GRAV], P[D_EXT] = r.g_m_per_s2, r.d_ext_N_s_per_m
    P[F_COUL] = extensions.coulomb_friction_N
    if Mode(mode) is Mode.ISOMETRIC:
        P[COMPL] = config.instruments.transducer_compliance_m_per_N
    else:
        P[COMPL] = extensions.series_compliance_m_per_N
    P[V_EPS], P[X_SUPPORT] = COULOMB_V_EPS, x_support
    P[H_M], P[H_CETA], P[H_K], P[H_NU], P[H_Q0] = h.m_per_s, h.c_mol_per_l * h.eta_l_per_mol, h.k, h.nu, h.q0
    P[ACT_K] = extensions.activation_length_exponent
    flags = np.array([VARIANT_CODE[Variant(variant)],
                      1 if m.hill_activation is HillActivation.VAN_SOEST_BOBBERT else 0,
                      1 if extensions.activation is Activation.HATZE else 0], dtype=np.int64)
    return P, flags


@jit
def activation_q(a, l_ce, P, flags):
    """Activation q from the activation state (identity for Eq. 1, Hatze's q(gamma, l_CE))."""
    if flags[F_HATZE] == 1:
        return hatze_activation(a, l_ce, P[LOPT], P[H_CETA], P[H_K], P[H_NU], P[H_Q0])
    return a


@jit
def mtc_length(l_ce, x, P):
    """MTC length l_m from the path length x: l_m + c F_SEE(l_m - l_CE) = x (Newton, monotone)."""
    c = P[COMPL]
    if c <= 0.0:
        return x
    l_m = x  # phi(l_m) = l_m + c F_SEE - x is convex and increasing: Newton from the right converges
    for _ in range(50):
        l_se = l_m - l_ce
        phi = l_m + c * F_SEE_eq4(l_se, P[LSEE0], P[LSEE_NLL], P[NU_SEE], P[K_SEE_NL], P[K_SEE_L], P[DF_SEE0]) - x
        dphi = 1.0 + c * dF_SEE_dl_eq4(l_se, P[LSEE0], P[LSEE_NLL], P[NU_SEE], P[K_SEE_NL], P[K_SEE_L])
        step = phi / dphi
        l_m -= step
        if abs(step) < 1e-15:
            break
    return l_m


@jit
def _v_ce(variant, l_ce, ldot_m, F_see, F_pee, k_see, k_pee, a0, A, B, P):
    """dl_CE/dt for one damping variant (Sects. 2.2.3-2.2.6)."""
    l_opt = P[LOPT]
    if l_ce < 0.01 * l_opt:          # Sect. 2.2.3: heavily shortened CE stops
        return 0.0
    if l_ce > 1.99 * l_opt:          # Sect. 2.2.3: over-stretched CE follows Eq. 15
        return v_CE_overstretched_eq15(ldot_m, k_pee, k_see)
    if variant == V_PARALLEL:
        C2, C1, C0 = coefficients_parallel_eq19(F_see, F_pee, P[FMAX], a0, A, B, l_opt, P[D_PE])
        return quadratic_minus_root(C2, C1, C0)
    if variant == V_SERIAL_CONST:
        C2, C1, C0 = coefficients_serial_constant_eq22(F_see, F_pee, P[FMAX], a0, A, B, l_opt, P[D_SE], ldot_m)
        return quadratic_minus_root(C2, C1, C0)
    if variant == V_SERIAL_FORCE:
        C2, C1, C0 = coefficients_serial_force_eq24(F_see, F_pee, P[FMAX], a0, A, B, l_opt,
                                                    P[D_SE_MAX], P[R_SE], ldot_m)
        return quadratic_minus_root(C2, C1, C0)
    # none / external damping: Eq. 3 gives F_CE, Eq. 6 and its continuations give the velocity
    return v_CE_undamped(F_see - F_pee, P[FMAX], a0, A, B, l_opt, P[SECC], P[FECC], P[DVDF_CON], P[DVDF_ECC])


@jit
def kinetics(a, l_ce, x, xdot, P, flags):
    """Everything the rhs and the outputs need at one state.

    Returns (q, l_m, dl_m/dt, dl_CE/dt, F_m, F_CE): MTC force F_m (tension > 0, N) includes the
    serial damper force; F_CE is the contractile force (N).
    """
    variant = flags[F_VARIANT]
    q = activation_q(a, l_ce, P, flags)
    l_m = mtc_length(l_ce, x, P)
    l_se = l_m - l_ce
    F_see = F_SEE_eq4(l_se, P[LSEE0], P[LSEE_NLL], P[NU_SEE], P[K_SEE_NL], P[K_SEE_L], P[DF_SEE0])
    k_see = dF_SEE_dl_eq4(l_se, P[LSEE0], P[LSEE_NLL], P[NU_SEE], P[K_SEE_NL], P[K_SEE_L])
    F_pee = F_PEE_eq14(l_ce, P[LPEE0], P[NU_PEE], P[K_PEE])
    k_pee = dF_PEE_dl_eq14(l_ce, P[LPEE0], P[NU_PEE], P[K_PEE])
    F_iso = F_isom_eq5(l_ce, P[LOPT], P[DW_ASC], P[NU_ASC], P[DW_DES], P[NU_DES])
    if F_iso < P[F_EPS]:
        F_iso = P[F_EPS]
    a0 = q * F_iso
    vs = flags[F_VANSOEST] == 1
    A = A_rel_eq8(l_ce, q, P[LOPT], P[AREL0], F_iso, vs)
    B = B_rel_eq9(q, P[BREL0], vs)
    ck = P[COMPL] * k_see
    ratio = 1.0 / (1.0 + ck)
    ldot_m = xdot * ratio
    v_ce = _v_ce(variant, l_ce, ldot_m, F_see, F_pee, k_see, k_pee, a0, A, B, P)
    if ck > 0.0:
        for _ in range(2):  # dl_m/dt and dl_CE/dt depend on each other through the compliance
            ldot_m = (xdot + ck * v_ce) * ratio
            v_ce = _v_ce(variant, l_ce, ldot_m, F_see, F_pee, k_see, k_pee, a0, A, B, P)
        ldot_m = (xdot + ck * v_ce) * ratio
    if variant == V_SERIAL_CONST:
        F_m = F_see + P[D_SE] * (ldot_m - v_ce)                       # Eq. 21, left side
    elif variant == V_SERIAL_FORCE:
        F_ce_ = F_CE_eq17(v_ce, P[FMAX], a0, A, B, P[LOPT])
        F_m = F_see + P[D_SE_MAX] * ((1.0 - P[R_SE]) * F_ce_ / P[FMAX] + P[R_SE]) * (ldot_m - v_ce)  # Eq. 23
    else:
        F_m = F_see
    if variant == V_PARALLEL:
        F_ce = F_see - F_pee - P[D_PE] * v_ce                          # Eq. 16
    else:
        F_ce = F_m - F_pee
    return q, l_m, ldot_m, v_ce, F_m, F_ce


@jit
def rhs(y, stim, phase, P, flags, dy):
    """dy/dt of the state-space contract (writes into dy). Autonomous within a sample."""
    a, l_ce, x, v = y[0], y[1], y[2], y[3]
    xdot = v if phase == P_FREE else 0.0
    q, l_m, ldot_m, v_ce, F_m, F_ce = kinetics(a, l_ce, x, xdot, P, flags)
    if flags[F_HATZE] == 1:
        dy[0] = hatze_gamma_rate(a, stim, P[H_M])
    else:
        tau_q = P[TAU_Q]
        if P[ACT_K] != 0.0:
            tau_q *= activation_length_factor(l_ce, P[LOPT], P[ACT_K])
        dy[0] = activation_rate_eq1(a, stim, tau_q, P[BETA_Q], P[Q0])
    dy[1] = v_ce
    dy[2] = xdot
    if phase == P_FREE:
        # load: m d2h/dt2 = F_m - m g - d_ext dh/dt - F_c sgn(dh/dt), with h = x_support - x
        f = F_m - P[MASS] * P[GRAV]
        if flags[F_VARIANT] == V_EXTERNAL:
            f += P[D_EXT] * v
        if P[F_COUL] > 0.0:
            f += P[F_COUL] * math.tanh(v / P[V_EPS])
        dy[3] = -f / P[MASS]
    else:
        dy[3] = 0.0


@jit
def lift_off_margin(y, P, flags):
    """Event function of lift-off from the support: F_m - m g - F_c (N); > 0 lifts the load."""
    q, l_m, ldot_m, v_ce, F_m, F_ce = kinetics(y[0], y[1], y[2], 0.0, P, flags)
    return F_m - P[MASS] * P[GRAV] - P[F_COUL]


@jit
def release_phase(y, P, flags):
    """Phase after the electromagnet lets go: FREE if the load is above its support or the MTC
    pulls harder than weight + friction, else RESTING. Returns (phase, lifts_off_now)."""
    above = y[2] < P[X_SUPPORT]
    if above or lift_off_margin(y, P, flags) > 0.0:
        return P_FREE, not above
    return P_RESTING, False
