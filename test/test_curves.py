"""The model lab on measured curves (lab/curves.py): noise from the curve itself, the
model's same observable, residuals and features, on analytic curves and on the digitized
set of Günther et al. (2007)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from hill_rig_ros.io.curve import read_items
from hill_rig_ros.io.importer import import_dataset
from hill_rig_ros.lab.curves import (curve_features, load_curves, model_curve,
                                     noise_difference, noise_local_fit)

DIGITIZED = Path(__file__).parent / "data" / "guenther2007_measured_digitized"


@pytest.fixture(scope="module")
def curves(tmp_path_factory):
    out = tmp_path_factory.mktemp("cv") / "measured"
    import_dataset([DIGITIZED], out, source_format="guenther2007-digitized")
    return {c.name: c for c in load_curves(read_items(out)[1])}


@dataclass
class FakePrediction:
    """A noise-free 'simulation' on the 1 ms grid (the fields the lab's Prediction has)."""
    time_s: np.ndarray
    velocity_m_per_s: np.ndarray
    force_N: np.ndarray
    lift_off_time_s: float | None
    ok: bool = True


# ---------------------------------------------------------------------------------
# noise estimators

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_both_noise_estimators_recover_a_known_sd_on_irregular_points(seed):
    """Digitizer-like: irregular abscissae, denser where the curve bends, white noise of a
    known SD on a damped oscillation (Fig. 6-like)."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0.0, 0.16, 300))
    clean = 0.1 * (1 - np.exp(-t / 0.01)) * (1 - 0.3 * np.exp(-t / 0.05) * np.cos(2 * np.pi * 19 * t))
    sd = 4e-4
    y = clean + rng.normal(0, sd, t.size)
    assert noise_difference(t, y) == pytest.approx(sd, rel=0.2)
    assert noise_local_fit(t, y) == pytest.approx(sd, rel=0.2)


def test_noise_estimators_see_no_noise_on_a_smooth_curve():
    t = np.linspace(0, 1, 200) ** 1.5
    y = np.sin(3 * t)
    # neighbour differences carry the curve's curvature: at most h^2 |y''| / 2 (h the
    # largest spacing, |y''| <= 9); the local parabola follows it (third-order residual)
    h = np.diff(t).max()
    assert noise_difference(t, y) < h * h * 9 / 2
    assert noise_local_fit(t, y) < 1e-5


def test_digitizing_error_agrees_between_the_two_estimators(curves):
    """Every curve with >= 50 points: the two independent estimators agree within a
    factor 2 (they share no computation; a disagreement would mean one of them sees
    curvature or outliers as noise)."""
    n_checked = 0
    for c in curves.values():
        if c.residual_index.size >= 50:
            ratio = c.sigma_curve / c.sigma_check
            assert 0.5 <= ratio <= 2.0, (c.name, c.sigma, c.sigma_check)
            n_checked += 1
    assert n_checked >= 10
    # scale: a digitizer's error is a fraction of a percent of the curve's range (the sparse
    # isometric curves, 23-41 points on a few corners, give curvature-inflated upper bounds)
    for c in curves.values():
        if c.residual_index.size < 50:
            continue
        rng_ = np.ptp(c.x if c.observable == "force_velocity" else c.y)
        assert 0 < c.sigma_curve < 0.01 * rng_, c.name
    # one SD per figure, the median of its curves'
    for obs in ("velocity_time", "force_time", "force_velocity"):
        fig = [c for c in curves.values() if c.observable == obs]
        assert len({c.sigma for c in fig}) == 1
        assert fig[0].sigma == pytest.approx(np.median([c.sigma_curve for c in fig]))


# ---------------------------------------------------------------------------------
# the model's same observable

def test_concentric_curve_is_aligned_at_the_models_own_lift_off(curves):
    c = curves["c0100g_concentric"]
    t = np.arange(600) * 1e-3
    for lift in (0.0183, 0.0471):
        tau = t - lift
        v = np.where(tau > 0, np.interp(tau, c.x, c.y), 0.0)      # the data, shifted
        p = FakePrediction(t, v, np.zeros_like(t), lift)
        r = c.model_minus_data(p)
        # the 1 ms sampling of the shifted curve is the only error left
        assert np.sqrt(np.mean(r ** 2)) < 0.01 * c.y.max()
    # without lift-off the model does not move
    p = FakePrediction(t, np.zeros_like(t), np.zeros_like(t), None)
    assert np.allclose(c.model_minus_data(p), -c.y)


def test_quick_release_compares_velocity_at_the_measured_force(curves):
    """A synthetic model path that passes through the measured points has (almost) zero
    residual whatever its timing; one with 10 % more velocity at every force is 10 % off."""
    c = curves["q0400g_quick_release"]
    k = int(np.argmax(c.x))
    v_meas, f_meas = np.maximum.accumulate(c.x[: k + 1]), c.y[: k + 1]
    t = np.arange(1300) * 1e-3
    k0 = 1000
    for dur in (0.03, 0.08):                      # two very different time courses
        tau = np.clip((t - t[k0]) / dur, 0.0, 1.0)
        v = v_meas.max() * tau
        f = np.interp(v, v_meas, f_meas)          # the measured path F(v)
        after = t > t[k0] + dur                   # beyond the maximum: slowing down
        v[after] = v_meas.max() * np.exp(-(t[after] - t[k0] - dur) / 0.01)
        f[after] = f_meas[-1] - 5.0 * (t[after] - t[k0] - dur)
        r = c.model_minus_data(FakePrediction(t, v, f, 1.0))
        assert np.median(np.abs(r)) < 0.005 * v_meas.max()
        rel = c.model_minus_data(FakePrediction(t, 1.1 * v, f, 1.0)) / c.ordinate
        assert np.median(rel) == pytest.approx(0.1, abs=0.01)
    assert c.ordinate.min() >= 0.05 * c.x.max()      # the vertical start stretch is left out


def test_isometric_residuals_cover_onset_and_relaxation(curves):
    # the relaxation after the stimulation (which ends at 1.1 s) is fitted data
    c = curves["i100_isometric"]
    assert c.x[c.residual_index].min() == c.x.min() and c.x[c.residual_index].max() == c.x.max() > 1.1 + 0.05
    assert c.fits_relaxation
    assert c.condition.duration_s >= c.x.max()
    t = np.arange(int(c.x.max() * 1e3) + 20) * 1e-3
    p = FakePrediction(t, np.zeros_like(t), np.interp(t, c.x, c.y), None)
    assert np.max(np.abs(c.model_minus_data(p))) < 0.005 * c.y.max()     # 1 ms resampling of rise and fall


# ---------------------------------------------------------------------------------
# features: the README's and the paper's numbers, read by the extractors

def test_features_of_the_measured_curves(curves):
    f = curve_features(curves["c0100g_concentric"])
    assert f["peak_velocity_m_per_s"] == pytest.approx(0.1095, abs=0.002)     # README: 0.1095 m/s at 31 ms
    assert f["peak_time_s"] == pytest.approx(0.031, abs=0.002)
    assert f["oscillation_frequency_hz"] == pytest.approx(19.0, abs=1.5)     # Sect. 3.1.2: 19.0 Hz at 100 g
    f = curve_features(curves["c1800g_concentric"])
    assert f["peak_velocity_m_per_s"] == pytest.approx(0.0119, abs=5e-4)     # README: 0.0119 m/s at 79 ms
    assert f["peak_time_s"] == pytest.approx(0.079, abs=0.004)
    f = curve_features(curves["i100_isometric"])
    assert f["passive_force_N"] == pytest.approx(1.58, abs=0.03)             # README: passive 1.58 N
    assert f["peak_force_N"] == pytest.approx(29.0, abs=0.1)                 # README: plateau 29.0 N
    starts = {n: curve_features(c)["start_force_N"] for n, c in curves.items() if c.observable == "force_velocity"}
    assert starts["q1000g_quick_release"] == pytest.approx(25.2, abs=0.05)
    assert all(27.0 - 0.05 <= v <= 27.8 + 0.05 for n, v in starts.items() if n != "q1000g_quick_release")


def test_model_curve_features_on_a_damped_sinusoid():
    """Dense model curves: an analytic damped oscillation on a ramp gives its own frequency
    and damping back."""
    from hill_rig_ros.lab.curves import LabCurve
    from hill_rig_ros.lab.data import Condition
    t = np.arange(0, 0.16, 1e-3)
    zeta, f0 = 0.08, 18.0
    wd = 2 * np.pi * f0
    sig = zeta * wd / math.sqrt(1 - zeta ** 2)
    v = 0.05 + 0.02 * np.exp(-sig * t) * np.sin(wd * t + 1.2)
    cond = Condition("concentric", 0.1, 0.0597, 0.0, 1.0, 1.0, None, 0.45, None)
    lc = LabCurve("x", "velocity_time", cond, t, v, 1e-4, 1e-4, "test")
    f = curve_features(lc, t, v, dense=True)
    assert f["oscillation_frequency_hz"] == pytest.approx(f0, rel=0.03)
    assert f["damping_ratio"] == pytest.approx(zeta, abs=0.02)


def test_table2_on_the_measured_curves_reproduces_the_papers_statements(curves):
    """Table 2 with force-dependent serial damping (the paper's final model) against the
    measured curves, in the paper's own words (Sect. 3.1): peak velocity at 100 g about right
    (0.11 m/s), latencies to the velocity maximum lower in the model at the heavy loads,
    isometric rise and fall too slow (Sects. 3.1.3, 3.2.1), quick releases from ~27.7 N."""
    from hill_rig_ros.lab.mechanisms import ModelSpec
    from hill_rig_ros.lab.simulate import simulate_condition
    from hill_rig_ros.model import Extensions, Variant, load_config
    spec = ModelSpec(load_config(), Variant.SERIAL_DAMPING_FORCE_DEPENDENT, Extensions())

    def feats(name):
        c = curves[name]
        p = simulate_condition(spec, c.record_condition)
        assert p.ok
        return curve_features(c), curve_features(c, *model_curve(c, p), dense=True)

    d, m = feats("c0100g_concentric")
    assert m["peak_velocity_m_per_s"] == pytest.approx(d["peak_velocity_m_per_s"], rel=0.06)
    d, m = feats("c1800g_concentric")
    assert m["peak_time_s"] < 0.7 * d["peak_time_s"]                      # "significantly lower in our model"
    d, m = feats("i100_isometric")
    assert m["rise_time_s"] > 1.5 * d["rise_time_s"] and m["fall_time_s"] > 1.5 * d["fall_time_s"]
    d, m = feats("q1000g_quick_release")
    assert m["start_force_N"] == pytest.approx(27.7, abs=0.1) and d["start_force_N"] < 25.3


def test_coincident_abscissas_are_one_point_of_their_mean():
    from hill_rig_ros.lab.curves_features import _merge_close_abscissas
    xs, ys = _merge_close_abscissas(np.array([0.0, 1.0, 1.0, 2.0, 2.0 + 1e-9, 3.0]),
                                    np.array([0.0, 1.0, 3.0, 2.0, 4.0, 3.0]))
    np.testing.assert_allclose(xs, [0.0, 1.0, 2.0 + 5e-10, 3.0])
    np.testing.assert_allclose(ys, [0.0, 2.0, 3.0, 3.0])
    # distinct points (spacing as small as a tenth of the median) are left alone
    x = np.array([0.0, 1.0, 1.1, 2.0, 3.0])
    np.testing.assert_array_equal(_merge_close_abscissas(x, x)[0], x)


def test_a_curve_with_two_points_2e8_s_apart_is_smoothed():
    """A curve control whose GCV smoothing once failed (scipy: "the problem is ill-posed"):
    it is smoothed, and as scipy smooths the same points without the second of the pair
    (one point of 262 less: within 0.2 % of the peak everywhere), keeping the data's peak."""
    from scipy.interpolate import make_smoothing_spline
    from hill_rig_ros.lab.curves_features import _smooth
    x, y = np.loadtxt(Path(__file__).parent / "data" / "curve_near_duplicate_abscissa.csv",
                      delimiter=",", comments="#", unpack=True)
    order = np.argsort(x)
    x, y = x[order], y[order]
    k = int(np.argmin(np.diff(x)))
    assert x[k + 1] - x[k] < 1e-7  # the pair is still in the file
    f, _ = _smooth(x, y)
    xr, yr = np.delete(x, k + 1), np.delete(y, k + 1)
    span = xr[-1] - xr[0]
    ref = make_smoothing_spline((xr - xr[0]) / span, yr)
    grid = np.linspace(x.min(), x.max(), 2000)
    peak = float(np.max(y))
    assert np.max(np.abs(f(grid) - ref((grid - xr[0]) / span))) <= 0.002 * peak
    assert abs(float(np.max(f(grid))) - peak) <= 0.02 * peak
