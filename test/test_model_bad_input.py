"""Bad input to the model core: a ValueError naming parameter, value and allowed range.

Allowed ranges with a source in the paper are checked against it: 0 <= STIM <= 1 (Eq. 1),
0 <= D_SE, R_SE <= 1 (Sect. 2.2.6), a positive load; the model's length range follows from
Table 2 (l_SEE,0 + 0.4 .. 1.9 l_CE,opt = 0.051 .. 0.0735 m, inside the CE validity limits
0.01 .. 1.99 l_CE,opt of Sect. 2.2.3) and must admit every length of the protocol.
Configuration errors are ConfigError (a ValueError) with the file, the key, the value and
what is allowed; a rejected call leaves the rig as it was.
"""

import dataclasses
import re
from pathlib import Path

import pytest

from hill_rig_ros.model import (ConfigError, Extensions, Mode, Rig, TrialPlan, Variant, default_config_path,
                                load_config, simulate_trial)

VARIANTS = "none, parallel_damping, serial_damping_constant, serial_damping_force_dependent, external_damping"
MODES = "isometric, concentric, quick_release"


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def table2_text():
    return Path(default_config_path()).read_text()


# ------------------------------------------------------------------ stimulation

@pytest.mark.parametrize("stim", [float("nan"), float("inf"), float("-inf"), -0.1, -1e-12, 1.0 + 1e-9, 2.0])
def test_step_rejects_out_of_range_stim_and_keeps_state(cfg, stim):
    rig = Rig(cfg, Mode.CONCENTRIC, load_kg=0.1)
    rig.step(1.0)
    before = rig.sample
    with pytest.raises(ValueError) as e:
        rig.step(stim)
    msg = str(e.value)
    assert msg.startswith(f"stim = {stim!r} ") and msg.endswith("allowed: 0 <= stim <= 1")
    assert rig.sample == before and rig.k == 1          # nothing advanced, nothing lost
    assert rig.step(1.0).k == 2


@pytest.mark.parametrize("stim", ["abc", None, [0.5], object()])
def test_step_rejects_non_numbers(cfg, stim):
    rig = Rig(cfg, Mode.ISOMETRIC)
    with pytest.raises(ValueError, match=r"^stim = .* is not a number; allowed: 0 <= stim <= 1$"):
        rig.step(stim)


def test_step_accepts_the_limits(cfg):
    rig = Rig(cfg, Mode.ISOMETRIC)
    assert rig.step(0.0).k == 1 and rig.step(1.0).k == 2 and rig.step(0).k == 3


@pytest.mark.parametrize("level", [1.5, -0.2, float("nan")])
def test_trial_plan_rejects_bad_stim_level(level):
    with pytest.raises(ValueError, match=re.escape(f"{level!r}") + r".*allowed: 0 <= stim.* <= 1"):
        TrialPlan(0.0, 1.0, None, 1.2, stim_level=level)


def test_trial_plan_stim_level_error_names_stim_level():
    with pytest.raises(ValueError, match=r"^stim_level = 1\.5 is out of range; allowed: 0 <= stim_level <= 1"):
        TrialPlan(0.0, 1.0, None, 1.2, stim_level=1.5)


@pytest.mark.parametrize("kwargs,name,problem", [
    (dict(stim_on_s=-0.1), "stim_on_s", "is out of range"),
    (dict(stim_duration_s=float("nan")), "stim_duration_s", "is not finite"),
    (dict(duration_s=0.0), "duration_s", "is out of range"),
    (dict(duration_s=float("inf")), "duration_s", "is not finite"),
    (dict(release_s=1.2), "release_s", "is out of range"), (dict(release_s=-0.5), "release_s", "is out of range"),
    (dict(stim_on_s=True), "stim_on_s", "is not a number"),
])
def test_trial_plan_rejects_bad_times(kwargs, name, problem):
    base = dict(stim_on_s=0.0, stim_duration_s=1.0, release_s=None, duration_s=1.2)
    base.update(kwargs)
    with pytest.raises(ValueError, match=rf"^{name} = .* {problem}; allowed: .*{name}.*\(s\)$"):
        TrialPlan(**base)


