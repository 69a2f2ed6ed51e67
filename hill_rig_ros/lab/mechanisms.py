"""The model lab's parameter space and its library of candidate mechanisms.

A *model* for the lab is a ``ModelSpec``: a core ``Config`` (all parameters, SI units), a
damping ``Variant`` and core ``Extensions``. A *parameter* is addressed by a dotted path
into that spec (``muscle.A_rel0``, ``rig.d_ext_N_s_per_m``,
``extensions.coulomb_friction_N``, ``hatze.m_per_s``); the short name used in files and
reports is the field name. ``ParameterSpec`` carries the unit, the physiological bounds
used by the fit and whether the optimiser works on a log scale.

A *mechanism* is one ``Mechanism`` entry of ``MECHANISMS``: the variant or extension it
switches on, its own few parameters (with the value that turns it off, a starting value
for the fit and the range the tests draw hidden magnitudes from), the base parameters it
is co-fitted with (those the base fit most likely bent to mimic it) and, optionally, a
simpler mechanism it reduces to (force-dependent serial damping with R_SE = 1 is constant
serial damping, Eq. 23). Adding a mechanism is adding one entry; nothing else in the lab
names mechanisms.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Callable, Mapping

from ..checks import value_text
from ..model import Config, Extensions, Variant

__all__ = [
    "ParameterSpec", "BASE_PARAMETERS", "DEFAULT_FREE", "SEE_LINEAR_PART", "SCREEN_BASE", "ModelSpec",
    "MechanismParameter", "Mechanism", "MECHANISMS", "NONE", "mechanism_names",
    "base_spec", "get_value", "set_values", "parameter_spec", "Nuisance", "NUISANCE_PARAMETERS",
    "LENGTH_NUISANCES", "length_nuisance_specs",
]


# ---- model specification ----------------------------------------------------------------
@dataclass(frozen=True)
class Nuisance:
    """Rig quantities nobody wrote down, applied by the lab's simulate layer (not the
    core): ``extra_moving_mass_kg`` is added to every recorded load (reel and wire;
    weight and inertia); ``delay_s`` is the electromechanical delay between the
    recorded stimulation and the muscle (the stimulation reaches the muscle that much
    later); ``fmax_factors`` are per-condition F_max factors ((condition index, factor)
    pairs of the lab's Predictor: the centres of the per-trial F_max variability that
    ``identify.FitProblem`` simulates exactly, see its ``fmax_centre``); ``encoder_scale``
    is the true metres per nominal metre of the encoder (a reel whose circumference is not
    the 100 mm of 20 000 counts: the recorded height is the true one times it)."""
    extra_moving_mass_kg: float = 0.0
    delay_s: float = 0.0
    encoder_scale: float = 1.0
    fmax_factors: tuple[tuple[int, float], ...] = ()


@dataclass(frozen=True)
class ModelSpec:
    """What the core simulates: parameters, damping variant, extensions, and the
    lab's nuisances (``Nuisance``)."""
    config: Config
    variant: Variant = Variant.NONE
    extensions: Extensions = Extensions()
    nuisance: Nuisance = Nuisance()


def base_spec(config: Config) -> ModelSpec:
    """The standard Hill-type model (CE + PEE + SEE, no extra damping, Eq. 1 activation)."""
    return ModelSpec(config, Variant.NONE, Extensions())


_SECTIONS = ("muscle", "rig", "hatze", "extensions", "nuisance")


def _split(path: str) -> tuple[str, str]:
    sec, _, name = path.partition(".")
    if sec not in _SECTIONS or not name:
        raise ValueError(f"parameter path {path!r}; allowed: <section>.<field> with section in "
                         f"{', '.join(_SECTIONS)}")
    return sec, name


def get_value(spec: ModelSpec, path: str) -> float:
    """Current value of a parameter of ``spec`` (SI units)."""
    sec, name = _split(path)
    obj = (spec.extensions if sec == "extensions" else spec.nuisance if sec == "nuisance"
           else getattr(spec.config, sec))
    if not hasattr(obj, name):
        raise ValueError(f"unknown parameter {path!r}")
    return float(getattr(obj, name))


