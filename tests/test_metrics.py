"""KITTI odometry and depth metrics: published test vectors, constructed cases with known answers,
a plain devkit-style loop as an independent check, and the torchmetrics wrappers (incl. DDP merging)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from conftest import DATA
from fusionvo.metrics import (
    DEPTH_METRIC_KEYS,
    DepthMetric,
    OdometryMetric,
    align_trajectory,
    depth_metrics,
    kitti_odometry_metrics,
    rotation_angle,
)
from fusionvo.trajectory import chain_relative_poses, load_kitti_poses, relative_poses

KITTI = DATA / "kitti_odometry"
REFERENCE = json.loads((KITTI / "reference_metrics.json").read_text())
REFERENCE_CASES = [(m, s) for m, seqs in REFERENCE["methods"].items() for s in seqs]
REFERENCE_FIELDS = {
    "t_rel_percent": "t_rel",
    "r_rel_deg_per_100m": "r_rel",
    "ate_rmse_m": "ate_rmse",
    "rpe_trans_m": "rpe_trans",
    "rpe_rot_deg": "rpe_rot",
}


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def drive(n: int = 1000, step: float = 1.07, seed: int = 0) -> np.ndarray:
    """A car-like camera-to-world path from the identity: forward along the camera z axis,
    turning (yaw) and pitching smoothly; ~n*step metres, so all of 100..800 m are present."""
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(0.03 * np.sin(np.arange(n) / 40.0) + 0.002 * rng.standard_normal(n))
    pitch = 0.02 * np.sin(np.arange(n) / 90.0)
    yaw -= yaw[0]
    pitch -= pitch[0]
    P = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        P[i, :3, :3] = rot_y(yaw[i]) @ rot_x(pitch[i])
        if i:
            P[i, :3, 3] = P[i - 1, :3, 3] + P[i - 1, :3, :3] @ np.array([0.0, 0.0, step])
    return P


def noisy(P: np.ndarray, seed: int = 1, sigma_t: float = 0.02, sigma_r: float = 0.002) -> np.ndarray:
    """Re-chain P's relative motions with small random errors (a drifting odometry)."""
    rng = np.random.default_rng(seed)
    M = relative_poses(P)
    for m in M:
        a = rng.normal(0.0, sigma_r, 3)
        m[:3, :3] = m[:3, :3] @ rot_x(a[0]) @ rot_y(a[1]) @ rot_z(a[2])
        m[:3, 3] += rng.normal(0.0, sigma_t, 3)
    return chain_relative_poses(M)


