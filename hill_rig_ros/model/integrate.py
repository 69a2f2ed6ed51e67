"""Integrators over the one right-hand side of ``mechanics.rhs``.

``advance`` integrates the rig over one sample interval [t0, t1] with constant inputs:
an adaptive Dormand-Prince 5(4) method for the non-stiff dynamics, switching to an
L-stable Rosenbrock 2(3) method (Shampine & Reichelt's ode23s, numerical Jacobian) where
the dynamics turn stiff, e.g. near the eccentric pole that the undamped model reaches in a
light-load quick release (docs/model.md, Sect. 2.2.3: dVdF_ecc = 4.5e4 m/(s N) for Table 2 gives
eigenvalues of order 1e8 1/s there; fixed-step explicit schemes blow up). Lift-off and landing are
located in time on a cubic Hermite interpolant of the accepted step, the phase switches and
the integration restarts at the event, so no event is stepped over.

All kernels compile with numba when available (``_jit``).
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import jit
from .mechanics import (
    LSEE0, P_FREE, P_RESTING, X_SUPPORT, kinetics, lift_off_margin, mtc_length, rhs,
)

# Dormand-Prince 5(4) coefficients
C2, C3, C4, C5 = 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0
A21 = 1.0 / 5.0
A31, A32 = 3.0 / 40.0, 9.0 / 40.0
A41, A42, A43 = 44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0
A51, A52, A53, A54 = 19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0
A61, A62, A63, A64, A65 = 9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0
B1, B3, B4, B5, B6 = 35.0 / 384.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0
E1, E3, E4, E5, E6, E7 = (71.0 / 57600.0, -71.0 / 16695.0, 71.0 / 1920.0, -17253.0 / 339200.0,
                          22.0 / 525.0, -1.0 / 40.0)
# Dormand-Prince continuous extension of order 4 (Hairer, Norsett & Wanner, dopri5)
D1, D3, D4, D5, D6, D7 = (-12715105075.0 / 11282082432.0, 87487479700.0 / 32700410799.0,
                          -10690763975.0 / 1880347072.0, 701980252875.0 / 199316789632.0,
                          -1453857185.0 / 822651844.0, 69997945.0 / 29380423.0)
# ode23s constants
ROS_D = 1.0 / (2.0 + math.sqrt(2.0))
ROS_E32 = 6.0 + math.sqrt(2.0)

N = 4
# A normal 1 ms sample takes 1-20 steps and a dense segment of 3 s a few 10^4; this bound
# turns a stalled integration (parameter sets far from Table 2) into a fast RuntimeError.
MAX_STEPS_PER_CALL = 200_000
H_MIN = 1e-13        # s, below this a step is taken regardless of the error (never seen in practice)
STIFF_H = 2e-6       # s, a DOPRI5 step this small signals stiffness -> Rosenbrock
# s, first step after a change of STIM: at rest the step grows to several ms, and a full
# 1 ms step across the onset of activation underestimates its own error about 6-fold
STIM_STEP_H = 1e-4
#: phase code of a sample the caller will not read (``trial.simulate_trial``'s ``samples``):
#: ``_fill`` neither interpolates nor writes it (the steps do not depend on the samples)
SKIP = -2
# Error scale per state (a, l_CE, x, v): sc_i = rtol (SCALE_i + |y_i|)
SCALE = np.array([1e-2, 1e-4, 1e-4, 1e-3])


@jit
def _err_norm(e, y0, y1, rtol):
    s = 0.0
    for i in range(N):
        sc = rtol * (SCALE[i] + max(abs(y0[i]), abs(y1[i])))
        r = e[i] / sc
        s += r * r
    return math.sqrt(s / N)


@jit
def _dopri_step(y, f0, h, stim, phase, P, flags, k2, k3, k4, k5, k6, f1, yt, y1, err):
    for i in range(N):
        yt[i] = y[i] + h * A21 * f0[i]
    rhs(yt, stim, phase, P, flags, k2)
    for i in range(N):
        yt[i] = y[i] + h * (A31 * f0[i] + A32 * k2[i])
    rhs(yt, stim, phase, P, flags, k3)
    for i in range(N):
        yt[i] = y[i] + h * (A41 * f0[i] + A42 * k2[i] + A43 * k3[i])
    rhs(yt, stim, phase, P, flags, k4)
    for i in range(N):
        yt[i] = y[i] + h * (A51 * f0[i] + A52 * k2[i] + A53 * k3[i] + A54 * k4[i])
    rhs(yt, stim, phase, P, flags, k5)
    for i in range(N):
        yt[i] = y[i] + h * (A61 * f0[i] + A62 * k2[i] + A63 * k3[i] + A64 * k4[i] + A65 * k5[i])
    rhs(yt, stim, phase, P, flags, k6)
    for i in range(N):
        y1[i] = y[i] + h * (B1 * f0[i] + B3 * k3[i] + B4 * k4[i] + B5 * k5[i] + B6 * k6[i])
    rhs(y1, stim, phase, P, flags, f1)
    for i in range(N):
        err[i] = h * (E1 * f0[i] + E3 * k3[i] + E4 * k4[i] + E5 * k5[i] + E6 * k6[i] + E7 * f1[i])
    return 7


@jit
def _solve4(W, b, out):
    """Solve W out = b (4x4, Gaussian elimination with partial pivoting; W, b are overwritten)."""
    for c in range(N):
        p = c
        for r in range(c + 1, N):
            if abs(W[r, c]) > abs(W[p, c]):
                p = r
        if p != c:
            for k in range(N):
                W[c, k], W[p, k] = W[p, k], W[c, k]
            b[c], b[p] = b[p], b[c]
        piv = W[c, c]
        if piv == 0.0:
            piv = 1e-300
        for r in range(c + 1, N):
            m = W[r, c] / piv
            if m != 0.0:
                for k in range(c, N):
                    W[r, k] -= m * W[c, k]
                b[r] -= m * b[c]
    for r in range(N - 1, -1, -1):
        s = b[r]
        for k in range(r + 1, N):
            s -= W[r, k] * out[k]
        d = W[r, r]
        out[r] = s / (d if d != 0.0 else 1e-300)


@jit
def _jacobian(y, f0, stim, phase, P, flags, J, yt, ft):
    for j in range(N):
        for i in range(N):
            yt[i] = y[i]
        d = 1.5e-8 * max(abs(y[j]), SCALE[j])
        yt[j] = y[j] + d
        rhs(yt, stim, phase, P, flags, ft)
        for i in range(N):
            J[i, j] = (ft[i] - f0[i]) / d
    return N


@jit
def _ros_step(y, f0, h, J, stim, phase, P, flags, k1, k2, k3, f1, f2, yt, y1, err, W, b):
    """One ode23s step (Shampine & Reichelt 1997), autonomous form. Returns rhs evaluations."""
    hd = h * ROS_D
    # k1 = W^-1 f0
    for i in range(N):
        for j in range(N):
            W[i, j] = (1.0 if i == j else 0.0) - hd * J[i, j]
        b[i] = f0[i]
    _solve4(W, b, k1)
    for i in range(N):
        yt[i] = y[i] + 0.5 * h * k1[i]
    rhs(yt, stim, phase, P, flags, f1)
    for i in range(N):
        for j in range(N):
            W[i, j] = (1.0 if i == j else 0.0) - hd * J[i, j]
        b[i] = f1[i] - k1[i]
    _solve4(W, b, k2)
    for i in range(N):
        k2[i] += k1[i]
        y1[i] = y[i] + h * k2[i]
    rhs(y1, stim, phase, P, flags, f2)
    for i in range(N):
        for j in range(N):
            W[i, j] = (1.0 if i == j else 0.0) - hd * J[i, j]
        b[i] = f2[i] - ROS_E32 * (k2[i] - f1[i]) - 2.0 * (k1[i] - f0[i])
    _solve4(W, b, k3)
    for i in range(N):
        err[i] = h / 6.0 * (k1[i] - 2.0 * k2[i] + k3[i])
    return 2


@jit
def _hermite(y0, f0, y1, f1, h, s, out):
    """Cubic Hermite interpolant at theta = s in [0, 1] of a step of size h."""
    h00 = (1.0 + 2.0 * s) * (1.0 - s) ** 2
    h10 = s * (1.0 - s) ** 2
    h01 = s * s * (3.0 - 2.0 * s)
    h11 = s * s * (s - 1.0)
    for i in range(N):
        out[i] = h00 * y0[i] + h10 * h * f0[i] + h01 * y1[i] + h11 * h * f1[i]


@jit
def _dopri_dense(y0, f0, k3, k4, k5, k6, f1, y1, h, s, out):
    """Dormand-Prince 4th-order dense output at theta = s of the step just taken."""
    for i in range(N):
        r2 = y1[i] - y0[i]
        r3 = h * f0[i] - r2
        r4 = r2 - h * f1[i] - r3
        r5 = h * (D1 * f0[i] + D3 * k3[i] + D4 * k4[i] + D5 * k5[i] + D6 * k6[i] + D7 * f1[i])
        out[i] = y0[i] + s * (r2 + (1.0 - s) * (r3 + s * (r4 + (1.0 - s) * r5)))


@jit
def _interpolate(y0, f0, k3, k4, k5, k6, f1, y1, h, s, dense_dopri, out):
    """State at theta = s of the last step: Dormand-Prince dense output, or cubic Hermite."""
    if dense_dopri:
        _dopri_dense(y0, f0, k3, k4, k5, k6, f1, y1, h, s, out)
    else:
        _hermite(y0, f0, y1, f1, h, s, out)


@jit
def write_sample(y, phase, P, flags, out, phase_out, k):
    """Outputs of sample k: (q, l_CE, l_m, dl_m/dt, F_m, height) and the phase code."""
    xdot = y[3] if phase == P_FREE else 0.0
    q, l_m, ldot_m, v_ce, F_m, F_ce = kinetics(y[0], y[1], y[2], xdot, P, flags)
    out[k, 0] = q
    out[k, 1] = y[1]
    out[k, 2] = l_m
    out[k, 3] = ldot_m
    out[k, 4] = F_m
    out[k, 5] = P[X_SUPPORT] - y[2]
    phase_out[k] = phase


@jit
def _fill(t, h, y0, f0, k3, k4, k5, k6, f1, y1, dense_dopri, phase, P, flags, out, phase_out, k_next,
          dt, ys):
    """Write every sample k >= k_next with t_k in (t, t + h] (except those marked SKIP);
    returns the next unfilled k."""
    n = out.shape[0]
    while k_next < n and k_next * dt <= t + h * (1.0 + 1e-12):
        if phase_out[k_next] != SKIP:
            s = (k_next * dt - t) / h
            if s >= 1.0:
                for i in range(N):
                    ys[i] = y1[i]
            elif dense_dopri:
                _dopri_dense(y0, f0, k3, k4, k5, k6, f1, y1, h, s, ys)
            else:
                _hermite(y0, f0, y1, f1, h, s, ys)
            write_sample(ys, phase, P, flags, out, phase_out, k_next)
        k_next += 1
    return k_next


@jit
def _slack_value(y, P):
    """l_SE - l_SEE,0 (m): where the SEE goes slack or taut Eq. 4 has its onset kink."""
    return mtc_length(y[1], y[2], P) - y[1] - P[LSEE0]


@jit
def _event_value(y, phase, P, flags):
    if phase == P_RESTING:
        return lift_off_margin(y, P, flags)
    if phase == P_FREE:
        return y[2] - P[X_SUPPORT]   # > 0: the load would be below its support
    return -1.0


@jit
def _locate(y, f0, k3, k4, k5, k6, f1, y1, h, dense_dopri, ye, phase, P, flags, kink, s0_taut):
    """Fraction theta of the step h where the dense output first crosses the event
    (kink False: _event_value > 0) or the SEE slack/taut kink (kink True: the sign of
    _slack_value differs from s0_taut); 60 bisections, the upper end returned."""
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        _interpolate(y, f0, k3, k4, k5, k6, f1, y1, h, mid, dense_dopri, ye)
        if kink:
            past = (_slack_value(ye, P) > 0.0) != s0_taut
        else:
            past = _event_value(ye, phase, P, flags) > 0.0
        if past:
            hi = mid
        else:
            lo = mid
    return hi


@jit
def _partial_step(y, f0, he, stiff, J, stim, phase, P, flags, k2, k3, k4, k5, k6, f1, yt, ye, err, W, b,
                  sampled, t, out, phase_out, k_next, dt, ys, stats):
    """Step of size he (to a located event or kink) from y into y, writing the samples it covers.

    The interpolant only locates theta; the state there comes from a proper step, so event
    states keep the method's order. On return f1 holds rhs(y). Returns the next unfilled k.
    """
    if stiff:
        stats[0] += _ros_step(y, f0, he, J, stim, phase, P, flags, k2, k3, k4, k5, f1, yt, ye, err, W, b)
    else:
        stats[0] += _dopri_step(y, f0, he, stim, phase, P, flags, k2, k3, k4, k5, k6, f1, yt, ye, err) - 1
    if sampled:
        k_next = _fill(t, he, y, f0, k3, k4, k5, k6, f1, ye, not stiff, phase, P, flags,
                       out, phase_out, k_next, dt, ys)
    for i in range(N):
        y[i] = ye[i]
    return k_next


@jit
def advance(y, t0, t1, stim, phase, P, flags, h, rtol, stats):
    """Integrate y in place from t0 to t1 with constant STIM, handling lift-off and landing.

    Returns (phase, h_next). stats (float64[6]) accumulates: [0] rhs evaluations, [1] accepted
    steps, [2] rejected steps, [3] Rosenbrock steps, [4] time of the first lift-off in this
    interval (nan if none), [5] time of the last landing (nan if none).
    """
    phase, h, k = advance_sampled(y, t0, t1, stim, phase, P, flags, h, rtol, stats, 1.0,
                                  np.empty((0, 6)), np.empty(0, dtype=np.int64), 0)
    return phase, h


@jit
def advance_sampled(y, t0, t1, stim, phase, P, flags, h, rtol, stats, dt, out, phase_out, k_next):
    """``advance`` across many samples: steps are not cut at sample ticks, and the outputs
    of every sample k >= k_next with t_k = k dt in (t0, t1] come from the dense output of
    the step that covers it (4th order for Dormand-Prince, cubic Hermite for Rosenbrock
    and event steps). Returns (phase, h_next, next unfilled k)."""
    f0 = np.empty(N)
    k2 = np.empty(N); k3 = np.empty(N); k4 = np.empty(N); k5 = np.empty(N); k6 = np.empty(N)
    f1 = np.empty(N); yt = np.empty(N); y1 = np.empty(N); err = np.empty(N); ye = np.empty(N)
    J = np.empty((N, N)); W = np.empty((N, N)); b = np.empty(N); ft = np.empty(N)
    ys = np.empty(N)
    sampled = out.shape[0] > 0
    h_max = 0.01  # s: a step never spans a lift-off margin that rises and falls again
    stats[4] = np.nan
    stats[5] = np.nan
    t = t0
    rhs(y, stim, phase, P, flags, f0)
    stats[0] += 1
    stiff = h < 0.0           # a negative hint carries "stiff" over from the previous interval
    h = abs(h)
    if h <= 0.0 or not math.isfinite(h):
        h = 1e-4
    g0 = _event_value(y, phase, P, flags)
    s0 = _slack_value(y, P)
    skip_kink = False
    n_iter = 0
    while t < t1:
        n_iter += 1
        if n_iter > MAX_STEPS_PER_CALL:
            raise RuntimeError("integration stalled: more than MAX_STEPS_PER_CALL steps in one advance "
                               "(stiff eccentric continuation far from Table 2; see docs/model.md)")
        last = False
        # steps while resting are capped at one sample: the lift-off time is then as accurate
        # as with one advance per sample (it is a feature the model lab reads)
        h = min(h, h_max if phase != P_RESTING else 1e-3)
        h_untruncated = h
        if t + h >= t1 - 1e-15 * max(1.0, abs(t1)):
            h = t1 - t
            last = True
        if stiff:
            stats[0] += _jacobian(y, f0, stim, phase, P, flags, J, yt, ft)
            stats[0] += _ros_step(y, f0, h, J, stim, phase, P, flags, k2, k3, k4, k5, f1, yt, y1, err, W, b)
            en = _err_norm(err, y, y1, rtol)   # f1 now holds rhs(y1)
            order = 3.0
        else:
            stats[0] += _dopri_step(y, f0, h, stim, phase, P, flags, k2, k3, k4, k5, k6, f1, yt, y1, err) - 1
            en = _err_norm(err, y, y1, rtol)
            order = 5.0
        finite = True
        for i in range(N):
            if not math.isfinite(y1[i]):
                finite = False
        if not finite:
            en = 1e10
        if en <= 1.0 or h <= H_MIN:
            if stiff:
                stats[3] += 1
            stats[1] += 1
            t_new = t1 if last else t + h
            g1 = _event_value(y1, phase, P, flags)
            # lift-off: margin crosses from <= 0 to > 0; landing: x crosses past the support
            # (a load that has just left its support starts FREE with g0 = 0 exactly)
            crossed = (phase == P_RESTING or phase == P_FREE) and g0 <= 0.0 and g1 > 0.0
            if crossed:
                he = _locate(y, f0, k3, k4, k5, k6, f1, y1, h, not stiff, ye, phase, P, flags, False, False) * h
                k_next = _partial_step(y, f0, he, stiff, J, stim, phase, P, flags, k2, k3, k4, k5, k6, f1, yt,
                                       ye, err, W, b, sampled, t, out, phase_out, k_next, dt, ys, stats)
                t = t + he
                if phase == P_RESTING:
                    phase = P_FREE
                    y[3] = 0.0
                    if math.isnan(stats[4]):
                        stats[4] = t
                else:
                    phase = P_RESTING
                    y[2] = P[X_SUPPORT]
                    y[3] = 0.0
                    stats[5] = t
                rhs(y, stim, phase, P, flags, f0)
                stats[0] += 1
                g0 = _event_value(y, phase, P, flags)
                s0 = _slack_value(y, P)
                if phase == P_RESTING and g0 > 0.0:
                    # landed while the MTC still pulls harder than the weight: lift off again
                    phase = P_FREE
                    if math.isnan(stats[4]):
                        stats[4] = t
                    rhs(y, stim, phase, P, flags, f0)
                    g0 = _event_value(y, phase, P, flags)
                h = max(h * 0.5, 1e-7)
                continue
            # The moving load can slacken the SEE and catch it again: step exactly to the
            # onset of Eq. 4 at l_SEE,0 (third derivative unbounded) instead of across it.
            s1 = _slack_value(y1, P) if phase == P_FREE else s0
            if phase == P_FREE and not skip_kink and (s0 > 0.0) != (s1 > 0.0):
                he = _locate(y, f0, k3, k4, k5, k6, f1, y1, h, not stiff, ye, phase, P, flags, True, s0 > 0.0) * h
                k_next = _partial_step(y, f0, he, stiff, J, stim, phase, P, flags, k2, k3, k4, k5, k6, f1, yt,
                                       ye, err, W, b, sampled, t, out, phase_out, k_next, dt, ys, stats)
                for i in range(N):
                    f0[i] = f1[i]
                t = t + he
                g0 = _event_value(y, phase, P, flags)
                s0 = _slack_value(y, P)
                skip_kink = True   # the next step starts on the kink: do not find it again
                h = max(h * 0.5, 1e-7)
                continue
            skip_kink = False
            s0 = s1
            if sampled:
                k_next = _fill(t, t_new - t, y, f0, k3, k4, k5, k6, f1, y1, not stiff, phase, P, flags,
                               out, phase_out, k_next, dt, ys)
            for i in range(N):
                y[i] = y1[i]
                f0[i] = f1[i]
            g0 = g1
            t = t_new
            fac = 5.0 if en == 0.0 else min(5.0, max(0.2, 0.9 * en ** (-1.0 / order)))
            h_prop = h * fac
            if stiff:
                # back to the explicit method once its stability limit (|h lambda| < ~3.3)
                # allows a comparable step: spectral radius bounded by the inf-norm of J
                rho = 0.0
                for i in range(N):
                    s = 0.0
                    for j in range(N):
                        s += abs(J[i, j])
                    rho = max(rho, s)
                if rho * h_prop < 3.0:
                    stiff = False
            # the last step was cut to end on t1: hand on the untruncated proposal as the hint
            h = max(h_prop, h_untruncated) if last else h_prop
        else:
            stats[2] += 1
            h = h * max(0.1, 0.9 * en ** (-1.0 / order))
            if not stiff and h < STIFF_H:
                stiff = True
    if stiff:
        return phase, -h, k_next
    return phase, h, k_next
