"""Parameters of the MTC, the rig, the instruments and the protocol (SI units).

Günther, Schmitt & Wank (2007), Table 2. Every dataclass is frozen; derived constants
(K_SEE,nl, K_SEE,l, nu_SEE, K_PEE, d_SE,max, v_max,0, dVdF_*) are properties computed from
the input parameters, never stored. ``load_config`` reads ``config/table2.yaml`` (or another
file of the same shape) and validates every value with an exact message: which key, which
value, what is allowed; ``write_config`` writes a Config as such a file (every field, so
that loading it gives the same Config).
"""
from __future__ import annotations

import dataclasses
import enum
import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from ..atomic import write_text
from ..checks import check_choice, check_number, range_text, value_text
from ..resources import load_yaml, share_file

__all__ = [
    "Mode", "Variant", "Activation", "HillActivation", "Phase",
    "MuscleParameters", "HatzeParameters", "RigParameters", "InstrumentParameters",
    "ProtocolDefaults", "ModePlanDefaults", "Extensions", "Config",
    "load_config", "write_config", "default_config_path", "ConfigError", "check_timing",
]


class Mode(str, enum.Enum):
    """Contraction mode of the rig (Sect. 2.1, Fig. 3: state of the trigger T)."""
    ISOMETRIC = "isometric"
    CONCENTRIC = "concentric"
    QUICK_RELEASE = "quick_release"


class Variant(str, enum.Enum):
    """Damping variant of the contraction dynamics (Sects. 2.2.4-2.2.6, Fig. 11)."""
    NONE = "none"
    PARALLEL_DAMPING = "parallel_damping"                          # Eqs. 16-20
    SERIAL_DAMPING_CONSTANT = "serial_damping_constant"            # Eqs. 21-22
    SERIAL_DAMPING_FORCE_DEPENDENT = "serial_damping_force_dependent"  # Eqs. 23-24
    EXTERNAL_DAMPING = "external_damping"                          # d_ext on the load


class Activation(str, enum.Enum):
    """Activation dynamics: Eq. 1 (Zajac with q0) or Hatze's length-dependent form."""
    ZAJAC = "zajac"
    HATZE = "hatze"


class HillActivation(str, enum.Enum):
    """Activation dependence of the Hill parameters: Eqs. 12-13 (paper) or 10-11."""
    PAPER = "paper"
    VAN_SOEST_BOBBERT = "van_soest_bobbert"


class Phase(str, enum.Enum):
    """Mechanical phase of the load path."""
    CLAMPED = "clamped"    # isometric: path fixed to the force transducer
    HELD = "held"          # electromagnet holds the load where it is
    RESTING = "resting"    # load rests on its support (clamp against the fixed bar)
    FREE = "free"          # load hangs on the MTC and moves


class ConfigError(ValueError):
    """A parameter file or value is invalid (subclass of ValueError)."""


