"""The controlled design of the fusion study: one frozen depth net for every row, its training disparities
computed once, and one pose-start rule.

* :func:`freeze_depth_net`: the depth net in eval mode (batch norm on its running statistics, which then
  never change) and without gradient; :class:`~fusionvo.system.FusionVOSystem` keeps it in eval mode while
  it trains itself (``model.freeze_depth``).
* :class:`DisparityCache`: the frozen net's sigmoid disparities of every training frame at every scale the
  loss reads, of the frame as read and of the frame flipped horizontally (the net is not flip-equivariant:
  the flipped frame's disparity is the net's output on the flipped frame). They are disparities of the
  un-jittered frames (``batch["frames"]``): the colour jitter does not reach the depth input, for every row
  alike (the pose nets still see it in ``frames_aug``). The flip is applied in the loader worker
  (:class:`~fusionvo.data.kitti.SnippetDataset`), the jitter on the device
  (:func:`~fusionvo.data.datamodule.finish_train_batch`); a training batch names its frames by ``seq_id``
  (the train sequence), ``index`` t and ``flipped``, with the data's ``frame_stride`` s: frames t−s, t, t+s,
  so the look-up is exact.
* :func:`load_pose_start`: ``model.pose_init_parts=trunks``, the pose start of the design (why: there).

Size (fp32): frames × 2 orientations × Σ_s (H/2^s · W/2^s) × 4 bytes. At 64×192 with the loss's 4 scales,
130,560 bytes a frame: 446 MiB for the 3,582 training frames of the default synthetic set. At 192×640,
1.31 MB a frame (26.6 GB for KITTI 00-08): over ``model.disparity_cache_mib``, so the frozen net runs on the
fly there, on the same un-jittered frames. The cache is kept in memory (on the depth net's device) and in
``disparities/<key>.pt`` beside the start checkpoint (``model.depth_init``), so the study's rows compute it
once; ``<key>`` digests the depth net's weights and buffers, its input normalisation, the training
sequences (names, frame counts, the data's ``fingerprint.txt``), the frame size and the scales.
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import torch
from torch import nn

from fusionvo.schema import expect_choice

log = logging.getLogger(__name__)

POSE_INIT_PARTS = ("all", "trunks")
CACHE_VERSION = 1
FILL_BATCH = 16  # frames per depth-net call while the cache is filled (each also flipped)


def freeze_depth_net(net: nn.Module) -> nn.Module:
    """``net`` in eval mode without gradient (in place); returned."""
    return net.eval().requires_grad_(False)


def cache_bytes(frame_counts: Sequence[int], height: int, width: int, num_scales: int) -> int:
    """Bytes of a :class:`DisparityCache` of sequences of ``frame_counts`` frames at ``height`` × ``width``."""
    pixels = sum((height >> s) * (width >> s) for s in range(num_scales))
    return sum(frame_counts) * 2 * pixels * 4


class DisparityCache:
    """Per-frame disparities of the training sequences, both orientations.

    Args:
        tables: per scale ``s`` a float32 ``(N, 2, 1, H/2^s, W/2^s)``: row ``offsets[q] + n`` is frame ``n`` of
            training sequence ``q``; orientation 0 the frame as read, 1 the frame flipped horizontally.
        offsets: ``(Q,)`` long, the first row of each training sequence (``seq_id`` order).
    """

    def __init__(self, tables: Sequence[torch.Tensor], offsets: torch.Tensor) -> None:
        self.tables = list(tables)
        self.offsets = offsets.long()

    @property
    def nbytes(self) -> int:
        return sum(t.numel() * t.element_size() for t in self.tables)

    def to(self, device: torch.device | str) -> DisparityCache:
        return DisparityCache([t.to(device) for t in self.tables], self.offsets.to(device))

    def lookup(self, seq_id: torch.Tensor, index: torch.Tensor, flipped: torch.Tensor, stride: int) -> list[torch.Tensor]:
        """Per scale ``(B, 3, 1, H/2^s, W/2^s)``: frames ``index − stride, index, index + stride`` of
        sequences ``seq_id`` ``(B,)``, flipped where ``flipped`` ``(B,)``; on ``index``'s device."""
        device = self.offsets.device
        steps = torch.tensor([-stride, 0, stride], device=device)
        rows = (self.offsets[seq_id.to(device).long()] + index.to(device).long())[:, None] + steps
        orientation = flipped.to(device).long()[:, None].expand_as(rows)
        return [table[rows, orientation].to(index.device, non_blocking=True) for table in self.tables]

    def batch_lookup(self, batch: dict[str, Any], stride: int) -> list[torch.Tensor]:
        """:meth:`lookup` of a collated training batch (``seq_id``, ``index``, ``flipped``)."""
        return self.lookup(batch["seq_id"], batch["index"], torch.as_tensor(batch["flipped"]), stride)

    def state(self, key: str) -> dict[str, Any]:
        return {"version": CACHE_VERSION, "key": key, "offsets": self.offsets.cpu(),
                "tables": [t.cpu() for t in self.tables]}


