"""Cross-check against a second, independent implementation (LS-DYNA piglet outputs).

The expected values are the peer's own outputs (Kleinbach et al. 2017, an independent
code of the same model family, ../shared/reference/kleinbach2017_lsdyna_piglet); the
tolerances, and why they are what they are, are in docs/peer-comparison.md. In short:
- concentric (force-dependent serial damping, time from lift-off): NOTES.md records that
  another independent implementation of Table 2 matches these traces within ~1 % in
  peak velocity, 2-6 % largest pointwise and ~1-1.5 % RMS deviation (of the peak); the
  pointwise figures are what a lift-off-time misalignment of about one peer output
  interval (1.8 ms) makes of the steepest part of the trace. We allow 2 / 6.5 / 2 %.
- quick release (start length chosen so that the held force is the peer's 25.23 N):
  peak velocity within 3.5 %, rising branch of the force-velocity path within 6 % (max)
  and 4 % (RMS); moving the start condition (release at l_m,0 once the rising force
  passes 25.23 N instead) alone shifts the peaks by up to 2.4 %.
- isometric (ideal clamp, stimulation timed from the peer's activation trace): force
  during stimulation within 3 % (max) / 1.5 % (RMS) of the peak, plateau and passive
  force within 1.5 % / 1 %.
- contrast: the undamped variant is > 8 % (concentric) / > 15 % (quick release) off in
  peak velocity at every load, so these tolerances do tell the variants apart.
The module is skipped, with the reason, where the peer data are not available (set
HILL_RIG_PEER_DIR). It runs in ~3 s.
"""

import dataclasses

import numpy as np
import pytest

from hill_rig_ros.model import Mode, TrialPlan, Variant, load_config, simulate_trial
from hill_rig_ros.model import peer as pr

PEER_DIR = pr.find_peer_dir()
pytestmark = pytest.mark.skipif(PEER_DIR is None, reason="peer data not found: set HILL_RIG_PEER_DIR to "
                                "the kleinbach2017_lsdyna_piglet directory (../shared/reference/)")

SERIAL = Variant.SERIAL_DAMPING_FORCE_DEPENDENT.value
NONE = Variant.NONE.value


@pytest.fixture(scope="module")
def peer():
    return pr.load_peer(PEER_DIR)


@pytest.fixture(scope="module")
def config():
    return load_config()


@pytest.fixture(scope="module")
def rows(config, peer):
    return pr.compare(config, variants=[SERIAL, NONE], peer=peer)


def _select(rows, kind, variant):
    sel = [r for r in rows if r["kind"] == kind and r["variant"] == variant]
    assert sel, (kind, variant)
    return sel


# ------------------------------------------------------------------ the data themselves
def test_peer_files_cover_the_expected_conditions(peer):
    assert sorted(peer.concentric) == [0.1, 0.2, 0.4, 0.6, 0.8, 1.4, 1.8]
    assert sorted(peer.quick_release) == [0.2, 0.4, 0.6, 0.8, 1.0, 1.5]
    assert sorted(peer.isometric) == [0.85, 0.88, 0.91, 0.94, 1.0, 1.03, 1.08, 1.1]
    for t, v in peer.concentric.values():          # time from lift-off: starts at rest
        assert t[0] == 0.0 and v[0] == 0.0 and np.all(np.diff(t) > 0)
    for v, f in peer.quick_release.values():       # README / NOTES: every path starts at 25.23 N
        assert v[0] == 0.0 and f[0] == pytest.approx(25.235, abs=2e-3)
    for t, f in peer.isometric.values():
        assert t[-1] == pytest.approx(1.5, abs=0.01)


def test_isometric_timing_constants_come_from_the_peer_activation(peer):
    # the isometric runs are the Zajac runs whose activation the peer recorded
    t_act, q = peer.activation_h100
    t_on, tau_r, t_off, tau_d = pr.equivalent_step_times(t_act, q)
    assert pr.ISO_STIM_ON_S == pytest.approx(round(t_on, 3), abs=1e-12)
    assert pr.ISO_STIM_OFF_S == pytest.approx(round(t_off, 3), abs=1e-12)
    assert tau_r == pytest.approx(0.0241, abs=3e-4) and tau_d == pytest.approx(0.0491, abs=3e-4)


# ------------------------------------------------------------------ the helpers
def test_cubic_interp_reproduces_cubics_on_a_nonuniform_grid():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.5e-3, 2e-3, 40))
    p = np.poly1d([3.0, -2.0, 0.5, 7.0])
    tq = np.linspace(t[0], t[-1], 777)
    assert np.max(np.abs(pr.cubic_interp(t, p(t), tq) - p(tq))) < 1e-12 * np.max(np.abs(p(tq)))
    with pytest.raises(ValueError, match="outside the nodes"):
        pr.cubic_interp(t, p(t), [t[-1] + 1.0])


