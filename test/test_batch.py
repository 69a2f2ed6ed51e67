"""Many datasets on Dask distributed: hill_rig_ros/lab/batch.py (issue 10 section 4, issue 19 item 4).

Reference: the lab run on each dataset by itself, in this process, with its simulations
in-process (``workers=0``). The batch runs the same datasets as tasks of a Dask
LocalCluster whose worker processes start the lab's own simulation processes
(``lab_workers=1``: nested processes). Required: every RESULT.json equal to the single
run's, up to the timing block. Four small datasets (a 3-trial protocol, different hidden
mechanisms and seeds) and a minimal optimiser budget keep it to about a minute on 2
loaded cores. The same against a scheduler and workers started as separate processes:
test_batch_cluster.py.
"""
import argparse
import json
import os
import socket

import pytest

pytest.importorskip("distributed")

from batch_common import EFFORT, three_trial_protocol  # noqa: E402
from hill_rig_ros.lab import batch as B  # noqa: E402
from hill_rig_ros.lab.api import analyze  # noqa: E402
from hill_rig_ros.lab.dataset import make_dataset  # noqa: E402

HIDDEN = [("none", 1), ("serial_damping_force_dependent", 2), ("parallel_damping", 3), ("none", 4)]


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("batch")
    out = []
    for i, (mech, seed) in enumerate(HIDDEN):
        d = root / f"ds{i}_{mech}"
        make_dataset(d, None if mech == "none" else mech, None, protocol=three_trial_protocol("batch3"), seed=seed)
        out.append(str(d))
    return out


def _without_timing(path):
    doc = json.loads(open(path).read())
    doc.pop("timing")
    return doc


@pytest.fixture(scope="module")
def singles(datasets, tmp_path_factory):
    """Each dataset's RESULT.json of a single in-process run (the reference)."""
    root = tmp_path_factory.mktemp("single")
    out = {}
    for d in datasets:
        p = root / os.path.basename(d) / "RESULT.json"
        analyze(d, effort=EFFORT, workers=0, json_path=p)
        out[d] = p
    return out


def test_batch_of_four_on_a_local_dask_cluster_gives_each_single_run_result(datasets, singles, tmp_path):
    out = tmp_path / "batch"
    lines = []
    rows = B.analyze_many(datasets, out, engine="dask", n_workers=2, lab_workers=1,
                          log=lines.append, effort=EFFORT)
    assert [r["dataset"] for r in rows] == datasets
    assert not [r for r in rows if r["error"]], rows
    for d, r in zip(datasets, rows):
        got = out / os.path.basename(d) / "RESULT.json"
        assert r["result"] == str(got)
        assert _without_timing(got) == _without_timing(singles[d]), d
        assert r["cause"] == json.loads(got.read_text())["cause"]
    # the tasks ran in Dask worker processes, not here, and the lab started its own
    # simulation processes inside them (lab_workers=1 would fail in a daemonic worker)
    assert all(r["worker"].rsplit(":", 1)[1] != str(os.getpid()) for r in rows)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["format"] == "hill-rig-batch/1" and summary["engine"] == "dask"
    assert summary["lab_workers"] == 1 and [r["dataset"] for r in summary["datasets"]] == datasets
    assert all(r["lab_workers"] == 1 for r in rows)
    assert any("2 worker(s)" in ln for ln in lines)
    assert not any("profiler on" in ln for ln in lines)      # the LocalCluster's WORKER_CONFIG
    table = B.format_table(rows).splitlines()
    assert table[0].split() == ["dataset", "trials", "cause", "margin", "seconds", "result"]
    assert len(table) == 2 + len(datasets)


def test_a_failing_dataset_is_reported_and_the_others_still_run(datasets, tmp_path):
    bad = tmp_path / "empty_dataset"
    bad.mkdir()
    rows = B.analyze_many([str(bad), datasets[0]], tmp_path / "out", engine="local",
                          lab_workers=0, effort=EFFORT)
    assert rows[0]["error"] and rows[0]["cause"] is None
    assert rows[1]["error"] is None and (tmp_path / "out" / os.path.basename(datasets[0]) / "RESULT.json").is_file()
    # one thread, no child processes: its CPU time cannot exceed its wall time
    assert 0 < rows[1]["cpu_s"] <= rows[1]["seconds"] + 0.02
    assert not (tmp_path / "out" / "empty_dataset" / "RESULT.json").exists()
    assert "FAILED" in B.format_table(rows)


def test_bad_batch_requests_are_refused_before_anything_runs(datasets, tmp_path):
    with pytest.raises(ValueError, match="engine = 'ray'; allowed: local, dask"):
        B.Engine("ray")
    with pytest.raises(ValueError, match="--address needs --engine dask"):
        B.Engine("local", address="tcp://127.0.0.1:8786")
    with pytest.raises(FileNotFoundError, match="no_such_dir"):
        B.analyze_many([datasets[0], str(tmp_path / "no_such_dir")], tmp_path / "o")
    twin = tmp_path / "x" / os.path.basename(datasets[0])
    twin.mkdir(parents=True)
    with pytest.raises(ValueError, match="the same name"):
        B.analyze_many([datasets[0], str(twin)], tmp_path / "o")
    with pytest.raises(ValueError, match="set per dataset"):
        B.analyze_many(datasets, tmp_path / "o", json_path="R.json")
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_daemonic_or_mismatched_workers_are_refused():
    import hill_rig_ros
    eng = B.Engine("dask", address="tcp://127.0.0.1:1", lab_workers=2)   # never started: only the checks
    eng.workers = {"tcp://w1": {"version": hill_rig_ros.__version__, "daemon": True, "cpus": 2,
                                "host": "h1"}}
    with pytest.raises(RuntimeError, match="DASK_DISTRIBUTED__WORKER__DAEMON=False"):
        eng._check_workers()
    eng.lab_workers = None  # chosen by the engine: 0 for a daemonic worker
    eng._check_workers()
    eng._resolve_lab_workers()
    assert eng.lab_workers_by_host == {"h1": 0}
    eng.lab_workers = 0  # simulating inside the task needs no child processes
    eng._check_workers()
    eng.workers["tcp://w1"]["version"] = "0.0.0-other"
    with pytest.raises(RuntimeError, match="same version on every worker"):
        eng._check_workers()


