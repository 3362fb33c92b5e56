"""KITTI-layout data: the reader, the LightningDataModule and the augmentation (the synthetic
generator lives in :mod:`fusionvo.data.synthetic`).

Names are imported on first use, so ``import fusionvo.data.synthetic`` (the generator, NumPy only)
does not pay for importing torch, kornia and Lightning.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__all__ = [
    "KITTI_SPLITS",
    "AugmentConfig",
    "FrameReader",
    "KittiOdometryDataModule",
    "KittiSequence",
    "PairDataset",
    "ResumableDataLoader",
    "SnippetDataset",
    "SnippetSampler",
    "apply_color_jitter",
    "build_pyramid",
    "finish_train_batch",
    "flip_intrinsics",
    "load_sequence",
    "read_calib_p2",
    "read_png_header",
    "read_poses",
    "scale_intrinsics",
]
_AUGMENT = ("AugmentConfig", "apply_color_jitter", "build_pyramid", "flip_intrinsics")
_DATAMODULE = ("KITTI_SPLITS", "KittiOdometryDataModule", "ResumableDataLoader", "SnippetSampler", "finish_train_batch")
_MODULE_OF = {
    name: "fusionvo.data." + ("augment" if name in _AUGMENT else "datamodule" if name in _DATAMODULE else "kitti")
    for name in __all__
}

if TYPE_CHECKING:
    from fusionvo.data.augment import AugmentConfig, apply_color_jitter, build_pyramid, flip_intrinsics
    from fusionvo.data.datamodule import (
        KITTI_SPLITS,
        KittiOdometryDataModule,
        ResumableDataLoader,
        SnippetSampler,
        finish_train_batch,
    )
    from fusionvo.data.kitti import (
        FrameReader,
        KittiSequence,
        PairDataset,
        SnippetDataset,
        load_sequence,
        read_calib_p2,
        read_png_header,
        read_poses,
        scale_intrinsics,
    )


def __getattr__(name: str) -> Any:
    if name not in _MODULE_OF:
        raise AttributeError(f"module 'fusionvo.data' has no attribute {name!r}")
    value = getattr(importlib.import_module(_MODULE_OF[name]), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
