"""What the lab's fit needs of a measurement: the ``Observation`` protocol.

The lab fits, ranks and judges a list of observations, whatever was measured. Two kinds
implement the protocol: a recorded trial (``data.LabTrial``: encoder position or
transducer force sample by sample) and a measured curve (``curves_observation.LabCurve``:
a digitized figure of a paper: velocity since lift-off, force against time, velocity
along a quick release's force path). A dataset may hold both; they go through the same
pipeline (``pipeline.run``) and only their features, findings and figures differ
(``trial_kind``, ``curve_kind``).

What the simulator, the fit, the noise bookkeeping and the leave-one-group-out folds use
of an observation is exactly this protocol:

- ``name`` (unique in the dataset) and ``group`` (the leave-one-out group: one load, its
  concentric and quick-release observations together, or one isometric length);
- ``condition``: a ``data.Condition``, what the core must simulate (observations with
  equal conditions share one simulation);
- ``mode``: "concentric", "quick_release" or "isometric" (per-trial nuisances act by mode);
- ``channel``: the noise channel (one SD per channel, e.g. "position", "force",
  "curve force_time"), ``sigma`` the SD the residuals are divided by and ``noise_floor``
  the SD below which no estimate goes (channel units);
- ``residual_index`` (its size is the number of residuals) and
  ``model_minus_data(prediction)`` (channel units) for a ``simulate.Prediction`` of its
  condition; ``prediction_samples``: the samples of the prediction's measured channel
  (``Prediction.measured``) that ``model_minus_data`` reads, or None when it reads the
  whole prediction (then a Jacobian's workers send all of it, ``simulate.lean_reply``);
- ``figure`` and ``figure_unit``: the figure its held-out error is pooled in (e.g.
  "concentric velocity", "curve force_time") and that error's unit, so that RESULT.json
  states held-out errors by figure with the same keys for every kind.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Observation"]


@runtime_checkable
class Observation(Protocol):
    """One measurement the lab fits (module docstring: what each member means)."""

    name: str

    @property
    def group(self) -> str: ...

    @property
    def condition(self): ...

    @property
    def mode(self): ...

    @property
    def channel(self) -> str: ...

    @property
    def sigma(self) -> float: ...

    @property
    def noise_floor(self) -> float: ...

    @property
    def figure(self) -> str: ...

    @property
    def figure_unit(self) -> str: ...

    residual_index: np.ndarray

    @property
    def prediction_samples(self) -> np.ndarray | None: ...

    def model_minus_data(self, pred) -> np.ndarray: ...