def test_the_documented_worker_environment_is_the_engines_worker_config():
    # read back by Dask's own parser of DASK_* variables, as `dask worker` reads them
    import dask
    parsed = dask.config.collect_env(B.WORKER_ENV)
    for key, value in B.WORKER_CONFIG.items():
        assert dask.config.get(key, config=parsed) == value, key
    assert len(B.WORKER_ENV) == len(B.WORKER_CONFIG)


def test_lab_workers_per_task_divide_the_cores_and_never_nest_one_child():
    # one slot per core: simulate inside the task (a single child only adds round trips)
    assert B.auto_lab_workers(cpus=2, slots=2, daemonic=False) == 0
    assert B.auto_lab_workers(cpus=8, slots=8, daemonic=False) == 0
    assert B.auto_lab_workers(cpus=3, slots=2, daemonic=False) == 0
    # spare cores: the task's own simulation processes use them (the lab's cap is 4)
    assert B.auto_lab_workers(cpus=8, slots=2, daemonic=False) == 4
    assert B.auto_lab_workers(cpus=16, slots=2, daemonic=False) == 4
    assert B.auto_lab_workers(cpus=6, slots=2, daemonic=False) == 3
    # a daemonic worker may not start children
    assert B.auto_lab_workers(cpus=8, slots=2, daemonic=True) == 0
    import hill_rig_ros
    eng = B.Engine("dask", address="tcp://127.0.0.1:1")   # never started: only the rule
    v = hill_rig_ros.__version__
    eng.workers = {"tcp://a1": dict(version=v, daemon=False, cpus=8, host="a", nthreads=1),
                   "tcp://a2": dict(version=v, daemon=False, cpus=8, host="a", nthreads=1),
                   "tcp://b1": dict(version=v, daemon=False, cpus=2, host="b", nthreads=2)}
    eng._resolve_lab_workers()
    assert eng.lab_workers_by_host == {"a": 4, "b": 0} and eng.n_slots == 4
    assert eng.lab_workers_summary() == {"a": 4, "b": 0}
    job = B.AnalysisJob("d", "r", lab_workers={socket.gethostname(): 3})
    assert B._job_lab_workers(job) == 3
    assert B._job_lab_workers(B.AnalysisJob("d", "r", lab_workers={"elsewhere": 3})) == 0
    eng.lab_workers = 2                                   # given: the same everywhere
    eng._resolve_lab_workers()
    assert eng.lab_workers_summary() == 2


def test_cli_options_of_the_batch():
    p = argparse.ArgumentParser()
    p.add_argument("dataset", nargs="+")
    p.add_argument("--json")
    p.add_argument("--report")
    p.add_argument("--workers", type=int)
    p.add_argument("--quiet", action="store_true")
    B.add_arguments(p)
    a = p.parse_args(["d1", "d2", "--out", "o", "--engine", "dask", "--address", "tcp://h:8786"])
    assert B.is_batch(a) and a.engine == "dask" and a.address == "tcp://h:8786"
    assert not B.is_batch(p.parse_args(["d1"]))
    with pytest.raises(ValueError, match="need --out"):
        B.run_cli(p.parse_args(["d1", "d2"]), {})
    with pytest.raises(ValueError, match="use --reports"):
        B.run_cli(p.parse_args(["d1", "d2", "--out", "o", "--report", "r"]), {})


def test_hill_rig_analyze_hands_several_datasets_to_the_batch(monkeypatch, tmp_path, capsys):
    from hill_rig_ros.cli import build_parser
    seen = {}

    def fake(datasets, out_dir, **kw):
        seen.update(datasets=list(datasets), out_dir=out_dir, **kw)
        return [{"dataset": d, "result": f"{out_dir}/x/RESULT.json", "cause": "none", "margin": 1.0,
                 "n_trials": 3, "seconds": 1.0, "worker": "h:1", "error": None} for d in datasets]

    monkeypatch.setattr(B, "analyze_many", fake)
    args = build_parser().parse_args(
        ["analyze", "d1", "d2", "--out", str(tmp_path), "--engine", "dask", "--address", "tcp://h:8786",
         "--workers", "2", "--effort", "fast", "--free", "F_max_N,A_rel0", "--quiet"])
    assert args.func(args) == 0
    assert seen["datasets"] == ["d1", "d2"] and seen["engine"] == "dask"
    assert seen["address"] == "tcp://h:8786" and seen["lab_workers"] == 2
    assert seen["effort"] == "fast" and seen["free"] == ["F_max_N", "A_rel0"]
    assert "json_path" not in seen and "workers" not in seen
    out = capsys.readouterr().out
    assert out.splitlines()[0].split()[:3] == ["dataset", "trials", "cause"]
    # one dataset without batch options: the single run, not the batch
    single = build_parser().parse_args(["analyze", "d1", "--json", "R.json"])
    assert not B.is_batch(single) and single.dataset == ["d1"]
    # an engine that cannot start is a clear error (exit 2), not a traceback
    monkeypatch.setattr(B, "analyze_many", lambda *a, **k: (_ for _ in ()).throw(
        ImportError("--engine dask needs Dask distributed")))
    assert args.func(args) == 2
    assert "needs Dask distributed" in capsys.readouterr().err
