"""The LightningDataModule over a KITTI-layout dataset (real KITTI odometry or the synthetic set).

Batches (docs/architecture.md, "data"):

* train: ``frames`` (B, 3, 3, H, W) un-jittered (t−1, t, t+1; flipped where ``flipped``); ``frames_aug``
  the network input; ``K`` (B, 3, 3); ``seq``; ``seq_id``; ``index``; ``pyramid`` (4 × (B, 3, 3, H/2^s, W/2^s));
  with a frozen depth net's cache ``disparities`` (per loss scale (B, 3, 1, H/2^s, W/2^s)).
  ``frames_aug`` and ``pyramid`` are added on the device by :meth:`KittiOdometryDataModule.on_after_batch_transfer`.
* val/test: ``frames`` (B, 2, 3, H, W) = (t, t+1); ``K``; ``seq``; ``seq_id``; ``index``;
  ``depth_gt`` (B, 1, H, W) when every sequence of the split has depth.

``seq_id`` is the position of ``seq`` in ``sequences(split)`` (sorted names).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from lightning.fabric.utilities.seed import pl_worker_init_function
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from fusionvo.data.augment import AugmentConfig, apply_color_jitter, build_pyramid
from fusionvo.data.kitti import FrameReader, PairDataset, SnippetDataset, check_root, load_sequence
from fusionvo.metrics.conditions import load_frame_conditions, load_sections
from fusionvo.schema import RULES

log = logging.getLogger(__name__)

SPLITS = ("train", "val", "test")
KITTI_SPLITS: dict[str, list[str]] = {
    "train": [f"{i:02d}" for i in range(9)],
    "val": [],
    "test": ["09", "10"],
}
CONDITIONS_FILE = "conditions.json"  # per sequence folder, written by the synthetic generator
MIN_FRAMES = {"train": 3, "val": 2, "test": 2}  # one snippet (t−1, t, t+1) / one pair (t, t+1)


def sequence_name(value: object) -> str:
    """Normalise a sequence given as int (9) or string ("9", "09") to KITTI's two-digit name."""
    text = str(value).strip()
    if isinstance(value, bool) or not text:
        raise ValueError(f"sequence name {value!r}: expected a KITTI sequence number such as 9 or '09'")
    return f"{int(text):02d}" if text.isdigit() else text


def sequence_names(values: Iterable[object] | None, key: str) -> list[str] | None:
    """Normalise a configured list of sequences (None = use the default for the split)."""
    if values is None:
        return None
    if isinstance(values, (str, int)):
        raise ValueError(f"{key}={values!r}: expected a list of sequences, e.g. ['09', '10']")
    return [sequence_name(v) for v in values]


def finish_train_batch(batch: dict, num_scales: int = 4) -> dict:
    """Add ``frames_aug`` (colour-jittered network input) and ``pyramid`` to a collated train batch.

    Lightning calls this through :meth:`KittiOdometryDataModule.on_after_batch_transfer` on the
    device; call it yourself when iterating ``train_dataloader()`` without a Trainer.
    """
    batch["frames_aug"] = apply_color_jitter(batch["frames"], batch["color_jitter"], batch["jitter_order"])
    batch["pyramid"] = build_pyramid(batch["frames"], num_scales)
    return batch


class SnippetSampler(DistributedSampler):
    """Training order as a function of ``(seed, epoch)`` only, resumable mid-epoch.

    Yields ``(index, epoch)`` keys so :class:`~fusionvo.data.kitti.SnippetDataset` can draw each
    snippet's augmentation from ``(seed, epoch, index)``. A :class:`DistributedSampler` (one shard
    per rank), so Lightning calls :meth:`set_epoch` and leaves it in place under DDP.
    ``consumed`` counts this epoch's samples handed to the model (the DataModule updates it in
    ``on_after_batch_transfer``, i.e. after the loader's prefetching); it is what a checkpoint stores.
    """

    def __init__(self, dataset: Dataset, seed: int, shuffle: bool = True, num_replicas: int = 1, rank: int = 0):
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=shuffle, seed=seed, drop_last=False)
        self.consumed = 0
        self._resume_at = 0

    def __iter__(self) -> Iterator[tuple[int, int]]:  # type: ignore[override]
        indices = list(super().__iter__())
        start, self._resume_at = self._resume_at, 0
        self.consumed = start
        epoch = self.epoch
        return iter([(index, epoch) for index in indices[start:]])

    def state_dict(self) -> dict[str, int]:
        return {"epoch": self.epoch, "consumed": self.consumed}

    def load_state_dict(self, state: Mapping[str, int]) -> None:
        epoch, consumed = int(state["epoch"]), int(state["consumed"])
        if consumed >= self.num_samples:  # saved at the end of an epoch: continue with the next one
            epoch, consumed = epoch + 1, 0
        self.set_epoch(epoch)
        self._resume_at = consumed


