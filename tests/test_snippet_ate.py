"""The snippet ATE (SfMLearner / Monodepth2's pose metric) on trajectories whose errors are known by
construction, and its way into every odometry summary: ``evaluate``'s metrics.json, ``odometry``'s, a
training run's (``OdometryMetric``).

The hand-made cases move 1 m per frame along z. One frame offset by ``d = √6`` m sideways at the end of a
snippet gives the least-squares scale ``s = 30 / (30 + d²) = 5/6`` and the squared error sum
``30 (s − 1)² + (s d)² = 30 d² / (30 + d²) = 5``, hence ``√5 / 5``: the first (zero) frame counts in N = 5
(dividing by the 4 moving frames would give ``√5 / 4``).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from fusionvo.metrics.odometry import (
    SNIPPET_LENGTH,
    SUMMARY_KEYS,
    OdometryMetric,
    average_summaries,
    kitti_odometry_metrics,
    snippet_ate,
)
from fusionvo.trajectory import save_kitti_poses

OFFSET = math.sqrt(6.0)
ONE_OFFSET_ERROR = math.sqrt(5.0) / 5.0


def straight(frames: int) -> np.ndarray:
    """``(frames, 4, 4)`` camera-to-world poses 1 m apart along z, no rotation."""
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, 2, 3] = np.arange(frames, dtype=np.float64)
    return poses


def curved(frames: int) -> np.ndarray:
    """A drive that turns and climbs: rotations about y and x, steps of 0.8-1.2 m."""
    poses = [np.eye(4)]
    for k in range(1, frames):
        step = np.eye(4)
        yaw, pitch = 0.05 * np.sin(0.3 * k), 0.01 * np.cos(0.2 * k)
        cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
        step[:3, :3] = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]]) @ np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
        step[:3, 3] = [0.05, 0.01, 1.0 + 0.2 * np.sin(0.5 * k)]
        poses.append(poses[-1] @ step)
    return np.stack(poses)


def similarity(poses: np.ndarray, scale: float) -> np.ndarray:
    """``poses`` with every translation times ``scale``, then a rigid motion on the left."""
    out = poses.copy()
    out[:, :3, 3] *= scale
    rigid = np.eye(4)
    angle = 0.7
    rigid[:3, :3] = [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
    rigid[:3, 3] = [3.0, -1.0, 7.0]
    return rigid @ out


def offset(poses: np.ndarray, frames: list[int], d: float = OFFSET) -> np.ndarray:
    """``poses`` with the positions of ``frames`` moved ``d`` along x."""
    out = poses.copy()
    out[frames, 0, 3] += d
    return out


def test_a_prediction_equal_to_the_truth_up_to_a_scale_has_no_error() -> None:
    gt = curved(40)
    errors = snippet_ate(similarity(gt, 0.03), gt)
    assert errors.shape == (40 - SNIPPET_LENGTH + 1,)  # every start 0..N-5, the windows overlapping
    np.testing.assert_allclose(errors, 0.0, atol=1e-12)


def test_one_offset_frame_per_snippet_gives_the_computed_error() -> None:
    gt = straight(15)
    pred = offset(gt, [4, 9, 14])  # the last frame of the disjoint snippets 0-4, 5-9, 10-14
    np.testing.assert_allclose(snippet_ate(pred, gt, starts=np.array([0, 5, 10])), ONE_OFFSET_ERROR, rtol=1e-12)
    # the error does not depend on the prediction's own scale (the snippet's least-squares one replaces it)
    np.testing.assert_allclose(snippet_ate(similarity(pred, 5.0), gt, starts=np.array([0, 5, 10])),
                               ONE_OFFSET_ERROR, rtol=1e-12)


def test_mean_and_std_over_the_snippets_of_a_sequence() -> None:
    gt = straight(6)  # two snippets: frames 0-4 exact, frames 1-5 with frame 5 offset
    pred = offset(gt, [5])
    np.testing.assert_allclose(snippet_ate(pred, gt), [0.0, ONE_OFFSET_ERROR], atol=1e-12)
    for alignment in ("none", "7dof"):  # the alignment cancels in each snippet's re-basing
        result = kitti_odometry_metrics(pred, gt, alignment)
        assert result.snippet_ate_mean == pytest.approx(ONE_OFFSET_ERROR / 2, rel=1e-12)
        assert result.snippet_ate_std == pytest.approx(ONE_OFFSET_ERROR / 2, rel=1e-12)  # ddof 0
        np.testing.assert_array_equal(result.snippet_frame_ids, [0, 1])
        summary = result.summary()
        assert list(summary) == list(SUMMARY_KEYS)
        assert summary["snippet_ate_mean"] == pytest.approx(ONE_OFFSET_ERROR / 2, rel=1e-12)


def test_a_prediction_that_does_not_move_is_scored_at_scale_zero() -> None:
    gt = straight(5)
    errors = snippet_ate(np.tile(np.eye(4), (5, 1, 1)), gt)
    np.testing.assert_allclose(errors, [math.sqrt(0 + 1 + 4 + 9 + 16) / 5])


def test_only_windows_of_five_held_frames_count() -> None:
    gt = straight(12)
    held = np.setdiff1d(np.arange(12), [6])  # windows 0-4, 1-5 and 7-11
    pred = offset(gt, [11])
    result = kitti_odometry_metrics(pred[held], gt, "7dof", frame_ids=held)
    np.testing.assert_array_equal(result.snippet_frame_ids, [0, 1, 7])
    np.testing.assert_allclose(result.snippet_ate_per_snippet, [0.0, 0.0, ONE_OFFSET_ERROR], atol=1e-12)
    short = kitti_odometry_metrics(gt[:4], gt[:4], "7dof")  # no window of five frames
    assert math.isnan(short.snippet_ate_mean) and math.isnan(short.snippet_ate_std)
    assert math.isnan(average_summaries([short.summary(), result.summary()])["snippet_ate_mean"])


def test_the_metric_reaches_every_summary(tmp_path) -> None:
    from fusionvo.evaluate import evaluate_predictions
    from fusionvo.odometry import SequenceOdometry, evaluate

    gt = {"09": straight(6), "10": curved(12)}
    pred = {"09": offset(gt["09"], [5]), "10": similarity(gt["10"], 2.0)}
    for seq in gt:
        save_kitti_poses(tmp_path / "gt" / f"{seq}.txt", gt[seq])
        save_kitti_poses(tmp_path / "pred" / f"{seq}.txt", pred[seq])
    expected = {"09": ONE_OFFSET_ERROR / 2, "10": 0.0, "average": ONE_OFFSET_ERROR / 4}

    # fusionvo.evaluate: its metrics.json
    evaluation = evaluate_predictions(tmp_path / "pred", tmp_path / "gt", plots=False)
    written = json.loads(evaluation.metrics_path.read_text())["methods"]
    method = next(iter(written.values()))
    for seq, value in expected.items():
        assert method[seq]["snippet_ate_mean"] == pytest.approx(value, abs=1e-8)  # KITTI text precision
        assert "snippet_ate_std" in method[seq]

    # fusionvo.odometry: the summary its metrics.json holds
    runs = [SequenceOdometry(seq, pred[seq], np.zeros((len(gt[seq]) - 1, 4, 4)), 0.0, 0.0) for seq in gt]
    for seq, value in expected.items():
        assert evaluate(runs, gt)[seq]["snippet_ate_mean"] == pytest.approx(value, abs=1e-12)

    # a training run's test block (OdometryMetric over relative motions)
    metric = OdometryMetric(gt, sequences=["09", "10"])
    for k, seq in enumerate(["09", "10"]):
        motions = np.linalg.inv(pred[seq][:-1]) @ pred[seq][1:]
        n = len(motions)
        metric.update(torch.full((n,), k), torch.arange(n), torch.from_numpy(motions))
    computed = metric.compute()
    for seq, value in expected.items():
        assert computed[seq]["snippet_ate_mean"] == pytest.approx(value, abs=1e-9)