def _p(unit: str, lo: float | None, hi: float | None, doc: str, *, lo_open: bool = False,
       hi_open: bool = False, default: Any = dataclasses.MISSING) -> Any:
    """A dataclass field carrying its unit, allowed range and meaning."""
    meta = {"unit": unit, "lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "doc": doc}
    return field(default=default, metadata=meta)


def _bounds(f: dataclasses.Field) -> dict[str, Any]:
    m = f.metadata
    return {"unit": m["unit"], "lo": m["lo"], "hi": m["hi"], "lo_open": m["lo_open"], "hi_open": m["hi_open"]}


def _range_text(f: dataclasses.Field) -> str:
    return range_text(f.name, **_bounds(f))


def check_value(owner: str, f: dataclasses.Field, value: Any) -> float:
    """Validate one numeric value against its field's range; return it as float."""
    return check_number(f"{owner}.{f.name}", value, **_bounds(f), error=ConfigError)


class _Validated:
    """Mixin: validate numeric fields against their metadata in __post_init__."""

    _section = ""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if "unit" in f.metadata:
                object.__setattr__(self, f.name, check_value(self._section, f, getattr(self, f.name)))
        self._check_relations()

    def _check_relations(self) -> None:
        pass

    @classmethod
    def describe(cls) -> dict[str, dict[str, Any]]:
        """Field name -> {unit, range, doc}: for CLI help, node parameter descriptors, docs."""
        return {f.name: {"unit": f.metadata["unit"], "range": _range_text(f), "doc": f.metadata["doc"]}
                for f in dataclasses.fields(cls) if "unit" in f.metadata}


@dataclass(frozen=True)
class MuscleParameters(_Validated):
    """Table 2 of Günther et al. (2007): the lumped piglet calf MTC (SI units)."""
    _section = "muscle"
    tau_q_s: float = _p("s", 0.0, 1.0, "time constant of rising activation (Eq. 1)", lo_open=True)
    beta_q: float = _p("1", 0.0, 10.0, "ratio rise/fall time constant (Eq. 1)", lo_open=True)
    q0: float = _p("1", 0.0, 0.5, "minimum activation (Eq. 1)", lo_open=True)
    F_max_N: float = _p("N", 0.0, 1e5, "maximum isometric force", lo_open=True)
    l_CE_opt_m: float = _p("m", 0.0, 1.0, "optimal CE length", lo_open=True)
    dW_des: float = _p("1", 0.0, 2.0, "width of the descending limb of F_isom (Eq. 5)", lo_open=True)
    nu_CE_des: float = _p("1", 0.5, 10.0, "exponent of the descending limb (Eq. 5)")
    dW_asc: float = _p("1", 0.0, 2.0, "width of the ascending limb of F_isom (Eq. 5)", lo_open=True)
    nu_CE_asc: float = _p("1", 0.5, 10.0, "exponent of the ascending limb (Eq. 5)")
    A_rel0: float = _p("1", 0.0, 5.0, "maximum of A_rel (Eq. 6)", lo_open=True)
    B_rel0_per_s: float = _p("1/s", 0.0, 100.0, "maximum of B_rel (Eq. 6)", lo_open=True)
    S_ecc: float = _p("1", 1.0, 10.0, "slope step of F(v) at v = 0 (Sect. 2.2.3)")
    F_ecc: float = _p("1", 1.0, 5.0, "eccentric pole / isometric force (Sect. 2.2.3)", lo_open=True)
    L_PEE0: float = _p("1", 0.0, 2.0, "PEE rest length / l_CE,opt (Eq. 14)", lo_open=True)
    nu_PEE: float = _p("1", 1.0, 10.0, "PEE exponent (Eq. 14)")
    F_PEE: float = _p("1", 0.0, 10.0, "PEE force / F_max at (1 + dW_des) l_CE,opt (Eq. 14)")
    l_SEE0_m: float = _p("m", 0.0, 1.0, "SEE rest length (Eq. 4)", lo_open=True)
    dU_SEE_nll: float = _p("1", 0.0, 2.0, "relative SEE stretch at the non-linear/linear transition (Eq. 4)", lo_open=True)
    dU_SEE_l: float = _p("1", 0.0, 2.0, "relative stretch of the linear SEE part per dF_SEE0 (Eq. 4)", lo_open=True)
    dF_SEE0_N: float = _p("N", 0.0, 1e5, "SEE force at the transition (Eq. 4)", lo_open=True)
    d_PE_N_s_per_m: float = _p("N s/m", 0.0, 1e4, "constant parallel damping d_PE (Eq. 16)")
    d_SE_N_s_per_m: float = _p("N s/m", 0.0, 1e4, "constant serial damping d_SE (Eq. 21)")
    D_SE: float = _p("1", 0.0, 1.0, "scale of d_SE,max (Eq. 23)")
    R_SE: float = _p("1", 0.0, 1.0, "minimum of d_SE / d_SE,max (Eq. 23)")
    F_EPS: float = _p("1", 0.0, 1e-3, "numerical lower bound of F_isom (Sect. 2.2.3)", lo_open=True)
    dVdF_con_factor: float = _p("1", 0.0, 1e8, "dVdF_con / (F_max l_CE,opt B_rel0 / A_rel0) (Sect. 2.2.3)", lo_open=True)
    dVdF_ecc_factor: float = _p("1", 0.0, 1e8, "dVdF_ecc / (F_max l_CE,opt B_rel0 / A_rel0) (Sect. 2.2.3)", lo_open=True)
    hill_activation: HillActivation = HillActivation.PAPER

    def _check_relations(self) -> None:
        object.__setattr__(self, "hill_activation", check_choice(
            "muscle.hill_activation", self.hill_activation, HillActivation, error=ConfigError))
        check_number("muscle.L_PEE0", self.L_PEE0, hi=1.0 + self.dW_des, hi_open=True,
                     hi_name="1 + dW_des", note="(Eq. 14: K_PEE needs a positive reference stretch)",
                     error=ConfigError)
        if self.nu_SEE < 1.0:
            raise ConfigError(f"muscle.dU_SEE_nll / muscle.dU_SEE_l = {self.nu_SEE:g} (nu_SEE) is out of "
                              "range; allowed: nu_SEE >= 1 (Eq. 4 must be convex)")

    # --- derived constants (Eq. 4, Eq. 14, Eq. 23, Table 2 footnotes) ---------------------
    @property
    def nu_SEE(self) -> float:
        """Eq. 4: exponent of the non-linear SEE part, dU_SEE,nll / dU_SEE,l."""
        return self.dU_SEE_nll / self.dU_SEE_l

    @property
    def l_SEE_nll_m(self) -> float:
        """Eq. 4: SEE length at the non-linear/linear transition (m)."""
        return (1.0 + self.dU_SEE_nll) * self.l_SEE0_m

    @property
    def K_SEE_nl(self) -> float:
        """Eq. 4: factor of the non-linear SEE part (N/m^nu_SEE)."""
        return self.dF_SEE0_N / (self.dU_SEE_nll * self.l_SEE0_m) ** self.nu_SEE

    @property
    def K_SEE_l_N_per_m(self) -> float:
        """Eq. 4: stiffness of the linear SEE part (N/m)."""
        return self.dF_SEE0_N / (self.dU_SEE_l * self.l_SEE0_m)

    @property
    def l_PEE0_m(self) -> float:
        """Eq. 14: PEE rest length (m)."""
        return self.L_PEE0 * self.l_CE_opt_m

    @property
    def K_PEE(self) -> float:
        """Eq. 14: PEE factor (N/m^nu_PEE)."""
        return self.F_PEE * self.F_max_N / (self.l_CE_opt_m * (self.dW_des + 1.0 - self.L_PEE0)) ** self.nu_PEE

    @property
    def d_SE_max_N_s_per_m(self) -> float:
        """Eq. 23: d_SE,max = D_SE F_max A_rel0 / (l_CE,opt B_rel0) (N s/m)."""
        return self.D_SE * self.F_max_N * self.A_rel0 / (self.l_CE_opt_m * self.B_rel0_per_s)

    @property
    def v_max0_m_per_s(self) -> float:
        """Table 2 footnote a: v_max,0 = B_rel0 / A_rel0 l_CE,opt (m/s)."""
        return self.B_rel0_per_s / self.A_rel0 * self.l_CE_opt_m

    @property
    def dVdF_con(self) -> float:
        """Sect. 2.2.3: slope of the linear continuation for F_CE < 0 (m/(s N))."""
        return self.dVdF_con_factor * self.F_max_N * self.l_CE_opt_m * self.B_rel0_per_s / self.A_rel0

    @property
    def dVdF_ecc(self) -> float:
        """Sect. 2.2.3: slope of the linear eccentric continuation (m/(s N))."""
        return self.dVdF_ecc_factor * self.F_max_N * self.l_CE_opt_m * self.B_rel0_per_s / self.A_rel0


@dataclass(frozen=True)
class HatzeParameters(_Validated):
    """Hatze's length-dependent activation as used by Kleinbach et al. (2017)."""
    _section = "hatze"
    m_per_s: float = _p("1/s", 0.0, 1e3, "rate constant of gamma", lo_open=True, default=11.3)
    c_mol_per_l: float = _p("mol/l", 0.0, 1.0, "Hatze's c", lo_open=True, default=1.373e-4)
    eta_l_per_mol: float = _p("l/mol", 0.0, 1e9, "Hatze's eta", lo_open=True, default=5.27e4)
    k: float = _p("1", 1.0, 100.0, "length-dependence constant of rho", lo_open=True, default=2.9)
    nu: float = _p("1", 0.5, 10.0, "exponent", default=3.0)
    q0: float = _p("1", 0.0, 0.5, "minimum activation", lo_open=True, default=0.005)


@dataclass(frozen=True)
class RigParameters(_Validated):
    """The rig of Sect. 2.1 / Fig. 3 (SI units)."""
    _section = "rig"
    l_m0_m: float = _p("m", 0.0, 1.0, "typical model MTC length l_m,0 (Sect. 3.1)", lo_open=True, default=0.0615)
    g_m_per_s2: float = _p("m/s^2", 0.0, 100.0, "gravitational acceleration", default=9.81)
    d_ext_N_s_per_m: float = _p("N s/m", 0.0, 1e4, "external damping on the load (Fig. 11)", default=6.0)
    # What a real rig hides from the experimenter (all 0 in Table 2's file): the rig node and
    # the core apply them, the recorded files show the nominal load, length and STIM.
    moving_mass_kg: float = _p("kg", 0.0, 1.0, "mass that moves with the load beyond the hung load "
                               "(hook, cable, the reel's inertia as an equivalent mass)", default=0.0)
    length_offset_m: float = _p("m", -0.005, 0.005, "true MTC length minus the set length (where the "
                                "clamps really hold the specimen)", default=0.0)
    stim_delay_s: float = _p("s", 0.0, 0.05, "the excitation reaches the muscle this long after the "
                             "recorded STIM (stimulator latency and electromechanical delay; whole ms)",
                             default=0.0)

    def _check_relations(self) -> None:
        ticks = self.stim_delay_s * 1000.0
        if abs(ticks - round(ticks)) > 1e-9:
            raise ConfigError(f"rig.stim_delay_s = {self.stim_delay_s:g} s is not a whole number of "
                              "1 ms samples; allowed: 0, 0.001, 0.002, ... 0.05 s")

    @property
    def stim_delay_ticks(self) -> int:
        """``stim_delay_s`` in 1 ms samples."""
        return int(round(self.stim_delay_s * 1000.0))


@dataclass(frozen=True)
class InstrumentParameters(_Validated):
    """Encoder and strain-gauge transducer of Sect. 2.1.1 (SI units)."""
    _section = "instruments"
    sample_rate_hz: float = _p("Hz", 1000.0, 1000.0, "DAQ sample rate (fixed: the core steps 1 ms)", default=1000.0)
    encoder_counts_per_rev: float = _p("1", 1.0, 1e9, "encoder counts per revolution", default=20000)
    reel_circumference_m: float = _p("m", 0.0, 10.0, "reel circumference", lo_open=True, default=0.1)
    transducer_range_N: float = _p("N", 0.0, 1e5, "+/- range of the strain gauge", lo_open=True, default=100.0)
    transducer_resolution_N: float = _p("N", 0.0, 100.0, "ADC step of the force reading", lo_open=True,
                                        default=200.0 / 65536.0)
    transducer_noise_sd_N: float = _p("N", 0.0, 100.0, "amplifier noise standard deviation", default=0.01)
    transducer_compliance_m_per_N: float = _p("m/N", 0.0, 1e-3, "transducer compliance (isometric set-up)",
                                              default=0.5e-6)
    transducer_offset_sd_N: float = _p("N", 0.0, 10.0, "standard deviation of the transducer's zero "
                                       "offset, drawn anew for each trial (re-zeroing error)", default=0.0)

    def _check_relations(self) -> None:
        if self.encoder_counts_per_rev != int(self.encoder_counts_per_rev):
            raise ConfigError(f"instruments.encoder_counts_per_rev = {value_text(self.encoder_counts_per_rev)} "
                              "is not an integer; allowed: integer counts per revolution >= 1")
        object.__setattr__(self, "encoder_counts_per_rev", int(self.encoder_counts_per_rev))

    @property
    def encoder_resolution_m(self) -> float:
        """Load displacement per encoder count (m): 0.1 m / 20000 = 5 um."""
        return self.reel_circumference_m / self.encoder_counts_per_rev


def check_timing(stim_on_s: Any, stim_duration_s: Any, duration_s: Any, release_s: Any, *,
                 prefix: str = "", where: str | None = None,
                 error: type[Exception] = ValueError) -> tuple[float, float, float, float | None]:
    """Times of a trial plan (s from the trial start): stim_on_s, stim_duration_s >= 0,
    1 ms <= duration_s <= 600 s, 0 <= release_s < duration_s or None. Returns them as
    floats; ``prefix`` goes before each field name ('protocol.isometric.')."""
    def num(name: str, v: Any, **bounds: Any) -> float:
        return check_number(prefix + name, v, unit="s", where=where, error=error, **bounds)
    on = num("stim_on_s", stim_on_s, lo=0.0)
    stim = num("stim_duration_s", stim_duration_s, lo=0.0)
    dur = num("duration_s", duration_s, lo=0.001, hi=600.0)
    rel = None if release_s is None else num("release_s", release_s, lo=0.0, hi=dur, hi_open=True,
                                             hi_name="duration_s")
    return on, stim, dur, rel


@dataclass(frozen=True)
class ModePlanDefaults:
    """Default timing of one mode's trials (s, from the trial start)."""
    stim_on_s: float
    stim_duration_s: float
    duration_s: float
    release_s: float | None = None


@dataclass(frozen=True)
class ProtocolDefaults:
    """The paper's protocol (Sect. 2.1.2) and the default start lengths."""
    isometric_lengths_rel: tuple[float, ...] = (0.85, 0.88, 0.91, 0.94, 0.97, 1.00, 1.03, 1.06, 1.08, 1.10)
    loads_kg: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.6, 0.8, 1.0, 1.4, 1.8)
    concentric_start_rel: float = 0.97
    quick_release_start_rel: float = 1.0
    isometric: ModePlanDefaults = ModePlanDefaults(0.1, 2.0, 3.0)
    concentric: ModePlanDefaults = ModePlanDefaults(0.0, 1.0, 1.2)
    quick_release: ModePlanDefaults = ModePlanDefaults(0.0, 1.5, 1.6, 1.0)

    def plan_defaults(self, mode: Mode) -> ModePlanDefaults:
        return {Mode.ISOMETRIC: self.isometric, Mode.CONCENTRIC: self.concentric,
                Mode.QUICK_RELEASE: self.quick_release}[Mode(mode)]


