"""The batch against a Dask cluster started as separate processes (issue 19, item 4).

A user with a cluster starts ``dask scheduler`` on one machine and ``dask worker`` on the
others, then points the batch at the scheduler (``hill-rig analyze ... --engine dask
--address``; docs/cluster.md). Here the same console scripts of this venv run on
localhost: the scheduler on a free port (``--port 0``, its address read from
``--scheduler-file``), ``dask worker`` processes with single-threaded worker processes,
all in their own process groups and torn down (SIGTERM, then SIGKILL) whatever the
test's outcome. Should this process die before that, they end anyway: the kernel sends
them SIGTERM when it dies (Linux ``PR_SET_PDEATHSIG``), and their own time-outs end them
(``--idle-timeout`` of the scheduler, ``--death-timeout`` of the workers).

Reference: the lab on each dataset by itself, in this process (``workers=0``). Required:
each RESULT.json equal to it up to the timing block (the files it names, such as the
parameter file, equal in name and bytes: the workers import the installed copy, this
process the source tree),
every task run by one of the cluster's worker processes, the engine's choice of the
lab's processes per task (``auto_lab_workers``) as the workers report their cores, and
a worker started without the documented environment (``batch.WORKER_ENV``) refused when
the lab needs child processes and its profiler named. Two datasets of a 3-trial protocol and a minimal optimiser budget
keep it short; one cluster serves the whole test.
"""
import contextlib
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")
psutil = pytest.importorskip("psutil")

from batch_common import EFFORT, three_trial_protocol  # noqa: E402
from hill_rig_ros.lab import batch as B  # noqa: E402
from hill_rig_ros.lab.api import analyze  # noqa: E402
from hill_rig_ros.lab.dataset import make_dataset  # noqa: E402

pytestmark = pytest.mark.timeout(240)

HIDDEN = [("none", 11), ("parallel_damping", 12)]
START_TIMEOUT_S = 120.0      # a loaded machine: interpreters importing distributed and the lab


# runs the command given after it, once the kernel is asked to SIGTERM it when its parent
# (this test process) dies (Linux PR_SET_PDEATHSIG; kept across exec). A wrapper rather
# than a preexec_fn, which is unsafe in a process with threads (a Dask client has some)
_DIE_WITH_PARENT = ("import ctypes, os, signal, sys\n"
                    "try:\n    ctypes.CDLL(None).prctl(1, signal.SIGTERM)\n"
                    "except (OSError, AttributeError):\n    pass\n"
                    "os.execv(sys.argv[1], sys.argv[1:])\n")


