"""Noise from the data (issue 8, section 2): the estimators on signals of known noise."""
import math

import numpy as np
import pytest

from hill_rig_ros.lab.noise import (channel_fit, channel_noise, effective_n, fit_bound, lag1_autocorrelation,
                                    rest_noise_variance, white_noise_sd)


def _signal(n=2000, fs=1000.0):
    t = np.arange(n) / fs
    # a damped 20 Hz eigenoscillation on a smooth rise: the rig's fastest features
    return 0.01 * (1 - np.exp(-t / 0.1)) + 1.3e-4 * np.exp(-3 * t) * np.sin(2 * np.pi * 20 * t)


@pytest.mark.parametrize("sd", [0.5e-6, 2e-6, 10e-6])
def test_white_noise_sd_recovers_the_sd_under_a_smooth_signal(sd):
    rng = np.random.default_rng(1)
    x = _signal() + rng.normal(0.0, sd, 2000)
    est = white_noise_sd(x)
    # MAD-based SD of 1996 4th differences: relative SE ~ 1.1/sqrt(N) / (1 - corr) ~ 4 %
    assert est == pytest.approx(sd, rel=0.12)


@pytest.mark.parametrize("jitter", [0.0, 1e-6, 3e-6])
def test_white_noise_sd_of_quantised_readings(jitter):
    # encoder readings: 5 um counts of a moving load plus jitter before quantisation; the
    # reading error's SD is known by construction (readings minus the true position)
    rng = np.random.default_rng(5)
    x = _signal() + 0.0437 * np.arange(2000) / 1000.0   # not a whole number of counts per sample
    y = np.floor((x + jitter * rng.standard_normal(x.size)) / 5e-6 + 0.5) * 5e-6
    assert white_noise_sd(y) == pytest.approx(float(np.std(y - x)), rel=0.12)


def test_white_noise_sd_is_robust_to_a_jump_in_acceleration():
    rng = np.random.default_rng(2)
    x = _signal() + rng.normal(0.0, 2e-6, 2000)
    x[1000:] += 0.5 * 50.0 * (np.arange(1000) / 1000.0) ** 2   # acceleration steps by 50 m/s^2
    assert white_noise_sd(x) == pytest.approx(2e-6, rel=0.12)


def test_lag1_autocorrelation_and_effective_n_of_ar1_noise():
    rng = np.random.default_rng(3)
    n, rho = 20000, 0.8
    e = rng.normal(0, 1, n)
    x = np.empty(n)
    x[0] = e[0]
    for k in range(1, n):
        x[k] = rho * x[k - 1] + math.sqrt(1 - rho ** 2) * e[k]
    assert lag1_autocorrelation(x) == pytest.approx(rho, abs=0.02)
    # AR(1): N (1 - rho) / (1 + rho)
    assert effective_n(x) == pytest.approx(n * 0.2 / 1.8, rel=0.1)
    white = rng.normal(0, 1, n)
    assert effective_n(white) == pytest.approx(n, rel=0.05)


def test_channel_fit_accepts_noise_and_rejects_structure():
    rng = np.random.default_rng(4)
    sd = 0.01
    noise = [("force", rng.normal(0, sd, 600), sd) for _ in range(5)]
    ok = channel_fit(noise)["force"]
    assert ok.within_noise and ok.chi2_per_residual == pytest.approx(1.0, abs=0.1)
    assert abs(ok.rho1) < 0.05
    t = np.arange(600) / 1000.0
    misfit = [("force", rng.normal(0, sd, 600) + 1.5 * sd * np.sin(2 * np.pi * 5 * t), sd) for _ in range(5)]
    bad = channel_fit(misfit)["force"]
    # a systematic misfit of 1.5 SD amplitude: chi^2/N = 1 + 1.5^2/2 ~ 2.1, strongly correlated
    assert not bad.within_noise and bad.chi2_per_residual == pytest.approx(2.125, abs=0.2)
    assert bad.rho1 > 0.4


def test_fit_bound_is_statistical_for_few_residuals_and_the_tolerance_otherwise():
    assert fit_bound(1e6, 0.5) == pytest.approx(1.5)
    assert fit_bound(8.0, 0.5) == pytest.approx(1.0 + 4.0 * math.sqrt(2.0 / 8.0))


def _ar1(rng, n, sd, phi):
    e = np.empty(n)
    e[0] = rng.standard_normal() * sd
    w = rng.standard_normal(n) * sd * math.sqrt(1.0 - phi ** 2)
    for k in range(1, n):
        e[k] = phi * e[k - 1] + w[k]
    return e


class _Obs:
    """An observation as channel_noise reads it: a rest segment, then a rising signal."""
    channel = "force"

    def __init__(self, x, n_rest):
        self.measured = x
        self.rest_index = np.arange(n_rest)
        self.residual_index = np.arange(x.size)


def test_coloured_noise_and_hum_are_seen_at_rest_where_4th_differences_miss_them():
    rng = np.random.default_rng(11)
    t = np.arange(1000) * 1e-3
    signal = np.where(t > 0.1, 20.0 * (1.0 - np.exp(-(t - 0.1) / 0.05)), 0.0)
    # AR(1) noise of known marginal SD (phi 0.9) over white noise: SD sqrt(15^2 + 5^2) mN
    red = [signal + _ar1(rng, t.size, 0.015, 0.9) + 0.005 * rng.standard_normal(t.size) for _ in range(6)]
    true_sd = math.hypot(0.015, 0.005)
    assert white_noise_sd(red[0]) < 0.6 * true_sd          # the 4th differences see the white part only
    est = channel_noise([_Obs(x, 98) for x in red])["force"].sd
    assert est == pytest.approx(true_sd, rel=0.15)
    # mains hum of amplitude A has SD A / sqrt(2)
    hum = [signal + 0.02 * np.sin(2 * np.pi * 50 * t + p) + 0.005 * rng.standard_normal(t.size)
           for p in rng.uniform(0, 2 * np.pi, 6)]
    est = channel_noise([_Obs(x, 98) for x in hum])["force"].sd
    assert est == pytest.approx(math.hypot(0.02 / math.sqrt(2), 0.005), rel=0.15)
    # white noise: both estimates agree, the rest does not inflate it
    white = [signal + 0.01 * rng.standard_normal(t.size) for _ in range(6)]
    assert channel_noise([_Obs(x, 98) for x in white])["force"].sd == pytest.approx(0.01, rel=0.1)


def test_rest_noise_variance_corrects_for_what_the_mean_absorbs():
    rng = np.random.default_rng(12)
    v = [rest_noise_variance(_ar1(rng, 60, 1.0, 0.8)) for _ in range(400)]
    # about the segment's own mean, 60 samples of AR(1) 0.8 keep ~85 % of the variance;
    # corrected, the mean over draws is the true variance
    assert float(np.mean(v)) == pytest.approx(1.0, rel=0.1)
    assert math.isnan(rest_noise_variance(np.zeros(10)))
