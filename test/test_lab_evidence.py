"""Error model, held-out evidence and the verdict on hand-made statistics (lab/evidence.py,
lab/verdict.py; docs/verdict.md). Every case is built so that the property is known
without running the code: no expected number comes from the code's own output."""
from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest

from hill_rig_ros.lab.evidence import EvidenceInput, FitRecord, TrialInfo, compute, load_raw, save_raw
from hill_rig_ros.lab.verdict import THRESHOLDS_FORMAT, Thresholds, decide

N = 200        # residuals per trial
ISO = [f"iso_{k}" for k in range(6)]
LOADS = [f"m{k}" for k in range(6)]


def _trials() -> list[TrialInfo]:
    out, k = [], 0
    for j, n in enumerate(ISO):
        out.append(TrialInfo(n, "isometric/force", f"length {j}", "isometric", float(k), None, 0.05 + 0.001 * j))
        k += 1
    for mode in ("concentric", "quick_release"):
        for j, n in enumerate(LOADS):
            out.append(TrialInfo(f"{mode[:3]}_{n}", f"{mode}/position", f"load {j}", mode, float(k),
                                 0.1 * (j + 1), 0.06))
            k += 1
    return out


def _noise(rng, sd):
    return rng.normal(0.0, sd, N)


def _record(name, trials, rng, in_sd, held_sd, factors=None, n_params=1, nuisances=None):
    """A fit whose residuals (noise units) have SD ``in_sd(trial)`` in sample and
    ``held_sd(trial)`` held out."""
    ins = {t.name: _noise(rng, in_sd(t)) for t in trials}
    held = {t.name: _noise(rng, held_sd(t)) for t in trials}
    tn = {t.name: {"fmax_factor": float(f)} for t, f in zip(trials, factors)} if factors is not None else {}
    return FitRecord(name, ins, held, [], tn, nuisances or {}, 0.03, n_params)


def _flat_factors(rng, trials):
    return 1.0 + rng.normal(0.0, 0.005, len(trials))


def _thresholds(**over) -> Thresholds:
    doc = {"format": THRESHOLDS_FORMAT, "provenance": {"set": "hand-made for the test"},
           "thresholds": {
               "gain_min": {"value": 0.1, "unit": "ln", "rule": "test", "calibrated_on": ["test"]},
               "sign_p_max": {"value": 0.05, "unit": "1", "rule": "test", "calibrated_on": ["statistical"]},
               "trend_p_max": {"value": 1e-3, "unit": "1", "rule": "test", "calibrated_on": ["test"]},
               "structure_p_max": {"value": 1e-3, "unit": "1", "rule": "test", "calibrated_on": ["test"]},
               "floor": {f: {"value": 4.0, "unit": "chi2/N", "rule": "test", "calibrated_on": ["test"]}
                         for f in ("isometric/force", "concentric/position", "quick_release/position")}}}
    for k, v in over.items():
        doc["thresholds"][k]["value"] = v
    return Thresholds.from_dict(doc, "test")


def _evidence(base_held, cand_held, base_in=lambda t: 1.5, cand_in=lambda t: 1.2, seed=1, base_factors=None,
              base_nuisances=None):
    rng = np.random.default_rng(seed)
    trials = _trials()
    bf = _flat_factors(rng, trials) if base_factors is None else base_factors
    fits = {"none": _record("none", trials, rng, base_in, base_held, bf, 0, base_nuisances),
            "mech_a": _record("mech_a", trials, rng, cand_in, cand_held, _flat_factors(rng, trials))}
    return EvidenceInput(trials, fits, "none")


def test_gain_on_every_group_is_named():
    # the base model predicts every held-out group 3x worse (in SD) than the candidate
    ev = compute(_evidence(lambda t: 3.0, lambda t: 1.0))
    h = ev["candidates"]["mech_a"]["held_out"]
    assert h["sign_better"] == h["n_groups"] == 12
    d = decide(ev, _thresholds())
    assert d.cause == "mech_a"


def test_gain_carried_by_one_group_is_not_named():
    # one load is predicted far better, every other group the same as by the base model
    def base(t):
        return 10.0 if t.group == "load 0" else 1.3

    def cand(t):
        return 1.0 if t.group == "load 0" else 1.3
    ev = compute(_evidence(base, cand))
    h = ev["candidates"]["mech_a"]["held_out"]
    assert h["largest_group"] == "load 0" and h["mean_gain"] > 0.1
    d = decide(ev, _thresholds())
    assert d.cause != "mech_a"
    assert d.checks["mech_a"]["significant"] and not d.checks["mech_a"]["robust"]
    assert d.cause == "none"         # the base model is within the floor and nothing else is wrong


