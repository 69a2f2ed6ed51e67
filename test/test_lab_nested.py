"""A mechanism and the smaller one nested in it start from each other's fit
(hill_rig_ros.lab.search._reduce_nested): the control flow on stand-in fits, so that the
rule is checked by itself (no simulation). What must hold whatever the data: both
directions are fitted, each from the other's fit carried across by the mechanism's own
mapping (inside the lab's bounds), each for the polish budget; a fit is taken only where
it ends lower than the candidate's own; how much is fitted does not depend on how good the
starts are; and nothing runs unless both of the pair are refined."""
from types import SimpleNamespace

import pytest

from hill_rig_ros.lab import search
from hill_rig_ros.lab.mechanisms import MECHANISMS
from hill_rig_ros.lab.screening import Candidate

BIG, SMALL = "serial_damping_force_dependent", "serial_damping_constant"
OPTS = {"polish_nfev": 7}


class _Problem:
    def __init__(self, predictor, spec, free, progress=None, label="", nuisance=None, **kw):
        self.predictor, self.spec, self.free, self.label, self.nuisance = predictor, spec, free, label, nuisance


def _apply(spec, values):
    """Stands in for Mechanism.apply: records where the start came from and its values."""
    return _Spec(name=None, config=spec["config"], **{"from": spec["name"]}, values=dict(values))


class _Spec(dict):
    """A stand-in spec: its name, and the muscle that the mappings read."""
    @property
    def config(self):
        return self["config"]


def _fit(name, cost, values):
    return SimpleNamespace(spec={"name": name}, values=values, cost_per_sample=cost,
                           problem=_Problem(f"pred-{name}", None, [f"free-{name}"], nuisance=f"nui-{name}"))


@pytest.fixture
def run(monkeypatch):
    calls, adopted = [], []

    def fit(problem, z0=None, max_nfev=60, **kw):
        calls.append((problem, max_nfev))
        # it ends where it started (its values), at the cost the case gives it
        to = problem.label.split(" from ")[0]
        return SimpleNamespace(problem=problem, cost_per_sample=reach[problem.label],
                               spec=_Spec(problem.spec, name=to), values=problem.spec["values"])

    monkeypatch.setattr(search, "FitProblem", _Problem)
    monkeypatch.setattr(search, "fit", fit)
    monkeypatch.setattr(search, "_adopt", lambda rk, c, fr, file_spec, opts: (adopted.append((c.name, fr)),
                                                                              setattr(c, "fine", fr)))
    monkeypatch.setattr(search, "redecide", lambda rk: rk)
    # the real mappings and bounds, a recording apply
    monkeypatch.setattr(search, "MECHANISMS", {n: SimpleNamespace(
        reduces_to=MECHANISMS[n].reduces_to, embeds=MECHANISMS[n].embeds, parameters=MECHANISMS[n].parameters,
        apply=_apply) for n in (BIG, SMALL)})
    reach = {}

    def go(big_cost, small_cost, reach_small, reach_big, d_se_max=8.0, stage_small="refined"):
        reach.clear()
        reach.update({f"{SMALL} from {BIG}": reach_small, f"{BIG} from {SMALL}": reach_big})
        calls.clear(), adopted.clear()
        # Table 2's F_max, A_rel0, l_CE,opt, B_rel0: d_SE,max = D_SE * 200 N s/m
        cfg = SimpleNamespace(muscle=SimpleNamespace(F_max_N=30.0, A_rel0=0.1, l_CE_opt_m=0.015, B_rel0_per_s=1.0))
        big = _fit(BIG, big_cost, {"D_SE": d_se_max / 200.0, "R_SE": 0.9})
        small = _fit(SMALL, small_cost, {"d_SE_N_s_per_m": 5.0})
        big.spec, small.spec = _Spec(name=BIG, config=cfg), _Spec(name=SMALL, config=cfg)
        cands = {BIG: Candidate(BIG, 2, fine=big, stage="refined"), SMALL: Candidate(SMALL, 1, fine=small,
                                                                                     stage=stage_small)}
        rk = SimpleNamespace(candidates=cands, notes=[])
        prog = SimpleNamespace(stage=lambda *a, **k: None)
        search._reduce_nested(rk, None, OPTS, prog)
        return calls, adopted, cands
    return go



