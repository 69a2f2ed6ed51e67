"""The paper's story end to end (`hill-rig main`, the README's main command).

1. The virtual rig, with Table 2 and force-dependent serial damping as the truth nobody
   tells the lab, runs the paper's 48-trial protocol (Sect. 2.1.2) — through ROS (rig
   node + experiment client, as fast as possible on sim time) when rclpy is available,
   else offline through the same core.
2. The model lab starts from the standard Hill model (no extra damping), shows the
   eigenoscillation it predicts, names the missing mechanism, extends the model and
   reports the held-out gain, with figures.

Outputs under OUT: dataset/ (the recorded trials), figures/, RESULT.json, report/.
"""
from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path

from .model import Variant, load_config

TRUTH = Variant.SERIAL_DAMPING_FORCE_DEPENDENT


def _say(msg: str) -> None:
    print(f"[hill-rig main] {msg}", flush=True)


def _acquire_offline(dataset: Path, params: str | None, seed: int) -> None:
    from .sim import paper_trials, simulate_and_record
    config = load_config(params)
    trials = paper_trials(config)

    def progress(i, n, name):
        print(f"  trial {i:2d} of {n}: {name}", flush=True)

    simulate_and_record(dataset, trials, config, variant=TRUTH, seed=seed, progress=progress)


def _acquire_through_ros(dataset: Path, params: str | None, seed: int) -> bool:
    """Run the protocol through the rig node and the experiment client; False if ROS is unavailable."""
    try:
        from .nodes.experiment_client import run_protocol_through_ros
    except ImportError as exc:
        _say(f"ROS path unavailable ({exc}); simulating the protocol offline instead")
        return False
    run_protocol_through_ros(dataset, params=params, variant=TRUTH.value, seed=seed)
    return True


def run_story(out: Path, *, params: str | None = None, seed: int = 0, use_ros: bool = True) -> int:
    t0 = time.perf_counter()
    out = Path(out)
    dataset = out / "dataset"
    if dataset.exists():
        shutil.rmtree(dataset)
    dataset.mkdir(parents=True)
    _say(f"1/3 the rig runs the paper's protocol (truth: Table 2 + {TRUTH.value}) -> {dataset}")
    if not (use_ros and _acquire_through_ros(dataset, params, seed)):
        _acquire_offline(dataset, params, seed)
    _say(f"    protocol recorded in {time.perf_counter() - t0:.1f} s")

    _say("2/3 figures of the recorded data (Figs. 5-7)")
    from .figures import protocol_figures
    for f in protocol_figures(dataset, out / "figures"):
        print(f"  {f}")

    _say("3/3 the model lab: identify the standard Hill model, find what it gets wrong, extend it")
    try:
        from .lab.api import analyze
    except ImportError as exc:
        _say(f"model lab unavailable ({exc})")
        return 1
    result = analyze(dataset, params=params, json_path=out / "RESULT.json", report_dir=out / "report",
                     progress="bar")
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
