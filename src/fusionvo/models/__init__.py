"""Networks: the ResNet-18 trunk, the Monodepth2 depth net, the six pose nets of the paper's study
(a seventh, cross-attention, is the plug-in :mod:`fusionvo.models.attention`), their frozen inference copies."""

from fusionvo.geometry import disp_to_depth
from fusionvo.models.depth import DepthNet, DepthOutput
from fusionvo.models.frozen import freeze
from fusionvo.models.pose import (
    POSE_NETS,
    DepthPose,
    EarlyFusionPose,
    LateFusionPose,
    MiddleFusionPose,
    MultiLayerFusionPose,
    PoseNet,
    PoseRegressor,
    RgbPose,
    build_pose_net,
    pose_net_kwargs,
    start_from_rgb_pose,
)
from fusionvo.models.precision import module_precision, set_precision, tune_cpu_allocator
from fusionvo.models.resnet import (
    ChannelExchange,
    ExchangeCount,
    ExchangeSpec,
    ResNetTrunk,
    exchange_summary,
    load_torchvision_resnet18,
)

__all__ = [
    "POSE_NETS",
    "ChannelExchange",
    "DepthNet",
    "DepthOutput",
    "DepthPose",
    "EarlyFusionPose",
    "ExchangeCount",
    "ExchangeSpec",
    "LateFusionPose",
    "MiddleFusionPose",
    "MultiLayerFusionPose",
    "PoseNet",
    "PoseRegressor",
    "ResNetTrunk",
    "RgbPose",
    "build_pose_net",
    "disp_to_depth",
    "exchange_summary",
    "freeze",
    "load_torchvision_resnet18",
    "module_precision",
    "pose_net_kwargs",
    "set_precision",
    "start_from_rgb_pose",
    "tune_cpu_allocator",
]
