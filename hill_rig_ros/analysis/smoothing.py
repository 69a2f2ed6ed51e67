"""Smoothing and differentiation of 1 kHz encoder position records (docs/smoothing.md).

Günther, Schmitt & Wank (2007), Sect. 2.1.1: the load's displacement is read by a
20000-count encoder on a 100 mm reel (5 µm per count) at 1 kHz; "recorded time curves of
muscle length were smoothed using spline functions (Reinsch 1967)" and differentiated
to get velocity and, from m (g + a), the MTC force. This module does that, offline on a
whole record and online one sample at a time with a fixed lag.

Method
------
A penalised smoothing spline in the sense of Reinsch (1967): x minimises

    sum_i (y_i - x(u_i))^2 + lam * integral (d^m x / du^m)^2 du

on the sample-index abscissa u = (t - t_0) / dt (so lam is scale-free; with seconds as
abscissa automatic lam searches over-smooth, shared/NOTES.md). The minimiser is a spline
of degree 2m - 1 with knots at the samples, computed exactly in a B-spline basis with
banded normal equations (O(N)). Reinsch's cubic spline is m = 2; the default here is
m = 4 (degree 7, "septic"): its natural end conditions put the 4th..7th derivatives to
zero at a free record end, so acceleration *and* jerk stay free there (a natural cubic
forces a = 0 at the ends, a quintic forces jerk = 0), and in the interior it is a
low-pass filter with gain 1 / (1 + (f / f_c)^(2m)): flat to within 0.4 % up to f_c / 2.

Choice of lam (``method``). 'adaptive' (default): fits at half-gain frequencies 40 Hz *
sqrt(2)^j up to fs / 4; at each sample the most smoothed fit whose acceleration agrees
with every less smoothed one within 4 noise SDs (Lepski's method; the SDs are propagated
exactly through each fit) is used. 40 Hz is a floor, not a target: it keeps the gain
>= 0.996 at the rig's eigenfrequencies (<= 20 Hz), so smoothing can neither fake nor hide
their damping, and higher bandwidth is taken only where the data demand it (the first
ms after a light-load release). 'gcv', 'ubre' (Mallows' C_L with the known noise SD,
e.g. the quantisation SD r / sqrt(12) = 1.44 µm) and 'discrepancy' (Reinsch's RSS =
N sigma^2; over-smooths short bursts) choose one lam per segment; 'fixed' takes it given.

Motion segments: a load resting on its support (or held by the electromagnet) reads a
constant count. Such samples are not smoothed across: each segment of motion is smoothed
on its own from its onset with zero velocity (the load was at rest), and at a lift-off
also zero acceleration (the MTC force passes m g continuously), while at a release the
acceleration is left free (it jumps). The onset time is located between samples by
minimising the penalised criterion (a lift-off shows in the counts only once the load
has risen half a count, ~9 ms after it left the support at 1.8 kg), or is given (the
release instant is known to the rig). Force from m (g + a) is valid only inside motion
segments (``force_valid_mask``).

Pure numpy/scipy; no ROS import.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import scipy.sparse as sp
from scipy.interpolate import BSpline
from scipy.linalg import cho_solve_banded, cholesky_banded
from scipy.ndimage import maximum_filter1d, uniform_filter1d
from scipy.optimize import brentq, minimize_scalar

__all__ = [
    "ENCODER_RESOLUTION_M", "QUANTISATION_SD_M", "ONLINE_CUTOFF_HZ", "DEFAULT_PENALTY_ORDER",
    "Segment", "Smoothed", "OnlineSmoother",
    "smooth_record", "smooth_encoder", "counts_to_position", "force_from_motion",
    "force_valid_mask", "detect_motion", "cutoff_to_lam", "lam_to_cutoff",
]

#: 100 mm reel / 20000 counts per revolution (Sect. 2.1.1), m per count.
ENCODER_RESOLUTION_M = 0.1 / 20000
#: SD of the rounding error of that encoder, r / sqrt(12), m.
QUANTISATION_SD_M = ENCODER_RESOLUTION_M / math.sqrt(12.0)
#: Default penalty order m (spline degree 2m - 1 = 7).
DEFAULT_PENALTY_ORDER = 4
#: Half-gain frequency of the online estimator's fixed lam, Hz: the rig's eigen-
#: oscillations are 10.7-18.9 Hz (NOTES.md); at 20 Hz the gain is 1 / (1 + 2^-8) = 0.996.
ONLINE_CUTOFF_HZ = 40.0

_ORDERS = (2, 3, 4, 5)
_STARTS = ("auto", "rest", "free")
# lam range as half-gain frequency in cycles per sample: up to 0.25 (little smoothing),
# down to a per-order minimum below which the normal equations lose precision (their
# condition grows as lam; at the minimum the interior gain is still right to ~1e-5)
_FC_MAX_PER_SAMPLE = 0.25
_FC_MIN_PER_SAMPLE = {2: 0.001, 3: 0.004, 4: 0.01, 5: 0.03}


# ------------------------------------------------------------------------ results --
@dataclass(frozen=True)
class Segment:
    """One smoothed stretch of a record.

    start, stop : sample indices [start, stop) the spline covers (stop exclusive).
    onset_s : time where the spline begins, s; for a motion segment the instant the load
        left rest (zero velocity there), else the record's first sample.
    onset_kind : 'lift_off' (zero velocity and acceleration at the onset), 'release'
        (zero velocity, free acceleration) or 'none' (a record that begins in motion:
        natural end conditions; ``onset_s`` is its first sample).
    method : 'adaptive', 'gcv', 'ubre', 'discrepancy', 'fixed' or 'too-short'.
    lam : smoothing parameter on the sample-index abscissa (adaptive: of the floor level).
    cutoff_hz : half-gain frequency of lam's interior filter, Hz (adaptive: the floor).
    """
    start: int
    stop: int
    onset_s: float
    onset_kind: str
    method: str
    lam: float
    cutoff_hz: float


@dataclass(frozen=True)
class Smoothed:
    """Result of ``smooth_record``: per-sample arrays (SI) and what was done.

    position_m, velocity_m_per_s, acceleration_m_per_s2 : smoothed load position (m, + up),
        velocity (m/s) and acceleration (m/s^2); velocity and acceleration are zero where
        the load rests.
    in_motion : bool per sample, True from the onset of a motion segment (or throughout a
        record that begins in motion) to its end; False while the load rests / is held.
    cutoff_hz : per sample, half-gain frequency (Hz) of the smoothing used there (NaN at rest).
    segments : the smoothed segments (``Segment``).
    noise_sd_m : noise SD used (m): the given one, else the estimate from the data (NaN
        for 'gcv' without one).
    penalty_order : m of the penalty (spline degree 2m - 1).
    """
    time_s: np.ndarray
    position_m: np.ndarray
    velocity_m_per_s: np.ndarray
    acceleration_m_per_s2: np.ndarray
    in_motion: np.ndarray
    cutoff_hz: np.ndarray
    segments: tuple
    noise_sd_m: float
    penalty_order: int

    def force_N(self, mass_kg: float, g_m_per_s2: float = 9.81, settle_s: float = 0.0) -> np.ndarray:
        """MTC force m (g + a), N, where valid (``force_valid_mask``), NaN elsewhere."""
        f = force_from_motion(mass_kg, self.acceleration_m_per_s2, g_m_per_s2)
        return np.where(force_valid_mask(self, settle_s), f, np.nan)


# ------------------------------------------------------------------ small helpers --
def _finite_positive(name: str, value: Any, unit: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number > 0 {unit}, got {value!r}") from None
    if isinstance(value, bool) or not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name} must be a finite number > 0 {unit}, got {value!r}")
    return v


def _order(penalty_order: Any) -> int:
    if isinstance(penalty_order, bool) or penalty_order not in _ORDERS:
        raise ValueError(f"penalty_order must be one of {', '.join(map(str, _ORDERS))}, "
                         f"got {penalty_order!r}")
    return int(penalty_order)


def _min_samples(m: int) -> int:
    # 4m samples: a few per unpenalised polynomial coefficient (degree m - 1) at each end
    return 4 * m


def cutoff_to_lam(cutoff_hz: float, sample_rate_hz: float = 1000.0,
                  penalty_order: int = DEFAULT_PENALTY_ORDER) -> float:
    """lam on the sample-index abscissa whose interior gain 1 / (1 + lam w^(2m)) is 1/2 at
    ``cutoff_hz`` (w = 2 pi f / sample_rate_hz, rad per sample)."""
    fs = _finite_positive("sample_rate_hz", sample_rate_hz, "Hz")
    fc = _finite_positive("cutoff_hz", cutoff_hz, "Hz")
    if fc >= fs / 2:
        raise ValueError(f"cutoff_hz must be below the Nyquist frequency {fs / 2:g} Hz, got {cutoff_hz!r}")
    m = _order(penalty_order)
    lo = _FC_MIN_PER_SAMPLE[m] * fs
    if fc < lo * (1 - 1e-12):
        raise ValueError(f"cutoff_hz must be >= {lo:g} Hz for penalty_order {m} at {fs:g} Hz "
                         f"(stronger smoothing loses precision), got {cutoff_hz!r}")
    return float((2.0 * math.pi * fc / fs) ** (-2 * m))


def lam_to_cutoff(lam: float, sample_rate_hz: float = 1000.0,
                  penalty_order: int = DEFAULT_PENALTY_ORDER) -> float:
    """Inverse of ``cutoff_to_lam``: half-gain frequency (Hz) of lam."""
    lam = _finite_positive("lam", lam, "(dimensionless)")
    fs = _finite_positive("sample_rate_hz", sample_rate_hz, "Hz")
    m = _order(penalty_order)
    return float(lam ** (-1.0 / (2 * m)) * fs / (2.0 * math.pi))


def counts_to_position(counts, counts_per_rev: int = 20000, reel_circumference_m: float = 0.1):
    """Load displacement (m, + up) from encoder counts: counts * circumference / counts_per_rev.

    ``counts`` : integer scalar or array (0 at trial start, + when the load rises).
    """
    if isinstance(counts_per_rev, bool) or not isinstance(counts_per_rev, (int, np.integer)) \
            or counts_per_rev <= 0:
        raise ValueError(f"counts_per_rev must be a positive integer, got {counts_per_rev!r}")
    circ = _finite_positive("reel_circumference_m", reel_circumference_m, "m")
    c = np.asarray(counts)
    if not np.issubdtype(c.dtype, np.integer):
        raise ValueError(f"counts must be integers, got dtype {c.dtype}")
    pos = c.astype(np.float64) * (circ / int(counts_per_rev))
    return float(pos) if pos.ndim == 0 else pos


def force_from_motion(mass_kg: float, acceleration_m_per_s2, g_m_per_s2: float = 9.81):
    """MTC tension from the load's motion, m (g + a), N (Newton's law for the hanging load;
    valid only while the load hangs free on the MTC, not while it rests or is held)."""
    m = _finite_positive("mass_kg", mass_kg, "kg")
    try:
        g = float(g_m_per_s2)
    except (TypeError, ValueError):
        raise ValueError(f"g_m_per_s2 must be a finite number >= 0 m/s^2, got {g_m_per_s2!r}") from None
    if not math.isfinite(g) or g < 0:
        raise ValueError(f"g_m_per_s2 must be a finite number >= 0 m/s^2, got {g_m_per_s2!r}")
    a = np.asarray(acceleration_m_per_s2, dtype=np.float64)
    f = m * (g + a)
    return float(f) if f.ndim == 0 else f


def force_valid_mask(smoothed: Smoothed, settle_s: float = 0.0) -> np.ndarray:
    """True where m (g + a) is the MTC force: inside motion segments (the load hangs free
    on the MTC), and at least ``settle_s`` after the segment's onset (s >= 0; the first ms
    after an onset carry the larger end error of any smoother)."""
    try:
        settle = float(settle_s)
    except (TypeError, ValueError):
        raise ValueError(f"settle_s must be a finite number >= 0 s, got {settle_s!r}") from None
    if not math.isfinite(settle) or settle < 0:
        raise ValueError(f"settle_s must be a finite number >= 0 s, got {settle_s!r}")
    t = smoothed.time_s
    mask = np.zeros(t.shape, dtype=bool)
    for s in smoothed.segments:
        sel = slice(s.start, s.stop)
        mask[sel] = t[sel] >= s.onset_s + settle - 1e-12
    return mask & smoothed.in_motion


# ------------------------------------------------------------- penalised spline --
def _derivative_maps(t: np.ndarray, k: int, upto: int) -> list:
    """Sparse maps from B-spline coefficients to those of the j-th derivative spline
    (knots t[j:len(t)-j], degree k - j), j = 0..upto (de Boor's difference formula)."""
    nb = len(t) - k - 1
    C = sp.identity(nb, format="csr")
    maps = [C]
    tt, kk = t, k
    for _ in range(upto):
        n = len(tt) - kk - 1
        den = tt[kk + 1:kk + n] - tt[1:n]
        D = sp.diags([-np.ones(n - 1), np.ones(n - 1)], [0, 1], shape=(n - 1, n), format="csr")
        C = (sp.diags(kk / den) @ D @ C).tocsr()
        maps.append(C)
        tt, kk = tt[1:-1], kk - 1
    return maps


def _band(M, bw: int) -> np.ndarray:
    """Upper band storage (LAPACK 'U') of a symmetric sparse matrix."""
    n = M.shape[0]
    ab = np.zeros((bw + 1, n))
    for d in range(bw + 1):
        ab[bw - d, d:] = M.diagonal(d)
    return ab


def _band_inverse(cb: np.ndarray) -> np.ndarray:
    """Band of A^-1 from the upper banded Cholesky factor U of A (A = U^T U).

    Returns S with S[i, d] = (A^-1)[i, i + d], d = 0..b (Hutchinson & de Hoog 1985,
    the recursion used for GCV of smoothing splines)."""
    b = cb.shape[0] - 1
    n = cb.shape[1]
    S = np.zeros((n, b + 1))
    W = np.zeros((b + 1, b + 1))  # (A^-1)[i..i+b, i..i+b] of the previous step
    idx = np.arange(1, b + 1)
    for i in range(n - 1, -1, -1):
        uii = cb[b, i]
        dmax = min(b, n - 1 - i)
        if dmax:
            u = cb[b - idx[:dmax], i + idx[:dmax]] / uii
            blk = W[:dmax, :dmax]
            s = -(u @ blk)
            sii = 1.0 / (uii * uii) - u @ s
            S[i, 1:dmax + 1] = s
        else:
            s = np.zeros(0)
            sii = 1.0 / (uii * uii)
        S[i, 0] = sii
        Wn = np.zeros((b + 1, b + 1))
        Wn[0, 0] = sii
        Wn[0, 1:dmax + 1] = s
        Wn[1:dmax + 1, 0] = s
        Wn[1:, 1:] = W[:b, :b]
        W = Wn
    return S


class _PenalisedSpline:
    """Basis, penalty and normal equations of the smoothing spline on abscissa ``u``
    (sample units, strictly increasing), beginning at ``ua`` <= u[0].

    Samples with u < ua (load at rest before an onset) take the spline's value at ua.
    ``zero_left`` = p > 0 imposes x^(1..p)(ua) = 0 (p = 1: velocity zero at the onset),
    exactly, by merging the first p + 1 clamped coefficients (they are equal iff the first
    p derivatives vanish at the clamped end).

    Fits remove the least-squares polynomial of the penalty's null space first (degree
    < m, meeting the same zero conditions) and smooth only the remainder: the smoother
    returns that polynomial unchanged, so this is the same spline, but the large lam of
    strong smoothing no longer multiplies the rounding error of a large polynomial part.
    """

    def __init__(self, u: np.ndarray, m: int, ua: float | None = None, zero_left: int = 0):
        k = 2 * m - 1
        self.m, self.k, self.p = m, k, zero_left
        ua = float(u[0]) if ua is None else float(ua)
        ub = float(u[-1])
        # interior knots at the samples; none closer than 1/4 sample to the start (a knot
        # interval of ~0 width would make the basis ill-conditioned)
        inner = u[(u > ua + 0.25) & (u < ub)]
        t = np.r_[np.full(k + 1, ua), inner, np.full(k + 1, ub)]
        self.t = t
        nb = len(t) - k - 1
        self.u = u
        B = BSpline.design_matrix(np.clip(u, ua, ub), t, k).tocsr()
        maps = _derivative_maps(t, k, m)
        self.maps = maps
        # Gram matrix of the degree m-1 B-splines (m-point Gauss-Legendre is exact)
        brk = np.unique(t)
        g, w = np.polynomial.legendre.leggauss(m)
        a, b = brk[:-1], brk[1:]
        xq = ((b - a)[:, None] * (g[None, :] + 1.0) / 2.0 + a[:, None]).ravel()
        wq = ((b - a)[:, None] * w[None, :] / 2.0).ravel()
        Wq = BSpline.design_matrix(xq, t[m:len(t) - m], m - 1).tocsr()
        Cm = maps[m]
        Om = (Cm.T @ (Wq.T @ sp.diags(wq) @ Wq) @ Cm).tocsr()
        p = zero_left
        if p:
            rows = np.r_[np.arange(nb)]
            cols = np.r_[np.zeros(p + 1, dtype=int), np.arange(1, nb - p)]
            T = sp.csr_matrix((np.ones(nb), (rows, cols)), shape=(nb, nb - p))
        else:
            T = sp.identity(nb, format="csr")
        self.T = T
        self.BT = (B @ T).tocsr()
        self.G = _band((self.BT.T @ self.BT).tocsr(), k)
        self.O = _band((T.T @ Om @ T).tocsr(), k)
        # the penalty value as a sum of squares of the m-th derivative at the quadrature
        # points (z^T O z cancels catastrophically when z has large smooth components)
        self._pen_map = (sp.diags(np.sqrt(wq)) @ Wq @ Cm @ T).tocsr()
        self.n = len(u)
        self.ua, self.span = ua, max(ub - ua, 1.0)
        self.powers = [0] + list(range(zero_left + 1, m))
        self.P = self._poly_basis(u)[0]

    def _poly_basis(self, ue: np.ndarray) -> list:
        """Null-space polynomials (and their 1st, 2nd derivatives, sample units) at ue."""
        s = (np.maximum(ue, self.ua) - self.ua) / self.span
        out = []
        for d in range(3):
            cols = []
            for k in self.powers:
                if k < d:
                    cols.append(np.zeros_like(s))
                else:
                    c = math.factorial(k) / math.factorial(k - d) / self.span ** d
                    cols.append(c * s ** (k - d))
            out.append(np.column_stack(cols))
        return out

    def detrend(self, y: np.ndarray):
        """(y minus its null-space LS polynomial, the polynomial's coefficients)."""
        c = np.linalg.lstsq(self.P, y, rcond=None)[0]
        return y - self.P @ c, c

    def fit(self, y: np.ndarray, lam: float):
        """Spline coefficients of the remainder and the polynomial coefficients."""
        r, c = self.detrend(y)
        return self.coefficients(r, lam), c

    def evaluate(self, z: np.ndarray, c: np.ndarray, ue: np.ndarray):
        """(x, x', x'') in sample-index units at ue of the fit (z, c)."""
        P = self._poly_basis(ue)
        return tuple(E @ z + Pd @ c for E, Pd in zip(self.eval_matrices(ue), P))

    # -- fitting --
    def _factor(self, lam: float) -> np.ndarray:
        return cholesky_banded(self.G + lam * self.O, lower=False)

    def coefficients(self, y: np.ndarray, lam: float, cb=None) -> np.ndarray:
        cb = self._factor(lam) if cb is None else cb
        z = cho_solve_banded((cb, False), self.BT.T @ y)
        return z

    def stats(self, y: np.ndarray, lam: float, need_trace: bool = True):
        """(RSS, trace of the hat matrix, penalty value, z of the detrended y) at lam."""
        y = self.detrend(y)[0]
        cb = self._factor(lam)
        z = cho_solve_banded((cb, False), self.BT.T @ y)
        r = y - self.BT @ z
        rss = float(r @ r)
        tr = math.nan
        if need_trace:
            S = _band_inverse(cb)
            k = self.k
            G = self.G
            tr = float(S[:, 0] @ G[k, :])
            for d in range(1, k + 1):
                tr += 2.0 * float(S[:-d, d] @ G[k - d, d:])
        d = self._pen_map @ z
        pen = float(d @ d)
        return rss, tr, pen, z

    def eval_matrices(self, ue: np.ndarray) -> list:
        """Sparse maps z -> (x, x', x'') at abscissae ue within [t[0], u[-1]]."""
        k, t = self.k, self.t
        ue = np.clip(ue, t[0], t[-1])
        out = []
        for j in range(3):
            Dj = BSpline.design_matrix(ue, t[j:len(t) - j], k - j).tocsr()
            out.append((Dj @ self.maps[j] @ self.T).tocsr())
        return out



def _select_lam(ps: _PenalisedSpline, y: np.ndarray, criterion: str, sigma: float | None) -> float:
    """lam minimising GCV or UBRE, or solving RSS(lam) = N sigma^2 (discrepancy), over the
    half-gain range from the order's minimum to 0.25 cycles per sample (log grid + Brent)."""
    m, n = ps.m, len(y)
    lo = math.log((2 * math.pi * _FC_MAX_PER_SAMPLE) ** (-2 * m))
    hi = math.log((2 * math.pi * _FC_MIN_PER_SAMPLE[m]) ** (-2 * m))
    scale = float(np.std(y)) or 1.0  # criterion in units of the data spread (conditioning)
    yy = y / scale
    s2 = None if sigma is None else (sigma / scale) ** 2
    grid = np.linspace(lo, hi, 15)
    if criterion == "discrepancy":
        def excess(ll: float) -> float:  # RSS rises monotonically with lam
            return ps.stats(yy, math.exp(ll), need_trace=False)[0] - n * s2
        ex = np.array([excess(g) for g in grid])
        if ex[0] >= 0:
            return math.exp(grid[0])
        if ex[-1] < 0:
            return math.exp(grid[-1])
        j = int(np.flatnonzero(ex >= 0)[0])
        return math.exp(brentq(excess, grid[j - 1], grid[j], xtol=1e-3))

    def crit(ll: float) -> float:
        rss, tr, _, _ = ps.stats(yy, math.exp(ll))
        if criterion == "gcv":
            return n * rss / max(n - tr, 1e-9) ** 2
        return rss + 2.0 * s2 * tr  # UBRE / Mallows' C_L

    vals = np.array([crit(g) for g in grid])
    j = int(np.argmin(vals))
    a, b = grid[max(j - 1, 0)], grid[min(j + 1, len(grid) - 1)]
    res = minimize_scalar(crit, bounds=(a, b), method="bounded", options={"xatol": 0.02})
    return math.exp(res.x if res.fun <= vals[j] else grid[j])


# --------------------------------------------------------------- segmentation --
def detect_motion(position_m, resolution_m: float = ENCODER_RESOLUTION_M, *,
                  start: str = "auto", min_rest_samples: int = 10) -> list:
    """Motion segments of an encoder position record, as (first, stop) index pairs.

    The rest level is the first sample's reading; a sample is 'at rest' when it reads
    within half a count of it (the load on its support or held; an encoder reads the
    support level only within half a count of it). ``first`` is the first sample that
    reads off the rest level (the load left rest before it, after the last rest sample);
    ``stop`` (exclusive) is the next sample back at the rest level (landing) or the end.

    start : 'rest' (the load is at rest at the first sample), 'auto' (only if the record
        begins with at least ``min_rest_samples`` samples at the rest level) or 'free' (no
        rest: one segment over the whole record, returned as (0, N)).
    """
    x = np.asarray(position_m, dtype=np.float64)
    if start not in _STARTS:
        raise ValueError(f"start must be one of {', '.join(_STARTS)}, got {start!r}")
    if isinstance(min_rest_samples, bool) or not isinstance(min_rest_samples, (int, np.integer)) \
            or min_rest_samples < 1:
        raise ValueError(f"min_rest_samples must be an integer >= 1, got {min_rest_samples!r}")
    r = _finite_positive("resolution_m", resolution_m, "m")
    n = x.size
    if start == "free" or n == 0:
        return [(0, n)]
    rest = np.abs(x - x[0]) <= 0.5 * r
    if start == "auto":
        lead = int(np.argmin(rest)) if not rest.all() else n
        if lead < min_rest_samples:
            return [(0, n)]
    segs = []
    i = 0
    while i < n:
        off = np.flatnonzero(~rest[i:])
        if off.size == 0:
            break
        first = i + int(off[0])
        back = np.flatnonzero(rest[first:])
        stop = first + int(back[0]) if back.size else n
        segs.append((first, stop))
        i = stop
    return segs


# ------------------------------------------------------------------ offline ----
def _check_record(t_s, position_m, m: int):
    t = np.asarray(t_s, dtype=np.float64)
    x = np.asarray(position_m, dtype=np.float64)
    if t.ndim != 1 or x.ndim != 1:
        raise ValueError(f"t_s and position_m must be 1-dimensional, got shapes {t.shape} and {x.shape}")
    if t.shape != x.shape:
        raise ValueError(f"t_s and position_m must have equal length, got {t.size} and {x.size}")
    need = _min_samples(m)
    if x.size < need:
        raise ValueError(f"record too short: {x.size} samples, smoothing with penalty_order {m} "
                         f"needs at least {need}")
    for name, arr in (("t_s", t), ("position_m", x)):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise ValueError(f"{name} must be finite, got {float(arr[bad[0]])!r} at index {int(bad[0])}")
    d = np.diff(t)
    bad = np.flatnonzero(d <= 0)
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"t_s must be strictly increasing, got t_s[{i}] = {float(t[i])!r} "
                         f"and t_s[{i + 1}] = {float(t[i + 1])!r}")
    return t, x, float(np.median(d))