def set_values(spec: ModelSpec, values: Mapping[str, float]) -> ModelSpec:
    """A copy of ``spec`` with the given parameters replaced (dataclasses.replace).

    Raises the core's ValueError (naming parameter, value and range) for a value the core
    does not accept.
    """
    groups: dict[str, dict[str, float]] = {}
    for path, v in values.items():
        sec, name = _split(path)
        groups.setdefault(sec, {})[name] = float(v)
    cfg = spec.config
    ext = spec.extensions
    nui = spec.nuisance
    for sec, changes in groups.items():
        if sec == "extensions":
            ext = dataclasses.replace(ext, **changes)
        elif sec == "nuisance":
            nui = dataclasses.replace(nui, **changes)
        else:
            cfg = dataclasses.replace(cfg, **{sec: dataclasses.replace(getattr(cfg, sec), **changes)})
    return ModelSpec(cfg, spec.variant, ext, nui)


# ---- parameter catalogue ----------------------------------------------------------------
@dataclass(frozen=True)
class ParameterSpec:
    """A fittable parameter: dotted path, unit, physiological bounds, optimiser scale."""
    path: str
    unit: str
    lower: float
    upper: float
    log: bool = False
    doc: str = ""

    @property
    def name(self) -> str:
        return self.path.split(".", 1)[1]

    def clip(self, value: float) -> float:
        """``value`` moved inside the lab's bounds (a start carried from elsewhere)."""
        return min(max(float(value), self.lower), self.upper)

    def check(self, value: float) -> None:
        if not (math.isfinite(value) and self.lower <= value <= self.upper):
            raise ValueError(f"{self.name} = {value_text(value)} is out of the lab's bounds; allowed: "
                             f"{self.lower:g} <= {self.name} <= {self.upper:g} ({self.unit})")


def _ps(path, unit, lo, hi, log=False, doc=""):
    return ParameterSpec(path, unit, lo, hi, log, doc)


#: Base-model parameters the lab knows bounds for (physiological ranges for a small
#: mammalian MTC, wide around Table 2). The descending limb is kept wider than 0.1
#: l_CE,opt with an exponent <= 5, the PEE at >= 0.3 F_max at (1 + dW_des) l_CE,opt and
#: its rest length at <= 1.0 l_CE,opt (Table 2's 0.9 + 10 %: a truth perturbed as issue 8
#: says must be reachable; 1 + dW_des - L_PEE0 >= 0.1, Eq. 14; what crawls beyond is now
#: stopped by the core's step limit, a failed prediction): in the
#: corners beyond, a stretched CE meets either almost no force (and runs into the stiff
#: eccentric branch) or an almost rigid PEE, and the core's integrator was measured to
#: crawl there (one 0.7 s isometric trial at 1.08 l_m,0: 55 s at dW_des = 0.05,
#: nu_CE_des = 8, F_PEE = 0.1; 44 s at dW_des = 0.08, L_PEE0 = 1.05, nu_PEE = 1.2;
#: 29 s at dW_des = 0.08, nu_CE_des = 6, F_PEE = 0.2 - millions of rejected steps).
BASE_PARAMETERS: dict[str, ParameterSpec] = {p.name: p for p in [
    _ps("muscle.F_max_N", "N", 10.0, 80.0, doc="maximum isometric force"),
    _ps("muscle.A_rel0", "1", 0.02, 1.0, log=True, doc="Hill A_rel,0 (Eq. 6)"),
    _ps("muscle.B_rel0_per_s", "1/s", 0.2, 20.0, log=True, doc="Hill B_rel,0 (Eq. 6)"),
    _ps("muscle.dW_des", "1", 0.1, 0.6, doc="F_isom descending-limb width (Eq. 5)"),
    _ps("muscle.nu_CE_des", "1", 1.0, 5.0, doc="F_isom descending-limb exponent (Eq. 5)"),
    _ps("muscle.dW_asc", "1", 0.2, 1.5, doc="F_isom ascending-limb width (Eq. 5)"),
    _ps("muscle.nu_CE_asc", "1", 1.0, 8.0, doc="F_isom ascending-limb exponent (Eq. 5)"),
    _ps("muscle.L_PEE0", "1", 0.6, 1.0, doc="PEE rest length / l_CE,opt (Eq. 14)"),
    _ps("muscle.nu_PEE", "1", 1.2, 5.0, doc="PEE exponent (Eq. 14)"),
    _ps("muscle.F_PEE", "1", 0.3, 5.0, log=True, doc="PEE force factor (Eq. 14)"),
    _ps("muscle.dU_SEE_nll", "1", 0.08, 0.5, doc="SEE relative stretch at the transition (Eq. 4)"),
    _ps("muscle.dU_SEE_l", "1", 0.03, 0.2, doc="SEE linear-part relative stretch (Eq. 4)"),
    _ps("muscle.dF_SEE0_N", "N", 20.0, 150.0, doc="SEE force at the transition (Eq. 4)"),
    _ps("muscle.tau_q_s", "s", 0.003, 0.2, log=True, doc="activation time constant (Eq. 1)"),
    _ps("muscle.beta_q", "1", 0.2, 5.0, log=True, doc="rise/fall time-constant ratio (Eq. 1)"),
    _ps("muscle.l_SEE0_m", "m", 0.03, 0.06, doc="SEE rest length (Eq. 4)"),
    _ps("muscle.l_CE_opt_m", "m", 0.008, 0.025, doc="optimal CE length"),
    _ps("muscle.S_ecc", "1", 1.0, 5.0, doc="eccentric slope step (Sect. 2.2.3)"),
    _ps("muscle.F_ecc", "1", 1.1, 3.0, doc="eccentric pole (Sect. 2.2.3)"),
]}