@dataclass(frozen=True)
class Extensions:
    """Model extensions beyond the paper's variants; all off by default.

    The model lab's candidate mechanisms ``coulomb_friction``, ``series_compliance`` and
    ``activation_length_dependent`` (``activation_length_exponent``) are these switches;
    Hatze's activation (``activation``) is a core option for the rig.
    """
    coulomb_friction_N: float = 0.0          # N, dry friction on the load / reel (moving load only)
    series_compliance_m_per_N: float = 0.0   # m/N, wire-and-reel compliance (concentric, quick-release)
    activation: Activation = Activation.ZAJAC
    # 1, k of tau_q (l_CE/l_CE,opt)^-k in Eq. 1 (elements.activation_length_factor); Eq. 1 only
    activation_length_exponent: float = 0.0

    def __post_init__(self) -> None:
        for name, unit, hi in (("coulomb_friction_N", "N", 100.0), ("series_compliance_m_per_N", "m/N", 1e-2)):
            object.__setattr__(self, name, check_number(f"extensions.{name}", getattr(self, name),
                                                        unit=unit, lo=0.0, hi=hi))
        object.__setattr__(self, "activation", check_choice("extensions.activation", self.activation, Activation))
        object.__setattr__(self, "activation_length_exponent", check_number(
            "extensions.activation_length_exponent", self.activation_length_exponent, unit="1", lo=-10.0, hi=10.0))
        if self.activation is Activation.HATZE and self.activation_length_exponent != 0.0:
            raise ValueError("extensions.activation_length_exponent = "
                             f"{self.activation_length_exponent} applies to Eq. 1 activation only; "
                             "with extensions.activation = hatze it must be 0")


