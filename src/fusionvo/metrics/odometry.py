"""KITTI odometry metrics (t_rel, r_rel, ATE, RPE) in vectorised NumPy, and a torchmetrics wrapper.

The numbers follow the KITTI devkit and the widely used Python evaluation of it
(the one reporting ATE and consecutive-frame RPE after a 7-DoF alignment):

1. Both trajectories are re-based to their first (held) frame: ``P <- P_0^-1 P``.
2. The prediction is aligned to the ground truth on positions: ``none``; ``scale`` (least
   squares ``s = <p, g> / <p, p>``); ``6dof`` (Umeyama, rigid); ``7dof`` (Umeyama with scale,
   the monocular protocol): translations are scaled by ``s``, then the rigid ``[R|t]`` is applied
   on the left of every pose.
3. t_rel / r_rel: for every start frame ``f`` (every 10th frame of the ground truth) and length
   ``L`` in 100..800 m, the end frame is the first ``l`` whose travelled ground-truth distance
   exceeds ``dist[f] + L``; the error pose is ``(P_pred_f^-1 P_pred_l)^-1 (P_gt_f^-1 P_gt_l)``;
   t err = ``|t| / L``, r err = ``arccos(clip((tr R - 1) / 2, -1, 1)) / L``. Both are averaged
   over all sub-sequences of all lengths (t_rel in %, r_rel in deg / 100 m).
4. ATE: RMSE of the aligned positions. RPE: mean translation (m) and rotation (deg) of
   ``(G_t^-1 G_{t+1})^-1 (P_t^-1 P_{t+1})`` over consecutive frames.
5. Snippet ATE (SfMLearner / Monodepth2's pose metric, :func:`snippet_ate`): mean ± std over every
   window of 5 consecutive frames of ``sqrt(sum ||s p_k - g_k||^2) / 5``, both trajectories re-based
   to the window's first frame and ``s`` the window's least-squares scale; independent of ``alignment``.

A prediction may hold only some frames (``frame_ids``): alignment, ATE and RPE then use the frames
it holds (RPE the pairs t, t+1 both held), the travelled distance comes from the full ground
truth and a sub-sequence counts only when both its end frames are held.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch
import torchmetrics
from torchmetrics.utilities import dim_zero_cat

from fusionvo.trajectory import as_homogeneous, chain_relative_poses, invert_affine, rebase

__all__ = [
    "ALIGNMENTS",
    "ODOMETRY_KEYS",
    "SEGMENT_LENGTHS",
    "SUMMARY_KEYS",
    "Alignment",
    "OdometryResult",
    "OdometryMetric",
    "align_trajectory",
    "average_summaries",
    "kitti_odometry_metrics",
    "rotation_angle",
    "snippet_ate",
    "travelled_distance",
    "umeyama",
]

Alignment = Literal["none", "scale", "6dof", "7dof"]
ALIGNMENTS: tuple[str, ...] = ("none", "scale", "6dof", "7dof")
#: The per-sequence odometry metrics (lower is better): what a run selects on and a sweeper minimises.
ODOMETRY_KEYS: tuple[str, ...] = ("t_rel", "r_rel", "ate_rmse", "rpe_trans", "rpe_rot")
SEGMENT_LENGTHS: tuple[int, ...] = (100, 200, 300, 400, 500, 600, 700, 800)
SEGMENT_STEP = 10  # start a sub-sequence every 10th frame, as the devkit does
SNIPPET_LENGTH = 5  # frames per snippet of the snippet ATE (SfMLearner's, Monodepth2's)
SUMMARY_KEYS: tuple[str, ...] = ("t_rel", "r_rel", "ate_rmse", "rpe_trans", "rpe_rot", "snippet_ate_mean",
                                 "snippet_ate_std")
_RAD_PER_M_TO_DEG_PER_100M = 180.0 / np.pi * 100.0


@dataclass
class OdometryResult:
    """KITTI odometry errors of one sequence.

    Attributes:
        t_rel: mean sub-sequence translation error, % (NaN if the ground truth is shorter than 100 m).
        r_rel: mean sub-sequence rotation error, deg / 100 m (NaN likewise).
        ate_rmse: RMSE of aligned positions, m.
        rpe_trans: mean consecutive-frame translation error, m.
        rpe_rot: mean consecutive-frame rotation error, deg.
        per_length: ``{L: (t_rel %, r_rel deg/100m)}`` for each length L with at least one sub-sequence.
        aligned: ``(N, 4, 4)`` the re-based prediction after alignment (the frames it holds, sorted).
        gt: ``(N, 4, 4)`` the re-based ground truth at the same frames.
        frame_ids: ``(N,)`` frame index of each row of ``aligned`` / ``gt``.
        rpe_frame_ids: ``(K,)`` frame t of each consecutive pair (t, t+1) used by RPE.
        rpe_trans_per_frame: ``(K,)`` translation error of each pair, m.
        rpe_rot_per_frame: ``(K,)`` rotation error of each pair, deg.
        num_segments: number of sub-sequences behind t_rel / r_rel.
        scale: the scale applied to the prediction by the alignment (1 for none / 6dof).
        snippet_ate_mean: mean over the 5-frame snippets of :func:`snippet_ate`, m (NaN: no snippet).
        snippet_ate_std: their standard deviation (ddof 0, as the papers report it), m.
        snippet_frame_ids: ``(S,)`` first frame of each snippet (all its 5 frames held).
        snippet_ate_per_snippet: ``(S,)`` the error of each snippet, m.
    """

    t_rel: float
    r_rel: float
    ate_rmse: float
    rpe_trans: float
    rpe_rot: float
    per_length: dict[int, tuple[float, float]]
    aligned: np.ndarray
    gt: np.ndarray
    frame_ids: np.ndarray
    rpe_frame_ids: np.ndarray
    rpe_trans_per_frame: np.ndarray
    rpe_rot_per_frame: np.ndarray
    num_segments: int
    scale: float = 1.0
    alignment: str = field(default="7dof")
    snippet_ate_mean: float = float("nan")
    snippet_ate_std: float = float("nan")
    snippet_frame_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    snippet_ate_per_snippet: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def aligned_in_sequence_frame(self, gt_poses: np.ndarray) -> np.ndarray:
        """``aligned`` moved from the first held frame's coordinates to frame 0's (where every figure
        draws the ground truth, ``rebase(gt_poses)``), so a run that holds only later frames lands on them.

        Args:
            gt_poses: the sequence's full ground truth ``(M, 4, 4)`` camera-to-world poses.

        Returns:
            ``(N, 4, 4)`` float64 poses.
        """
        return rebase(as_homogeneous(gt_poses))[int(self.frame_ids[0])] @ self.aligned

    def summary(self) -> dict[str, float]:
        """The headline numbers ``{t_rel, r_rel, ate_rmse, rpe_trans, rpe_rot, snippet_ate_mean,
        snippet_ate_std}`` (:data:`SUMMARY_KEYS`) as floats."""
        return {key: float(getattr(self, key)) for key in SUMMARY_KEYS}


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) of rotation matrices, from the trace, clipped into arccos' domain.

    Args:
        R: ``(..., 3, 3)`` or ``(..., 4, 4)`` (the top-left 3x3 block is used).

    Returns:
        ``(...)`` angles in [0, pi].
    """
    trace = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    return np.arccos(np.clip(0.5 * (trace - 1.0), -1.0, 1.0))


