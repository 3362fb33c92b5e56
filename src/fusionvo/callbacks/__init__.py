"""Lightning callbacks of a training run (``conf/callbacks/``).

* :mod:`.training`: atomic checkpoints (:class:`AtomicModelCheckpoint`, the resume point
  :class:`LastCheckpoint`), RNG state, the non-finite-loss guard, and the stop on Ctrl-C or SIGTERM
  (:func:`stop_on_signal`, :class:`TrainingInterrupted`).
* :mod:`.averaging`: :class:`WeightAveraging`, the EMA of the weights that are validated and tested
  (the system attaches it when ``model.ema_decay`` is set).
* :mod:`.outputs`: :class:`ImagePanels` (dashboard images and trajectory plots) and
  :class:`RunOutputs` (trajectories, plots and γ histograms in the run directory).
"""

from fusionvo.callbacks.averaging import WeightAveraging
from fusionvo.callbacks.outputs import ImagePanels, RunOutputs
from fusionvo.callbacks.training import (
           AtomicModelCheckpoint,
           LastCheckpoint,
           NonFiniteLossError,
           NonFiniteLossGuard,
           RNGStateCallback,
           TrainingInterrupted,
           stop_on_signal,
)

__all__ = ["AtomicModelCheckpoint", "ImagePanels", "LastCheckpoint", "NonFiniteLossError", "NonFiniteLossGuard",
           "RNGStateCallback", "RunOutputs", "TrainingInterrupted", "WeightAveraging", "stop_on_signal"]