def test_no_gain_and_base_within_floor_is_none():
    ev = compute(_evidence(lambda t: 1.3, lambda t: 1.3))
    assert decide(ev, _thresholds()).cause == "none"


def test_base_beyond_the_floor_is_unexplained():
    # the base model leaves chi^2/N ~ 9 in sample, above a floor of 4, and nothing helps
    ev = compute(_evidence(lambda t: 3.0, lambda t: 3.0, base_in=lambda t: 3.0))
    d = decide(ev, _thresholds())
    assert d.cause == "unexplained"
    assert any("floor" in r for r in d.checks["none"]["beyond_floor"])


def test_a_mechanism_beyond_the_floor_is_unexplained_with_it_as_best():
    ev = compute(_evidence(lambda t: 4.0, lambda t: 2.5, base_in=lambda t: 3.0, cand_in=lambda t: 2.5))
    d = decide(ev, _thresholds())
    assert d.cause == "unexplained" and d.best_candidate == "mech_a"


def test_monotone_fmax_trend_warns_and_blocks_none():
    trials = _trials()
    # F_max falls 20 % over the recording: in every mode block
    falling = np.linspace(1.1, 0.9, len(trials))
    ev = compute(_evidence(lambda t: 1.3, lambda t: 1.3, base_factors=falling))
    ns = ev["nuisance_structure"]["none"]
    assert ns["order_trend_direction"] == "falling" and ns["order_trend_p"] < 1e-3
    d = decide(ev, _thresholds())
    assert d.cause == "unexplained"
    assert any("recording order" in w for w in d.warnings)


def test_a_step_between_mode_blocks_is_no_trend():
    # the modes are recorded in blocks: a factor that differs by mode but is flat within each
    # mode is no drift over the recording
    trials = _trials()
    rng = np.random.default_rng(5)
    step = np.array([{"isometric": 1.05, "concentric": 1.0, "quick_release": 0.95}[t.mode] for t in trials])
    step = step + rng.normal(0, 0.003, len(trials))
    ev = compute(_evidence(lambda t: 1.3, lambda t: 1.3, base_factors=step))
    assert ev["nuisance_structure"]["none"]["order_trend_p"] > 0.01
    assert decide(ev, _thresholds()).cause == "none"


def test_nuisance_at_a_bound_blocks_none():
    nui = {"delay_s": (0.01, 0.0, 0.01), "extra_moving_mass_kg": (0.0, 0.0, 0.02)}
    ev = compute(_evidence(lambda t: 1.3, lambda t: 1.3, base_nuisances=nui))
    at = ev["nuisance_structure"]["none"]["at_bound"]
    # the delay at its upper limit counts; no extra mass (a physical zero) does not
    assert [a["nuisance"] for a in at] == ["delay_s"]
    assert decide(ev, _thresholds()).cause == "unexplained"


def test_gains_do_not_depend_on_a_figures_noise_unit():
    # a figure measured in a 10x finer noise unit (residuals 10x larger in noise units, for
    # every model alike) gets a 100x larger discrepancy scale and the same gains
    a = _evidence(lambda t: 3.0, lambda t: 1.0, base_in=lambda t: 2.0)
    b = _evidence(lambda t: 3.0, lambda t: 1.0, base_in=lambda t: 2.0)
    for rec in b.fits.values():
        for d in (rec.in_sample, rec.held_out):
            for t in b.trials:
                if t.figure == "isometric/force":
                    d[t.name] = d[t.name] * 10.0
    ea, eb = compute(a), compute(b)
    ga = ea["candidates"]["mech_a"]["held_out"]["groups"]
    gb = eb["candidates"]["mech_a"]["held_out"]["groups"]
    for g in ga:
        assert gb[g]["gain"] == pytest.approx(ga[g]["gain"], rel=1e-9)
    assert eb["figures"]["isometric/force"]["scale2"] == pytest.approx(100 * ea["figures"]["isometric/force"]["scale2"])


def test_discrepancy_scale_is_zero_within_noise():
    ev = compute(_evidence(lambda t: 1.0, lambda t: 1.0, base_in=lambda t: 0.9))
    for f in ev["figures"].values():
        assert f["tau_over_sigma"] == 0.0 and f["scale2"] == 1.0


def test_raw_round_trip(tmp_path: Path):
    inp = _evidence(lambda t: 3.0, lambda t: 1.0)
    p = save_raw(inp, tmp_path / "raw.npz")
    assert compute(load_raw(p)) == compute(inp)