def travelled_distance(poses: np.ndarray) -> np.ndarray:
    """Cumulative path length along a trajectory.

    Args:
        poses: ``(N, 4, 4)`` camera-to-world poses.

    Returns:
        ``(N,)`` distance travelled from frame 0 to each frame (``dist[0] = 0``).
    """
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity (Umeyama 1991) mapping ``src`` points onto ``dst``.

    Args:
        src: ``(N, 3)`` points to move.
        dst: ``(N, 3)`` target points.
        with_scale: fit the scale too (Sim(3)); otherwise the scale is 1 (SE(3)).

    Returns:
        ``R`` ``(3, 3)``, ``t`` ``(3,)``, ``s`` such that ``dst ~ s R src + t``.
    """
    mean_src, mean_dst = src.mean(axis=0), dst.mean(axis=0)
    src_c, dst_c = src - mean_src, dst - mean_dst
    var_src = np.mean(np.sum(src_c**2, axis=1))
    if var_src <= 0.0:
        raise ValueError("cannot align: all predicted positions are identical (the prediction does not move)")
    cov = dst_c.T @ src_c / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0.0:
        S[2] = -1.0  # reflection -> proper rotation
    R = (U * S) @ Vt
    s = float(np.sum(D * S) / var_src) if with_scale else 1.0
    t = mean_dst - s * R @ mean_src
    return R, t, s


def align_trajectory(pred: np.ndarray, gt: np.ndarray, alignment: str = "7dof") -> tuple[np.ndarray, float]:
    """Align predicted poses to ground truth poses at the same frames (positions only).

    Args:
        pred: ``(N, 4, 4)`` predicted poses (already re-based).
        gt: ``(N, 4, 4)`` ground-truth poses at the same frames (already re-based).
        alignment: ``none`` | ``scale`` | ``6dof`` | ``7dof``.

    Returns:
        The aligned prediction ``(N, 4, 4)`` (a new array) and the scale applied.
    """
    if alignment not in ALIGNMENTS:
        raise ValueError(f"alignment {alignment!r}: expected one of {', '.join(ALIGNMENTS)}")
    aligned = pred.copy()
    if alignment == "none":
        return aligned, 1.0
    p, g = pred[:, :3, 3], gt[:, :3, 3]
    if alignment == "scale":
        norm = np.sum(p * p)
        if norm <= 0.0:
            raise ValueError("cannot align scale: all predicted positions are at the origin")
        scale = float(np.sum(p * g) / norm)
        aligned[:, :3, 3] *= scale
        return aligned, scale
    R, t, scale = umeyama(p, g, with_scale=alignment == "7dof")
    # Scale the translations, then apply the rigid part on the left of every pose.
    aligned[:, :3, 3] *= scale
    rigid = np.eye(4)
    rigid[:3, :3], rigid[:3, 3] = R, t
    return rigid @ aligned, scale


def snippet_ate(
    pred: np.ndarray, gt: np.ndarray, length: int = SNIPPET_LENGTH, starts: np.ndarray | None = None
) -> np.ndarray:
    """Snippet ATE, the pose metric of SfMLearner (Zhou et al. 2017) that Monodepth2 reports: one error
    per window of ``length`` consecutive frames.

    For the window of frames ``i .. i+n-1`` (``n = length``), positions ``g_k`` and ``p_k`` are the
    translations of ``G_i^-1 G_{i+k}`` and ``P_i^-1 P_{i+k}`` (the camera-to-world poses re-based to the
    window's first frame, so ``g_0 = p_0 = 0``), the prediction's scale is the least-squares
    ``s = sum_k <g_k, p_k> / sum_k <p_k, p_k>`` (0 for a window whose prediction does not move), and

        error_i = sqrt(sum_{k=0}^{n-1} ||s p_k - g_k||^2) / n

    with the first (zero) frame counted in ``n``. This is the published definition, not a root mean
    square (that would divide inside the square root: ``sqrt(sum / n)``); it is kept so the numbers sit
    beside the papers'. Monodepth2's script differs in two details: it also scores the shorter windows at
    the sequence's end, and it chains the inverted relative motions (its positions are those of
    ``M_i^-1 M_{i+1}^-1 ...``, not of ``P_i^-1 P_{i+k}``); for forward driving both are close.

    Args:
        pred: ``(N, 4, 4)`` predicted camera-to-world poses (any common origin and scale).
        gt: ``(N, 4, 4)`` ground-truth poses of the same frames.
        length: frames per window (5).
        starts: ``(S,)`` first rows of the windows to score (default every ``i = 0 .. N - length``,
            consecutive windows overlapping by ``length - 1`` frames).

    Returns:
        ``(S,)`` float64 errors, m (empty when ``N < length``).

    Example:
        >>> import numpy as np
        >>> gt = np.tile(np.eye(4), (6, 1, 1)); gt[:, 2, 3] = np.arange(6.0)
        >>> pred = gt.copy(); pred[:, :3, 3] *= 3.0
        >>> snippet_ate(pred, gt).round(12)
        array([0., 0.])
    """
    if length < 2:
        raise ValueError(f"snippet length must be >= 2, got {length}")
    if pred.shape != gt.shape:
        raise ValueError(f"snippet_ate: prediction {pred.shape} and ground truth {gt.shape} differ in shape")
    if starts is None:
        starts = np.arange(max(len(gt) - length + 1, 0))
    starts = np.asarray(starts, dtype=np.int64)
    if len(starts) == 0:
        return np.zeros(0)
    window = starts[:, None] + np.arange(length)[None, :]  # (S, n) frame rows
    p = (invert_affine(pred[starts])[:, None] @ pred[window])[..., :3, 3]  # (S, n, 3)
    g = (invert_affine(gt[starts])[:, None] @ gt[window])[..., :3, 3]
    norm = np.sum(p * p, axis=(1, 2))
    scale = np.divide(np.sum(g * p, axis=(1, 2)), norm, out=np.zeros_like(norm), where=norm > 0.0)
    error = scale[:, None, None] * p - g
    return np.sqrt(np.sum(error**2, axis=(1, 2))) / length


def _check_frame_ids(frame_ids: np.ndarray | None, n_pred: int, n_gt: int) -> np.ndarray:
    """Validated ``(N,)`` int64 frame ids of the prediction (``arange(N)`` when not given)."""
    if frame_ids is None:
        if n_pred != n_gt:
            raise ValueError(
                f"prediction has {n_pred} poses but the ground truth has {n_gt}; a prediction of only "
                "some frames must give their indices (frame_ids, or the 13-number KITTI line format)"
            )
        return np.arange(n_pred)
    ids = np.asarray(frame_ids)
    if ids.shape != (n_pred,) or not np.issubdtype(ids.dtype, np.integer):
        raise ValueError(
            f"frame_ids: expected ({n_pred},) integers (one per predicted pose), got {ids.shape} {ids.dtype}"
        )
    out_of_range = ids[(ids < 0) | (ids >= n_gt)]
    if len(out_of_range):
        raise ValueError(
            f"frame_ids {out_of_range[:5].tolist()} are outside the ground truth's frames 0..{n_gt - 1}"
        )
    if len(np.unique(ids)) != len(ids):
        raise ValueError("frame_ids: a frame index appears more than once")
    return ids.astype(np.int64)


def _segment_errors(
    gt: np.ndarray, pred_full: np.ndarray, held: np.ndarray, lengths: Sequence[int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-sub-sequence errors, all lengths at once.

    Args:
        gt: ``(M, 4, 4)`` full ground truth.
        pred_full: ``(M, 4, 4)`` prediction indexed by frame (rows of frames not held are unused).
        held: ``(M,)`` bool, frames the prediction holds.
        lengths: sub-sequence lengths in metres.

    Returns:
        ``length (S,)``, ``t_err (S,)`` in m per m, ``r_err (S,)`` in rad per m.
    """
    dist = travelled_distance(gt)
    starts = np.arange(0, len(gt), SEGMENT_STEP)
    firsts, lasts, seg_lengths = [], [], []
    for length in lengths:
        # First frame whose distance strictly exceeds dist[first] + length (the devkit's test).
        last = np.searchsorted(dist, dist[starts] + length, side="right")
        ok = last < len(gt)
        first, last = starts[ok], last[ok]
        both_held = held[first] & held[last]
        firsts.append(first[both_held])
        lasts.append(last[both_held])
        seg_lengths.append(np.full(both_held.sum(), float(length)))
    first, last, seg_length = np.concatenate(firsts), np.concatenate(lasts), np.concatenate(seg_lengths)
    # (Pf^-1 Pl)^-1 (Gf^-1 Gl) = Pl^-1 Pf Gf^-1 Gl: invert each trajectory once, not each segment.
    error = invert_affine(pred_full[last]) @ pred_full[first] @ invert_affine(gt[first]) @ gt[last]
    t_err = np.linalg.norm(error[:, :3, 3], axis=1) / seg_length
    r_err = rotation_angle(error) / seg_length
    return seg_length, t_err, r_err