def _noise_sd_from_differences(y: np.ndarray) -> float:
    """Robust noise SD of a smooth signal plus white noise: MAD of 4th differences
    (var of a 4th difference of white noise = 70 sigma^2; the signal's 4th differences are
    negligible at 1 kHz)."""
    if y.size < 6:
        return 0.0
    d = np.diff(y, 4)
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(70.0))


def _fit_fixed(u, y, m, lam, ua=None, zero_left=0):
    ps = _PenalisedSpline(u, m, ua=ua, zero_left=zero_left)
    rss, _, pen, z = ps.stats(y, lam, need_trace=False)
    return ps, z, rss + lam * pen


def _locate_onset(u, y, m, lam, lo: float, hi: float, zero_left: int = 1):
    """Onset abscissa in [lo, hi) minimising the penalised criterion of the model 'at rest
    before the onset, spline with zero velocity at it' (at fixed lam). Only data up to ~150
    samples past ``hi`` can inform the onset (the smoother's kernel is ~30 samples wide)."""
    keep = u <= hi + 150.0
    uu, yy = u[keep], y[keep]

    def q(ua: float) -> float:
        return _fit_fixed(uu, yy, m, lam, ua=ua, zero_left=zero_left)[2]

    hi_c = hi - 0.05
    grid = np.arange(hi_c, lo - 1e-9, -0.5)
    if grid.size == 0 or grid[-1] > lo + 1e-9:
        grid = np.r_[grid, lo]
    vals = np.array([q(g) for g in grid])
    j = int(np.argmin(vals))
    a = max(lo, grid[j] - 0.5)
    b = min(hi_c, grid[j] + 0.5)
    if b - a < 1e-6:
        return float(grid[j]), float(vals[j])
    res = minimize_scalar(q, bounds=(a, b), method="bounded", options={"xatol": 0.01})
    return (float(res.x), float(res.fun)) if res.fun <= vals[j] else (float(grid[j]), float(vals[j]))


