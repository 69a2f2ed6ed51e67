"""The model lab: show what a Hill-type MTC model gets wrong, name the cause, extend the
model and measure the gain (docs/model-lab.md).

features    features the paper reasons with (eigenoscillation, lift-off, plateau, ...)
mechanisms  parameter space and the library of candidate mechanisms (one entry each)
data        the lab's view of a recorded dataset (never the "simulation" block)
simulate    model predictions of the measured signals through the core
identify    joint least-squares fit, Gauss-Newton uncertainty, identifiability
select      screening, refinement and leave-one-group-out ranking of the candidates
dataset     simulated protocol datasets with a hidden mechanism

No ROS import anywhere in this package.
"""