#: The default free set: the parameters the paper tuned (Sect. 3.1: F_max, A_rel,0,
#: B_rel,0, the F_isom limb widths and exponents, the PEE shape, the SEE shape, tau_q)
#: minus dF_SEE0_N. Below the 60 N transition the SEE is F = K_nl (l - l0)^nu with
#: K_nl = dF0 / (dU_nll l0)^nu and nu = dU_nll / dU_l: two numbers, which dU_SEE_nll and
#: dU_SEE_l already set. Freeing dF_SEE0_N as well adds a direction (the transition
#: point) that no protocol below 60 N can see (docs/model-lab.md, "Free parameters").
DEFAULT_FREE: tuple[str, ...] = (
    "F_max_N", "A_rel0", "B_rel0_per_s", "dW_des", "nu_CE_des", "dW_asc", "nu_CE_asc",
    "L_PEE0", "nu_PEE", "F_PEE", "dU_SEE_nll", "dU_SEE_l", "tau_q_s")

#: Base parameters every mechanism's screen refits with its own (the ones with the
#: largest effect across modes: F_max from the isometric plateaus, the Hill constants
#: from the concentric velocities, the SEE from the quick releases and oscillation
#: frequencies, tau_q from the rises; Sect. 3.1). The shape parameters of F_isom and the
#: PEE are left to the refinement. ``Mechanism.coupled`` adds mechanism-specific ones.
SCREEN_BASE: tuple[str, ...] = ("F_max_N", "A_rel0", "B_rel0_per_s", "tau_q_s", "dU_SEE_nll", "dU_SEE_l")

#: SEE parameters of Eq. 4 of which at most two combinations act below dF_SEE0_N.
SEE_LINEAR_PART: tuple[str, ...] = ("dF_SEE0_N", "dU_SEE_nll", "dU_SEE_l")


#: Nuisance parameters fitted with every model (docs/model-lab.md, "Nuisances"):
#: bounds as the issue states them (0-20 g, 0-10 ms); the encoder scale within +-3 % (a
#: reel circumference known to 3 mm in 100 mm).
NUISANCE_PARAMETERS: dict[str, ParameterSpec] = {p.name: p for p in [
    _ps("nuisance.extra_moving_mass_kg", "kg", 0.0, 0.02, doc="moving mass not in the recorded load"),
    _ps("nuisance.delay_s", "s", 0.0, 0.01, doc="electromechanical delay after the recorded stimulation"),
    _ps("nuisance.encoder_scale", "1", 0.97, 1.03, doc="recorded height per true height (reel calibration)"),
]}

#: Fixed lengths of the parameter file freed within these relative bounds.
LENGTH_NUISANCES: dict[str, float] = {"l_SEE0_m": 0.03, "l_CE_opt_m": 0.05}