def _stop(proc: subprocess.Popen) -> None:
    """End a process group started with start_new_session: SIGTERM (the nanny closes its
    workers), SIGKILL after a grace period."""
    for sig, grace in ((signal.SIGTERM, 30.0), (signal.SIGKILL, 10.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(grace)
            break
        except subprocess.TimeoutExpired:
            continue


def _group_alive(pgid: int) -> bool:
    def pgid_of(p):
        try:
            return os.getpgid(p.pid)
        except (ProcessLookupError, PermissionError):
            return None
    alive = []
    for p in psutil.process_iter():
        try:
            if pgid_of(p) == pgid and p.status() != psutil.STATUS_ZOMBIE:
                alive.append(p)
        except psutil.NoSuchProcess:
            continue
    return bool(alive)


class Cluster:
    """A ``dask scheduler`` of this venv on localhost and the ``dask worker`` commands
    started against it (:meth:`start_worker`)."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.dask_cli = Path(sys.executable).parent / "dask"
        assert self.dask_cli.is_file(), f"{self.dask_cli}: the 'cluster' extra installs Dask's console script"
        self.procs: list[subprocess.Popen] = []
        self._logs = []
        self.address = None
        # the environment of a user's shell: none of this test run's Dask settings
        self.env = {k: v for k, v in os.environ.items() if not k.startswith("DASK_")}

    def _start(self, name, argv, env):
        log = open(self.tmp / f"{name}.log", "wb")
        self._logs.append(log)
        p = subprocess.Popen([sys.executable, "-c", _DIE_WITH_PARENT, str(self.dask_cli), *argv],
                             stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             start_new_session=True, cwd=self.tmp, env=env)
        p.name = name
        self.procs.append(p)
        return p

    def log_text(self) -> str:
        return "\n".join(f"--- {f.name}\n" + Path(f.name).read_text(errors="replace")[-3000:] for f in self._logs)

    def start_scheduler(self) -> str:
        sched_file = self.tmp / "scheduler.json"
        sched = self._start("scheduler", ["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                          "--scheduler-file", str(sched_file), "--idle-timeout", "300"], self.env)
        deadline = time.monotonic() + START_TIMEOUT_S
        while self.address is None:
            assert sched.poll() is None, f"dask scheduler exited ({sched.returncode}):\n{self.log_text()}"
            assert time.monotonic() < deadline, f"no scheduler file after {START_TIMEOUT_S} s:\n{self.log_text()}"
            try:
                self.address = json.loads(sched_file.read_text())["address"]
            except (OSError, ValueError, KeyError):
                time.sleep(0.2)
        return self.address

    def start_worker(self, name: str, n: int, env: dict, total: int) -> subprocess.Popen:
        """``dask worker ADDRESS --nworkers n --nthreads 1`` with ``env`` added; returns
        when the scheduler has ``total`` workers."""
        p = self._start(name, ["worker", self.address, "--nworkers", str(n), "--nthreads", "1",
                               "--host", "127.0.0.1", "--no-dashboard", "--death-timeout", "60",
                               "--local-directory", str(self.tmp / f"{name}-space")], {**self.env, **env})
        with distributed.Client(self.address, timeout="60s") as c:
            try:
                c.wait_for_workers(total, timeout=START_TIMEOUT_S)
            except TimeoutError:
                pytest.fail(f"{total} workers did not connect in {START_TIMEOUT_S} s:\n{self.log_text()}")
        return p

    def stop(self) -> None:
        for p in reversed(self.procs):
            _stop(p)
        for f in self._logs:
            f.close()


@contextlib.contextmanager
def dask_cluster(tmp: Path):
    cl = Cluster(tmp)
    try:
        cl.start_scheduler()
        yield cl
    finally:
        cl.stop()


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("cluster-data")
    out = []
    for i, (mech, seed) in enumerate(HIDDEN):
        d = root / f"c{i}_{mech}"
        make_dataset(d, None if mech == "none" else mech, None, protocol=three_trial_protocol("cluster3"), seed=seed)
        out.append(str(d))
    return out


def _by_content(value):
    """Files named in a RESULT.json (the parameter file, the thresholds file, ...) by name
    and content: the workers read the installed copy, this process the source tree."""
    if isinstance(value, dict):
        return {k: _by_content(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_by_content(v) for v in value]
    if isinstance(value, str) and os.path.isabs(value) and os.path.isfile(value):
        return (os.path.basename(value), hashlib.sha256(Path(value).read_bytes()).hexdigest())
    return value


def _comparable(path):
    """RESULT.json without its timing block, the files it names by name and content."""
    doc = json.loads(Path(path).read_text())
    doc.pop("timing")
    return _by_content(doc)


def test_batch_on_a_scheduler_and_workers_started_as_separate_processes(datasets, tmp_path):
    singles = {}
    for d in datasets:
        singles[d] = tmp_path / "single" / os.path.basename(d) / "RESULT.json"
        analyze(d, effort=EFFORT, workers=0, json_path=singles[d])
    with dask_cluster(tmp_path) as cl:
        address = cl.address
        # workers as docs/cluster.md starts them: two single-threaded processes, with the
        # environment it gives (not daemonic, Dask's profiler off)
        assert B.WORKER_ENV["DASK_DISTRIBUTED__WORKER__DAEMON"] == "False"
        worker = cl.start_worker("worker", 2, B.WORKER_ENV, total=2)
        worker_pids = {c.pid for c in psutil.Process(worker.pid).children(recursive=True)}
        out = tmp_path / "batch"
        lines = []
        with B.Engine("dask", address=address) as eng:
            assert len(eng.workers) == 2 and eng.n_slots == 2
            assert not any(i["daemon"] or i["profiler"] for i in eng.workers.values())
            expected = B.auto_lab_workers(os.cpu_count() or 1, 2, daemonic=False)
            assert eng.lab_workers_by_host == {i["host"]: expected for i in eng.workers.values()}
            rows = B.analyze_many(datasets, out, engine=eng, log=lines.append, effort=EFFORT)
            assert eng.running                    # handed over running: still the caller's
        assert not [r for r in rows if r["error"]], rows
        for d, r in zip(datasets, rows):
            got = out / os.path.basename(d) / "RESULT.json"
            assert r["result"] == str(got) and r["lab_workers"] == expected
            assert _comparable(got) == _comparable(singles[d]), d
            pid = int(r["worker"].rsplit(":", 1)[1])
            assert pid in worker_pids and pid != os.getpid()
        summary = json.loads((out / "summary.json").read_text())
        assert summary["engine"] == "dask" and summary["address"] == address
        assert summary["startup_s"] > 0 and summary["warmup_s"] > 0
        head = [ln for ln in lines if f"dask {address}: 2 worker(s), 2 slot(s) on 1 host(s)" in ln]
        assert len(head) == 1 and "profiler on" not in head[0], lines

        # a task with the lab's own simulation process, a child of the worker process;
        # the engine is started by analyze_many, so analyze_many closes it
        nested = B.Engine("dask", address=address, lab_workers=1)
        one = B.analyze_many(datasets[:1], tmp_path / "nested", engine=nested, effort=EFFORT)
        assert not nested.running
        assert one[0]["error"] is None and one[0]["lab_workers"] == 1, one
        assert _comparable(tmp_path / "nested" / os.path.basename(datasets[0]) / "RESULT.json") == \
            _comparable(singles[datasets[0]])

        # a worker started as Dask starts it by default: daemonic processes
        cl.start_worker("daemonic", 1, {}, total=3)
        with pytest.raises(RuntimeError, match="is a daemonic process.*DASK_DISTRIBUTED__WORKER__DAEMON=False"):
            B.Engine("dask", address=address, lab_workers=2).start()
        with B.Engine("dask", address=address) as eng:     # chosen by the engine: in the task
            assert sum(i["daemon"] for i in eng.workers.values()) == 1
            assert sum(i["profiler"] for i in eng.workers.values()) == 1
            assert eng.lab_workers_by_host == {i["host"]: 0 for i in eng.workers.values()}
            assert "profiler on in 1 worker(s)" in eng.describe()
        # the engines closed their clients only: the cluster runs until torn down
        assert all(p.poll() is None for p in cl.procs)
    for p in cl.procs:
        assert p.poll() is not None
        assert not _group_alive(p.pid), f"processes of {p.name} left running"