# ------------------------------------------------------------------ load, length, variant, mode

@pytest.mark.parametrize("load", [0.0, -0.1, float("nan"), float("inf"), 1e3])
@pytest.mark.parametrize("mode", [Mode.CONCENTRIC, Mode.QUICK_RELEASE])
def test_bad_load_rejected(cfg, mode, load):
    problem = "is out of range" if abs(load) < float("inf") else "is not finite"
    want = f"load_kg = {load!r} {problem}; allowed: 0 < load_kg <= 100 (kg)"
    with pytest.raises(ValueError) as e:
        Rig(cfg, mode, load_kg=load)
    assert str(e.value) == want
    with pytest.raises(ValueError) as e:
        simulate_trial(cfg, mode, load_kg=load)
    assert str(e.value) == want


def test_missing_or_non_numeric_load_rejected(cfg):
    with pytest.raises(ValueError, match=r"^load_kg is required in concentric mode; allowed: 0 < load_kg"):
        Rig(cfg, Mode.CONCENTRIC)
    with pytest.raises(ValueError, match=r"^load_kg = 'heavy' is not a number; allowed: 0 < load_kg <= 100 \(kg\)$"):
        Rig(cfg, Mode.QUICK_RELEASE, load_kg="heavy")


def test_isometric_mode_ignores_load(cfg):
    assert Rig(cfg, Mode.ISOMETRIC, load_kg=-5.0).load_kg is None


@pytest.mark.parametrize("length", [0.03, 0.0509, 0.0736, 0.2, -0.06, float("nan"), "long"])
@pytest.mark.parametrize("mode", list(Mode))
def test_length_outside_model_range_rejected(cfg, mode, length):
    with pytest.raises(ValueError) as e:
        Rig(cfg, mode, load_kg=0.1, length_m=length)
    problem = ("is not a number" if isinstance(length, str) else
               "is not finite" if length != length else "is out of range")
    assert str(e.value) == (f"length_m = {length!r} {problem}; allowed: 0.051 <= length_m <= 0.0735 (m) "
                            "(the model's range: l_SEE,0 + 0.4..1.9 l_CE,opt)")


def test_every_protocol_length_is_in_range(cfg):
    for rel in cfg.protocol.isometric_lengths_rel:
        Rig(cfg, Mode.ISOMETRIC, length_m=rel * cfg.rig.l_m0_m)
    Rig(cfg, Mode.ISOMETRIC, length_m=0.051)
    Rig(cfg, Mode.ISOMETRIC, length_m=0.0735)


def test_unknown_variant_and_mode_rejected(cfg):
    with pytest.raises(ValueError) as e:
        Rig(cfg, Mode.CONCENTRIC, load_kg=0.1, variant="viscous")
    assert str(e.value) == f"variant = 'viscous' is unknown; allowed: {VARIANTS}"
    with pytest.raises(ValueError) as e:
        simulate_trial(cfg, "eccentric", load_kg=0.1)
    assert str(e.value) == f"mode = 'eccentric' is unknown; allowed: {MODES}"
    # the enum values themselves are accepted as strings (CLI, files, model lab)
    assert Rig(cfg, "concentric", load_kg=0.1, variant="serial_damping_force_dependent").variant is \
        Variant.SERIAL_DAMPING_FORCE_DEPENDENT


def test_bad_tolerance_and_extensions_rejected(cfg):
    for rtol in (0.0, 1e-13, 0.1, float("nan")):
        with pytest.raises(ValueError, match=r"^rtol = .* is (out of range|not finite); allowed: 1e-12 <= rtol <= 0\.01$"):
            Rig(cfg, Mode.ISOMETRIC, rtol=rtol)
    with pytest.raises(ValueError, match=r"^extensions\.coulomb_friction_N = -1\.0 is out of range; allowed: 0 <="):
        Extensions(coulomb_friction_N=-1.0)
    with pytest.raises(ValueError, match=r"^extensions\.activation = 'calcium' is unknown; allowed: zajac, hatze$"):
        Extensions(activation="calcium")