class ResumableDataLoader(DataLoader):
    """A DataLoader whose position Lightning saves in checkpoints (its ``_Stateful`` protocol)."""

    def state_dict(self) -> dict[str, int]:
        return self.sampler.state_dict()  # type: ignore[union-attr]

    def load_state_dict(self, state: Mapping[str, int]) -> None:
        self.sampler.load_state_dict(state)  # type: ignore[union-attr]


def _init_worker(worker_id: int, rank: int) -> None:
    # Our augmentation does not use the workers' RNGs (see SnippetSampler); seed them anyway as
    # Lightning would after seed_everything(workers=True), for user code that does.
    # (No cv2.setNumThreads here: after a fork it deadlocks once the parent has used OpenCV's pool.)
    if int(os.environ.get("PL_SEED_WORKERS", 0)):
        pl_worker_init_function(worker_id, rank=rank)
    # Ctrl-C / SIGTERM to the process group is the trainer's to handle (a last save, then stop): a
    # worker killed by it first would end the fit without that save
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


class KittiOdometryDataModule(L.LightningDataModule):
    """KITTI odometry layout → train snippets and val/test pairs.

    Args:
        root: dataset root holding ``sequences/`` and ``poses/``.
        height, width: network input size (divisible by 32); frames are resized to it and K scaled.
        batch_size: training batch size; ``eval_batch_size`` (default: the same) for val/test.
        num_workers: DataLoader worker processes.
        train_sequences, val_sequences, test_sequences: sequence names or numbers. ``None`` takes
            ``<root>/splits.json`` when the dataset has one (the synthetic set), else KITTI's
            default (train 00–08, no validation, test 09–10).
        augment: :class:`~fusionvo.data.augment.AugmentConfig` or a mapping of its fields.
        num_scales: pyramid levels built per train batch.
        cache_images: decode and resize every frame once in ``setup()`` and keep them in memory
            (uint8, shared with forked workers) instead of decoding PNGs on every read.
        load_depth: put ``depth_gt`` in val/test batches when the split's sequences have depth.
        train_depth: put ``depth_gt`` of the three frames in training snippets too (needed by
            ``fusion.depth_source=ground_truth``; an error when a train sequence has no depth).
        frame_stride: training snippets are (t−s, t, t+s) with ``s`` this (1: consecutive frames).
        seed: seed of the training order and augmentation; ``None`` follows
            ``seed_everything`` (``PL_GLOBAL_SEED``), else 0.
        pin_memory: DataLoader pinning; ``None`` pins when CUDA is available.
        synthetic: a :class:`~fusionvo.data.synthetic.SyntheticConfig` (or mapping): ``prepare_data()``
            then generates that set into ``root`` unless ``root/fingerprint.txt`` already matches it.
    """

    def __init__(
        self,
        root: str | Path,
        height: int = 192,
        width: int = 640,
        batch_size: int = 8,
        num_workers: int = 2,
        train_sequences: Iterable[object] | None = None,
        val_sequences: Iterable[object] | None = None,
        test_sequences: Iterable[object] | None = None,
        augment: AugmentConfig | Mapping[str, Any] | None = None,
        num_scales: int = 4,
        cache_images: bool = False,
        load_depth: bool = True,
        seed: int | None = None,
        pin_memory: bool | None = None,
        eval_batch_size: int | None = None,
        synthetic: Any = None,
        train_depth: bool = False,
        frame_stride: int = 1,
    ) -> None:
        super().__init__()
        for key, value in (("height", height), ("width", width)):
            RULES[f"data.{key}"](value)
        for key, value in (("batch_size", batch_size), ("eval_batch_size", eval_batch_size),
                           ("num_workers", num_workers), ("num_scales", num_scales), ("frame_stride", frame_stride)):
            RULES[f"data.{key}"](value)
        self.root = Path(root)
        self.size = (height, width)
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size or batch_size
        self.num_workers = num_workers
        self.augment = AugmentConfig.from_mapping(augment)
        self.num_scales = num_scales
        self.cache_images = cache_images
        self.load_depth = load_depth
        self.train_depth = bool(train_depth)
        self.frame_stride = frame_stride
        self.seed = seed
        self.pin_memory = torch.cuda.is_available() if pin_memory is None else pin_memory
        self.synthetic = _synthetic_config(synthetic)
        # wall seconds spent in prepare_data and setup (generation, checks, caching): the run record keeps
        # them apart from the training time, since Lightning calls both inside fit
        self.data_seconds = 0.0
        self._configured = {
            "train": sequence_names(train_sequences, "data.train_sequences"),
            "val": sequence_names(val_sequences, "data.val_sequences"),
            "test": sequence_names(test_sequences, "data.test_sequences"),
        }
        if self.synthetic is None:
            check_root(self.root)  # cheap, and a wrong path should fail before anything else runs
        self._readers: dict[str, FrameReader] = {}  # by sequence name, shared between splits
        self._split_readers: dict[str, list[FrameReader]] = {}
        self._train_sampler: SnippetSampler | None = None
        # batch -> per scale (B, 3, 1, H/2^s, W/2^s) disparities of its snippets: a frozen depth net's
        # cache (fusionvo.controlled.attach_disparity_cache); None: the model computes them
        self.train_disparities: Callable[[dict], list[torch.Tensor]] | None = None

    # ----------------------------------------------------------------------------------- splits
    def split_names(self, split: str) -> list[str]:
        """The configured sequences of ``split`` (before short ones are skipped)."""
        if split not in SPLITS:
            raise ValueError(f"split={split!r}: expected one of {SPLITS}")
        configured = self._configured[split]
        if configured is not None:
            return list(configured)
        splits_file = self.root / "splits.json"
        if splits_file.is_file():
            return _read_splits(splits_file)[split]
        if self.synthetic is not None:  # not generated yet: the generator names its splits deterministically
            from fusionvo.data.synthetic import split_names

            return list(split_names(self.synthetic)[split])
        return list(KITTI_SPLITS[split])

    @property
    def val_is_test(self) -> bool:
        """Whether a validation sequence is also a test sequence (model selection on the test set)."""
        return bool(set(self.split_names("val")) & set(self.split_names("test")))

    def sequences(self, split: str) -> list[str]:
        """The sequences of ``split`` that are used (sorted; ``seq_id`` indexes this list)."""
        return [reader.sequence.name for reader in self._load_split(split)]

    def gt_poses(self, split: str) -> dict[str, np.ndarray]:
        """Ground-truth camera-to-world poses (N, 4, 4) of the split's sequences that have a poses file."""
        return {r.sequence.name: r.sequence.poses for r in self._load_split(split) if r.sequence.poses is not None}

    def frame_conditions(self, split: str) -> dict[str, np.ndarray]:
        """Per-frame camera condition labels ``{seq: (N,) labels}`` of the split's sequences.

        From ``sequences/NN/conditions.json`` (the synthetic set); a sequence without one (KITTI) is
        all ``"normal"``. See :mod:`fusionvo.metrics.conditions`.
        """
        return {
            r.sequence.name: load_frame_conditions(r.sequence.folder / CONDITIONS_FILE, len(r))
            for r in self._load_split(split)
        }

    def condition_sections(self, split: str) -> dict[str, list[tuple[str, int, int]]]:
        """Hard sections ``{seq: [(kind, start, length), ...]}`` of the split's sequences ([] without a file)."""
        return {r.sequence.name: load_sections(r.sequence.folder / CONDITIONS_FILE) for r in self._load_split(split)}

    def _load_split(self, split: str) -> list[FrameReader]:
        if split in self._split_readers:
            return self._split_readers[split]
        if self.synthetic is not None and not (self.root / "fingerprint.txt").is_file():
            raise FileNotFoundError(
                f"{self.root}: the synthetic set is not generated yet; call prepare_data() first "
                f"(Lightning does before setup())"
            )
        check_root(self.root)
        names = sorted(set(self.split_names(split)))
        readers = []
        for name in names:
            if name not in self._readers:
                self._readers[name] = FrameReader(load_sequence(self.root, name), self.size)
            reader = self._readers[name]
            if len(reader) < MIN_FRAMES[split]:
                warnings.warn(
                    f"sequence {reader.sequence.folder} has {len(reader)} frame(s), fewer than the "
                    f"{MIN_FRAMES[split]} of one {split} sample; skipped",
                    stacklevel=2,
                )
                continue
            readers.append(reader)
        if names and not readers:
            raise ValueError(
                f"{split} split is empty: every sequence of {names} under {self.root} is shorter than "
                f"{MIN_FRAMES[split]} frames"
            )
        self._split_readers[split] = readers
        return readers

    # -------------------------------------------------------------------------- lightning hooks
    def prepare_data(self) -> None:
        """Generate the synthetic set into ``root`` (once; rank 0 per node, Lightning semantics)."""
        if self.synthetic is not None:
            from fusionvo.data.synthetic import ensure_synthetic_dataset

            with self._counted():
                ensure_synthetic_dataset(self.synthetic, self.root)

    def setup(self, stage: str | None = None) -> None:
        """Load and validate the stage's sequences (headers, calib, poses) and build the datasets."""
        wanted = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), None: SPLITS}.get(stage)
        if wanted is None:
            raise ValueError(f"stage={stage!r}: expected fit, validate, test or None")
        with self._counted():
            for split in wanted:
                readers = self._load_split(split)
                if not readers and split in ("train", "test") and stage is not None:
                    raise ValueError(f"data.{split}_sequences: no {split} sequences configured under {self.root}")
            if self.cache_images:
                self._fill_caches(wanted)

    @contextmanager
    def _counted(self) -> Iterator[None]:
        """Add the block's wall seconds to :attr:`data_seconds`."""
        started = time.perf_counter()
        try:
            yield
        finally:
            self.data_seconds += time.perf_counter() - started

    def _fill_caches(self, splits: Iterable[str]) -> None:
        """Decode the splits' frames into memory (depth for val/test, and for train with ``train_depth``)."""
        readers: dict[str, FrameReader] = {}
        with_depth: dict[str, bool] = {}
        for split in splits:
            for reader in self._load_split(split):
                name = reader.sequence.name
                readers[name] = reader
                with_depth[name] = with_depth.get(name, False) or (
                    self.train_depth if split == "train" else self.load_depth
                )
        todo = [(r, with_depth[name], *r.cache_todo(with_depth[name])) for name, r in readers.items()]
        todo = [job for job in todo if job[2]]  # (reader, depth, frames, bytes)
        if not todo:
            return
        total = sum(job[2] for job in todo)
        log.info("caching %d frames at %dx%d in memory (%.0f MiB)", total, *self.size,
                 sum(job[3] for job in todo) / 2**20)
        show = self.trainer is None or self.trainer.is_global_zero
        columns = (TextColumn("caching frames"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
        with Progress(*columns, disable=not show, transient=True) as progress:
            task = progress.add_task("cache", total=total)
            for reader, depth, _, _ in todo:
                reader.fill_cache(depth, threads=max(2, self.num_workers), advance=lambda n: progress.advance(task, n))

    def on_after_batch_transfer(self, batch: Any, dataloader_idx: int) -> Any:
        """Finish train batches on the device: colour jitter (``frames_aug``), the pyramid and, with a
        frozen depth net's cache, ``disparities`` (per scale ``(B, 3, 1, H/2^s, W/2^s)``)."""
        if isinstance(batch, dict) and "color_jitter" in batch:
            batch = finish_train_batch(batch, self.num_scales)
            if self.train_disparities is not None:
                batch["disparities"] = self.train_disparities(batch)
            if self._train_sampler is not None:
                self._train_sampler.consumed += len(batch["index"])
        return batch

    # ------------------------------------------------------------------------------ dataloaders
    def train_dataset(self) -> SnippetDataset:
        return SnippetDataset(self._load_split("train"), self.augment, self._resolved_seed(),
                              stride=self.frame_stride, with_depth=self.train_depth)

    def eval_dataset(self, split: str) -> PairDataset:
        readers = self._load_split(split)
        with_depth = self.load_depth and bool(readers) and all(r.has_depth for r in readers)
        if self.load_depth and not with_depth and any(r.has_depth for r in readers):
            lacking = [r.sequence.name for r in readers if not r.has_depth]
            warnings.warn(f"{split}: sequences {lacking} have no depth/ folder; no depth_gt for this split", stacklevel=2)
        # frame t+1's depth only for the ground-truth depth source (train_depth), which feeds both frames
        return PairDataset(readers, with_depth=with_depth, next_depth=with_depth and self.train_depth)

    def train_dataloader(self) -> DataLoader:
        dataset = self.train_dataset()
        if len(dataset) < self.batch_size:
            raise ValueError(
                f"train split {self.sequences('train')} under {self.root} has {len(dataset)} snippets, fewer than "
                f"data.batch_size={self.batch_size}"
            )
        world, rank = (self.trainer.world_size, self.trainer.global_rank) if self.trainer else (1, 0)
        self._train_sampler = SnippetSampler(dataset, seed=self._resolved_seed(), num_replicas=world, rank=rank)
        return ResumableDataLoader(
            dataset, batch_size=self.batch_size, sampler=self._train_sampler, drop_last=True,
            **self._loader_options(rank),
        )

    def val_dataloader(self) -> DataLoader | list:
        if not self._load_split("val"):
            return []  # no validation sequences configured: Lightning skips validation
        return DataLoader(self.eval_dataset("val"), batch_size=self.eval_batch_size, shuffle=False,
                          **self._loader_options())

    def test_dataloader(self) -> DataLoader:
        if not self._load_split("test"):
            raise ValueError(f"data.test_sequences: no test sequences configured under {self.root}")
        return DataLoader(self.eval_dataset("test"), batch_size=self.eval_batch_size, shuffle=False,
                          **self._loader_options())

    def _loader_options(self, rank: int | None = None) -> dict[str, Any]:
        if rank is None:
            rank = self.trainer.global_rank if self.trainer else 0
        return {
            "num_workers": self.num_workers,
            "pin_memory": self.pin_memory,
            "persistent_workers": self.num_workers > 0,
            "worker_init_fn": partial(_init_worker, rank=rank) if self.num_workers > 0 else None,
        }

    def _resolved_seed(self) -> int:
        if self.seed is not None:
            return int(self.seed)
        return int(os.environ.get("PL_GLOBAL_SEED", 0))


def _read_splits(path: Path) -> dict[str, list[str]]:
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(data, dict) or any(not isinstance(data.get(s), list) for s in SPLITS):
        raise ValueError(f"{path}: expected {{\"train\": [...], \"val\": [...], \"test\": [...]}}")
    return {split: [sequence_name(v) for v in data[split]] for split in SPLITS}


def _synthetic_config(value: Any) -> Any:
    """A SyntheticConfig from a config mapping (validated now, so a bad value fails before training)."""
    if value is None:
        return None
    from fusionvo.data.synthetic import SyntheticConfig

    if isinstance(value, SyntheticConfig):
        return value
    try:
        from omegaconf import DictConfig, OmegaConf

        fields = OmegaConf.to_container(value, resolve=True) if isinstance(value, DictConfig) else dict(value)
        return SyntheticConfig(**fields)
    except TypeError as err:
        raise ValueError(f"data.synthetic: {err} (valid keys are the SyntheticConfig fields)") from None