def _onset(u, y, m, first: int, rest_run: int, kind: str, lam_lift: float, lam_release: float,
           min_rest_samples: int):
    """Onset abscissa and kind for the motion whose first off-rest sample is u[first].

    lift_off: located in [u[0], u[first]) with zero velocity and acceleration at the onset,
    at the floor lam (the counts show a lift-off only after half a count). release: located
    in the last 3 samples before u[first] (a released load reads off rest within ~2 ms
    for a >= 1 m/s^2) with zero velocity only, at a 4x higher cutoff (the start is violent).
    auto: release if the record begins less than ``min_rest_samples`` before the motion
    (a record cut at the release), else lift-off. The data cannot tell the two apart: a
    held load reads like a resting one, and a heavy load released at a = 5 m/s^2 starts
    like a light one lifting off 2 ms earlier."""
    hi = float(u[first])
    if kind == "auto":
        kind = "release" if rest_run < min_rest_samples else "lift_off"
    if kind == "release":
        lo_r = max(float(u[0]), float(u[first - 1]) - 3.0)
        return _locate_onset(u, y, m, lam_release, lo_r, hi, zero_left=1)[0], kind
    return _locate_onset(u, y, m, lam_lift, float(u[0]), hi, zero_left=2)[0], kind


def _ladder(floor_hz: float, top_hz: float) -> list:
    """Cutoffs floor * sqrt(2)^j up to top (Hz)."""
    out = [floor_hz]
    while out[-1] * math.sqrt(2.0) <= top_hz * (1 + 1e-9):
        out.append(out[-1] * math.sqrt(2.0))
    return out