def similarity(P: np.ndarray, scale: float, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Apply x -> scale * R x + t to the positions and R to the orientations of every pose."""
    out = P.copy()
    out[:, :3, :3] = R @ P[:, :3, :3]
    out[:, :3, 3] = scale * P[:, :3, 3] @ R.T + t
    return out


def devkit_loop(gt: np.ndarray, pred: dict[int, np.ndarray]):
    """The KITTI devkit's definitions written as plain per-frame loops (independent of the
    vectorised code): gt (M,4,4) re-based full ground truth, pred {frame: aligned 4x4 pose}."""
    dist = [0.0]
    for i in range(1, len(gt)):
        dist.append(dist[-1] + float(np.linalg.norm(gt[i, :3, 3] - gt[i - 1, :3, 3])))
    segments = []
    for first in range(0, len(gt), 10):
        for length in (100, 200, 300, 400, 500, 600, 700, 800):
            last = next((i for i in range(first, len(gt)) if dist[i] > dist[first] + length), -1)
            if last == -1 or first not in pred or last not in pred:
                continue
            d_gt = np.linalg.inv(gt[first]) @ gt[last]
            d_pred = np.linalg.inv(pred[first]) @ pred[last]
            err = np.linalg.inv(d_pred) @ d_gt
            angle = math.acos(max(min(0.5 * (np.trace(err[:3, :3]) - 1.0), 1.0), -1.0))
            segments.append((length, np.linalg.norm(err[:3, 3]) / length, angle / length))
    frames = sorted(pred)
    ate = math.sqrt(np.mean([np.sum((gt[i, :3, 3] - pred[i][:3, 3]) ** 2) for i in frames]))
    rpe_t, rpe_r = [], []
    for i in frames:
        if i + 1 in pred:
            err = np.linalg.inv(np.linalg.inv(gt[i]) @ gt[i + 1]) @ (np.linalg.inv(pred[i]) @ pred[i + 1])
            rpe_t.append(np.linalg.norm(err[:3, 3]))
            rpe_r.append(math.degrees(math.acos(max(min(0.5 * (np.trace(err[:3, :3]) - 1.0), 1.0), -1.0))))
    return segments, ate, float(np.mean(rpe_t)), float(np.mean(rpe_r))


# --- the acceptance test: published numbers --------------------------------------------------


@pytest.mark.parametrize(("method", "seq"), REFERENCE_CASES)
def test_reproduces_reference_metrics(method: str, seq: str) -> None:
    pred, frame_ids = load_kitti_poses(KITTI / "reference_trajectories" / method / f"{seq}.txt")
    gt, _ = load_kitti_poses(KITTI / "poses" / f"{seq}.txt")
    result = kitti_odometry_metrics(pred, gt, alignment="7dof", frame_ids=frame_ids).summary()
    expected = REFERENCE["methods"][method][seq]
    for field, key in REFERENCE_FIELDS.items():
        assert result[key] == pytest.approx(expected[field], abs=0.002), (method, seq, key)


# --- alignment ---------------------------------------------------------------------------------


def test_alignment_of_a_scaled_and_rotated_prediction() -> None:
    gt = drive()
    R, t = rot_z(0.4) @ rot_y(-1.1), np.array([5.0, -2.0, 30.0])
    pred = similarity(gt, 3.0, R, t)
    g = gt[:, :3, 3]  # gt starts at the identity, so re-based gt == gt

    sim = kitti_odometry_metrics(pred, gt, "7dof")
    assert sim.scale == pytest.approx(1 / 3)
    for key, value in sim.summary().items():
        # arccos near 1 turns round-off of ~1e-16 into angles of ~1e-8 rad, hence the looser bound.
        assert value == pytest.approx(0.0, abs=1e-5 if key in ("r_rel", "rpe_rot") else 1e-8), key
    np.testing.assert_allclose(sim.aligned, gt, atol=1e-9)

    # Re-basing removes the rigid part, so a least-squares scale finishes the job too.
    scale = kitti_odometry_metrics(pred, gt, "scale")
    assert scale.scale == pytest.approx(1 / 3)
    assert scale.ate_rmse == pytest.approx(0.0, abs=1e-8) and scale.t_rel == pytest.approx(0.0, abs=1e-8)

    # No alignment: positions 3x too far from the start -> ATE = 2 * RMS |g|, RPE = 2 * mean step,
    # no rotation error at all.
    none = kitti_odometry_metrics(pred, gt, "none")
    assert none.ate_rmse == pytest.approx(2 * np.sqrt(np.mean(np.sum(g**2, axis=1))), rel=1e-9)
    assert none.rpe_trans == pytest.approx(2 * 1.07, rel=1e-9)
    assert none.rpe_rot == pytest.approx(0.0, abs=1e-5) and none.r_rel == pytest.approx(0.0, abs=1e-5)
    # Each sub-sequence's error is twice its chord; a prediction standing still at the origin
    # (right orientations) has exactly the chord as error.
    standing = gt.copy()
    standing[:, :3, 3] = 0.0
    chords = [seg[1] for seg in devkit_loop(gt, dict(enumerate(standing)))[0]]
    assert none.t_rel == pytest.approx(2 * 100 * np.mean(chords), rel=1e-9)

    # Rigid only: the best rigid fit of 3g onto g is the identity rotation shifted by -2 mean(g):
    # residual g - (3g - 2 mean g) = -2 (g - mean g).
    rigid = kitti_odometry_metrics(pred, gt, "6dof")
    assert rigid.scale == 1.0
    expected = 2 * np.sqrt(np.mean(np.sum((g - g.mean(axis=0)) ** 2, axis=1)))
    assert rigid.ate_rmse == pytest.approx(expected, rel=1e-7)
    assert rigid.rpe_trans == pytest.approx(2 * 1.07, rel=1e-7)  # scale is not recovered


def test_align_trajectory_recovers_rigid_motion_but_6dof_not_scale() -> None:
    gt = noisy(drive(400), seed=3)  # any trajectory
    R, t = rot_x(0.3) @ rot_z(2.0), np.array([-7.0, 1.0, 4.0])

    rigid_pred = similarity(gt, 1.0, R.T, -R.T @ t)  # inverse rigid motion of (R, t)
    aligned, s = align_trajectory(rigid_pred, gt, "6dof")
    assert s == 1.0
    np.testing.assert_allclose(aligned, gt, atol=1e-9)
    unaligned, _ = align_trajectory(rigid_pred, gt, "none")
    np.testing.assert_array_equal(unaligned, rigid_pred)
    assert np.abs(unaligned - gt).max() > 1.0

    sim_pred = similarity(gt, 0.25, R, t)
    aligned, s = align_trajectory(sim_pred, gt, "7dof")
    assert s == pytest.approx(4.0)
    np.testing.assert_allclose(aligned, gt, atol=1e-9)
    aligned6, s6 = align_trajectory(sim_pred, gt, "6dof")
    assert s6 == 1.0
    assert np.abs(aligned6[:, :3, 3] - gt[:, :3, 3]).max() > 1.0

    scaled = gt.copy()
    scaled[:, :3, 3] *= 0.5
    aligned, s = align_trajectory(scaled, gt, "scale")
    assert s == pytest.approx(2.0)
    np.testing.assert_allclose(aligned, gt, atol=1e-9)


def test_bad_alignment_and_degenerate_inputs_are_rejected() -> None:
    gt = drive(50)
    with pytest.raises(ValueError, match="alignment 'sim3'"):
        kitti_odometry_metrics(gt, gt, "sim3")
    still = np.tile(np.eye(4), (50, 1, 1))
    with pytest.raises(ValueError, match="does not move"):
        kitti_odometry_metrics(still, gt, "7dof")
    with pytest.raises(ValueError, match="49 poses but the ground truth has 50"):
        kitti_odometry_metrics(gt[:49], gt)
    bad = gt.copy()
    bad[7, 0, 3] = np.nan
    with pytest.raises(ValueError, match=r"non-finite poses at rows \[7\]"):
        kitti_odometry_metrics(bad, gt)
    with pytest.raises(ValueError, match="outside the ground truth's frames"):
        kitti_odometry_metrics(gt[:3], gt, frame_ids=np.array([0, 1, 50]))


def test_rotation_angle_known_values_and_clipping() -> None:
    R = np.stack([np.eye(3), rot_x(0.5), rot_y(-2.0), rot_z(math.pi)])
    np.testing.assert_allclose(rotation_angle(R), [0.0, 0.5, 2.0, math.pi], atol=1e-7)
    # Round-off can push the trace just above 3: the angle must be 0, not NaN.
    assert rotation_angle(np.eye(3) * (1 + 1e-12)) == 0.0


def test_a_run_holding_later_frames_is_drawn_on_them_in_frame_zero_coordinates() -> None:
    gt = drive(120)
    held = np.arange(30, 120)
    moved = similarity(gt[held], 2.5, rot_y(0.4), np.array([3.0, -1.0, 7.0]))  # exact up to a similarity
    result = kitti_odometry_metrics(moved, gt, alignment="7dof", frame_ids=held)
    drawn = result.aligned_in_sequence_frame(gt)
    np.testing.assert_allclose(drawn, (np.linalg.inv(gt[0]) @ gt)[held], atol=1e-6)
    # Without the move the path would start at the origin, 30 frames (~30 m) away from its frames.
    assert np.linalg.norm(result.aligned[0, :3, 3] - drawn[0, :3, 3]) > 20


def test_short_sequence_has_no_segments() -> None:
    gt = drive(60)  # ~64 m < 100 m
    result = kitti_odometry_metrics(noisy(gt), gt)
    assert result.num_segments == 0 and result.per_length == {}
    assert math.isnan(result.t_rel) and math.isnan(result.r_rel)
    assert result.ate_rmse > 0 and result.rpe_trans > 0


# --- independent check of the vectorised code, full and with skipped frames ---------------------


def _check_against_loop(result, gt_full: np.ndarray) -> None:
    rebased_gt = np.linalg.inv(gt_full[result.frame_ids[0]]) @ gt_full
    pred = {int(i): p for i, p in zip(result.frame_ids, result.aligned)}
    segments, ate, rpe_t, rpe_r = devkit_loop(rebased_gt, pred)
    assert result.num_segments == len(segments)
    assert result.t_rel == pytest.approx(100 * np.mean([s[1] for s in segments]), rel=1e-9)
    assert result.r_rel == pytest.approx(180 / math.pi * 100 * np.mean([s[2] for s in segments]), rel=1e-9)
    for length, (t_rel, _) in result.per_length.items():
        assert t_rel == pytest.approx(100 * np.mean([s[1] for s in segments if s[0] == length]), rel=1e-9)
    assert result.ate_rmse == pytest.approx(ate, rel=1e-9)
    assert result.rpe_trans == pytest.approx(rpe_t, rel=1e-9)
    assert result.rpe_rot == pytest.approx(rpe_r, rel=1e-6)


def test_vectorised_metrics_equal_the_devkit_loop() -> None:
    gt = drive(900)
    pred = similarity(noisy(gt, seed=5), 0.3, rot_y(0.7), np.array([1.0, 2.0, 3.0]))
    for alignment in ("none", "scale", "6dof", "7dof"):
        result = kitti_odometry_metrics(pred, gt, alignment)
        assert len(result.per_length) == 8
        _check_against_loop(result, gt)


def test_skipped_frames_use_only_held_frames() -> None:
    gt = drive(900)
    pred_full = noisy(gt, seed=7)
    held = np.setdiff1d(np.arange(12, 900), np.r_[300:340, 501, 777])  # late start and gaps
    shuffled = np.random.default_rng(0).permutation(len(held))
    result = kitti_odometry_metrics(pred_full[held[shuffled]], gt, "7dof", frame_ids=held[shuffled])
    np.testing.assert_array_equal(result.frame_ids, held)
    assert set(result.rpe_frame_ids) == {i for i in held if i + 1 in set(held)}
    _check_against_loop(result, gt)

    # Sub-sequences need both end frames: fewer than with every frame, none starting before frame 12.
    full = kitti_odometry_metrics(pred_full, gt, "7dof")
    assert 0 < result.num_segments < full.num_segments

    # The same frames given as a complete indexed prediction equal the plain one.
    complete = kitti_odometry_metrics(pred_full[::-1], gt, "7dof", frame_ids=np.arange(900)[::-1])
    assert complete.summary() == pytest.approx(full.summary(), rel=1e-12)

    # A partial prediction that is exact where it holds frames has no error at all.
    exact = kitti_odometry_metrics(
        similarity(gt, 2.0, rot_x(1.0), np.ones(3))[held], gt, "7dof", frame_ids=held
    )
    for key, value in exact.summary().items():
        assert value == pytest.approx(0.0, abs=1e-5 if key in ("r_rel", "rpe_rot") else 1e-8), key


# --- torchmetrics wrapper -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def two_sequences() -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    gt = {s: load_kitti_poses(KITTI / "poses" / f"{s}.txt")[0] for s in ("04", "10")}
    pred = {
        s: load_kitti_poses(KITTI / "reference_trajectories" / "SC-SfMLearner" / f"{s}.txt")[0] for s in gt
    }
    return gt, pred


def _batches(pred: dict[str, np.ndarray], sequences: list[str]):
    """All (seq_id, index, M_t) of the sequences, with M_t in float32 as a network gives it."""
    seq_id = np.concatenate([np.full(len(pred[s]) - 1, k) for k, s in enumerate(sequences)])
    index = np.concatenate([np.arange(len(pred[s]) - 1) for s in sequences])
    rel = np.concatenate([relative_poses(pred[s]) for s in sequences])
    return torch.from_numpy(seq_id), torch.from_numpy(index), torch.from_numpy(rel).float()


def test_odometry_metric_matches_function_out_of_order(two_sequences) -> None:
    gt, pred = two_sequences
    sequences = sorted(gt)
    seq_id, index, rel = _batches(pred, sequences)
    metric = OdometryMetric(gt, alignment="7dof")
    order = torch.from_numpy(np.random.default_rng(0).permutation(len(seq_id)))
    for chunk in torch.split(order, 64):
        metric.update(seq_id[chunk], index[chunk], rel[chunk])
    out = metric.compute()
    assert set(out) == {"04", "10", "average"}
    for k, s in enumerate(sequences):
        in_order = rel[seq_id == k].double().numpy()  # _batches lists each sequence's frames in order
        expected = kitti_odometry_metrics(chain_relative_poses(in_order), gt[s]).summary()
        assert out[s] == pytest.approx(expected, rel=1e-9)
        # float32 motions chained over 1200 frames stay close to the float64 trajectory.
        assert out[s] == pytest.approx(kitti_odometry_metrics(pred[s], gt[s]).summary(), abs=2e-3)
        np.testing.assert_allclose(metric.trajectories[s], pred[s], atol=1e-2)
        assert metric.results[s].ate_rmse == out[s]["ate_rmse"]
    for key in out["average"]:
        assert out["average"][key] == pytest.approx(np.mean([out[s][key] for s in sequences]))


def test_odometry_metric_merged_ranks_with_padding_equal_single(two_sequences) -> None:
    gt, pred = two_sequences
    seq_id, index, rel = _batches(pred, sorted(gt))
    single = OdometryMetric(gt)
    single.update(seq_id, index, rel)
    expected = single.compute()

    # Two ranks: interleaved halves, each padded with repeats of the other's samples (as
    # DistributedSampler does), merged like a DDP gather.
    n = len(seq_id)
    rank0, rank1 = np.r_[0:n:2, 1, 3, 5], np.r_[1:n:2, 0, 2]
    ranks = [OdometryMetric(gt), OdometryMetric(gt)]
    for metric, part in zip(ranks, (rank0, rank1)):
        for chunk in np.array_split(part, 5):
            metric.update(seq_id[chunk], index[chunk], rel[chunk])
    ranks[0].merge_state(ranks[1])
    merged = ranks[0].compute()
    for s in expected:
        assert merged[s] == pytest.approx(expected[s], rel=1e-12)


def test_odometry_metric_reports_missing_frames(two_sequences) -> None:
    gt, pred = two_sequences
    seq_id, index, rel = _batches(pred, sorted(gt))
    keep = ~((seq_id == 1) & ((index == 17) | (index == 400)))
    metric = OdometryMetric(gt)
    metric.update(seq_id[keep], index[keep], rel[keep])
    with pytest.raises(
        ValueError,
        match=r"sequence 10: relative motions missing for 2 of 1200 frames \(frame indices 17, 400\)",
    ):
        metric.compute()

    only_first = OdometryMetric(gt)
    first = seq_id == 0
    only_first.update(seq_id[first], index[first], rel[first])
    with pytest.raises(ValueError, match="sequence 10: relative motions missing for 1200 of 1200"):
        only_first.compute()
    partial_ok = OdometryMetric(gt, require_all_sequences=False)
    partial_ok.update(seq_id[first], index[first], rel[first])
    assert set(partial_ok.compute()) == {"04", "average"}

    with pytest.raises(ValueError, match=r"sequences \['11'\] have no ground truth"):
        OdometryMetric(gt, sequences=["04", "11"])
    bad = OdometryMetric(gt)
    bad.update(torch.tensor([2]), torch.tensor([0]), torch.eye(4)[None])
    with pytest.raises(ValueError, match=r"seq_id values \[2\]"):
        bad.compute()
    with pytest.raises(ValueError, match="expected seq_id"):
        bad.update(torch.tensor([0, 0]), torch.tensor([0]), torch.eye(4)[None])


# --- depth ---------------------------------------------------------------------------------------


def _depth_gt(seed: int = 0, shape=(3, 1, 16, 24)) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    gt = 1.0 + 49.0 * torch.rand(shape, generator=gen, dtype=torch.float64)  # x1.5 stays below 80 m
    gt[:, :, :2] = 0.0  # no LiDAR return
    gt[:, :, -1, :5] = 95.0  # beyond 80 m: invalid
    return gt


def test_depth_metrics_known_values() -> None:
    gt = _depth_gt()
    valid = (gt > 1e-3) & (gt <= 80)
    scaled = depth_metrics(gt * 2.0, gt, median_scaling=True)
    for key in ("abs_rel", "sq_rel", "rmse", "rmse_log"):
        assert scaled[key] == pytest.approx(0.0, abs=1e-12), key
    assert scaled["a1"] == scaled["a2"] == scaled["a3"] == 1.0

    # Without scaling, pred = 1.5 gt: abs rel 0.5, sq rel 0.25 g, RMSE 0.5 g, RMSE log ln 1.5,
    # ratio 1.5 fails 1.25 but passes 1.25^2 and 1.25^3.
    raw = depth_metrics(gt * 1.5, gt, median_scaling=False)
    g = [gt[b][valid[b]] for b in range(len(gt))]
    assert raw["abs_rel"] == pytest.approx(0.5)
    assert raw["sq_rel"] == pytest.approx(np.mean([0.25 * x.mean().item() for x in g]))
    assert raw["rmse"] == pytest.approx(np.mean([0.5 * x.pow(2).mean().sqrt().item() for x in g]))
    assert raw["rmse_log"] == pytest.approx(math.log(1.5))
    assert (raw["a1"], raw["a2"], raw["a3"]) == (0.0, 1.0, 1.0)

    # Predictions beyond 80 m are clamped to 80 m.
    far = depth_metrics(torch.full_like(gt, 500.0), gt, median_scaling=False)
    assert far["rmse"] == pytest.approx(np.mean([(80.0 - x).pow(2).mean().sqrt().item() for x in g]))


def test_depth_median_scaling_uses_the_true_median() -> None:
    gt = torch.tensor([[1.0, 2.0, 3.0, 10.0]])
    pred = torch.tensor([[1.0, 1.0, 1.0, 1.0]])  # scaled by median(gt) = 2.5 (not the lower middle, 2)
    out = depth_metrics(pred, gt)
    expected_abs_rel = np.mean(np.abs(np.array([1, 2, 3, 10]) - 2.5) / np.array([1, 2, 3, 10]))
    assert out["abs_rel"] == pytest.approx(expected_abs_rel)


def test_depth_metric_accumulates_and_merges() -> None:
    gt = torch.cat([_depth_gt(1), _depth_gt(2)])
    pred = gt * (
        1.0 + 0.3 * torch.rand(gt.shape, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    )
    expected = depth_metrics(pred, gt)
    metric = DepthMetric()
    metric.update(pred[:4], gt[:4])
    other = DepthMetric()
    other.update(pred[4:], gt[4:])
    other.update(pred[:1] * 2, torch.zeros_like(gt[:1]))  # an image without valid depth is not counted
    metric.merge_state(other)
    out = metric.compute()
    assert int(metric.count) == 6
    for key in DEPTH_METRIC_KEYS:
        assert float(out[key]) == pytest.approx(expected[key], rel=1e-12), key
    assert 0.0 < expected["abs_rel"] < 0.2


def test_depth_bad_inputs() -> None:
    with pytest.raises(ValueError, match="differ in shape"):
        depth_metrics(torch.ones(1, 1, 4, 4), torch.ones(1, 1, 4, 5))
    with pytest.raises(ValueError, match="no ground-truth depth"):
        depth_metrics(torch.ones(2, 1, 4, 4), torch.zeros(2, 1, 4, 4))
    with pytest.raises(ValueError, match="median predicted depth"):
        depth_metrics(torch.zeros(1, 1, 4, 4), torch.ones(1, 1, 4, 4))
    with pytest.raises(ValueError, match="no image with valid ground-truth depth"), pytest.warns(UserWarning):
        DepthMetric().compute()  # torchmetrics warns about compute before update; we raise


def test_disparity_health_reads_a_flat_saturated_map_and_a_spread_one() -> None:
    from fusionvo.metrics import disparity_health

    flat = disparity_health(torch.full((2, 1, 4, 6), 0.99))  # the collapse of the fp32 runs
    assert flat["disp_mean"].item() == pytest.approx(0.99) and flat["disp_cv"].item() == pytest.approx(0.0, abs=1e-6)
    assert flat["disp_saturated"].item() == 1.0
    spread = torch.tensor([[0.25, 0.75], [0.25, 0.75]]).reshape(1, 1, 2, 2)
    health = disparity_health(torch.cat([spread, torch.tensor([0.01, 0.5, 0.5, 0.5]).reshape(1, 1, 2, 2)]))
    assert health["disp_mean"].item() == pytest.approx((0.5 + 1.51 / 4) / 2)
    cv_second = torch.tensor([0.01, 0.5, 0.5, 0.5]).std(unbiased=False).item() / (1.51 / 4)
    assert health["disp_cv"].item() == pytest.approx((0.5 + cv_second) / 2)  # std/mean per image, then averaged
    assert health["disp_saturated"].item() == pytest.approx(1 / 8)  # the one pixel at 0.01
