"""Figures of a recorded dataset like the paper's Figs. 5-7 (matplotlib, Agg backend).

Velocities are estimated from the encoder counts with the project's smoothing
(``hill_rig_ros.analysis.smoothing``), as the paper did; the true states are not used.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .model import Mode


def _smooth(trial):
    """Encoder position smoothed as the paper did (the release is an onset with free acceleration)."""
    from .analysis.smoothing import smooth_record
    onset = trial.release_time_s if trial.mode == Mode.QUICK_RELEASE else None
    return smooth_record(trial.time_s, trial.position_m, onset_s=onset)


def _velocity(trial) -> tuple[np.ndarray, np.ndarray]:
    """Time (s) and MTC shortening velocity (m/s, > 0 shortening) from the encoder."""
    return trial.time_s, np.asarray(_smooth(trial).velocity_m_per_s)


def _finish(plt, fig, ax, path: Path, xlabel: str, ylabel: str, title: str, legend_size: int) -> Path:
    """Label, save (PNG, 120 dpi) and close one figure; returns its path."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=legend_size, ncol=3)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _one_per_load(trials, mode: Mode):
    """The first trial of ``mode`` at each load, in the dataset's order (one line per load)."""
    seen = set()
    for tr in trials:
        if tr.mode == mode and tr.load_kg not in seen:
            seen.add(tr.load_kg)
            yield tr


def protocol_figures(dataset_dir: str | Path, out_dir: str | Path) -> list[Path]:
    """Draw velocity-time (Fig. 6), force-velocity (Fig. 5) and isometric force-time (Fig. 7)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from .io.recording import read_dataset

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    trials = read_dataset(dataset_dir)
    paths = []

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for tr in _one_per_load(trials, Mode.CONCENTRIC):
        t, v = _velocity(tr)
        moving = np.nonzero(tr.encoder_counts > 0)[0]
        if not len(moving):
            continue
        t0 = t[moving[0]]
        sel = (t >= t0 - 0.01) & (t <= t0 + 0.16)
        ax.plot((t[sel] - t0) * 1e3, v[sel], label=f"{tr.load_kg * 1e3:.0f} g")
    paths.append(_finish(plt, fig, ax, out / "fig6_concentric_velocity.png", "time since lift-off (ms)", "MTC shortening velocity (m/s)", "Concentric contractions (cf. Fig. 6)",
                         legend_size=7))

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for tr in _one_per_load(trials, Mode.QUICK_RELEASE):
        sm = _smooth(tr)
        t, v = tr.time_s, np.asarray(sm.velocity_m_per_s)
        force = np.asarray(sm.force_N(tr.load_kg))   # m (g + a), valid while the load moves
        # as in Fig. 5: from just after the release to a little beyond the maximum velocity
        win = (t >= tr.release_time_s) & (t <= tr.release_time_s + 0.1)
        t_peak = t[win][np.argmax(v[win])]
        after = (t >= tr.release_time_s + 0.002) & (t <= t_peak + 0.01)
        ax.plot(v[after], force[after], label=f"{tr.load_kg * 1e3:.0f} g")
    paths.append(_finish(plt, fig, ax, out / "fig5_quick_release_force_velocity.png", "MTC shortening velocity (m/s)", "MTC force m (g + a) (N)", "Quick release (cf. Fig. 5)",
                         legend_size=7))

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for tr in trials:
        if tr.mode != Mode.ISOMETRIC or tr.force_N is None:
            continue
        ax.plot(tr.time_s, tr.force_N, lw=0.8, label=f"{tr.mtc_length_m * 1e3:.1f} mm")
    paths.append(_finish(plt, fig, ax, out / "fig7_isometric_force.png", "time (s)", "transducer force (N)", "Isometric contractions (cf. Fig. 7)",
                         legend_size=6))
    return paths