def _adaptive(ps: _PenalisedSpline, y: np.ndarray, ue: np.ndarray, lams: list, sigma: float,
              kappa: float, window: int, spread: int, min_diff: float = 0.0,
              step: float | None = None, probes: int = 64):
    """Pointwise choice among fixed-lam fits (Lepski's method on the acceleration).

    Level j (lam_j, decreasing = less smoothing) is accepted at a sample when its
    acceleration agrees with every less smoothed level j' > j within kappa times the SD of
    their difference or sqrt(2) times its largest probe (and within ``min_diff``), both as
    RMS over +-``window`` samples; the
    most smoothed accepted level is used there, after widening the choice of higher
    levels by +-``spread`` samples. The noise SDs are propagated exactly through each fit
    by seeded probes (so the larger end variance of any smoother is accounted for). For
    encoder readings (``step``) the probes are the rounding errors of the most smoothed
    fit itself at random sub-count phases (plus white noise for any SD above step /
    sqrt(12)): rounding error is white only while the load moves fast; near a whole
    number of counts per sample it is a slow saw-tooth, which white probes would take for
    signal. Else white noise of SD sigma. Returns (x, x', x'', level), sample-index units."""
    n = y.size
    rng = np.random.default_rng(20070101)
    r, c = ps.detrend(y)
    if step is not None:
        z0 = ps.coefficients(r, lams[0])
        x0 = ps.BT @ z0 + ps.P @ c
        phase = rng.uniform(-0.5 * step, 0.5 * step, probes)
        shifted = x0[:, None] + phase[None, :]
        eps = step * np.round(shifted / step) - shifted
        extra = sigma * sigma - step * step / 12.0
        if extra > 0:
            eps += rng.standard_normal((n, probes)) * math.sqrt(extra)
    else:
        eps = rng.standard_normal((n, probes)) * sigma
    rhs = ps.BT.T @ np.column_stack([r, eps])
    E0, E1, E2 = ps.eval_matrices(ue)
    P0, P1, P2 = (Pd @ c for Pd in ps._poly_basis(ue))
    X, V, A, N = [], [], [], []
    for lam in lams:
        cb = ps._factor(lam)
        Z = cho_solve_banded((cb, False), rhs)
        X.append(E0 @ Z[:, 0] + P0)
        V.append(E1 @ Z[:, 0] + P1)
        a = E2 @ Z
        A.append(a[:, 0] + P2)
        N.append(a[:, 1:])
    J = len(lams)
    best = np.full(n, J - 1)
    w = 2 * window + 1
    for j in range(J - 2, -1, -1):
        ok = np.ones(n, dtype=bool)
        for jp in range(j + 1, J):
            d2 = uniform_filter1d((A[j] - A[jp]) ** 2, w, mode="nearest")
            p2 = uniform_filter1d((N[j] - N[jp]) ** 2, w, axis=0, mode="nearest")
            # kappa SDs, but never less than twice the worst probe: rounding error near a
            # turning point is mostly nil with a rare one-count jump (heavy-tailed)
            lim = np.maximum(kappa * kappa * p2.mean(axis=1), _LEPSKI_PROBE_MAX * p2.max(axis=1))
            ok &= d2 <= np.maximum(lim, min_diff * min_diff)
        best = np.where(ok, j, best)
    if spread > 0:
        best = maximum_filter1d(best, 2 * spread + 1, mode="nearest")
    idx = np.arange(n)
    return (np.array(X)[best, idx], np.array(V)[best, idx], np.array(A)[best, idx], best)