# ------------------------------------------------------------------ config loading

def _write(tmp_path, text):
    p = tmp_path / "params.yaml"
    p.write_text(text)
    return p


def _load_error(tmp_path, text):
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    return str(p), str(e.value)


def test_default_config_loads_from_table2_yaml(cfg):
    assert Path(cfg.source).name == "table2.yaml"
    assert isinstance(ConfigError("x"), ValueError)


def test_missing_key(tmp_path, table2_text):
    text = re.sub(r"\n  F_max_N:[^\n]*", "", table2_text)
    p, msg = _load_error(tmp_path, text)
    assert msg == f"{p}: muscle.F_max_N is missing (maximum isometric force; allowed: 0 < F_max_N <= 100000 (N))"


def test_missing_muscle_section(tmp_path):
    p, msg = _load_error(tmp_path, "format: hill-rig-params/1\nrig: {l_m0_m: 0.0615}\n")
    assert msg == f"{p}: section 'muscle' is missing"


@pytest.mark.parametrize("literal,shown", [(".nan", "nan"), (".inf", "inf"), ("-.inf", "-inf")])
def test_non_finite_value(tmp_path, table2_text, literal, shown):
    p, msg = _load_error(tmp_path, table2_text.replace("F_max_N: 30.0", f"F_max_N: {literal}"))
    assert msg == f"{p}: muscle.F_max_N = {shown} is not finite; allowed: 0 < F_max_N <= 100000 (N)"


def test_out_of_range_value_uses_paper_range(tmp_path, table2_text):
    # Sect. 2.2.6: 0 <= D_SE, R_SE <= 1
    p, msg = _load_error(tmp_path, table2_text.replace("R_SE: 0.01", "R_SE: 1.5"))
    assert msg == f"{p}: muscle.R_SE = 1.5 is out of range; allowed: 0 <= R_SE <= 1"
    p, msg = _load_error(tmp_path, table2_text.replace("D_SE: 0.3", "D_SE: -0.3"))
    assert msg == f"{p}: muscle.D_SE = -0.3 is out of range; allowed: 0 <= D_SE <= 1"
    p, msg = _load_error(tmp_path, table2_text.replace("F_max_N: 30.0", "F_max_N: 0"))
    assert msg == f"{p}: muscle.F_max_N = 0 is out of range; allowed: 0 < F_max_N <= 100000 (N)"


def test_non_number_value(tmp_path, table2_text):
    p, msg = _load_error(tmp_path, table2_text.replace("R_SE: 0.01", "R_SE: high"))
    assert msg == f"{p}: muscle.R_SE = 'high' is not a number; allowed: 0 <= R_SE <= 1"
    p, msg = _load_error(tmp_path, table2_text.replace("beta_q: 1.0", "beta_q: true"))
    assert msg.startswith(f"{p}: muscle.beta_q = True is not a number; allowed:")


def test_yaml_exponent_without_dot_is_a_number(tmp_path, table2_text):
    # PyYAML reads 1e3 as a string; the loader must still take it as 1000
    c = load_config(_write(tmp_path, table2_text.replace("dVdF_con_factor: 1.0e+3", "dVdF_con_factor: 1e3")))
    assert c.muscle.dVdF_con == pytest.approx(4.5e3)


def test_unknown_key_and_section(tmp_path, table2_text):
    p, msg = _load_error(tmp_path, table2_text.replace("  R_SE: 0.01", "  R_SE: 0.01\n  R_SEE: 0.5"))
    assert msg.startswith(f"{p}: unknown key(s) muscle.R_SEE; allowed: A_rel0, B_rel0_per_s, D_SE,")
    p, msg = _load_error(tmp_path, table2_text.replace("\nrig:", "\nrigg:"))
    assert msg == f"{p}: unknown section(s) rigg"


