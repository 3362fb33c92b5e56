"""Synthetic KITTI-format driving sequences: the embedded default dataset.

A procedural street (road with lane markings and kerbs, facades, parked cars, poles, trees) ray cast
along a KITTI-like trajectory, written in the KITTI odometry layout with ground-truth depth::

    from fusionvo.data.synthetic import SyntheticConfig, ensure_synthetic_dataset
    root = ensure_synthetic_dataset(SyntheticConfig(), "data/synthetic")

or ``python -m fusionvo.data.synthetic out=data/synthetic height=96 width=320``.
"""

from .config import GENERATOR_VERSION, SyntheticConfig, dataset_fingerprint, intrinsics, split_names
from .trajectory import Trajectory, generate_trajectory
from .writer import ensure_synthetic_dataset, generate_dataset, read_fingerprint

__all__ = [
    "GENERATOR_VERSION",
    "SyntheticConfig",
    "Trajectory",
    "dataset_fingerprint",
    "ensure_synthetic_dataset",
    "generate_dataset",
    "generate_trajectory",
    "intrinsics",
    "read_fingerprint",
    "split_names",
]
