"""The six pose nets of the fusion study, each a small class over :class:`ResNetTrunk`.

Every net has the same call::

    net(rgb_target, rgb_source, disp_target, disp_source) -> (B, 6)   # T_target→source as [t, r]

with RGB ``(B, 3, H, W)`` in ``[0, 1]`` and sigmoid disparity ``(B, 1, H, W)`` (a net that does not use a
modality accepts ``None`` for it). Frames are stacked in the order ``[target, source]``; the regressor
output is multiplied by ``output_scale``.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from pathlib import Path
from typing import ClassVar

import torch
import torch.nn as nn
import torch.nn.functional as F

from fusionvo.geometry import invert_transform, mat_to_pose_vec, pose_vec_to_mat
from fusionvo.models.normalise import normalise_fixed, standardise
from fusionvo.models.recording import RecordsInitKwargs
from fusionvo.models.resnet import (
    FEATURE_CHANNELS,
    STREAM_LABELS,
    ExchangeCount,
    ExchangeSpec,
    ResNetTrunk,
    load_trunk_state,
)
from fusionvo.schema import expect_choice, expect_number

ROTATIONS = ("axisangle", "euler")
DEPTH_CHANNELS = (1, 3)
EXCHANGE_CHOICES = ("paper", "release", "all", "none")
RGB_NORMALISATIONS = (True, False, "per_pair")
HIDDEN = 512


class PoseRegressor(nn.Module):
    """Two FC layers with ReLU and a final FC: ``(N, in_features) -> (N, 6)`` = ``[t, r]`` (unscaled)."""

    def __init__(self, in_features: int, hidden: int = HIDDEN) -> None:
        super().__init__()
        self.fc1 = nn.Linear(in_features, hidden)
        self.fc2 = nn.Linear(hidden, hidden)
        self.fc3 = nn.Linear(hidden, 6)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.fc1(x), inplace=True)
        x = F.relu(self.fc2(x), inplace=True)
        return self.fc3(x)


class PoseNet(RecordsInitKwargs, nn.Module):
    """Base of the pose nets: input checks, pair stacking, output scale, precision handling.

    Args:
        height, width: input resolution (divisible by 32); the regressor's input size follows from it
            (``512 × H/32 × W/32``).
        rotation: ``"axisangle"`` or ``"euler"`` (x-y-z, ``R = Rx·Ry·Rz``), how ``r`` is read downstream.
        output_scale: factor on the regressor output (0.01; the authors' release uses 0.001).
        depth_channels: channels per disparity frame fed to the encoder: 1, or 3 (replicated as the
            authors do).
        pretrained: local path of a torchvision ``resnet18`` state dict for the encoder(s), or ``None``.
        normalize_rgb: feed RGB as ``(x - 0.45) / 0.225`` (``False``: raw ``[0, 1]`` as the authors' release;
            ``"per_pair"``: each pair standardised by its own mean and std over both frames, so a pair
            at a few per cent of the light gives the net the same input; both frames share the statistics,
            which keeps the antisymmetric output antisymmetric).
        temporal_order: the net was trained on time-ordered pairs ``[I_prev, I_cur]`` with output
            ``T_prev→cur`` (Monodepth2 / the authors' release); then a call with ``source_is_previous=True``
            stacks ``[source, target]`` and inverts the result, so the output is still ``T_target→source``.
        antisymmetric: return ``(f(a, b) − f(b, a)) / 2`` of the regressor ``f`` (both orders in one
            batched call), so swapping the frames negates the pose vector (≈ the inverse motion). A net
            that ignores its input can then only output zero: this removes the degenerate early-training
            solution where one constant rotation, with the per-pixel minimum over the sources t−1 and
            t+1, explains half of the forward-motion flow (see experiments/results/make_train_cpu.md).
    """

    name: ClassVar[str] = ""
    uses_rgb: ClassVar[bool] = True
    uses_depth: ClassVar[bool] = True

    def __init__(
        self,
        height: int,
        width: int,
        rotation: str = "axisangle",
        output_scale: float = 0.01,
        depth_channels: int = 1,
        pretrained: str | Path | None = None,
        normalize_rgb: bool | str = True,
        temporal_order: bool = False,
        antisymmetric: bool = False,
    ) -> None:
        super().__init__()
        for label, size in (("height", height), ("width", width)):
            if not isinstance(size, int) or size <= 0 or size % 32:
                raise ValueError(f"pose net {label} must be a positive multiple of 32, got {size!r}")
        if rotation not in ROTATIONS:
            raise ValueError(f"rotation must be one of {ROTATIONS}, got {rotation!r}")
        if depth_channels not in DEPTH_CHANNELS:
            raise ValueError(f"depth_channels must be one of {DEPTH_CHANNELS}, got {depth_channels!r}")
        if not output_scale > 0:
            raise ValueError(f"output_scale must be > 0, got {output_scale!r}")
        if not (isinstance(normalize_rgb, bool) or normalize_rgb == "per_pair"):
            raise ValueError(f"normalize_rgb must be one of {RGB_NORMALISATIONS}, got {normalize_rgb!r}")
        self.height, self.width = height, width
        self.rotation = rotation
        self.output_scale = float(output_scale)
        self.depth_channels = depth_channels
        self.normalize_rgb = normalize_rgb
        self.temporal_order = temporal_order
        self.antisymmetric = bool(antisymmetric)
        self.feature_size = FEATURE_CHANNELS[-1] * (height // 32) * (width // 32)

    # ----------------------------------------------------------------------------------- inputs
    def _check_frame(self, label: str, x: torch.Tensor | None, channels: int, used: bool) -> None:
        if x is None:
            if used:
                raise ValueError(f"{type(self).__name__} needs {label}, got None")
            return
        expected = (channels, self.height, self.width)
        if x.dim() != 4 or tuple(x.shape[1:]) != expected:
            raise ValueError(
                f"{type(self).__name__}: {label} must have shape "
                f"(B, {channels}, {self.height}, {self.width}) "
                f"(the net was built for {self.height}x{self.width}), got {tuple(x.shape)}"
            )

    def _pair_buffer(self, like: torch.Tensor, channels: int) -> torch.Tensor:
        """An empty ``(B, channels, H, W)`` input in the dtype / memory format of the net's first conv."""
        weight = next(m.weight for m in self.modules() if isinstance(m, nn.Conv2d))
        channels_last = weight.is_contiguous(memory_format=torch.channels_last)
        layout = torch.channels_last if channels_last else torch.contiguous_format
        shape = (like.shape[0], channels, *like.shape[2:])
        return torch.empty(shape, dtype=weight.dtype, device=like.device, memory_format=layout)

    def rgb_pair(self, first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
        """``(B, 3, H, W)`` ×2 → ``(B, 6, H, W)``, normalised as ``normalize_rgb`` says."""
        pair = self._pair_buffer(first, 6)  # filled in place: no concatenate-then-convert copies
        if self.normalize_rgb == "per_pair":
            first, second = standardise(first, second)
        elif self.normalize_rgb:
            first, second = normalise_fixed(first), normalise_fixed(second)
        pair[:, :3] = first
        pair[:, 3:] = second
        return pair

    def depth_pair(
        self, first: torch.Tensor, second: torch.Tensor, channels: int | None = None
    ) -> torch.Tensor:
        """``(B, 1, H, W)`` ×2 → ``(B, 2·c, H, W)``, each disparity repeated to ``c`` channels."""
        c = self.depth_channels if channels is None else channels
        pair = self._pair_buffer(first, 2 * c)
        pair[:, :c] = first
        pair[:, c:] = second
        return pair

    # ---------------------------------------------------------------------------------- forward
    def forward(
        self,
        rgb_target: torch.Tensor | None,
        rgb_source: torch.Tensor | None,
        disp_target: torch.Tensor | None = None,
        disp_source: torch.Tensor | None = None,
        source_is_previous: bool | torch.Tensor = False,
    ) -> torch.Tensor:
        """Relative pose ``T_target→source`` as ``(B, 6)`` = ``[t, r]`` (float32), times ``output_scale``.

        ``source_is_previous`` (bool or ``(B,)`` bool tensor) only matters for ``temporal_order`` nets:
        where true, the pair is fed as ``[source, target]`` and the prediction inverted.
        """
        self._check_frame("rgb_target", rgb_target, 3, self.uses_rgb)
        self._check_frame("rgb_source", rgb_source, 3, self.uses_rgb)
        self._check_frame("disp_target", disp_target, 1, self.uses_depth)
        self._check_frame("disp_source", disp_source, 1, self.uses_depth)
        swap = self._swap_flags(source_is_previous, rgb_target if self.uses_rgb else disp_target)
        if swap is not None:
            rgb_target, rgb_source = _swap_where(swap, rgb_target, rgb_source)
            disp_target, disp_source = _swap_where(swap, disp_target, disp_source)
        if self.antisymmetric:  # [a, b] and [b, a] stacked on the batch: one regressor call
            rgb_target, rgb_source = _both_orders(rgb_target, rgb_source)
            disp_target, disp_source = _both_orders(disp_target, disp_source)
        rgb = self.rgb_pair(rgb_target, rgb_source) if self.uses_rgb else None
        depth = self._depth_input(disp_target, disp_source) if self.uses_depth else None
        pose = self.regress(rgb, depth).float() * self.output_scale
        if self.antisymmetric:
            forward_order, reverse_order = pose.chunk(2)
            pose = (forward_order - reverse_order) / 2
        if swap is not None:
            inverse = mat_to_pose_vec(invert_transform(pose_vec_to_mat(pose, self.rotation)), self.rotation)
            pose = torch.where(swap[:, None], inverse, pose)
        return pose

    def _swap_flags(
        self, source_is_previous: bool | torch.Tensor, reference: torch.Tensor
    ) -> torch.Tensor | None:
        """``(B,)`` bool: which samples to feed as ``[source, target]``; ``None`` when there are none."""
        if not self.temporal_order:
            return None
        batch = reference.shape[0]
        flags = torch.as_tensor(source_is_previous, dtype=torch.bool, device=reference.device)
        if flags.dim() == 0:
            flags = flags.expand(batch)
        if tuple(flags.shape) != (batch,):
            raise ValueError(
                f"source_is_previous must be a bool or a ({batch},) tensor, got shape {tuple(flags.shape)}"
            )
        return flags if bool(flags.any()) else None

    def _depth_input(self, first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
        return self.depth_pair(first, second)

    def regress(self, rgb: torch.Tensor | None, depth: torch.Tensor | None) -> torch.Tensor:
        """Unscaled ``(B, 6)`` from the pairs ``rgb`` ``(B, 6, H, W)``, ``depth`` ``(B, 2c, H, W)``."""
        raise NotImplementedError

    def extra_losses(self) -> dict[str, torch.Tensor]:
        """Terms the net adds to the training loss, already weighted (``{name: scalar}``; logged as
        ``train/extra/<name>``). None by default; a plug-in's own regulariser goes here."""
        return {}

    # ------------------------------------------------------------------------- channel exchange
    def exchangeable_bn_scales(self) -> list[torch.Tensor]:
        """1-D γ of the exchangeable channels of every BN layer with channel exchange, per stream."""
        return []

    def exchange_fractions(self) -> dict[str, float]:
        """Fraction of ALL channels currently exchanged per BN layer and stream (nets with CE only)."""
        return {f"{c.layer}/{c.stream}": c.exchanged / c.channels for c in self.exchange_counts()}

    def exchange_counts(self) -> list[ExchangeCount]:
        """Exchanged and exchangeable channels per BN layer with channel exchange and stream."""
        return []

    def exchange_bn_weights(self) -> list[nn.Parameter]:
        """The γ of every BN layer with channel exchange, both streams (their own learning rate)."""
        return []

    def exchange_gammas(self) -> dict[str, torch.Tensor]:
        """Per BN layer with channel exchange: its γ ``(2, C)`` (stream 0 = RGB) as fp32 copies."""
        return {}


def _swap_where(
    swap: torch.Tensor, first: torch.Tensor | None, second: torch.Tensor | None
) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """Exchange ``first`` and ``second`` ``(B, C, H, W)`` where ``swap`` ``(B,)`` is true."""
    if first is None or second is None:
        return first, second
    mask = swap[:, None, None, None]
    return torch.where(mask, second, first), torch.where(mask, first, second)


def _both_orders(
    first: torch.Tensor | None, second: torch.Tensor | None
) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """``(B, C, H, W)`` ×2 → ``[first; second]`` and ``[second; first]`` ``(2B, C, H, W)``."""
    if first is None or second is None:
        return first, second
    return torch.cat([first, second]), torch.cat([second, first])


def _mix(alpha: torch.Tensor, first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
    """Softmax-weighted sum of two ``(B, 6)`` predictions."""
    weights = torch.softmax(alpha.float(), dim=0)
    return weights[0] * first.float() + weights[1] * second.float()


class RgbPose(PoseNet):
    """One encoder on the RGB pair (6 channels)."""

    name = "rgb"
    uses_depth = False

    def __init__(self, **common) -> None:
        super().__init__(**common)
        self.encoder = ResNetTrunk((3, 3), pretrained=common.get("pretrained"))
        self.regressor = PoseRegressor(self.feature_size)

    def regress(self, rgb, depth):
        return self.regressor(self.encoder.encode(rgb).flatten(1))


class DepthPose(PoseNet):
    """One encoder on the disparity pair (``2 · depth_channels`` channels)."""

    name = "depth"
    uses_rgb = False

    def __init__(self, **common) -> None:
        super().__init__(**common)
        c = self.depth_channels
        self.encoder = ResNetTrunk((c, c), pretrained=common.get("pretrained"))
        self.regressor = PoseRegressor(self.feature_size)

    def regress(self, rgb, depth):
        return self.regressor(self.encoder.encode(depth).flatten(1))


class EarlyFusionPose(PoseNet):
    """One encoder on the RGB-D pair stacked on channels: ``[rgb_t, rgb_s, disp_t, disp_s]``."""

    name = "early"

    def __init__(self, **common) -> None:
        super().__init__(**common)
        c = self.depth_channels
        self.encoder = ResNetTrunk((3, 3, c, c), pretrained=common.get("pretrained"))
        self.regressor = PoseRegressor(self.feature_size)

    def regress(self, rgb, depth):
        return self.regressor(self.encoder.encode(torch.cat([rgb, depth], dim=1)).flatten(1))


class LateFusionPose(PoseNet):
    """Two independent encoder+regressor nets (RGB, depth); their 6-vectors mixed by ``softmax(alpha)``."""

    name = "late"

    def __init__(self, **common) -> None:
        super().__init__(**common)
        c, pretrained = self.depth_channels, common.get("pretrained")
        self.rgb_encoder = ResNetTrunk((3, 3), pretrained=pretrained)
        self.depth_encoder = ResNetTrunk((c, c), pretrained=pretrained)
        self.rgb_regressor = PoseRegressor(self.feature_size)
        self.depth_regressor = PoseRegressor(self.feature_size)
        self.alpha = nn.Parameter(torch.ones(2))

    def regress(self, rgb, depth):
        rgb_pose = self.rgb_regressor(self.rgb_encoder.encode(rgb).flatten(1))
        depth_pose = self.depth_regressor(self.depth_encoder.encode(depth).flatten(1))
        return _mix(self.alpha, rgb_pose, depth_pose)


class MiddleFusionPose(PoseNet):
    """Two encoders; per-stream embeddings fused by Soft Fusion (Chen et al. 2019) before one regressor.

    ``e = [relu(rgb_embed(f_rgb)), relu(depth_embed(f_depth))]``, ``fused = e · sigmoid(soft_fusion(e))``,
    pose ``= regressor(fused)`` (the authors' released layout with ``embed_dim = 256``).
    """

    name = "middle"

    def __init__(self, embed_dim: int = 256, **common) -> None:
        super().__init__(**common)
        if embed_dim < 1:
            raise ValueError(f"embed_dim must be >= 1, got {embed_dim!r}")
        c, pretrained = self.depth_channels, common.get("pretrained")
        self.rgb_encoder = ResNetTrunk((3, 3), pretrained=pretrained)
        self.depth_encoder = ResNetTrunk((c, c), pretrained=pretrained)
        self.rgb_embed = nn.Linear(self.feature_size, embed_dim)
        self.depth_embed = nn.Linear(self.feature_size, embed_dim)
        self.soft_fusion = nn.Linear(2 * embed_dim, 2 * embed_dim)
        self.regressor = PoseRegressor(2 * embed_dim)

    def regress(self, rgb, depth):
        rgb_feat = F.relu(self.rgb_embed(self.rgb_encoder.encode(rgb).flatten(1)))
        depth_feat = F.relu(self.depth_embed(self.depth_encoder.encode(depth).flatten(1)))
        joint = torch.cat([rgb_feat, depth_feat], dim=1)
        return self.regressor(joint * torch.sigmoid(self.soft_fusion(joint)))


class MultiLayerFusionPose(PoseNet):
    """MLF-VO: two streams sharing every conv and the regressor, private BN, channel exchange.

    Channel exchange sits after the second BN of every residual block (:class:`ExchangeSpec`). Since the
    first conv is shared with the 6-channel RGB pair, the disparity pair is always fed as 6 channels
    (each frame repeated 3×), whatever ``depth_channels`` says. Both streams run through every conv
    and the regressor as ONE batched call; the two 6-vectors are mixed by ``softmax(alpha)``.

    Args:
        threshold: ``|γ|`` below which a channel is exchanged (0.02).
        exchange: ``"paper"`` (RGB may exchange its first half of channels, depth its second half),
            ``"release"`` (the authors' code: any channel below the threshold is swapped; the
            regulariser still sees the paper's halves), ``"all"``, or ``"none"`` (no exchange).
    """

    name = "mlf"

    def __init__(self, threshold: float = 0.02, exchange: str = "paper", **common) -> None:
        super().__init__(**common)
        expect_choice("fusion.pose_net.exchange", exchange, EXCHANGE_CHOICES)
        self.threshold = float(expect_number("fusion.pose_net.threshold", threshold, low=0, high=1,
                                             low_open=True, high_open=True))
        spec = None if exchange == "none" else ExchangeSpec(threshold=threshold, mode=exchange)
        self.encoder = ResNetTrunk((3, 3), num_streams=2, exchange=spec, pretrained=common.get("pretrained"))
        self.regressor = PoseRegressor(self.feature_size)
        self.alpha = nn.Parameter(torch.ones(2))

    def _depth_input(self, first, second):
        return self.depth_pair(first, second, channels=3)

    def regress(self, rgb, depth):
        batch = rgb.shape[0]
        poses = self.regressor(self.encoder.encode([rgb, depth]).flatten(1))
        return _mix(self.alpha, poses[:batch], poses[batch:])

    def exchangeable_bn_scales(self) -> list[torch.Tensor]:
        scales = []
        for _, exchange, bn in self.encoder.exchange_modules():
            for stream, span in enumerate(exchange.exchangeable):
                scales.append(bn[stream].weight[span])
        return scales

    def exchange_counts(self) -> list[ExchangeCount]:
        counts = []
        for name, exchange, bn in self.encoder.exchange_modules():
            mask = exchange.exchange_mask(bn.scales())
            for stream, label in enumerate(STREAM_LABELS):
                counts.append(ExchangeCount(
                    layer=f"{name}.bn2", stream=label, exchanged=int(mask[stream].sum()),
                    exchangeable=int(exchange.allowed[stream].sum()), channels=int(mask.shape[1]),
                ))
        return counts

    def exchange_bn_weights(self) -> list[nn.Parameter]:
        return [norm.weight for _, _, bn in self.encoder.exchange_modules() for norm in bn]

    def exchange_gammas(self) -> dict[str, torch.Tensor]:
        return {f"{name}.bn2": bn.scales().detach().float().cpu().clone()
                for name, _, bn in self.encoder.exchange_modules()}


def start_from_rgb_pose(
    net: PoseNet, encoder: Mapping[str, torch.Tensor], regressor: Mapping[str, torch.Tensor], where: str,
) -> list[str]:
    """Start every trunk of ``net`` from a trained RGB pose net's encoder, every regressor of its shape
    from its regressor; return the names of the started modules.

    Args:
        net: any of the six pose nets. encoder: an :class:`RgbPose` encoder's state dict (first conv
            ``(64, 6, 7, 7)``). regressor: its :class:`PoseRegressor` state dict. where: names the source
            in errors.

    The first conv goes to each trunk's first two frames (a disparity frame gets the filters summed over
    RGB) and further frames get zeros (:func:`load_trunk_state`): the RGB stream of late / middle, the
    shared convs of mlf and early fusion's RGB half start as the RGB net; a regressor whose input differs
    (middle's, after its embeddings) stays fresh.

    So rgb, early and attention start with the RGB net's output, middle and the others do not. Not every
    net can: middle reaches its regressor through ``embed_dim`` (256) linear maps of the RGB features,
    fewer than the RGB regressor's 512 hidden units, and mlf mixes its shared regressor's two outputs by
    ``softmax(alpha)``, whose depth weight is 0 only at ``-inf``, where it no longer learns. The controlled
    design's one rule for every row is therefore the trunks alone (:func:`fusionvo.controlled.load_pose_start`).
    """
    started = []
    for name, module in net.named_modules():
        if isinstance(module, ResNetTrunk):
            load_trunk_state(module, encoder, where, imagenet=False)
            started.append(name)
        elif isinstance(module, PoseRegressor) and all(
                key in regressor and regressor[key].shape == value.shape
                for key, value in module.state_dict().items()):
            module.load_state_dict(regressor, strict=True)
            started.append(name)
    return started


POSE_NETS: dict[str, type[PoseNet]] = {
    cls.name: cls
    for cls in (RgbPose, DepthPose, EarlyFusionPose, LateFusionPose, MiddleFusionPose, MultiLayerFusionPose)
}


def pose_net_kwargs(name: str) -> list[str]:
    """Keyword arguments ``build_pose_net(name, ...)`` accepts (the net's own, then the common ones)."""
    names: list[str] = []
    for init in (_pose_class(name).__init__, PoseNet.__init__):
        for param in inspect.signature(init).parameters.values():
            if param.name != "self" and param.kind is not param.VAR_KEYWORD and param.name not in names:
                names.append(param.name)
    return names


def _pose_class(name: str) -> type[PoseNet]:
    if name not in POSE_NETS:
        raise ValueError(f"unknown pose net {name!r}; valid names: {', '.join(POSE_NETS)}")
    return POSE_NETS[name]


def build_pose_net(name: str, **kwargs) -> PoseNet:
    """Build the pose net registered as ``name`` (rgb|depth|early|late|middle|mlf)."""
    cls = _pose_class(name)
    accepted = pose_net_kwargs(name)
    for key in kwargs:
        if key not in accepted:
            raise ValueError(f"pose net {name!r} got unknown option {key!r}; accepted: {', '.join(accepted)}")
    return cls(**kwargs)
