"""Files of a run directory that fusionvo.train writes besides Hydra's and the loggers' own.

``metrics.json`` (schema in docs/architecture.md, "Run directory"; :func:`json_safe` is the one helper
that makes a payload strict JSON), the resolved ``config.yaml``, and the constant-straight-motion
baseline that metrics.json carries for reference.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fusionvo.metrics import OdometryResult, average_summaries, condition_breakdown, kitti_odometry_metrics
from fusionvo.trajectory import chain_relative_poses, relative_poses
from fusionvo.utils.atomic import atomic_write_text

METRICS_FILE = "metrics.json"


def straight_motion_trajectory(gt: np.ndarray) -> np.ndarray:
    """Constant straight motion with the ground truth's mean step length.

    Args:
        gt: ``(N, 4, 4)`` ground-truth camera-to-world poses.

    Returns:
        ``(N, 4, 4)``: every ``M_t`` a translation along +z (forward) by the mean per-frame distance.
    """
    if len(gt) < 2:
        raise ValueError(f"a trajectory needs at least 2 poses for a baseline, got {len(gt)}")
    step = float(np.linalg.norm(relative_poses(gt)[:, :3, 3], axis=1).mean())
    motions = np.broadcast_to(np.eye(4), (len(gt) - 1, 4, 4)).copy()
    motions[:, 2, 3] = step
    return chain_relative_poses(motions)


def straight_motion_baseline(gt_poses: Mapping[str, np.ndarray], alignment: str = "7dof") -> dict[str, dict]:
    """The odometry metrics of :func:`straight_motion_trajectory` per sequence, plus their average.

    Evaluated exactly like the predictions (same alignment), so a model that cannot beat it has
    learnt no motion beyond the average speed.
    """
    results = {seq: result.summary() for seq, result in _straight_motion_results(gt_poses, alignment).items()}
    results["average"] = average_summaries(list(results.values()))
    return results


def straight_motion_conditions(
    gt_poses: Mapping[str, np.ndarray], labels: Mapping[str, np.ndarray], alignment: str = "7dof"
) -> dict[str, dict]:
    """The RPE per camera condition of :func:`straight_motion_trajectory`, per sequence and averaged.

    Args:
        gt_poses: ``{seq: (M, 4, 4)}`` ground-truth poses.
        labels: ``{seq: (M,) per-frame condition labels}`` (a sequence not in it is all normal).

    Returns:
        ``{seq: {condition: {rpe_trans, rpe_rot, pairs}}, ..., "average": {...}}``
        (:func:`fusionvo.metrics.condition_breakdown`).
    """
    return condition_breakdown(_straight_motion_results(gt_poses, alignment), labels)


def _straight_motion_results(gt_poses: Mapping[str, np.ndarray], alignment: str) -> dict[str, OdometryResult]:
    if not gt_poses:
        raise ValueError("straight_motion_baseline: no ground-truth sequences given")
    return {
        seq: kitti_odometry_metrics(straight_motion_trajectory(gt), gt, alignment)
        for seq, gt in sorted(gt_poses.items())
    }


def json_safe(value: Any) -> Any:
    """Floats that JSON cannot hold (NaN, Inf) become null; NumPy scalars become Python numbers."""
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(float(value)) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def write_metrics_json(run_dir: str | Path, payload: Mapping[str, Any]) -> Path:
    """Write ``<run_dir>/metrics.json`` atomically (a killed job never leaves half a file)."""
    text = json.dumps(json_safe(payload), indent=2, allow_nan=False) + "\n"
    return atomic_write_text(Path(run_dir) / METRICS_FILE, text)


def write_resolved_config(run_dir: str | Path, cfg: Any) -> Path:
    """Write ``<run_dir>/config.yaml`` (atomically): the composed config with every interpolation resolved."""
    from omegaconf import OmegaConf

    return atomic_write_text(Path(run_dir) / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))


def read_metrics_json(run_dir: str | Path) -> dict[str, Any]:
    """Read ``<run_dir>/metrics.json``."""
    path = Path(run_dir) / METRICS_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no metrics.json in this run directory")
    return json.loads(path.read_text())