def kitti_odometry_metrics(
    pred: np.ndarray,
    gt: np.ndarray,
    alignment: str = "7dof",
    frame_ids: np.ndarray | None = None,
    lengths: Sequence[int] = SEGMENT_LENGTHS,
) -> OdometryResult:
    """KITTI odometry errors of a predicted trajectory against the ground truth.

    Args:
        pred: ``(N, 4, 4)`` or ``(N, 3, 4)`` predicted camera-to-world poses.
        gt: ``(M, 4, 4)`` or ``(M, 3, 4)`` ground-truth camera-to-world poses of the whole sequence.
        alignment: ``none`` | ``scale`` | ``6dof`` | ``7dof`` (default, the monocular protocol).
        frame_ids: ``(N,)`` ground-truth frame index of each predicted pose (any order); ``None``
            means the prediction holds every frame (then N must equal M).
        lengths: sub-sequence lengths in metres (the devkit's 100..800).

    Returns:
        :class:`OdometryResult`.
    """
    if alignment not in ALIGNMENTS:
        raise ValueError(f"alignment {alignment!r}: expected one of {', '.join(ALIGNMENTS)}")
    pred = as_homogeneous(pred, "prediction")
    gt = as_homogeneous(gt, "ground truth")
    ids = _check_frame_ids(frame_ids, len(pred), len(gt))
    if len(ids) < 2:
        raise ValueError(f"prediction holds {len(ids)} pose(s); at least 2 are needed")
    for what, poses in (("prediction", pred), ("ground truth", gt)):
        bad = ~np.isfinite(poses).all(axis=(1, 2))
        if bad.any():
            raise ValueError(f"{what} has non-finite poses at rows {np.flatnonzero(bad)[:5].tolist()}")
    order = np.argsort(ids)
    ids, pred = ids[order], pred[order]

    # Re-base both to the prediction's first frame; distances, and sub-sequence and RPE errors of
    # the ground truth, do not change under it, but the alignment and ATE do.
    pred = rebase(pred)
    gt = rebase(gt, at=int(ids[0]))
    gt_held = gt[ids]
    aligned, scale = align_trajectory(pred, gt_held, alignment)

    held = np.zeros(len(gt), dtype=bool)
    held[ids] = True
    pred_full = np.broadcast_to(np.eye(4), gt.shape).copy()
    pred_full[ids] = aligned
    seg_length, t_err, r_err = _segment_errors(gt, pred_full, held, lengths)
    per_length = {
        int(length): (
            float(t_err[seg_length == length].mean() * 100.0),
            float(r_err[seg_length == length].mean() * _RAD_PER_M_TO_DEG_PER_100M),
        )
        for length in lengths
        if np.any(seg_length == length)
    }
    no_segments = len(seg_length) == 0  # ground truth shorter than the shortest length
    t_rel = np.nan if no_segments else float(t_err.mean() * 100.0)
    r_rel = np.nan if no_segments else float(r_err.mean() * _RAD_PER_M_TO_DEG_PER_100M)

    ate_rmse = float(np.sqrt(np.mean(np.sum((gt_held[:, :3, 3] - aligned[:, :3, 3]) ** 2, axis=1))))

    pair = np.flatnonzero(np.diff(ids) == 1)  # consecutive frames t, t+1 both held
    if len(pair) == 0:
        raise ValueError("prediction holds no two consecutive frames; RPE needs at least one pair t, t+1")
    # (G_t^-1 G_t+1)^-1 (P_t^-1 P_t+1) = G_t+1^-1 G_t P_t^-1 P_t+1
    rel_err = (
        invert_affine(gt_held[pair + 1]) @ gt_held[pair] @ invert_affine(aligned[pair]) @ aligned[pair + 1]
    )
    rpe_trans = np.linalg.norm(rel_err[:, :3, 3], axis=1)
    rpe_rot = np.degrees(rotation_angle(rel_err))

    # windows of SNIPPET_LENGTH consecutive held frames; the alignment cancels in each window's re-basing
    span = SNIPPET_LENGTH - 1
    snippet_rows = np.flatnonzero(ids[span:] - ids[:-span] == span) if len(ids) > span else np.zeros(0, np.int64)
    snippets = snippet_ate(pred, gt_held, SNIPPET_LENGTH, snippet_rows)

    return OdometryResult(
        t_rel=t_rel,
        r_rel=r_rel,
        ate_rmse=ate_rmse,
        rpe_trans=float(rpe_trans.mean()),
        rpe_rot=float(rpe_rot.mean()),
        per_length=per_length,
        aligned=aligned,
        gt=gt_held,
        frame_ids=ids,
        rpe_frame_ids=ids[pair],
        rpe_trans_per_frame=rpe_trans,
        rpe_rot_per_frame=rpe_rot,
        num_segments=len(seg_length),
        scale=scale,
        alignment=alignment,
        snippet_ate_mean=float(snippets.mean()) if len(snippets) else float("nan"),
        snippet_ate_std=float(snippets.std()) if len(snippets) else float("nan"),
        snippet_frame_ids=ids[snippet_rows],
        snippet_ate_per_snippet=snippets,
    )


