"""Evaluation metrics: KITTI odometry (t_rel, r_rel, ATE, RPE), RPE per camera condition and monocular depth, NumPy + torchmetrics."""

from fusionvo.metrics.conditions import (
    CONDITIONS,
    average_by_condition,
    condition_breakdown,
    load_frame_conditions,
    load_sections,
    rpe_by_condition,
)
from fusionvo.metrics.depth import (
    DEPTH_METRIC_KEYS,
    DepthMetric,
    depth_errors_per_image,
    depth_metrics,
    disparity_health,
)
from fusionvo.metrics.odometry import (
    ALIGNMENTS,
    ODOMETRY_KEYS,
    SEGMENT_LENGTHS,
    SUMMARY_KEYS,
    OdometryMetric,
    OdometryResult,
    align_trajectory,
    average_summaries,
    kitti_odometry_metrics,
    odometry_metric_of,
    rotation_angle,
    travelled_distance,
    umeyama,
)

__all__ = [
    "ALIGNMENTS",
    "ODOMETRY_KEYS",
    "CONDITIONS",
    "DEPTH_METRIC_KEYS",
    "SEGMENT_LENGTHS",
    "SUMMARY_KEYS",
    "DepthMetric",
    "OdometryMetric",
    "OdometryResult",
    "align_trajectory",
    "average_by_condition",
    "average_summaries",
    "condition_breakdown",
    "depth_errors_per_image",
    "depth_metrics",
    "disparity_health",
    "kitti_odometry_metrics",
    "load_frame_conditions",
    "load_sections",
    "odometry_metric_of",
    "rotation_angle",
    "rpe_by_condition",
    "travelled_distance",
    "umeyama",
]
