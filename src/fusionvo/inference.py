"""Pair inference, the one pipeline from frames to relative motions: the test stage
(``fusionvo.system``) and ``fusionvo.odometry`` both run it.

For consecutive frames t, t+1, … the depth net runs once per frame, the pose net once per pair
(target t, source t+1) and gives ``T_t→t+1``; the relative motion is ``M_t = T_t→t+1^-1`` in float64
(docs/architecture.md). Numerics follow the nets as given (their dtype, memory format, an enclosing
autocast); only the pose-vector → motion conversion runs in float64 with autocast off.

Imports ``fusionvo.geometry`` only (the nets come in as arguments): no Lightning, data or metrics.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import torch
from torch import nn

from fusionvo.geometry import depth_to_disp, disp_to_depth, invert_transform, pose_vec_to_mat


class ClipInference(NamedTuple):
    """``disp``: ``(F, 1, H, W)`` float32 scale-0 disparity of every frame of the clip;
    ``motions``: ``(F-1, 4, 4)`` float64 ``M_t`` of its consecutive pairs."""

    disp: torch.Tensor
    motions: torch.Tensor


class DepthOracle(NamedTuple):
    """The true depth ``depth`` ``(..., 1, H, W)`` (metres, 0 = invalid) of the frames the depth net sees, and
    the run's depth range: the pose net's depth input with ``fusion.depth_source=ground_truth``."""

    depth: torch.Tensor
    min_depth: float
    max_depth: float

    def disparity(self, disp: torch.Tensor) -> torch.Tensor:
        """:func:`oracle_disparity` at the scale of the depth net's disparities ``disp`` of the same frames."""
        return oracle_disparity(self.depth, disp, self.min_depth, self.max_depth)


class PairInference(NamedTuple):
    """``disp``: ``(B, 2, 1, H, W)`` float32 scale-0 disparities of frames t, t+1 of every pair;
    ``motions``: ``(B, 4, 4)`` float64 ``M_t``."""

    disp: torch.Tensor
    motions: torch.Tensor


def frame_disparities(depth_net: nn.Module, frames: torch.Tensor) -> torch.Tensor:
    """Scale-0 disparity ``(F, 1, H, W)`` float32 of frames ``(F, 3, H, W)`` in [0, 1]: one depth-net call."""
    return depth_net(frames).disp[0].float()


def pair_motions(
    pose_net: nn.Module,
    rgb_t: torch.Tensor,
    rgb_next: torch.Tensor,
    disp_t: torch.Tensor | None,
    disp_next: torch.Tensor | None,
) -> torch.Tensor:
    """``M_t = T_t→t+1^-1`` ``(B, 4, 4)`` float64 of pairs (t, t+1): ONE pose-net call, target t, source t+1.

    ``rgb_*``: ``(B, 3, H, W)``; ``disp_*``: ``(B, 1, H, W)`` (``None`` for a net that does not use depth).
    """
    vec = pose_net(rgb_t, rgb_next, disp_t, disp_next)
    rotation = getattr(pose_net, "rotation", "axisangle")
    with torch.autocast(vec.device.type, enabled=False):  # an enclosing autocast would round to bf16
        return invert_transform(pose_vec_to_mat(vec.double(), rotation))


def infer_clip(
    depth_net: nn.Module,
    pose_net: nn.Module,
    frames: torch.Tensor,
    known_disp: torch.Tensor | None = None,
    oracle: DepthOracle | None = None,
) -> ClipInference:
    """Consecutive frames ``(F, 3, H, W)`` (F ≥ 2): disparities and the motions of the F-1 pairs.

    Args:
        known_disp: ``(K, 1, H, W)`` disparities of the first K frames, already computed (the last
            frame of the previous clip): the depth net runs on the other F-K frames only.
        oracle: the true depth ``(F, 1, H, W)`` of the frames, fed to the pose net instead of the depth
            net's disparities (the ground-truth depth source); the returned ``disp`` is still the depth net's.
    """
    if frames.shape[0] < 2:
        raise ValueError(f"a clip needs at least 2 frames for one pair, got {frames.shape[0]}")
    known = 0 if known_disp is None else known_disp.shape[0]
    disp = frame_disparities(depth_net, frames[known:])
    if known_disp is not None:
        disp = torch.cat([known_disp.float(), disp])
    feed = disp if oracle is None else oracle.disparity(disp)
    return ClipInference(disp, pair_motions(pose_net, frames[:-1], frames[1:], feed[:-1], feed[1:]))


def consecutive_pairs(seq_id: torch.Tensor, index: torch.Tensor) -> bool:
    """Whether pairs ``(B,)`` ``seq_id``/``index`` (frame t of each pair) are (t, t+1), (t+1, t+2), … of one
    sequence, so that they hold B+1 distinct frames (what sequential loaders give; not DDP's shards)."""
    return seq_id.shape[0] > 1 and bool(((seq_id[1:] == seq_id[:-1]) & (index[1:] == index[:-1] + 1)).all())