# Lepski statistic: RMS over +-_LEPSKI_WINDOW samples; higher levels widened by +-_LEPSKI_SPREAD
_LEPSKI_WINDOW = 6
_LEPSKI_SPREAD = 4
_LEPSKI_MIN_DIFF = 0.05  # m/s^2
_LEPSKI_PROBE_MAX = 2.0
_ONSETS = ("auto", "lift_off", "release")
_METHODS = ("adaptive", "gcv", "ubre", "discrepancy", "fixed")


def smooth_record(t_s, position_m, noise_sd_m: float | None = None, *, start: str = "auto",
                  onset_s: float | None = None, onset_kind: str = "auto", locate_onset: bool = True,
                  max_onset_search_s: float = 0.02, resolution_m: float = ENCODER_RESOLUTION_M,
                  min_rest_samples: int = 10, method: str = "adaptive",
                  cutoff_hz: float | None = None, max_cutoff_hz: float | None = None,
                  lam: float | None = None, kappa: float = 4.0,
                  penalty_order: int = DEFAULT_PENALTY_ORDER) -> Smoothed:
    """Smooth a position record and differentiate it: position, velocity, acceleration.

    Parameters
    ----------
    t_s : 1-D array, s, strictly increasing (the rig samples at 1 kHz exactly).
    position_m : 1-D array, load position, m (+ up), e.g. ``counts_to_position(counts)``.
    noise_sd_m : SD of the measurement noise, m (quantisation alone: ``QUANTISATION_SD_M``
        = 1.44 µm; add extra noise in quadrature). None: resolution_m / sqrt(12) when every
        reading is a whole number of encoder steps, else estimated from the data (MAD of
        4th differences); 'gcv' needs none.
    start : how the record begins. 'auto' (default): at rest if it begins with at least
        ``min_rest_samples`` samples at one reading, else in motion; 'rest': the load is at
        rest at the first sample (e.g. a record cut at the release); 'free': in motion
        (no rest detection; natural end conditions at both ends).
    onset_s : known instant the load left rest, s (e.g. the release time); the first
        motion segment then starts exactly there with zero velocity.
    onset_kind : 'lift_off' (the load leaves a support: zero velocity and acceleration at
        the onset), 'release' (the electromagnet lets go: zero velocity, acceleration free)
        or 'auto' (default): release when ``onset_s`` is given or the record begins less
        than ``min_rest_samples`` before the motion (cut at the release), else lift-off.
        A held load reads like a resting one: give ``onset_s`` (the release time) or
        onset_kind='release' for a whole quick-release record.
    locate_onset : when no ``onset_s`` is given, locate each onset between samples by
        minimising the penalised criterion: a lift-off up to ``max_onset_search_s`` before
        the last rest sample (it shows on the encoder only after half a count), a release
        within the last 3 samples. False puts it at the last rest sample, release kind
        (what the online estimator does).
    resolution_m : encoder step, m (rest detection: within half a step of the rest reading).
    method : 'adaptive' (default): per sample the most smoothed of the fits with half-gain
        frequencies ``cutoff_hz`` (floor, default 40 Hz) * sqrt(2)^j up to
        ``max_cutoff_hz`` (default fs / 4) whose acceleration is consistent with all less
        smoothed ones (Lepski's method, threshold ``kappa`` noise SDs); 'gcv', 'ubre'
        (Mallows' C_L with the noise SD) or 'discrepancy' (Reinsch 1967: RSS = N sigma^2):
        one lam per segment by that criterion; 'fixed': lam, or ``cutoff_hz`` (default 40 Hz).
    penalty_order : m in 2..5 (spline degree 2m - 1); default 4.

    Returns
    -------
    Smoothed. ValueError for non-finite input, non-increasing time, a record shorter
    than 4 m samples, or inconsistent options.
    """
    m = _order(penalty_order)
    t, x, dt = _check_record(t_s, position_m, m)
    n = x.size
    fs = 1.0 / dt
    if method not in _METHODS:
        raise ValueError(f"method must be one of {', '.join(_METHODS)}, got {method!r}")
    sigma = None if noise_sd_m is None else _finite_positive("noise_sd_m", noise_sd_m, "m")
    if lam is not None and method != "fixed":
        raise ValueError(f"lam is for method='fixed', got method={method!r}")
    if lam is not None and cutoff_hz is not None:
        raise ValueError("give lam or cutoff_hz, not both")
    if lam is not None:
        lam_floor = _finite_positive("lam", lam, "(dimensionless)")
        cutoff_to_lam(lam_to_cutoff(lam_floor, fs, m), fs, m)     # range check
    else:
        lam_floor = cutoff_to_lam(ONLINE_CUTOFF_HZ if cutoff_hz is None else cutoff_hz, fs, m)
    fc_floor = lam_to_cutoff(lam_floor, fs, m)
    levels = [lam_floor]
    if method == "adaptive":
        top = fs / 4.0 if max_cutoff_hz is None else _finite_positive("max_cutoff_hz", max_cutoff_hz, "Hz")
        if top >= fs / 2 or top < fc_floor:
            raise ValueError(f"max_cutoff_hz must lie in [{fc_floor!r}, {fs / 2!r}) Hz, got {top!r}")
        levels = [cutoff_to_lam(f, fs, m) for f in _ladder(fc_floor, top)]
        kappa = _finite_positive("kappa", kappa, "(noise SDs)")
    search = 0.0 if max_onset_search_s == 0 else \
        _finite_positive("max_onset_search_s", max_onset_search_s, "s")
    if start not in _STARTS:
        raise ValueError(f"start must be one of {', '.join(_STARTS)}, got {start!r}")
    if onset_kind not in _ONSETS:
        raise ValueError(f"onset_kind must be one of {', '.join(_ONSETS)}, got {onset_kind!r}")
    if onset_s is not None:
        try:
            onset_s = float(onset_s)
        except (TypeError, ValueError):
            raise ValueError(f"onset_s must be a time within the record, s, got {onset_s!r}") from None
        if not (math.isfinite(onset_s) and t[0] <= onset_s <= t[-1]):
            raise ValueError(f"onset_s must lie within the record [{float(t[0])!r}, {float(t[-1])!r}] s, "
                             f"got {onset_s!r}")
        if start == "free":
            raise ValueError("onset_s needs a record that begins at rest, not start='free'")
        start = "rest"

    u = (t - t[0]) / dt
    segs_idx = detect_motion(x, resolution_m, start=start, min_rest_samples=min_rest_samples)
    steps = x / resolution_m
    quantised = bool(np.all(np.abs(steps - np.round(steps)) <= 1e-6))   # encoder readings
    if sigma is None and method in ("adaptive", "ubre", "discrepancy"):
        moving = np.zeros(n, dtype=bool)
        for first, stop in segs_idx:
            moving[max(first - 1, 0):stop] = True
        if quantised:
            sigma = resolution_m / math.sqrt(12.0)   # encoder readings: quantisation noise
        else:
            sigma = _noise_sd_from_differences(x[moving]) or resolution_m / math.sqrt(12.0)
    pos = x.copy()
    vel = np.zeros(n)
    acc = np.zeros(n)
    fcs = np.full(n, np.nan)
    in_motion = np.zeros(n, dtype=bool)
    segments = []
    prev_stop = 0
    lam_release = cutoff_to_lam(min(4.0 * fc_floor, fs / 4.0), fs, m)
    for si, (first, stop) in enumerate(segs_idx):
        kind = onset_kind
        if first == 0:
            # record in motion from its first sample: natural end conditions at both ends
            i0, ua, kind = 0, None, "none"
        elif si == 0 and onset_s is not None:
            if onset_s > t[first]:
                raise ValueError(f"onset_s = {onset_s!r} s is after the load moved "
                                 f"(sample {first} at {t[first]!r} s reads off rest)")
            ua = (onset_s - t[0]) / dt
            i0 = int(np.searchsorted(u, ua - 1e-9))
            kind = "release" if kind == "auto" else kind
        elif not locate_onset:
            i0, ua = first - 1, u[first - 1]
            kind = "release" if kind == "auto" else kind
        else:
            i0 = int(np.searchsorted(u, max(u[prev_stop], u[first - 1] - search * fs) - 1e-9))
            ua, kind = _onset(u[i0:stop], x[i0:stop], m, first - i0, first - prev_stop, kind,
                              lam_floor, lam_release, min_rest_samples)
        prev_stop = stop
        uu, yy = u[i0:stop], x[i0:stop]
        if uu.size < _min_samples(m):
            # too short to smooth (e.g. motion in the record's last ms): no derivative
            in_motion[first:stop] = True
            segments.append(Segment(int(i0), int(stop), float(t[max(first - 1, 0)]), kind,
                                    "too-short", math.nan, math.nan))
            continue
        # zero velocity at every onset; zero acceleration too at a lift-off (the force
        # passes m g continuously), free acceleration at a release (it jumps)
        zl = {"none": 0, "release": 1, "lift_off": 2}[kind]
        ps = _PenalisedSpline(uu, m, ua=ua, zero_left=zl)
        ue = np.clip(uu, ps.t[0], uu[-1])
        lam_seg = lam_floor
        if method == "adaptive":
            xs, vs, as_, lev = _adaptive(ps, yy, ue, levels, sigma, kappa, window=_LEPSKI_WINDOW,
                                         spread=_LEPSKI_SPREAD, min_diff=_LEPSKI_MIN_DIFF * dt * dt,
                                         step=resolution_m if quantised else None)
            fseg = np.array([lam_to_cutoff(levels[j], fs, m) for j in range(len(levels))])[lev]
        else:
            if method != "fixed":
                lam_seg = _select_lam(ps, yy, method, sigma)
            xs, vs, as_ = ps.evaluate(*ps.fit(yy, lam_seg), ue)
            fseg = np.full(uu.size, lam_to_cutoff(lam_seg, fs, m))
        resting = uu < ps.t[0]           # window samples before a located onset
        pos[i0:stop] = xs
        vel[i0:stop] = np.where(resting, 0.0, vs / dt)
        acc[i0:stop] = np.where(resting, 0.0, as_ / (dt * dt))
        fcs[i0:stop] = np.where(resting, np.nan, fseg)
        in_motion[i0:stop] = ~resting
        segments.append(Segment(int(i0), int(stop), float(t[0] + ps.t[0] * dt), kind, method,
                                float(lam_seg), lam_to_cutoff(lam_seg, fs, m)))
    return Smoothed(time_s=t, position_m=pos, velocity_m_per_s=vel, acceleration_m_per_s2=acc,
                    in_motion=in_motion, cutoff_hz=fcs, segments=tuple(segments),
                    noise_sd_m=float(sigma) if sigma is not None else math.nan,
                    penalty_order=m)