def length_nuisance_specs(config: Config) -> list[ParameterSpec]:
    """l_SEE,0 and l_CE,opt as free parameters within +-3 % / +-5 % of the file's values."""
    out = []
    for name, rel in LENGTH_NUISANCES.items():
        v = float(getattr(config.muscle, name))
        base = BASE_PARAMETERS[name]
        out.append(ParameterSpec(base.path, base.unit, v * (1 - rel), v * (1 + rel), False,
                                 f"{base.doc}, within {100 * rel:.0f} % of the parameter file"))
    return out


def parameter_spec(name: str) -> ParameterSpec:
    """ParameterSpec of a base, nuisance or mechanism parameter by short name or dotted path."""
    short = name.split(".", 1)[1] if "." in name else name
    if short in BASE_PARAMETERS:
        return BASE_PARAMETERS[short]
    if short in NUISANCE_PARAMETERS:
        return NUISANCE_PARAMETERS[short]
    for mech in MECHANISMS.values():
        for p in mech.parameters:
            if p.spec.name == short:
                return p.spec
    raise ValueError(f"unknown parameter {name!r}; known: "
                     + ", ".join(sorted(set(BASE_PARAMETERS) | {p.spec.name for m in MECHANISMS.values()
                                                                 for p in m.parameters})))


# ---- mechanisms -------------------------------------------------------------------------
@dataclass(frozen=True)
class MechanismParameter:
    """One parameter of a mechanism.

    ``off`` is the value at which the mechanism has no effect (None when it cannot be
    switched off continuously), ``start`` the fit's starting value (several values are
    tried coarse-to-fine), ``draw`` the (low, high) range from which tests and the
    dataset command draw hidden magnitudes, chosen inside physiological limits.
    """
    spec: ParameterSpec
    off: float | None
    start: tuple[float, ...]
    draw: tuple[float, float]


@dataclass(frozen=True)
class Mechanism:
    """A candidate model extension.

    ``variant`` / ``extensions`` say what the core must switch on; ``parameters`` are its
    own; ``coupled`` base parameters refitted with it in the screen besides
    ``SCREEN_BASE`` (those it is most likely to trade off against); ``ignores`` base parameters
    that have no effect once it is on (e.g. tau_q with Hatze activation); ``reduces_to``
    = (simpler mechanism, test on the fitted values and SDs, mapping of values) when a
    fitted special case makes the simpler one the honest answer (``embeds``: the way back).
    ``nested``: with its parameters at ``off`` the model *is* the base model (same
    simulation), so a fit of it is also a fit of the base model (not so for the damped
    variants, whose concentric branch extrapolates into the eccentric region differently,
    Sect. 2.2.3).
    """
    name: str
    description: str
    variant: Variant = Variant.NONE
    extensions: Mapping[str, object] = field(default_factory=dict)
    parameters: tuple[MechanismParameter, ...] = ()
    coupled: tuple[str, ...] = ()
    ignores: tuple[str, ...] = ()
    reduces_to: tuple[str, Callable[[Mapping[str, float], Mapping[str, float]], bool],
                      Callable[[ModelSpec, Mapping[str, float]], Mapping[str, float]]] | None = None
    nested: bool = False
    #: the inverse of ``reduces_to``'s mapping: the simpler mechanism's values as this
    #: one's at the reduced value (so that each of the two can start from the other's fit)
    embeds: Callable[[ModelSpec, Mapping[str, float]], Mapping[str, float]] | None = None
    paper: str = ""
    #: the modes in which the mechanism itself changes the prediction (a load that does not
    #: move meets no external damping, no friction and no wire-and-reel compliance)
    acts_on: tuple[str, ...] = ("isometric", "concentric", "quick_release")
    label: str = ""

    @property
    def words(self) -> str:
        """Short name in words for sentences (``label`` or the name with spaces)."""
        return self.label or self.name.replace("_", " ")

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(p.spec.name for p in self.parameters)

    def apply(self, spec: ModelSpec, values: Mapping[str, float] | None = None) -> ModelSpec:
        """``spec`` with this mechanism switched on (parameters from ``values``, by short
        name or path, else the spec's current values)."""
        ext = dataclasses.replace(spec.extensions, **dict(self.extensions))
        out = ModelSpec(spec.config, self.variant if self.variant is not Variant.NONE else spec.variant, ext,
                        spec.nuisance)
        if values:
            paths = {}
            for p in self.parameters:
                if p.spec.name in values:
                    paths[p.spec.path] = values[p.spec.name]
                elif p.spec.path in values:
                    paths[p.spec.path] = values[p.spec.path]
            out = set_values(out, paths)
        return out

    def switched_off(self, spec: ModelSpec) -> ModelSpec:
        """The base model at the base parameters of ``spec``: variant NONE, no extensions,
        this mechanism's own parameters in the muscle at their "off" value (the ablation of
        Fig. 11, and the start of a base refit from a mechanism's fit). The nuisances of
        ``spec`` are not carried over."""
        s = ModelSpec(spec.config, Variant.NONE, Extensions())
        offs = {p.spec.path: p.off for p in self.parameters
                if p.off is not None and not p.spec.path.startswith("extensions.")}
        return set_values(s, offs) if offs else s

    def draw(self, rng) -> dict[str, float]:
        """Seeded draw of hidden magnitudes (uniform on ``draw``; log-uniform for log params)."""
        out = {}
        for p in self.parameters:
            lo, hi = p.draw
            if p.spec.log and lo > 0:
                out[p.spec.name] = float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
            else:
                out[p.spec.name] = float(rng.uniform(lo, hi))
        return out