@dataclass(frozen=True)
class Config:
    """Everything a simulation needs; ``source`` is the file it came from (or None),
    ``source_sha256`` the SHA-256 of that file's bytes as read (recordings name the file
    by its name and this hash, not by a path of the recording machine)."""
    muscle: MuscleParameters
    hatze: HatzeParameters = HatzeParameters()
    rig: RigParameters = RigParameters()
    instruments: InstrumentParameters = InstrumentParameters()
    protocol: ProtocolDefaults = ProtocolDefaults()
    source: str | None = None
    source_sha256: str | None = None

    def replace_muscle(self, **changes: Any) -> "Config":
        return dataclasses.replace(self, muscle=dataclasses.replace(self.muscle, **changes))


def default_config_path() -> Path:
    """config/table2.yaml: source tree, ament share directory or <sys.prefix>/share
    (``hill_rig_ros.resources.share_file``)."""
    return share_file("config/table2.yaml")


def _section(data: Mapping[str, Any], cls: type, name: str, src: str, *, required: bool = True) -> Any:
    raw = data.get(name)
    if raw is None:
        if required:
            raise ConfigError(f"{src}: section '{name}' is missing")
        return cls()
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{src}: section '{name}' must be a mapping, got {type(raw).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if not f.name.startswith("_")}
    unknown = sorted(set(raw) - set(fields))
    if unknown:
        raise ConfigError(f"{src}: unknown key(s) {', '.join(name + '.' + u for u in unknown)}; "
                          f"allowed: {', '.join(sorted(fields))}")
    kwargs = {}
    for fname, f in fields.items():
        if fname in raw:
            kwargs[fname] = raw[fname]
        elif required and f.default is dataclasses.MISSING:
            m = f.metadata
            raise ConfigError(f"{src}: {name}.{fname} is missing ({m.get('doc', '')}; "
                              f"allowed: {_range_text(f) if 'unit' in m else 'see docs'})")
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{src}: {exc}") from None
    except ValueError as exc:  # enum values
        raise ConfigError(f"{src}: {name}: {exc}") from None