def _frames(reader: Any, numbers: range) -> torch.Tensor:
    """Frames ``numbers`` of ``reader`` as ``(F, 3, H, W)`` float32 in [0, 1], exactly as training snippets hold them."""
    import numpy as np

    from fusionvo.data.kitti import _to_tensor

    return _to_tensor(np.stack([reader.image(n) for n in numbers]))


@torch.no_grad()
def compute_disparities(depth_net: nn.Module, readers: Sequence[Any], num_scales: int,
                        batch: int = FILL_BATCH) -> DisparityCache:
    """The :class:`DisparityCache` of ``depth_net`` (in eval mode) over every frame of ``readers``."""
    if depth_net.training:
        raise ValueError("compute_disparities needs the depth net in eval mode (freeze_depth_net)")
    device = next(depth_net.parameters()).device
    parts: list[list[torch.Tensor]] = [[] for _ in range(num_scales)]
    offsets, total = [], 0
    for reader in readers:
        offsets.append(total)
        total += len(reader)
        for first in range(0, len(reader), batch):
            frames = _frames(reader, range(first, min(first + batch, len(reader)))).to(device)
            disp = depth_net(torch.cat([frames, frames.flip(-1)])).disp
            for scale in range(num_scales):
                parts[scale].append(torch.stack(disp[scale].float().chunk(2), dim=1))
    return DisparityCache([torch.cat(p) for p in parts], torch.tensor(offsets))


def cache_key(depth_net: nn.Module, readers: Sequence[Any], root: Path, num_scales: int) -> str:
    """What a cache's content depends on, digested (20 hex digits; see the module doc)."""
    sha = hashlib.sha256(f"v{CACHE_VERSION} scales={num_scales} "
                         f"input={getattr(depth_net, 'normalize_input', 'fixed')}\n".encode())
    for name, tensor in sorted(depth_net.state_dict().items()):
        sha.update(name.encode())
        sha.update(tensor.detach().float().contiguous().cpu().numpy().tobytes())
    fingerprint = root / "fingerprint.txt"
    sha.update(fingerprint.read_bytes() if fingerprint.is_file() else str(root.resolve()).encode())
    for reader in readers:
        sha.update(f"{reader.sequence.name}:{len(reader)}:{tuple(reader.size)}\n".encode())
    return sha.hexdigest()[:20]