def smooth_encoder(position_m, sample_rate_hz: float = 1000.0,
                   resolution_m: float = ENCODER_RESOLUTION_M, *, t0_s: float = 0.0,
                   start: str = "rest", extra_noise_sd_m: float = 0.0, **kwargs) -> Smoothed:
    """``smooth_record`` for an encoder position record sampled at ``sample_rate_hz`` (Hz)
    from ``t0_s``: noise SD = quantisation SD resolution_m / sqrt(12) (plus
    ``extra_noise_sd_m`` in quadrature); the load is at rest at the first sample unless
    ``start`` says otherwise (the model lab cuts records at stimulation onset or release).
    Other keywords (method, onset_s, ...) go to ``smooth_record``."""
    fs = _finite_positive("sample_rate_hz", sample_rate_hz, "Hz")
    r = _finite_positive("resolution_m", resolution_m, "m")
    extra = float(extra_noise_sd_m)
    if not math.isfinite(extra) or extra < 0:
        raise ValueError(f"extra_noise_sd_m must be a finite number >= 0 m, got {extra_noise_sd_m!r}")
    x = np.asarray(position_m, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f"position_m must be 1-dimensional, got shape {x.shape}")
    t = t0_s + np.arange(x.size) / fs
    sd = math.sqrt(r * r / 12.0 + extra * extra)
    return smooth_record(t, x, kwargs.pop("noise_sd_m", sd), start=start, resolution_m=r, **kwargs)


