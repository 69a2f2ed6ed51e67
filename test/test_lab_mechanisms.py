"""The lab's parameter space and mechanism library (registry structure, mapping to the core)."""
import dataclasses

import numpy as np
import pytest

from hill_rig_ros.lab import mechanisms as M
from hill_rig_ros.model import Activation, Mode, TrialPlan, Variant, load_config, simulate_trial

ISSUE_NAMES = {"serial_damping_force_dependent", "serial_damping_constant", "parallel_damping",
               "external_damping", "coulomb_friction", "series_compliance", "activation_length_dependent"}


def test_library_holds_the_issue_mechanisms_and_none():
    assert set(M.MECHANISMS) == ISSUE_NAMES
    assert M.mechanism_names()[0] == "none" and set(M.mechanism_names()) == ISSUE_NAMES | {"none"}


def test_every_damping_variant_of_the_core_has_exactly_one_mechanism_of_the_same_name():
    for v in Variant:
        if v is Variant.NONE:
            continue
        owners = [m for m in M.MECHANISMS.values() if m.variant is v]
        assert [m.name for m in owners] == [v.value]


def test_parameters_have_consistent_bounds_off_values_and_draw_ranges():
    for m in M.MECHANISMS.values():
        assert m.parameters, m.name
        for p in m.parameters:
            s = p.spec
            assert s.lower < s.upper
            assert s.lower <= p.draw[0] < p.draw[1] <= s.upper, (m.name, s.name)
            assert all(s.lower <= v <= s.upper for v in p.start)
            if p.off is not None:
                assert s.lower <= p.off <= s.upper
                assert not (p.draw[0] <= p.off <= p.draw[1]), "hidden magnitudes must be away from 'off'"
        for n in m.coupled:
            assert n in M.BASE_PARAMETERS


def test_apply_sets_the_core_fields_named_in_the_brief():
    spec = M.base_spec(load_config())
    s = M.MECHANISMS["serial_damping_force_dependent"].apply(spec, {"D_SE": 0.25, "R_SE": 0.2})
    assert s.variant is Variant.SERIAL_DAMPING_FORCE_DEPENDENT
    assert (s.config.muscle.D_SE, s.config.muscle.R_SE) == (0.25, 0.2)
    s = M.MECHANISMS["serial_damping_constant"].apply(spec, {"d_SE_N_s_per_m": 7.0})
    assert s.variant is Variant.SERIAL_DAMPING_CONSTANT and s.config.muscle.d_SE_N_s_per_m == 7.0
    s = M.MECHANISMS["parallel_damping"].apply(spec, {"d_PE_N_s_per_m": 5.0})
    assert s.variant is Variant.PARALLEL_DAMPING and s.config.muscle.d_PE_N_s_per_m == 5.0
    s = M.MECHANISMS["external_damping"].apply(spec, {"d_ext_N_s_per_m": 2.0})
    assert s.variant is Variant.EXTERNAL_DAMPING and s.config.rig.d_ext_N_s_per_m == 2.0
    s = M.MECHANISMS["coulomb_friction"].apply(spec, {"coulomb_friction_N": 0.3})
    assert s.variant is Variant.NONE and s.extensions.coulomb_friction_N == 0.3
    s = M.MECHANISMS["series_compliance"].apply(spec, {"series_compliance_m_per_N": 1e-4})
    assert s.extensions.series_compliance_m_per_N == 1e-4
    s = M.MECHANISMS["activation_length_dependent"].apply(spec, {"activation_length_exponent": 1.5})
    assert s.extensions.activation is Activation.ZAJAC and s.extensions.activation_length_exponent == 1.5
    # the base spec itself is untouched (frozen dataclasses, replaced copies)
    assert spec.variant is Variant.NONE and spec.config.muscle.D_SE == load_config().muscle.D_SE


def test_draws_are_seeded_and_inside_the_draw_range():
    for m in M.MECHANISMS.values():
        a = m.draw(np.random.default_rng(7))
        b = m.draw(np.random.default_rng(7))
        assert a == b
        for p in m.parameters:
            assert p.draw[0] <= a[p.spec.name] <= p.draw[1]