def _r_se_is_one(values: Mapping[str, float], sds: Mapping[str, float]) -> bool:
    """R_SE cannot be told from 1: within two SDs of 1 (or within 0.05 when SD is NaN)."""
    r = values["R_SE"]
    sd = sds.get("R_SE", float("nan"))
    tol = 2.0 * sd if math.isfinite(sd) else 0.05
    return 1.0 - r <= max(tol, 0.02)


def _force_to_constant(spec: ModelSpec, values: Mapping[str, float]) -> dict[str, float]:
    """Eq. 23 with R_SE = 1 is Eq. 21 with d_SE = d_SE,max = D_SE F_max A_rel0/(l_CE,opt B_rel0)."""
    m = spec.config.muscle
    d = values["D_SE"] * m.F_max_N * m.A_rel0 / (m.l_CE_opt_m * m.B_rel0_per_s)
    return {"d_SE_N_s_per_m": d}


def _constant_to_force(spec: ModelSpec, values: Mapping[str, float]) -> dict[str, float]:
    """Eq. 21's d_SE as Eq. 23 at R_SE = 1: D_SE = d_SE l_CE,opt B_rel0/(F_max A_rel0)."""
    m = spec.config.muscle
    return {"D_SE": values["d_SE_N_s_per_m"] * m.l_CE_opt_m * m.B_rel0_per_s / (m.F_max_N * m.A_rel0),
            "R_SE": 1.0}


NONE = "none"