# ------------------------------------------------------------------- online ----
def _hat_rows(n: int, m: int, lam: float, rows: Sequence[int], zero_left: int) -> np.ndarray:
    """Rows of the linear maps y -> (x, x', x'') (sample-index units) of the fixed-lam
    smoother on n equally spaced samples: array (3, len(rows), n)."""
    u = np.arange(n, dtype=np.float64)
    ps = _PenalisedSpline(u, m, zero_left=zero_left)
    Pinv = np.linalg.pinv(ps.P)                       # polynomial part of each unit vector
    R = np.eye(n) - ps.P @ Pinv
    Z = cho_solve_banded((ps._factor(lam), False), ps.BT.T @ R)
    ur = u[np.asarray(rows)]
    return np.stack([E @ Z + Pd @ Pinv for E, Pd in zip(ps.eval_matrices(ur), ps._poly_basis(ur))])


def _moment_corrected(K: np.ndarray, degree: int) -> np.ndarray:
    """Truncated interior kernels (rows x, x', x'' over offsets -L..L) corrected in their
    tails so that they again reproduce polynomials up to ``degree`` exactly, as the
    untruncated kernel of the penalty order m does up to 2m - 1 (its gain 1/(1 + lam w^2m)
    is flat to that order at w = 0)."""
    L = (K.shape[1] - 1) // 2
    j = np.arange(-L, L + 1) / L
    P = np.vander(j, degree + 1, increasing=True).T          # (degree+1, 2L+1)
    D = np.abs(j) ** 8                                        # put the correction in the tails
    out = K.copy()
    for r in range(3):
        target = np.zeros(degree + 1)
        target[r] = math.factorial(r) / float(L) ** r         # d^r/du^r of u^r at 0, u = L j
        resid = target - P @ K[r]
        out[r] = K[r] + D * (P.T @ np.linalg.solve((P * D) @ P.T, resid))
    return out


def _truncated_row(R: np.ndarray, i: int, L: int, powers: Sequence[int]) -> np.ndarray:
    """Boundary rows (x, x', x'') for sample i of a segment starting at sample 0, cut to
    columns 0..i+L, corrected in their right tail so that they again reproduce the
    penalty's null-space polynomials u^k, k in ``powers`` (those meeting the onset's zero
    conditions), exactly as the uncut rows do."""
    keep = i + L + 1
    c = np.arange(keep, dtype=np.float64) / L
    P = np.array([c ** k for k in powers])
    D = np.maximum(c - i / L, 0.0) ** 8
    out = R[:, :keep].copy()
    x0 = i / L
    for r in range(3):
        # d^r/du^r of (u/L)^k at u = i
        target = np.array([0.0 if k < r else
                           math.factorial(k) / math.factorial(k - r) * x0 ** (k - r) / float(L) ** r
                           for k in powers])
        out[r] += D * (P.T @ np.linalg.solve((P * D) @ P.T, target - P @ out[r]))
    return out


@functools.lru_cache(maxsize=8)
def _online_kernels(lam: float, m: int, tol: float, lag: int | None):
    """(lag, interior kernel rows (3, 2 lag + 1), onset rows {zero_left: [rows of sample i]})
    in sample-index units; cached: an analysis node builds one estimator per trial."""
    # interior kernel from a long window (its ends are far from the middle row)
    width = max(8, int(math.ceil(4.0 * lam ** (1.0 / (2 * m)))))
    n_long = 2 * 40 * width + 1
    mid = n_long // 2
    H = _hat_rows(n_long, m, lam, [mid], 0)[:, 0, :]
    if lag is None:
        absw = np.abs(H)
        tot = absw.sum(axis=1)
        L = 1
        while L < mid:
            tail = absw[:, :mid - L].sum(axis=1) + absw[:, mid + L + 1:].sum(axis=1)
            if np.all(tail <= tol * tot):
                break
            L += 1
    else:
        L = lag
        if L >= mid:
            raise ValueError(f"lag_samples must be < {mid}, got {lag!r}")
    K = _moment_corrected(H[:, mid - L:mid + L + 1], 2 * m - 1)
    # rows for the first L samples of a segment (columns 0..i+L of a 4L+1 window)
    left = {}
    for zl in (0, 1):
        R = _hat_rows(4 * L + 1, m, lam, list(range(L)), zl)
        powers = [0] + list(range(zl + 1, m))
        left[zl] = [_truncated_row(R[:, i, :], i, L, powers) for i in range(L)]
    return L, K, left


