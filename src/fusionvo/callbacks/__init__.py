"""Lightning callbacks of a training run (``conf/callbacks/``).

* :mod:`.training`: the resume point (:class:`LastCheckpoint`), RNG state, the non-finite-loss guard.
* :mod:`.averaging`: :class:`WeightAveraging`, the EMA of the weights that are validated and tested
  (the system attaches it when ``model.ema_decay`` is set).
* :mod:`.outputs`: :class:`ImagePanels` (dashboard images and trajectory plots) and
  :class:`RunOutputs` (trajectories, plots and γ histograms in the run directory).
"""

from fusionvo.callbacks.averaging import WeightAveraging
from fusionvo.callbacks.outputs import ImagePanels, RunOutputs
from fusionvo.callbacks.training import (
           LastCheckpoint,
           NonFiniteLossError,
           NonFiniteLossGuard,
           RNGStateCallback,
)

__all__ = ["ImagePanels", "LastCheckpoint", "NonFiniteLossError", "NonFiniteLossGuard", "RNGStateCallback",
           "RunOutputs", "WeightAveraging"]