def test_wrong_format(tmp_path, table2_text):
    p, msg = _load_error(tmp_path, table2_text.replace("format: hill-rig-params/1", "format: hill-rig-params/2"))
    assert msg == f"{p}: format = 'hill-rig-params/2'; allowed: 'hill-rig-params/1'"
    p, msg = _load_error(tmp_path, "- 1\n- 2\n")
    assert msg == f"{p}: top level must be a mapping"
    p, msg = _load_error(tmp_path, "muscle: [\n")
    assert msg.startswith(f"{p}: not valid YAML:")
    p, msg = _load_error(tmp_path, table2_text.replace("hill_activation: paper", "hill_activation: hill"))
    assert msg == f"{p}: muscle.hill_activation = 'hill' is unknown; allowed: paper, van_soest_bobbert"
    # the protocol itself lives in config/protocol_paper.yaml; the loader still checks these keys
    p, msg = _load_error(tmp_path, table2_text.replace("protocol:\n", "protocol:\n  loads_kg: [-0.1, 0.2]\n"))
    assert msg == f"{p}: protocol.loads_kg[0] = -0.1 is out of range; allowed: loads_kg[0] > 0 (kg)"
    missing = str(tmp_path / "nowhere.yaml")
    with pytest.raises(ConfigError) as e:
        load_config(missing)
    assert str(e.value) == f"{missing}: parameter file not found"


def test_relation_between_values_checked(tmp_path, table2_text):
    # Eq. 4 needs nu_SEE = dU_SEE,nll / dU_SEE,l >= 1 (C1 transition of a convex curve)
    p, msg = _load_error(tmp_path, table2_text.replace("dU_SEE_l: 0.073", "dU_SEE_l: 0.5"))
    assert msg.startswith(f"{p}: muscle.dU_SEE_nll / muscle.dU_SEE_l = 0.365 (nu_SEE) is out of range")


@pytest.mark.parametrize("value", ["5", "[1, 2]"])
def test_protocol_section_not_a_mapping(tmp_path, table2_text, value):
    text = table2_text.split("\nprotocol:")[0] + f"\nprotocol: {value}\n"
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=re.escape(f"{p}: section 'protocol' must be a mapping")):
        load_config(p)


@pytest.mark.parametrize("value", ["-5", ".nan"])
def test_protocol_times_validated_at_load(tmp_path, table2_text, value):
    text = table2_text.replace("protocol:\n", f"protocol:\n  isometric: {{stim_on_s: {value}, "
                                                "stim_duration_s: 2.0, duration_s: 3.0}\n")
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=re.escape(f"{p}: protocol.isometric.stim_on_s")):
        load_config(p)


# ------------------------------------------------------------------ immutability

def test_parameter_dataclasses_are_frozen(cfg):
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.muscle.F_max_N = 40.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.rig.l_m0_m = 0.07
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.muscle = None
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.instruments.transducer_range_N = 10.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        TrialPlan(0.0, 1.0, None, 1.2).stim_level = 0.5
    with pytest.raises(dataclasses.FrozenInstanceError):
        Rig(cfg, Mode.ISOMETRIC).sample.f_mtc_N = 0.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        Extensions().coulomb_friction_N = 1.0
    assert cfg.muscle.F_max_N == 30.0


def test_replace_validates_like_loading(cfg):
    with pytest.raises(ConfigError, match=r"^muscle\.R_SE = 2\.0 is out of range; allowed: 0 <= R_SE <= 1$"):
        dataclasses.replace(cfg.muscle, R_SE=2.0)
    with pytest.raises(ConfigError, match=r"^rig\.l_m0_m = -0\.06 is out of range"):
        dataclasses.replace(cfg.rig, l_m0_m=-0.06)