class OnlineSmoother:
    """Fixed-lag online version of ``smooth_record`` with a fixed lam (one sample at a time).

    ``update(position_m)`` takes the newest sample and returns ``(x, v, a)`` (m, m/s,
    m/s^2) for the sample ``lag_samples`` back, or None for the first ``lag_samples``
    calls. Away from segment ends each estimate is the offline smoother's interior
    equivalent kernel (same lam, same penalty order) truncated to +-lag samples; for the
    first ``lag_samples`` samples of a segment the boundary rows of the offline smoother
    are used (zero velocity at the last rest sample, as ``smooth_record(...,
    locate_onset=False)``); at a landing (reading back at rest) and at ``flush()`` the
    pending samples are smoothed exactly over the buffered segment.

    Parameters
    ----------
    sample_rate_hz : Hz (1000 on the rig). resolution_m : encoder step, m (rest detection).
    cutoff_hz : half-gain frequency of the fixed lam, Hz (default 40 Hz), or ``lam``.
    penalty_order : m (default 4, as offline).
    lag_samples : fixed lag; default the smallest lag whose truncated kernel tails weigh
        less than ``tail_tolerance`` of the kernels' absolute sums.
    detect_rest : treat readings at the first sample's level as rest (default True): a
        record that begins with at least ``min_rest_samples`` such samples starts at rest.
    """

    def __init__(self, sample_rate_hz: float = 1000.0, resolution_m: float = ENCODER_RESOLUTION_M,
                 *, cutoff_hz: float | None = None, lam: float | None = None,
                 penalty_order: int = DEFAULT_PENALTY_ORDER, lag_samples: int | None = None,
                 detect_rest: bool = True, min_rest_samples: int = 10,
                 tail_tolerance: float = 1e-4):
        self.sample_rate_hz = _finite_positive("sample_rate_hz", sample_rate_hz, "Hz")
        self.resolution_m = _finite_positive("resolution_m", resolution_m, "m")
        self.penalty_order = m = _order(penalty_order)
        if lam is not None and cutoff_hz is not None:
            raise ValueError("give lam or cutoff_hz, not both")
        if lam is None:
            lam = cutoff_to_lam(ONLINE_CUTOFF_HZ if cutoff_hz is None else cutoff_hz,
                                self.sample_rate_hz, m)
        self.lam = _finite_positive("lam", lam, "(dimensionless)")
        cutoff_to_lam(lam_to_cutoff(self.lam, self.sample_rate_hz, m), self.sample_rate_hz, m)
        self.cutoff_hz = lam_to_cutoff(self.lam, self.sample_rate_hz, m)
        tol = _finite_positive("tail_tolerance", tail_tolerance, "(fraction)")
        if isinstance(min_rest_samples, bool) or not isinstance(min_rest_samples, (int, np.integer)) \
                or min_rest_samples < 1:
            raise ValueError(f"min_rest_samples must be an integer >= 1, got {min_rest_samples!r}")
        self.min_rest_samples = int(min_rest_samples)
        self.detect_rest = bool(detect_rest)
        if lag_samples is not None:
            if isinstance(lag_samples, bool) or not isinstance(lag_samples, (int, np.integer)) \
                    or lag_samples < 1:
                raise ValueError(f"lag_samples must be an integer >= 1, got {lag_samples!r}")
            lag_samples = int(lag_samples)
        L, K, left = _online_kernels(self.lam, m, tol, lag_samples)
        self.lag_samples = L
        W = 2 * L + 1
        dt = 1.0 / self.sample_rate_hz
        scale = np.array([1.0, 1.0 / dt, 1.0 / (dt * dt)])[:, None]
        self._K = np.ascontiguousarray(K * scale)
        self._left = {zl: [np.ascontiguousarray(R * scale) for R in rows] for zl, rows in left.items()}
        self._scale = scale
        self._hist = 4 * L + W + 2  # samples kept (onset row needs <= 2L back, end fit <= 4L)
        self.reset()

    @property
    def lag_s(self) -> float:
        """The fixed lag in seconds."""
        return self.lag_samples / self.sample_rate_hz

    def reset(self) -> None:
        """Forget all samples (new record)."""
        H = self._hist
        self._buf = np.zeros(2 * H)
        self._n = 0            # samples fed
        self._rest = None      # rest reading (the first sample's)
        self._lead = 0         # leading samples at the rest reading (before any motion)
        self._segments = []    # [first, stop or None, zero_left]; zero_left 0 = began in motion
        self._cache = {}       # exact estimates of the pending samples of an ended segment

    def _window(self, j0: int, j1: int) -> np.ndarray:
        """Samples [j0, j1) from the retained history (contiguous view)."""
        H, n = self._hist, self._n
        p = (n - 1) % H
        off = j0 - (n - H)
        return self._buf[p + 1 + off:p + 1 + off + (j1 - j0)]

    def _exact(self, s0: int, j1: int, zero_left: int, pending_from: int) -> None:
        """Exact fixed-lam smoothing of segment samples [s0, j1) (at most the last 4 lag + 1
        samples: earlier ones do not reach the pending estimates); caches samples >= pending_from."""
        L = self.lag_samples
        j0 = max(s0, j1 - 4 * L - 1, self._n - self._hist)
        zl = zero_left if j0 == s0 else 0
        y = self._window(j0, j1).copy()
        if y.size < _min_samples(self.penalty_order):
            for j in range(max(j0, pending_from), j1):
                self._cache[j] = (float(y[j - j0]), 0.0, 0.0)
            return
        u = np.arange(y.size, dtype=np.float64)
        ps = _PenalisedSpline(u, self.penalty_order, zero_left=zl)
        sel = u[max(j0, pending_from) - j0:]
        x, v, a = ps.evaluate(*ps.fit(y, self.lam), sel)
        s = self._scale[:, 0]
        for i, j in enumerate(range(max(j0, pending_from), j1)):
            self._cache[j] = (float(x[i] * s[0]), float(v[i] * s[1]), float(a[i] * s[2]))

    def update(self, position_m: float):
        """Feed the newest sample (m); returns (x, v, a) in m, m/s, m/s^2 for the sample
        ``lag_samples`` back, or None while fewer than lag_samples + 1 samples were fed."""
        x = float(position_m)
        if not math.isfinite(x):
            raise ValueError(f"position_m must be finite, got {position_m!r}")
        H = self._hist
        k = self._n                       # index of the new sample
        p = k % H
        self._buf[p] = x
        self._buf[p + H] = x
        self._n = k + 1
        segs = self._segments
        L = self.lag_samples
        if k == 0:
            self._rest = x
            if not self.detect_rest:
                segs.append([0, None, 0])
        elif self.detect_rest:
            at_rest = abs(x - self._rest) <= 0.5 * self.resolution_m
            open_seg = bool(segs) and segs[-1][1] is None
            if not open_seg:
                if not at_rest:
                    if not segs and self._lead < self.min_rest_samples:
                        segs.append([0, None, 0])        # the record began in motion
                    else:
                        segs.append([k - 1, None, 1])    # onset at the last rest sample
            elif at_rest and segs[-1][2] == 1:
                # back at the rest reading: landed. Smooth the segment's pending samples exactly.
                self._exact(segs[-1][0], k, 1, k - L)
                segs[-1][1] = k
        if self.detect_rest and not segs and abs(x - self._rest) <= 0.5 * self.resolution_m:
            self._lead += 1
        j = k - L
        if j < 0:
            return None
        return self._estimate(j)

    def _segment_of(self, j: int):
        for seg in reversed(self._segments):
            if j >= seg[0]:
                return seg if (seg[1] is None or j < seg[1]) else None
        return None

    def _estimate(self, j: int):
        hit = self._cache.pop(j, None)
        if hit is not None:
            return hit
        seg = self._segment_of(j)
        if seg is None:
            return (float(self._window(j, j + 1)[0]), 0.0, 0.0)
        s0, _, zl = seg
        L = self.lag_samples
        i = j - s0
        if i < L:
            r = self._left[zl][i] @ self._window(s0, s0 + i + L + 1)
        else:
            r = self._K @ self._window(j - L, j + L + 1)
        return (float(r[0]), float(r[1]), float(r[2]))

    def flush(self) -> list:
        """Estimates (x, v, a) of the last ``lag_samples`` samples (the record ended: exact
        smoothing of the buffered segment, natural end), in sample order; then ``reset``."""
        n, L = self._n, self.lag_samples
        out = []
        if n == 0:
            return out
        segs = self._segments
        if segs and segs[-1][1] is None:
            self._exact(segs[-1][0], n, segs[-1][2], n - L)
        for j in range(max(0, n - L), n):
            out.append(self._estimate(j))
        self.reset()
        return out