def test_thresholds_file_loads_with_provenance(tmp_path: Path):
    import yaml
    th = _thresholds()
    doc = {"format": THRESHOLDS_FORMAT, "provenance": {"cases": ["a", "b"]},
           "thresholds": {k: {kk: (list(vv) if isinstance(vv, tuple) else vv) for kk, vv in v.items() if kk != "name"}
                          for k, v in th.as_dict().items() if k in ("gain_min", "sign_p_max", "trend_p_max",
                                                                     "structure_p_max")}}
    doc["thresholds"]["floor"] = {f: {kk: (list(vv) if isinstance(vv, tuple) else vv) for kk, vv in v.items()
                                      if kk != "name"} for f, v in th.as_dict()["floor"].items()}
    p = tmp_path / "th.yaml"
    p.write_text(yaml.safe_dump(doc))
    got = Thresholds.load(p)
    assert got.gain_min.value == 0.1 and got.gain_min.calibrated_on == ("test",)
    assert got.provenance == {"cases": ["a", "b"]}
    assert got.as_dict()["floor"]["isometric/force"]["value"] == 4.0


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(format="x/1"), "th.yaml: format: 'x/1'; expected 'hill-rig-lab-thresholds/1'"),
    (lambda d: d["thresholds"]["gain_min"].update(value=-1), "th.yaml: thresholds.gain_min.value: -1; allowed: > 0"),
    (lambda d: d["thresholds"]["sign_p_max"].update(value=2), "th.yaml: thresholds.sign_p_max.value: 2; allowed: "
                                                              "0 < p <= 1"),
    (lambda d: d["thresholds"]["gain_min"].pop("calibrated_on"), "th.yaml: thresholds.gain_min: missing "
                                                                 "'calibrated_on'"),
    (lambda d: d["thresholds"].update(gain=1), "th.yaml: thresholds: unknown key(s) ['gain']"),
    (lambda d: d["thresholds"].update(floor={}), "th.yaml: thresholds.floor: missing, empty or not a mapping"),
])
def test_bad_thresholds_file_gives_an_exact_error(tmp_path: Path, edit, message):
    import yaml
    doc = {"format": THRESHOLDS_FORMAT,
           "thresholds": {k: {"value": 0.01, "unit": "1", "rule": "r", "calibrated_on": ["c"]}
                          for k in ("gain_min", "sign_p_max", "trend_p_max", "structure_p_max")}}
    doc["thresholds"]["floor"] = {"isometric/force": {"value": 2.0, "unit": "1", "rule": "r", "calibrated_on": ["c"]}}
    edit(doc)
    p = tmp_path / "th.yaml"
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(ValueError) as exc:
        Thresholds.load(p)
    assert str(exc.value).startswith(str(tmp_path / message.split(": ", 1)[0]) + ": " + message.split(": ", 1)[1])


def _nested_evidence(larger_sd, seed=3):
    """The base model at 3 SD on every held-out group; constant serial damping at 1 SD;
    the force-dependent one, which contains it, at ``larger_sd``."""
    rng = np.random.default_rng(seed)
    trials = _trials()
    fits = {"none": _record("none", trials, rng, lambda t: 1.5, lambda t: 3.0, _flat_factors(rng, trials), 0),
            "serial_damping_constant": _record("serial_damping_constant", trials, rng, lambda t: 1.1,
                                               lambda t: 1.0, _flat_factors(rng, trials), 1),
            "serial_damping_force_dependent": _record("serial_damping_force_dependent", trials, rng,
                                                      lambda t: 1.05, larger_sd, _flat_factors(rng, trials), 2)}
    return compute(EvidenceInput(trials, fits, "none"))


def test_a_larger_mechanism_is_named_only_where_the_held_out_data_ask_for_it():
    # both serial dampings have strong evidence over the base model; the larger one predicts
    # the held-out groups as well as the smaller (same SD, other noise draws): the smaller
    # is named, whatever the draw says about which is ahead
    for seed in (3, 4, 5):
        d = decide(_nested_evidence(lambda t: 1.0, seed), _thresholds())
        assert d.cause == "serial_damping_constant", (seed, d.reasons)
    # held-out errors halved on every group by the larger one: a gain of ln 4 over the
    # smaller on every group, and the larger is named
    d = decide(_nested_evidence(lambda t: 0.5), _thresholds())
    assert d.cause == "serial_damping_force_dependent", d.reasons
    over = d.checks["serial_damping_force_dependent"]["gain_over_serial_damping_constant"]
    assert over["mean_gain"] == pytest.approx(math.log(4.0), abs=0.3)