def pair_disparities(depth_net: nn.Module, frames: torch.Tensor, consecutive: bool) -> torch.Tensor:
    """Scale-0 disparities ``(B, 2, 1, H, W)`` of pairs ``frames (B, 2, 3, H, W)``: one depth-net call on
    the B+1 distinct frames of ``consecutive`` pairs, else on all 2B frames."""
    if consecutive:
        disp = frame_disparities(depth_net, torch.cat([frames[:, 0], frames[-1:, 1]]))
        return torch.stack([disp[:-1], disp[1:]], dim=1)
    return frame_disparities(depth_net, frames.flatten(0, 1)).unflatten(0, tuple(frames.shape[:2]))


def infer_pairs(
    depth_net: nn.Module,
    pose_net: nn.Module,
    frames: torch.Tensor,
    consecutive: bool,
    oracle: DepthOracle | None = None,
) -> PairInference:
    """A batch of pairs ``frames (B, 2, 3, H, W)`` (t, t+1): disparities and motions ``M_t``.

    ``consecutive`` pairs (see :func:`consecutive_pairs`) run as one clip of B+1 frames
    (:func:`infer_clip`), others with the depth net on all 2B frames. ``oracle``: the true depth
    ``(B, 2, 1, H, W)`` of the pairs, fed to the pose net instead of the depth net's (the ground-truth depth source).
    """
    if consecutive:
        clip = infer_clip(
            depth_net, pose_net, torch.cat([frames[:, 0], frames[-1:, 1]]),
            oracle=None if oracle is None else oracle._replace(depth=torch.cat([oracle.depth[:, 0], oracle.depth[-1:, 1]])),
        )  # fmt: skip
        return PairInference(torch.stack([clip.disp[:-1], clip.disp[1:]], dim=1), clip.motions)
    disp = pair_disparities(depth_net, frames, consecutive=False)
    feed = disp if oracle is None else oracle.disparity(disp)
    return PairInference(disp, pair_motions(pose_net, frames[:, 0], frames[:, 1], feed[:, 0], feed[:, 1]))


def true_depth(batch: Mapping[str, Any], keys: Sequence[str]) -> torch.Tensor:
    """A batch's true depth ``(B, F, 1, H, W)`` float32 (metres, 0 = invalid): what the pose net's depth stream
    gets, through :func:`oracle_disparity`, with ``fusion.depth_source=ground_truth`` (the oracle bound).

    Args:
        batch: holds ``keys``.
        keys: one key of a ``(B, F, 1, H, W)`` entry (training snippets: ``depth_gt``), or one
            ``(B, 1, H, W)`` key per frame (evaluation pairs: ``depth_gt``, ``depth_gt_next``).
    """
    missing = [key for key in keys if batch.get(key) is None]
    if missing:
        raise ValueError(f"fusion.depth_source=ground_truth: the batch has no {missing[0]!r} (the data needs depth/ "
                         f"maps, data.load_depth=true and data.train_depth=true)")
    depth = batch[keys[0]] if len(keys) == 1 else torch.stack([batch[k] for k in keys], dim=1)
    return depth.float()


def oracle_disparity(depth: torch.Tensor, disp: torch.Tensor, min_depth: float, max_depth: float) -> torch.Tensor:
    """The true depth at the depth net's scale, as its sigmoid disparity ``(..., 1, H, W)``: each image's truth
    times ``median(predicted depth) / median(true depth)`` over its valid pixels (the evaluation's median
    scaling, reversed), then :func:`fusionvo.geometry.depth_to_disp`.

    The pose net's translations are trained in the depth net's units, and a monocular net's depth has a scale
    of its own (~0.07 here, where the truth's median is metres): fed metric, the oracle would differ from the
    predicted input in scale as well as shape (at ``min_depth`` 0.01 its disparity would be <= 0.01 where the
    net's spans [0, 1]). Matched, the two differ only by the depth error that the evaluation measures. What
    the scaled truth puts beyond the depth range is clamped to it, as the net's own output is.

    Args:
        depth: ``(..., 1, H, W)`` true depth, metres, 0 = invalid (:func:`true_depth`).
        disp: ``(..., 1, H, W)`` the depth net's sigmoid disparities of the same frames (only their scale is
            used, without gradient).
    """
    predicted = disp_to_depth(disp.detach().float(), min_depth, max_depth)[1]
    valid = depth > 0
    nan = torch.full_like(depth, float("nan"))
    medians = [torch.where(valid, d, nan).flatten(-3).nanmedian(dim=-1).values for d in (predicted, depth)]
    scale = (medians[0] / medians[1]).nan_to_num(1.0)  # an image with no valid pixel stays all invalid
    return depth_to_disp(depth * scale[..., None, None, None], min_depth, max_depth)