def test_adding_a_mechanism_is_one_registry_entry(monkeypatch):
    extra = M.Mechanism(
        name="test_only_damping", description="a second copy of constant serial damping",
        variant=Variant.SERIAL_DAMPING_CONSTANT,
        parameters=(M.MechanismParameter(M.ParameterSpec("muscle.d_SE_N_s_per_m", "N s/m", 0.0, 100.0),
                                         off=0.0, start=(1.0,), draw=(2.0, 3.0)),))
    monkeypatch.setitem(M.MECHANISMS, extra.name, extra)
    assert "test_only_damping" in M.mechanism_names()
    assert M.parameter_spec("d_SE_N_s_per_m").unit == "N s/m"
    spec = M.MECHANISMS["test_only_damping"].apply(M.base_spec(load_config()), {"d_SE_N_s_per_m": 2.5})
    assert spec.config.muscle.d_SE_N_s_per_m == 2.5


def test_default_free_set_excludes_the_unidentifiable_see_combination():
    assert "dF_SEE0_N" not in M.DEFAULT_FREE
    assert not set(M.SEE_LINEAR_PART) <= set(M.DEFAULT_FREE)
    assert len(M.DEFAULT_FREE) == len(set(M.DEFAULT_FREE)) >= 12
    for n in M.DEFAULT_FREE:
        lo, hi = M.BASE_PARAMETERS[n].lower, M.BASE_PARAMETERS[n].upper
        v = getattr(load_config().muscle, n)
        assert lo < v < hi, f"Table 2 value of {n} must lie inside the lab's bounds"


def test_see_linear_part_has_no_effect_below_the_transition():
    # the reason dF_SEE0_N is not freed: with nu and K_nl fixed, changing the transition
    # point (dF0 and dU_nll together) leaves the SEE force below the transition unchanged
    m = load_config().muscle
    k_nl, nu = m.K_SEE_nl, m.nu_SEE
    dF0 = 80.0
    dU_nll = (dF0 / k_nl) ** (1 / nu) / m.l_SEE0_m   # same K_nl with the new dF0
    m2 = dataclasses.replace(m, dF_SEE0_N=dF0, dU_SEE_nll=dU_nll, dU_SEE_l=dU_nll / nu)
    assert m2.K_SEE_nl == pytest.approx(k_nl, rel=1e-12) and m2.nu_SEE == pytest.approx(nu, rel=1e-12)


def test_reduction_rule_for_r_se_and_the_d_se_max_mapping():
    test = M.MECHANISMS["serial_damping_force_dependent"].reduces_to[1]
    assert test({"R_SE": 0.999}, {"R_SE": 0.001})
    assert test({"R_SE": 0.9}, {"R_SE": 0.06})           # within 2 SD of 1
    assert not test({"R_SE": 0.01}, {"R_SE": 0.005})
    mapping = M.MECHANISMS["serial_damping_force_dependent"].reduces_to[2]
    spec = M.base_spec(load_config())
    # Eq. 23 with Table 2: d_SE,max = 0.3 * 30 N * 0.1 / (0.015 m * 1/s) = 60 N s/m
    assert mapping(spec, {"D_SE": 0.3})["d_SE_N_s_per_m"] == pytest.approx(60.0, rel=1e-12)


def test_force_dependent_serial_damping_with_r_se_1_is_constant_serial_damping():
    # Eq. 23 with R_SE = 1 is Eq. 21 with d_SE = d_SE,max: the reduction rule relies on it
    cfg = load_config()
    spec = M.base_spec(cfg)
    sdf = M.MECHANISMS["serial_damping_force_dependent"].apply(spec, {"D_SE": 0.1, "R_SE": 1.0})
    d = M.MECHANISMS["serial_damping_force_dependent"].reduces_to[2](spec, {"D_SE": 0.1})
    sdc = M.MECHANISMS["serial_damping_constant"].apply(spec, d)
    plan = TrialPlan(0.0, 1.0, None, 0.3)
    a = simulate_trial(sdf.config, Mode.CONCENTRIC, plan, load_kg=0.2, variant=sdf.variant)
    b = simulate_trial(sdc.config, Mode.CONCENTRIC, plan, load_kg=0.2, variant=sdc.variant)
    assert np.max(np.abs(a.height_m - b.height_m)) < 1e-9