def test_the_rank_correlation_p_of_a_few_points_is_exact():
    # five points in order: 2 of the 5! orderings (this one and its reverse) are as extreme
    from hill_rig_ros.lab.evidence import _spearman
    rho, p, n = _spearman([1, 2, 3, 4, 5], [0.1, 0.5, 0.7, 0.8, 2.0])
    assert n == 5 and rho == pytest.approx(1.0) and p == pytest.approx(2 / 120)
    # one swap of neighbours in six: rho = 1 - 6 * 2 / (6 * 35) = 33/35; the orderings at least as
    # far from random: the identity, the 5 single neighbour swaps, and their reverses -> 12 / 720
    rho, p, _ = _spearman([1, 2, 3, 4, 5, 6], [1, 3, 2, 4, 5, 6])
    assert rho == pytest.approx(33 / 35) and p == pytest.approx(12 / 720)
    # many points: never below the rarest ordering, 2 / n!
    rho, p, n = _spearman(list(range(12)), list(range(12)))
    assert p >= 2 / math.factorial(12)


def test_the_sign_test_counts_only_the_groups_a_mechanism_acts_on():
    # external damping acts on a moving load only; the isometric lengths' held-out costs
    # move with the refit alone (here: 1.3x worse, beyond the tie width), the loads' are
    # 3x better in SD: the sign test is 6 of 6 loads better, p = 2^-6, the lengths not counted
    rng = np.random.default_rng(7)
    trials = _trials()
    held = lambda t: 1.3 if t.mode == "isometric" else 1.0     # noqa: E731
    fits = {"none": _record("none", trials, rng, lambda t: 1.5, lambda t: 1.0 if t.mode == "isometric" else 3.0,
                            _flat_factors(rng, trials), 0),
            "external_damping": _record("external_damping", trials, rng, lambda t: 1.2, held,
                                        _flat_factors(rng, trials)),
            "mech_a": _record("mech_a", trials, rng, lambda t: 1.2, held, _flat_factors(rng, trials))}
    ev = compute(EvidenceInput(trials, fits, "none"))
    ext = ev["candidates"]["external_damping"]["held_out"]
    assert ext["sign_groups_not_counted"] == sorted(f"length {j}" for j in range(len(ISO)))
    assert (ext["sign_better"], ext["sign_worse"]) == (6, 0)
    assert ext["sign_p"] == pytest.approx(2.0 ** -6)
    # a candidate outside the library acts everywhere: the lengths count, as worse
    other = ev["candidates"]["mech_a"]["held_out"]
    assert other["sign_groups_not_counted"] == [] and other["sign_worse"] == 6


def _few_loads_evidence(n_loads, worse_loads=(), seed=11):
    """Two isometric lengths and ``n_loads`` concentric loads; external damping predicts the
    loads 3x better in SD than the base (but those in ``worse_loads``, 1.5x worse) and the
    lengths like the base."""
    rng = np.random.default_rng(seed)
    trials = [TrialInfo(f"iso_{j}", "isometric/force", f"length {j}", "isometric", float(j), None, 0.05)
              for j in range(2)]
    trials += [TrialInfo(f"con_{j}", "concentric/position", f"load {j}", "concentric", float(2 + j),
                         0.1 * (j + 1), 0.06) for j in range(n_loads)]

    def cand(t):
        if t.mode == "isometric":
            return 1.0
        return 4.5 if int(t.group.split()[1]) in worse_loads else 1.0
    fits = {"none": _record("none", trials, rng, lambda t: 1.5, lambda t: 1.0 if t.mode == "isometric" else 3.0,
                            _flat_factors(rng, trials), 0),
            "external_damping": _record("external_damping", trials, rng, lambda t: 1.2, cand,
                                        _flat_factors(rng, trials))}
    return compute(EvidenceInput(trials, fits, "none"))