def test_concentric_deviation_of_a_scaled_copy_is_the_scale():
    # ours = 1.02 x peer, lift-off at 0.05 s: peak +2 %, largest and RMS deviation 2 % of the
    # peak times max|v|/peak and rms(v)/peak (analytic)
    tp = np.arange(0, 0.3, 1.8e-3)
    vp = 0.1 * np.sin(2 * np.pi * 5 * tp) * np.exp(-tp / 0.2)
    t = np.arange(0, 0.5, 1e-3)
    tt = t - 0.05
    v_m = np.where(tt > 0, -1.02 * 0.1 * np.sin(2 * np.pi * 5 * tt) * np.exp(-tt / 0.2), 0.0)  # < 0 shortening
    d = pr.concentric_deviation(t, v_m, 0.05, tp[tp < 0.29], vp[tp < 0.29])
    vpk = vp[tp < 0.29]
    assert d.peak_pct == pytest.approx(2.0, abs=0.05)
    assert d.max_pct == pytest.approx(2.0, abs=0.05)
    assert d.rms_pct == pytest.approx(2.0 * np.sqrt(np.mean(vpk ** 2)) / vpk.max(), abs=0.05)


def test_quick_release_deviation_reads_velocity_at_equal_force():
    # our path v = g(F) sampled in time; the peer's points lie on 0.97 g(F): each point is
    # off by 0.03 g(F), the largest (at the peer's peak g(11 N)) 0.03 / 0.97 of the peak
    t = np.arange(0, 0.1, 1e-3)
    f = 25.0 * np.exp(-t / 0.02)
    g = lambda F: 0.2 * (1 - F / 25.0) * (F / 25.0 + 0.2)  # peak 0.072 m/s at F = 10 N
    pf = np.linspace(25.0, 11.0, 15)
    pv = 0.97 * g(pf)
    d = pr.quick_release_deviation(t, -g(f), f, 0.0, pv, pf)
    assert d.n == 15
    assert d.max_pct == pytest.approx(100 * 0.03 / 0.97, abs=0.02)
    assert d.peak_pct == pytest.approx(100 * (1 / 0.97 - 1), abs=0.05)


# ------------------------------------------------------------------ agreement with the peer
def test_concentric_serial_damping_agrees_with_the_peer(rows):
    for r in _select(rows, "concentric", SERIAL):
        d = r["dev"]
        assert abs(d.peak_pct) <= 2.0, r
        assert d.max_pct <= 6.5, r
        assert d.rms_pct <= 2.0, r


def test_concentric_undamped_is_clearly_off_at_every_load(rows):
    for r in _select(rows, "concentric", NONE):
        assert r["dev"].peak_pct >= 8.0, r          # undamped oscillation overshoots


def test_quick_release_serial_damping_agrees_with_the_peer(rows, config):
    for r in _select(rows, "quick_release", SERIAL):
        d = r["dev"]
        assert r["start_rel"] < 1.0               # 25.23 N needs a start below l_m,0 (27.7 N there)
        assert abs(d.peak_pct) <= 3.5, r
        assert d.max_pct <= 6.0, r
        assert d.rms_pct <= 4.0, r


def test_quick_release_undamped_is_clearly_off_at_every_load(rows):
    for r in _select(rows, "quick_release", NONE):
        assert r["dev"].peak_pct >= 15.0, r


def test_quick_release_start_length_gives_the_peer_held_force(config, peer):
    f0 = float(np.mean([f[0] for _, f in peer.quick_release.values()]))
    l_start = pr.quick_release_start_length(config, f0)
    r = simulate_trial(config, Mode.QUICK_RELEASE, load_kg=0.6, length_m=l_start, variant=SERIAL)
    k_r = int(round(r.release_time_s / 1e-3))
    assert r.f_mtc_N[k_r] == pytest.approx(f0, abs=1e-4)
    assert r.f_mtc_N[k_r + 5] < f0 - 1.0            # released: the force falls


@pytest.mark.parametrize("variant", [SERIAL, NONE])
def test_isometric_force_during_stimulation_agrees_with_the_peer(rows, variant):
    for r in _select(rows, "isometric", variant):
        d = r["dev"]
        assert d.max_pct <= 3.0, r
        assert d.rms_pct <= 1.5, r
        assert abs(d.peak_pct) <= 1.5, r          # plateau at the end of stimulation
        assert abs(r["passive_pct"]) <= 1.0, r    # passive force before stimulation


def test_isometric_relaxation_matches_with_the_peers_activation_constants(config, peer):
    # The peer's activation decays with tau = 49 ms (its activation file), Table 2's Eq. 1
    # with 25 ms. Given the peer's own rise and decay constants, our undamped model (van
    # Soest & Bobbert eccentric branch) reproduces their relaxation, too.
    t_on, tau_r, t_off, tau_d = pr.equivalent_step_times(*peer.activation_h100)
    m = dataclasses.replace(config.muscle, tau_q_s=tau_r, beta_q=tau_r / tau_d)
    cfg = dataclasses.replace(config, muscle=m, instruments=dataclasses.replace(
        config.instruments, transducer_compliance_m_per_N=0.0))
    plan = TrialPlan(pr.ISO_STIM_ON_S, pr.ISO_STIM_OFF_S - pr.ISO_STIM_ON_S, None, pr.ISO_DURATION_S)
    for rel, (t, f) in peer.isometric.items():
        r = simulate_trial(cfg, Mode.ISOMETRIC, plan, length_m=rel * config.rig.l_m0_m, variant=NONE)
        d = pr.isometric_deviation(r.time_s, r.f_mtc_N, t, f, t_from=pr.ISO_ACTIVE_END_S, t_to=t[-1])
        assert d.max_pct <= 4.0 and d.rms_pct <= 1.5, (rel, d)
