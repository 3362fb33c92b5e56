"""Evaluation metrics: KITTI odometry (t_rel, r_rel, ATE, RPE) and monocular depth, NumPy + torchmetrics."""

from fusionvo.metrics.depth import DEPTH_METRIC_KEYS, DepthMetric, depth_errors_per_image, depth_metrics
from fusionvo.metrics.odometry import (
    ALIGNMENTS,
    SEGMENT_LENGTHS,
    SUMMARY_KEYS,
    OdometryMetric,
    OdometryResult,
    align_trajectory,
    average_summaries,
    kitti_odometry_metrics,
    rotation_angle,
    travelled_distance,
    umeyama,
)

__all__ = [
    "ALIGNMENTS",
    "DEPTH_METRIC_KEYS",
    "SEGMENT_LENGTHS",
    "SUMMARY_KEYS",
    "DepthMetric",
    "OdometryMetric",
    "OdometryResult",
    "align_trajectory",
    "average_summaries",
    "depth_errors_per_image",
    "depth_metrics",
    "kitti_odometry_metrics",
    "rotation_angle",
    "travelled_distance",
    "umeyama",
]