def load_or_compute(depth_net: nn.Module, readers: Sequence[Any], root: Path, num_scales: int,
                    folder: Path | None) -> DisparityCache:
    """The cache of ``folder/<key>.pt`` when there is one, else computed now (and written there)."""
    from fusionvo.utils.atomic import WriteError, atomic_save

    key = cache_key(depth_net, readers, root, num_scales)
    path = folder / f"{key}.pt" if folder is not None else None
    if path is not None and path.is_file():
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
            if state.get("key") == key and len(state.get("tables", ())) == num_scales:
                log.info("frozen depth net: training disparities read from %s", path)
                return DisparityCache(state["tables"], state["offsets"])
        except Exception as err:  # noqa: BLE001 - an unreadable cache is computed again
            log.warning("frozen depth net: %s unreadable (%s): computing it again", path, err)
    started = time.perf_counter()
    cache = compute_disparities(depth_net, readers, num_scales)
    log.info("frozen depth net: disparities of %d training frames computed in %.1f s (%.0f MiB)",
             sum(len(r) for r in readers), time.perf_counter() - started, cache.nbytes / 2**20)
    if path is not None:
        try:
            atomic_save(path, lambda tmp: torch.save(cache.state(key), tmp))
        except WriteError as err:
            log.warning("frozen depth net: the cache stays in memory only: %s", err)
    return cache


def attach_disparity_cache(datamodule: Any, depth_net: nn.Module, num_scales: int, max_mib: float,
                           start: str | Path | None) -> DisparityCache | None:
    """Hand ``datamodule``'s training batches the frozen net's disparities (``batch["disparities"]``).

    None, and the frozen net runs on the fly, when the data is no KITTI-layout datamodule or the cache
    would take more than ``max_mib`` MiB. ``start``: the depth start; its folder holds the cache file.
    """
    if datamodule is None or not hasattr(datamodule, "train_disparities"):
        return None
    dataset = datamodule.train_dataset()
    readers = dataset.readers
    size = cache_bytes([len(r) for r in readers], *datamodule.size, num_scales)
    if size > max_mib * 2**20:
        log.info("frozen depth net: on the fly (its training disparities would take %.0f MiB, over "
                 "model.disparity_cache_mib=%g)", size / 2**20, max_mib)
        datamodule.train_disparities = None
        return None
    folder = Path(start).parent / "disparities" if start is not None else None
    device = next(depth_net.parameters()).device
    cache = load_or_compute(depth_net, readers, Path(datamodule.root), num_scales, folder).to(device)
    lookup: Callable[[dict[str, Any]], list[torch.Tensor]] = partial(cache.batch_lookup, stride=dataset.stride)
    datamodule.train_disparities = lookup
    return cache


def load_pose_start(pose_net: nn.Module, path: str | Path | None, parts: str,
                    depth_range: tuple[float, float] | None = None) -> list[str]:
    """Start ``pose_net`` from the rgb pose net of checkpoint ``path`` (``model.pose_init``; None: none);
    return the started modules. ``parts``: ``all`` (:func:`fusionvo.checkpoint.load_pose_init`: the trunks,
    and every regressor of the start's shape) or ``trunks``: the trunks only, while every regressor,
    embedding, mixing weight and attention layer keeps its fresh initialisation.

    ``trunks`` is the one rule every row can follow. Starting each row equal to the rgb net is not
    possible for all: middle's 256-wide rgb embedding cannot carry the rgb regressor's 512 hidden units,
    and mlf's shared regressor and softmax mix give the depth stream a weight that cannot be zero while
    it still learns (:func:`fusionvo.models.start_from_rgb_pose`).
    """
    from fusionvo.checkpoint import load_pose_init
    from fusionvo.models import ResNetTrunk

    expect_choice("model.pose_init_parts", parts, POSE_INIT_PARTS)
    if path is None:
        return []
    trunks = [name for name, module in pose_net.named_modules() if isinstance(module, ResNetTrunk)]
    fresh = {key: value.clone() for key, value in pose_net.state_dict().items()
             if not any(key.startswith(f"{name}.") for name in trunks)}
    started = load_pose_init(pose_net, path, depth_range)
    if parts == "all":
        return started
    pose_net.load_state_dict(fresh, strict=False)
    return [name for name in started if name in trunks]