def _protocol(raw: Any, src: str) -> ProtocolDefaults:
    if raw is None:
        return ProtocolDefaults()
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{src}: section 'protocol' must be a mapping, got {type(raw).__name__}")
    base = ProtocolDefaults()
    kw: dict[str, Any] = {}
    for key, unit in (("isometric_lengths_rel", "1"), ("loads_kg", "kg")):
        if key in raw:
            vals = raw[key]
            if not isinstance(vals, (list, tuple)) or not vals:
                raise ConfigError(f"{src}: protocol.{key} = {value_text(vals)}; allowed: non-empty list of positive numbers")
            kw[key] = tuple(check_number(f"protocol.{key}[{i}]", v, unit=unit, lo=0.0, lo_open=True,
                                         where=src, error=ConfigError) for i, v in enumerate(vals))
    for key in ("concentric_start_rel", "quick_release_start_rel"):
        if key in raw:
            kw[key] = check_number(f"protocol.{key}", raw[key], lo=0.5, hi=1.5, where=src,
                                   error=ConfigError)
    keys = ("stim_on_s", "stim_duration_s", "duration_s", "release_s")
    for mode in Mode:
        if mode.value in raw:
            d = raw[mode.value]
            if not isinstance(d, Mapping):
                raise ConfigError(f"{src}: protocol.{mode.value} = {value_text(d)}; allowed: mapping of "
                                  "stim_on_s, stim_duration_s, duration_s, release_s (s)")
            unknown = sorted(set(d) - set(keys))
            if unknown:
                raise ConfigError(f"{src}: unknown key(s) protocol.{mode.value}.{', '.join(unknown)}")
            old = base.plan_defaults(mode)
            vals = [d.get(k, getattr(old, k)) for k in keys]
            kw[mode.value] = ModePlanDefaults(*check_timing(
                *vals, prefix=f"protocol.{mode.value}.", where=src, error=ConfigError))
    unknown = sorted(set(raw) - {f.name for f in dataclasses.fields(ProtocolDefaults)})
    if unknown:
        raise ConfigError(f"{src}: unknown key(s) in protocol: {', '.join(unknown)}")
    return ProtocolDefaults(**kw)