@pytest.mark.parametrize("reach_small,reach_big", [(0.5, 0.4), (5.0, 5.0), (0.5, 5.0), (5.0, 0.4)])
def test_both_directions_are_fitted_with_the_polish_budget_whatever_they_reach(run, reach_small, reach_big):
    calls, adopted, cands = run(big_cost=1.0, small_cost=2.0, reach_small=reach_small, reach_big=reach_big)
    assert [(p.label, n) for p, n in calls] == [(f"{SMALL} from {BIG}", OPTS["polish_nfev"]),
                                                (f"{BIG} from {SMALL}", OPTS["polish_nfev"])]
    # each problem is the receiving candidate's own (its free set, nuisances, predictor)
    for p, _ in calls:
        to = p.label.split(" from ")[0]
        assert p.free == [f"free-{to}"] and p.nuisance == f"nui-{to}" and p.predictor == f"pred-{to}"


def test_the_smaller_starts_at_the_larger_fit_reduced_and_the_larger_at_the_smaller_embedded(run):
    calls, _, _ = run(big_cost=1.0, small_cost=2.0, reach_small=0.5, reach_big=0.4, d_se_max=8.0)
    down, up = calls[0][0].spec, calls[1][0].spec
    # Eq. 23 at R_SE = 1: d_SE = D_SE F_max A_rel0 / (l_CE,opt B_rel0) = 8 N s/m
    assert down["from"] == BIG and down["values"]["d_SE_N_s_per_m"] == pytest.approx(8.0, rel=1e-12)
    # the larger starts from the smaller's fit as taken (0.5 < 2, at 8 N s/m): back at
    # D_SE = 8 / 200 with R_SE = 1
    assert up["from"] == SMALL and up["values"]["R_SE"] == 1.0
    assert up["values"]["D_SE"] == pytest.approx(0.04, rel=1e-12)


def test_a_carried_value_outside_the_bounds_is_clipped_to_them(run):
    hi = MECHANISMS[SMALL].parameters[0].spec.upper
    calls, _, _ = run(big_cost=1.0, small_cost=2.0, reach_small=5.0, reach_big=5.0, d_se_max=10 * hi)
    assert calls[0][0].spec["values"]["d_SE_N_s_per_m"] == hi


@pytest.mark.parametrize("reach_small,reach_big,taken", [
    (0.5, 0.4, [SMALL, BIG]),      # both improve on their own fits
    (5.0, 5.0, []),                # neither does: both keep their fits
    (0.5, 5.0, [SMALL]),
    (3.0, 0.4, [BIG])])
def test_a_fit_is_taken_only_where_it_ends_lower(run, reach_small, reach_big, taken):
    _, adopted, cands = run(big_cost=1.0, small_cost=2.0, reach_small=reach_small, reach_big=reach_big)
    assert [n for n, _ in adopted] == taken
    assert cands[SMALL].fine.cost_per_sample == min(2.0, reach_small)
    assert cands[BIG].fine.cost_per_sample == min(1.0, reach_big)


def test_nothing_runs_unless_both_are_refined(run):
    calls, adopted, _ = run(big_cost=1.0, small_cost=2.0, reach_small=0.5, reach_big=0.4, stage_small="screen")
    assert calls == [] and adopted == []


def test_the_larger_starts_from_the_smaller_own_fit_where_the_smaller_kept_it(run):
    calls, _, _ = run(big_cost=1.0, small_cost=2.0, reach_small=5.0, reach_big=5.0, d_se_max=8.0)
    # the smaller kept its own fit at 5 N s/m: D_SE = 5 / 200
    assert calls[1][0].spec["values"]["D_SE"] == pytest.approx(0.025, rel=1e-12)