def test_a_sign_test_on_few_groups_asks_every_one_to_be_better():
    # one-sided sign test: n groups all better give p = 2^-n, so 4 groups cannot reach 0.05;
    # there every counted group must be better (p = 1/16), and fewer than 4 groups are too few
    ev = _few_loads_evidence(4)
    h = ev["candidates"]["external_damping"]["held_out"]
    assert (h["sign_better"], h["sign_worse"], h["sign_p"]) == (4, 0, pytest.approx(1 / 16))
    d = decide(ev, _thresholds())
    assert d.cause == "external_damping" and d.checks["external_damping"]["sign_level"] == pytest.approx(1 / 16)
    # one of the four loads worse: p = 5/16, not robust, whatever the mean gain
    ev = _few_loads_evidence(4, worse_loads=(3,))
    assert ev["candidates"]["external_damping"]["held_out"]["mean_gain"] > 0.1
    assert decide(ev, _thresholds()).cause != "external_damping"
    # three loads, all better: p = 1/8 from too few groups
    d = decide(_few_loads_evidence(3), _thresholds())
    assert d.cause != "external_damping" and d.checks["external_damping"]["sign_level"] == 0.0
    # from 5 groups on the fixed level applies (2^-5 < 0.05)
    d = decide(_few_loads_evidence(5), _thresholds())
    assert d.cause == "external_damping" and d.checks["external_damping"]["sign_level"] == 0.05


def test_tied_groups_drop_out_of_the_sign_test_and_of_its_level():
    # 8 groups, 4 within their tie width of no gain, 4 better: the test decides on 4 groups,
    # p = 1/16, and its level is that of 4 groups, not of 8
    from hill_rig_ros.lab.evidence import gain_statistics
    from hill_rig_ros.lab.verdict import sign_level
    ties = {f"load {j}": 0.5 for j in range(8)}
    gains = {f"load {j}": (1.0 if j < 4 else 0.1 * (j - 5.5)) for j in range(8)}
    h = gain_statistics(gains, ties)
    assert (h["sign_better"], h["sign_worse"], h["sign_ties"]) == (4, 0, 4)
    assert h["sign_p"] == pytest.approx(1 / 16)
    assert sign_level(h, _thresholds()) == pytest.approx(1 / 16)
    # 3 better and 5 tied: too few decided groups
    h = gain_statistics({**gains, "load 3": 0.2}, ties)
    assert (h["sign_better"], h["sign_ties"]) == (3, 5) and sign_level(h, _thresholds()) == 0.0
    # 5 better, 3 tied: 2^-5 < 0.05, the fixed level
    h = gain_statistics({**gains, "load 4": 1.0}, ties)
    assert h["sign_better"] == 5 and sign_level(h, _thresholds()) == 0.05


def test_a_curve_set_is_judged_with_the_curves_gain_threshold():
    # the same evidence decided as trials and as curves (figures renamed "curve ..."):
    # a gain between the two thresholds names the mechanism on the kind whose threshold
    # it passes only, and a file without gain_min_curves judges curves with gain_min
    from hill_rig_ros.lab.verdict import CURVES, TRIALS, data_kind
    ev = _few_loads_evidence(9)
    g = ev["candidates"]["external_damping"]["held_out"]["mean_gain"]
    wo = ev["candidates"]["external_damping"]["held_out"]["mean_gain_without_largest"]
    assert data_kind(ev) == TRIALS
    cv = copy.deepcopy(ev)
    rename = {f: f"curve {f.replace('/', '_')}" for f in ev["figures"]}
    cv["figures"] = {rename[f]: v for f, v in ev["figures"].items()}
    for c in cv["candidates"].values():
        c["in_sample_chi2"] = {rename[f]: v for f, v in c["in_sample_chi2"].items()}
    assert data_kind(cv) == CURVES
    low, high = 0.5 * min(g, wo), 2.0 * g
    doc = _thresholds(gain_min=high).as_dict()
    floor = {rename.get(f, f): t for f, t in doc["floor"].items()}
    for t in floor.values():
        t.pop("name")
    th = _thresholds(gain_min=high)
    both = Thresholds.from_dict({"format": THRESHOLDS_FORMAT, "thresholds": {
        **{k: {kk: vv for kk, vv in doc[k].items() if kk != "name"} for k in ("gain_min", "sign_p_max",
                                                                           "trend_p_max", "structure_p_max")},
        "gain_min_curves": {"value": low, "unit": "ln", "rule": "test", "calibrated_on": ["test"]},
        "floor": floor}}, "test")
    assert decide(ev, th).cause != "external_damping"
    assert decide(cv, both).cause == "external_damping"
    assert decide(cv, both).checks["external_damping"]["gain_min"] == low
    no_curves = Thresholds.from_dict({"format": THRESHOLDS_FORMAT, "thresholds": {
        **{k: {kk: vv for kk, vv in doc[k].items() if kk != "name"} for k in ("gain_min", "sign_p_max",
                                                                           "trend_p_max", "structure_p_max")},
        "floor": floor}}, "test")
    assert no_curves.gain_min_curves is None and decide(cv, no_curves).cause != "external_damping"