_MECHS = [
    Mechanism(
        name="serial_damping_force_dependent",
        label="force-dependent serial damping",
        description="force-dependent damping in parallel with the SEE (Eq. 23)",
        variant=Variant.SERIAL_DAMPING_FORCE_DEPENDENT,
        parameters=(
            MechanismParameter(_ps("muscle.D_SE", "1", 0.0, 1.0, doc="d_SE,max scale (Eq. 23)"),
                               off=0.0, start=(0.1, 0.3), draw=(0.2, 0.5)),
            MechanismParameter(_ps("muscle.R_SE", "1", 0.0, 1.0, doc="force-independent share (Eq. 23)"),
                               off=None, start=(0.05, 0.5), draw=(0.0, 0.05)),
        ),
        coupled=("A_rel0", "B_rel0_per_s"),
        reduces_to=("serial_damping_constant", _r_se_is_one, _force_to_constant),
        embeds=_constant_to_force,
        paper="Sect. 2.2.6, Figs. 6, 11, 12"),
    Mechanism(
        name="serial_damping_constant",
        label="constant serial damping",
        description="constant damping in parallel with the SEE (Eq. 21)",
        variant=Variant.SERIAL_DAMPING_CONSTANT,
        parameters=(MechanismParameter(_ps("muscle.d_SE_N_s_per_m", "N s/m", 0.0, 200.0, doc="d_SE (Eq. 21)"),
                                       off=0.0, start=(2.0, 10.0), draw=(4.0, 15.0)),),
        coupled=("A_rel0", "B_rel0_per_s"),
        paper="Sect. 2.2.5"),
    Mechanism(
        name="parallel_damping",
        label="parallel damping",
        description="constant damping in parallel with CE and PEE (Eq. 16)",
        variant=Variant.PARALLEL_DAMPING,
        parameters=(MechanismParameter(_ps("muscle.d_PE_N_s_per_m", "N s/m", 0.0, 200.0, doc="d_PE (Eq. 16)"),
                                       off=0.0, start=(2.0, 10.0), draw=(4.0, 15.0)),),
        coupled=("A_rel0", "B_rel0_per_s", "tau_q_s"),
        paper="Sect. 2.2.4, Fig. 11"),
    Mechanism(
        name="external_damping",
        label="external damping",
        description="viscous damping on the load, proportional to the MTC velocity",
        variant=Variant.EXTERNAL_DAMPING,
        parameters=(MechanismParameter(_ps("rig.d_ext_N_s_per_m", "N s/m", 0.0, 50.0, doc="d_ext (Fig. 11)"),
                                       off=0.0, start=(0.5, 3.0), draw=(1.0, 4.0)),),
        coupled=("A_rel0", "B_rel0_per_s"),
        nested=True,
        acts_on=("concentric", "quick_release"),
        paper="Sect. 3.2.3, Fig. 11"),
    Mechanism(
        name="coulomb_friction",
        label="dry friction",
        description="dry friction on the moving load / reel (concentric, quick release)",
        extensions={},
        parameters=(MechanismParameter(_ps("extensions.coulomb_friction_N", "N", 0.0, 10.0,
                                           doc="friction force while the load moves"),
                                       off=0.0, start=(0.05, 0.3), draw=(0.15, 0.4)),),
        coupled=("A_rel0", "B_rel0_per_s"),
        nested=True,
        acts_on=("concentric", "quick_release"),
        paper="set-up of Sect. 2.1.1 (reel, load stamp)"),
    Mechanism(
        name="series_compliance",
        label="the series compliance",
        description="extra compliance of wire and reel (concentric, quick release; not isometric)",
        extensions={},
        parameters=(MechanismParameter(_ps("extensions.series_compliance_m_per_N", "m/N", 0.0, 2e-3,
                                           doc="wire-and-reel compliance"),
                                       off=0.0, start=(1e-5, 1e-4), draw=(5e-5, 1.5e-4)),),
        coupled=("dU_SEE_nll", "dU_SEE_l"),
        nested=True,
        acts_on=("concentric", "quick_release"),
        paper="set-up of Fig. 1 (isometric vs concentric path)"),
    Mechanism(
        name="activation_length_dependent",
        label="length-dependent activation",
        description="activation and deactivation rates depending on l_CE: Eq. 1 with "
                    "tau_q (l_CE/l_CE,opt)^-k (Hatze 1977's dq/dt(l_CE, q) in its simplest form)",
        extensions={},
        parameters=(
            MechanismParameter(_ps("extensions.activation_length_exponent", "1", -3.0, 3.0,
                                   doc="k of the length factor (l_CE/l_CE,opt)^-k on tau_q"),
                               off=0.0, start=(0.5, 1.5), draw=(0.5, 2.0)),
        ),
        # at l_CE,opt the factor is 1: k trades off against the rise and fall times themselves
        coupled=("tau_q_s", "beta_q"),
        nested=True,
        paper="Sect. 2.2.1 (Hatze 1977: dq/dt depends on l_CE; docs/model.md)"),
]

#: The library, by name. ``none`` is not an entry: it is the base model itself.
MECHANISMS: dict[str, Mechanism] = {m.name: m for m in _MECHS}


def mechanism_names(include_none: bool = True) -> tuple[str, ...]:
    """All cause names the lab can return, ``none`` first."""
    return ((NONE,) if include_none else ()) + tuple(MECHANISMS)
