"""The paper's story end to end (`hill-rig main`, the README's main command).

1. The virtual rig, with Table 2 and force-dependent serial damping as the truth nobody
   tells the lab, runs the paper's 48-trial protocol (Sect. 2.1.2) — through ROS (rig
   node + experiment client, as fast as possible on sim time) when rclpy is installed,
   else (or with ``--offline``) offline through the same acquisition layer
   (``hill_rig_ros.protocol``), which gives byte-identical trial files.
2. The model lab starts from the standard Hill model (no extra damping), shows the
   eigenoscillation it predicts, names the missing mechanism, extends the model and
   reports the held-out gain, with figures.

Outputs under OUT: dataset/ (the recorded trials), figures/, RESULT.json, report/.
"""
from __future__ import annotations

import importlib.util
import shutil
import sys
import time
from pathlib import Path

from .figures import protocol_figures
from .lab.api import analyze
from .model import Variant, load_config
from .protocol import load_protocol, run_offline

TRUTH = Variant.SERIAL_DAMPING_FORCE_DEPENDENT


def _say(msg: str) -> None:
    print(f"[hill-rig main] {msg}", flush=True)


def _ros_available() -> bool:
    """rclpy is installed (the [ros] extra); our own modules are imported plainly, so a
    bug in them raises instead of looking like a missing ROS."""
    return importlib.util.find_spec("rclpy") is not None


def _acquire(dataset: Path, params: str | None, seed: int, protocol: str | None, use_ros: bool) -> None:
    """Record the protocol through ROS (rig node + experiment client, sim time) or
    offline; both give byte-identical trial files for the same seed."""
    if use_ros and not _ros_available():
        _say("rclpy is not installed (pip install .[ros]); simulating the protocol offline instead")
        use_ros = False
    if use_ros:
        from .nodes.experiment_client import run_protocol_through_ros
        run_protocol_through_ros(dataset, params=params, variant=TRUTH.value, seed=seed, protocol=protocol)
        return
    config = load_config(params)
    proto = load_protocol(protocol, l_m0_m=config.rig.l_m0_m)
    _say(f"    {proto.name}: {proto.n_trials} trials, offline (the core's 1 ms stepping, no ROS)")

    def progress(spec, name):
        print(f"  trial {spec.index:2d} of {spec.n_trials}: {name}", flush=True)

    run_offline(proto, dataset, config, variant=TRUTH, seed=seed, progress=progress)


def run_story(out: Path, *, params: str | None = None, seed: int = 0, use_ros: bool = True,
              protocol: str | None = None, effort: str = "thorough") -> int:
    t0 = time.perf_counter()
    out = Path(out)
    dataset = out / "dataset"
    if dataset.exists():
        shutil.rmtree(dataset)
    dataset.mkdir(parents=True)
    _say(f"1/3 the rig runs the protocol (truth: Table 2 + {TRUTH.value}) -> {dataset}")
    _acquire(dataset, params, seed, protocol, use_ros)
    _say(f"    protocol recorded in {time.perf_counter() - t0:.1f} s")

    _say("2/3 figures of the recorded data (Figs. 5-7)")
    for f in protocol_figures(dataset, out / "figures"):
        print(f"  {f}")

    _say("3/3 the model lab: identify the standard Hill model, find what it gets wrong, extend it")
    result = analyze(dataset, params=params, json_path=out / "RESULT.json", report_dir=out / "report",
                     progress="bar", effort=effort)
    _say(f"cause named: {result['cause']} (margin {result.get('margin')})")
    gain = result.get("gain")
    if gain:
        def fmt(x):
            return "n/a" if x is None else f"{x:.4g}"
        _say("held-out gain: velocity RMSE {} -> {} m/s, force RMSE {} -> {} N".format(
            *(fmt(gain.get(k)) for k in ("velocity_rmse_base_m_per_s", "velocity_rmse_extended_m_per_s",
                                         "force_rmse_base_N", "force_rmse_extended_N"))))
    _say(f"wrote {out / 'RESULT.json'} and {out / 'report'} in {time.perf_counter() - t0:.1f} s")
    from .measured_story import run_measured_story  # the measured story: the paper's own experiment
    run_measured_story(out / "measured", params=params)
    return 0 if result["cause"] else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(run_story(Path(sys.argv[1] if len(sys.argv) > 1 else "results/story")))