def average_summaries(summaries: Sequence[dict[str, float]]) -> dict[str, float]:
    """Mean over sequences of each headline number (the "average" row of the paper's tables).

    Args:
        summaries: one :meth:`OdometryResult.summary` dict per sequence (every :data:`SUMMARY_KEYS`);
            ``snippet_ate_std`` averages the sequences' standard deviations.
    """
    if not summaries:
        raise ValueError("no sequences to average")
    return {key: float(np.mean([s[key] for s in summaries])) for key in SUMMARY_KEYS}


class OdometryMetric(torchmetrics.Metric):
    """KITTI odometry metrics accumulated from predicted relative motions, DDP-safe.

    Each ``update`` holds a batch of relative motions ``M_t = P_t^-1 P_{t+1}`` of frame pairs
    (t, t+1) with the sequence id and t. ``compute`` gathers them, sorts each sequence by frame,
    drops repeated (sequence, frame) pairs (DistributedSampler pads ranks by repeating samples),
    chains them into a trajectory starting at the identity and calls
    :func:`kitti_odometry_metrics` against the ground truth.

    Args:
        gt_poses: ``{sequence name: (M, 4, 4) ground-truth poses}``.
        alignment: ``none`` | ``scale`` | ``6dof`` | ``7dof``.
        sequences: names that ``seq_id`` indexes (default: ``sorted(gt_poses)``); each must be a key
            of ``gt_poses``.
        require_all_sequences: if False, sequences that received no frame at all are left out of
            the result (a sequence that received only some frames is always an error).

    After ``compute``: ``trajectories`` ``{seq: (M, 4, 4)}`` the chained, un-aligned predictions (what
    goes into ``NN.txt``) and ``results`` ``{seq: OdometryResult}``.
    """

    full_state_update = False
    is_differentiable = False
    higher_is_better = False

    def __init__(
        self,
        gt_poses: dict[str, np.ndarray],
        alignment: str = "7dof",
        sequences: Sequence[str] | None = None,
        require_all_sequences: bool = True,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        if alignment not in ALIGNMENTS:
            raise ValueError(f"alignment {alignment!r}: expected one of {', '.join(ALIGNMENTS)}")
        if not gt_poses:
            raise ValueError("gt_poses is empty: expected {sequence name: (M, 4, 4) poses}")
        self.sequences = list(sorted(gt_poses) if sequences is None else sequences)
        missing = [s for s in self.sequences if s not in gt_poses]
        if missing:
            raise ValueError(
                f"sequences {missing} have no ground truth in gt_poses (keys: {sorted(gt_poses)})"
            )
        self.gt_poses = {s: as_homogeneous(gt_poses[s], f"gt_poses[{s!r}]") for s in self.sequences}
        self.alignment = alignment
        self.require_all_sequences = require_all_sequences
        self.add_state("seq_id", default=[], dist_reduce_fx="cat")
        self.add_state("index", default=[], dist_reduce_fx="cat")
        self.add_state("rel_pose", default=[], dist_reduce_fx="cat")
        self.trajectories: dict[str, np.ndarray] = {}
        self.results: dict[str, OdometryResult] = {}

    def update(self, seq_id: torch.Tensor, index: torch.Tensor, rel_pose: torch.Tensor) -> None:
        """Add a batch.

        Args:
            seq_id: ``(B,)`` long, index into ``sequences``.
            index: ``(B,)`` long, frame t of the pair (t, t+1).
            rel_pose: ``(B, 4, 4)`` relative motion ``M_t`` (kept in float64 so long chains stay exact).
        """
        seq_id, index = torch.as_tensor(seq_id), torch.as_tensor(index)
        batch = seq_id.shape[0] if seq_id.ndim == 1 else -1
        if seq_id.ndim != 1 or index.shape != (batch,) or rel_pose.shape != (batch, 4, 4):
            raise ValueError(
                "OdometryMetric.update: expected seq_id (B,), index (B,), rel_pose (B, 4, 4); got "
                f"{tuple(seq_id.shape)}, {tuple(index.shape)}, {tuple(rel_pose.shape)}"
            )
        self.seq_id.append(seq_id.detach().long())
        self.index.append(index.detach().long().to(seq_id.device))
        self.rel_pose.append(rel_pose.detach().to(torch.float64))

    def _gathered(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """States as NumPy ``seq_id (K,)``, ``index (K,)``, ``rel_pose (K, 4, 4)`` (K = 0 if none)."""
        if isinstance(self.seq_id, list) and len(self.seq_id) == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 4, 4))
        return tuple(dim_zero_cat(s).cpu().numpy() for s in (self.seq_id, self.index, self.rel_pose))

    def compute(self) -> dict[str, dict[str, float]]:
        """``{seq: {t_rel, r_rel, ate_rmse, rpe_trans, rpe_rot}, ..., "average": {...}}``."""
        seq_id, index, rel_pose = self._gathered()
        unknown = np.setdiff1d(seq_id, np.arange(len(self.sequences)))
        if len(unknown):
            raise ValueError(f"seq_id values {unknown.tolist()} do not index sequences {self.sequences}")
        self.trajectories, self.results = {}, {}
        for k, seq in enumerate(self.sequences):
            mine = seq_id == k
            if not mine.any() and not self.require_all_sequences:
                continue
            frames, motions = index[mine], rel_pose[mine]
            order = np.argsort(frames, kind="stable")
            frames, motions = frames[order], motions[order]
            first = np.ones(len(frames), dtype=bool)
            first[1:] = frames[1:] != frames[:-1]  # drop repeats (DDP padding)
            frames, motions = frames[first], motions[first]
            n_pairs = len(self.gt_poses[seq]) - 1
            missing = np.setdiff1d(np.arange(n_pairs), frames)
            outside = frames[(frames < 0) | (frames >= n_pairs)]
            if len(outside):
                raise ValueError(
                    f"sequence {seq}: frame indices {outside[:10].tolist()} are outside its pairs 0..{n_pairs - 1}"
                )
            if len(missing):
                shown = ", ".join(map(str, missing[:20])) + (" ..." if len(missing) > 20 else "")
                raise ValueError(
                    f"sequence {seq}: relative motions missing for {len(missing)} of {n_pairs} frames "
                    f"(frame indices {shown})"
                )
            self.trajectories[seq] = chain_relative_poses(motions)
            self.results[seq] = kitti_odometry_metrics(
                self.trajectories[seq], self.gt_poses[seq], self.alignment
            )
        if not self.results:
            raise ValueError(f"OdometryMetric.compute: no frames received for any of {self.sequences}")
        out = {seq: result.summary() for seq, result in self.results.items()}
        out["average"] = average_summaries(list(out.values()))
        return out

    def reset(self) -> None:
        """Clear the states and the trajectories / results of the last compute."""
        super().reset()
        self.trajectories, self.results = {}, {}


def odometry_metric_of(datamodule: Any, split: str, alignment: str = "7dof") -> OdometryMetric:
    """The :class:`OdometryMetric` of a data module's ``split`` (``sequences(split)``, ``gt_poses(split)``).

    Raises:
        ValueError: a sequence of the split has no ground-truth poses (one line naming them).
    """
    sequences = list(datamodule.sequences(split))
    gt = datamodule.gt_poses(split)
    missing = [s for s in sequences if s not in gt]
    if missing:
        raise ValueError(f"{split} sequences {missing} have no ground-truth poses (<root>/poses/NN.txt): "
                         f"odometry metrics need them")
    return OdometryMetric(gt, alignment=alignment, sequences=sequences)
