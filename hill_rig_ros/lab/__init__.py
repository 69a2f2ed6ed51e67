"""The model lab: show what a Hill-type MTC model gets wrong, name the cause, extend the
model and measure the gain (docs/model-lab.md).

features    features the paper reasons with (eigenoscillation, lift-off, plateau, ...)
mechanisms  parameter space and the library of candidate mechanisms (one entry each)
data        the lab's view of a recorded dataset (never the "simulation" block)
simulate    model predictions of the measured signals through the core
identify    joint least-squares fit, Gauss-Newton uncertainty, identifiability
select      screening, refinement and leave-one-group-out ranking of the candidates
diagnose    the paper's features, data against model, with SDs; findings in words
api         analyze(): the whole chain; report: Markdown + PNG; cli: hill-rig subcommands
dataset     simulated protocol datasets with a hidden mechanism

No ROS import anywhere in this package. ``from hill_rig_ros.lab import analyze`` is the
Python API (``hill_rig_ros.lab.api.analyze``), imported on first use.
"""

__all__ = ["analyze"]


def analyze(*args, **kwargs):
    """``hill_rig_ros.lab.api.analyze`` (see there)."""
    from .api import analyze as _analyze
    return _analyze(*args, **kwargs)