def test_the_way_back_from_constant_to_force_dependent_serial_damping():
    # embeds inverts reduces_to's mapping (Eq. 23 solved for D_SE at R_SE = 1): Table 2's
    # d_SE,max = D_SE * 30 N * 0.1 / (0.015 m * 1/s), so 60 N s/m is D_SE 0.3
    sdf = M.MECHANISMS["serial_damping_force_dependent"]
    spec = M.base_spec(load_config())
    back = sdf.embeds(spec, {"d_SE_N_s_per_m": 60.0})
    assert back["R_SE"] == 1.0 and back["D_SE"] == pytest.approx(0.3, rel=1e-12)
    for d in (0.5, 8.3, 150.0):
        there = sdf.embeds(spec, {"d_SE_N_s_per_m": d})
        assert sdf.reduces_to[2](spec, there)["d_SE_N_s_per_m"] == pytest.approx(d, rel=1e-12)


def test_clip_moves_a_value_inside_the_bounds_and_keeps_one_inside():
    p = M.BASE_PARAMETERS["A_rel0"]
    assert p.clip(p.upper * 10) == p.upper and p.clip(p.lower - 1.0) == p.lower
    mid = 0.5 * (p.lower + p.upper)
    assert p.clip(mid) == mid


def test_set_values_validates_through_the_core():
    spec = M.base_spec(load_config())
    with pytest.raises(ValueError, match="D_SE"):
        M.set_values(spec, {"muscle.D_SE": 2.0})
    with pytest.raises(ValueError, match="section"):
        M.set_values(spec, {"nosuch.D_SE": 0.1})
    with pytest.raises(ValueError, match="unknown parameter"):
        M.parameter_spec("no_such_parameter")
    with pytest.raises(ValueError, match="out of the lab's bounds"):
        M.BASE_PARAMETERS["A_rel0"].check(5.0)


@pytest.mark.parametrize("name", [n for n, m in M.MECHANISMS.items() if m.nested])
def test_nested_mechanisms_at_off_are_the_base_model(name):
    # the lab restarts the base fit from a nested candidate's fit: that is only right if
    # the mechanism switched off simulates exactly like the base model
    mech = M.MECHANISMS[name]
    spec = M.base_spec(load_config())
    off = mech.apply(spec, {p.spec.name: p.off for p in mech.parameters})
    for mode, load, plan in ((Mode.CONCENTRIC, 0.1, TrialPlan(0.0, 1.0, None, 0.3)),
                             (Mode.QUICK_RELEASE, 0.2, TrialPlan(0.0, 1.0, 0.3, 0.5))):
        a = simulate_trial(spec.config, mode, plan, load_kg=load, variant=spec.variant, extensions=spec.extensions)
        b = simulate_trial(off.config, mode, plan, load_kg=load, variant=off.variant, extensions=off.extensions)
        assert np.array_equal(a.height_m, b.height_m), (name, mode)


def test_damped_variants_at_zero_damping_are_not_nested():
    # the damped variants extrapolate their concentric branch into the eccentric region
    # (Sect. 2.2.3) instead of van Soest & Bobbert's hyperbola: at zero damping they
    # differ from the base model where the CE lengthens (quick release at a light load)
    spec = M.base_spec(load_config())
    plan = TrialPlan(0.0, 1.0, 0.6, 1.0)
    a = simulate_trial(spec.config, Mode.QUICK_RELEASE, plan, load_kg=0.2)
    for name in ("serial_damping_constant", "parallel_damping"):
        mech = M.MECHANISMS[name]
        assert not mech.nested
        off = mech.apply(spec, {p.spec.name: 0.0 for p in mech.parameters})
        b = simulate_trial(off.config, Mode.QUICK_RELEASE, plan, load_kg=0.2, variant=off.variant)
        assert np.max(np.abs(a.height_m - b.height_m)) > 1e-4
