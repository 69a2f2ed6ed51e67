"""What the two batch tests share (test_batch.py, test_batch_cluster.py): the smallest
optimiser budget through every stage, and a 3-trial protocol."""
from hill_rig_ros.protocol import parse_protocol

EFFORT = dict(base_nfev=2, screen_nfev=1, refine_nfev=1, top=1, n_draws=1, loo_iter=1, screen_starts=1, polish_nfev=1,
              extend_top=1, restarts=1, restart_nfev=1)


def three_trial_protocol(name: str):
    """3 trials: isometric at l_m0, concentric at 100 and 1000 g from 0.97 l_m0."""
    return parse_protocol({
        "format": "hill-rig-protocol/1", "name": name,
        "timing": {"isometric": {"stim_on_s": 0.05, "stim_duration_s": 0.3, "duration_s": 0.4},
                   "concentric": {"stim_on_s": 0.0, "stim_duration_s": 1.0, "duration_s": 0.3}},
        "series": [{"mode": "isometric", "lengths_rel": [1.0]},
                   {"mode": "concentric", "length_rel": 0.97, "loads_kg": [0.1, 1.0]}]}, l_m0_m=0.0615)