def load_config(path: str | Path | None = None) -> Config:
    """Load and validate a parameter file (default ``config/table2.yaml``).

    Raises ConfigError (a ValueError) naming file, key, value and allowed range.
    """
    p = Path(path) if path is not None else default_config_path()
    src = str(p)
    data = load_yaml(p, what="parameter file", error=ConfigError)
    sha256 = hashlib.sha256(p.read_bytes()).hexdigest()
    if not isinstance(data, Mapping):
        raise ConfigError(f"{src}: top level must be a mapping")
    fmt = data.get("format", "hill-rig-params/1")
    if fmt != "hill-rig-params/1":
        raise ConfigError(f"{src}: format = {fmt!r}; allowed: 'hill-rig-params/1'")
    unknown = sorted(set(data) - {"format", "muscle", "hatze", "rig", "instruments", "protocol"})
    if unknown:
        raise ConfigError(f"{src}: unknown section(s) {', '.join(unknown)}")
    return Config(
        muscle=_section(data, MuscleParameters, "muscle", src),
        hatze=_section(data, HatzeParameters, "hatze", src, required=False),
        rig=_section(data, RigParameters, "rig", src, required=False),
        instruments=_section(data, InstrumentParameters, "instruments", src, required=False),
        protocol=_protocol(data.get("protocol"), src),
        source=src,
        source_sha256=sha256,
    )


def _plain(obj: Any) -> dict[str, Any]:
    """A parameter dataclass as the mapping its section of the file holds."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        if f.name.startswith("_"):
            continue
        v = getattr(obj, f.name)
        if isinstance(v, enum.Enum):
            v = v.value
        elif isinstance(v, tuple):
            v = list(v)
        elif dataclasses.is_dataclass(v):
            v = {k: x for k, x in dataclasses.asdict(v).items() if x is not None}
        out[f.name] = v
    return out


def write_config(config: Config, path: str | Path, *, header: str = "") -> Path:
    """Write ``config`` as a parameter file (``load_config``'s schema, every field, floats
    as repr so that they load bit for bit); ``header`` becomes ``#`` comment lines. Written
    to a temporary name, fsynced and renamed: never a half-written file that loads."""
    import yaml  # PyYAML, as load_yaml uses

    doc = {"format": "hill-rig-params/1", "muscle": _plain(config.muscle), "hatze": _plain(config.hatze),
           "rig": _plain(config.rig), "instruments": _plain(config.instruments),
           "protocol": _plain(config.protocol)}
    text = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines())
    text += yaml.safe_dump(doc, sort_keys=False, default_flow_style=False)
    return write_text(path, text)
